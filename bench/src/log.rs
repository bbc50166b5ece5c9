//! `bench log`: subscribes to the telemetry services and writes a file (CSV, candump or MDF4)
//! until SIGINT/SIGTERM, the run-stop event, or the publisher leaving without one; reports what
//! it received and lost.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use io_adapters::candump::{CandumpWriter, LogFrame};
use io_adapters::telemetry::csv::CsvWriter;
use io_adapters::telemetry::mdf4::Mdf4Writer;
use io_adapters::telemetry::{
    wall_ns, CanSample, EventKind, EventSample, LossCounter, Stream, TelemetryConfig,
    TelemetryNode, TelemetrySample, TelemetrySubscriber,
};

use crate::rt_args::stop_on_signals;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Telemetry samples, one line each, header with units.
    Csv,
    /// CAN frames as a candump -L log.
    Candump,
    /// ASAM MDF 4.10: telemetry channels and CAN bus logging.
    Mf4,
}

#[derive(clap::Args)]
pub struct Args {
    /// Output format.
    #[arg(long, value_enum)]
    format: Format,
    /// Output file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Services to subscribe to, comma-separated (telemetry, can, events). Default: what the
    /// format writes, and events.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    services: Vec<String>,
    /// Service name prefix.
    #[arg(long, value_name = "P", default_value = "minibus")]
    prefix: String,
    /// Timestamps of the candump lines: `wall` (Unix time the frame was published, as candump
    /// prints) or `sim` (simulated time since the run started, as `bench run`'s can.log).
    #[arg(long, value_enum, default_value_t = TimeBase::Wall)]
    timestamps: TimeBase,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TimeBase {
    /// Wall-clock time, s since the Unix epoch.
    Wall,
    /// Simulated time, s since the run started.
    Sim,
}

enum Writer {
    Csv(CsvWriter<BufWriter<File>>),
    Candump(CandumpWriter<BufWriter<File>>, TimeBase),
    Mf4(Box<Mdf4Writer<BufWriter<File>>>),
}

impl Writer {
    fn telemetry(&mut self, s: &TelemetrySample) -> anyhow::Result<()> {
        match self {
            Writer::Csv(w) => w.write_sample(s)?,
            Writer::Mf4(w) => w.write_telemetry(s)?,
            Writer::Candump(..) => {}
        }
        Ok(())
    }

    fn can(&mut self, c: &CanSample) -> anyhow::Result<()> {
        match self {
            Writer::Candump(w, time) => {
                let t_ns = if c.wall_ns != 0 && *time == TimeBase::Wall {
                    c.wall_ns
                } else {
                    c.t_ns
                };
                w.write_frame(
                    t_ns,
                    &format!("can{}", c.port),
                    &LogFrame::Classic(c.frame()),
                )?
            }
            Writer::Mf4(w) => w.write_can(c),
            Writer::Csv(_) => {}
        }
        Ok(())
    }

    fn finish(self) -> anyhow::Result<()> {
        match self {
            Writer::Csv(w) => drop(w.finish()?),
            Writer::Candump(mut w, _) => w.flush()?,
            Writer::Mf4(w) => drop(w.finish()?),
        }
        Ok(())
    }
}

fn report(name: &str, loss: Option<LossCounter>) -> serde_json::Value {
    match loss {
        Some(l) => {
            if l.lost > 0 {
                tracing::warn!(service = name, lost = l.lost, "samples lost");
            }
            serde_json::json!({
                "received": l.received,
                "lost": l.lost,
                "first_seq": l.first,
                "last_seq": l.last(),
            })
        }
        None => serde_json::Value::Null,
    }
}

/// How long the logger sleeps when nothing is waiting. Its buffers hold 1 s of telemetry, so
/// 5 ms loses nothing; fewer wake-ups leave more of the machine to the tick (three loggers
/// waking every millisecond raised the tick's wake-up latency on the 2-core host).
const IDLE_SLEEP: Duration = Duration::from_millis(5);

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let stop = stop_on_signals()?;
    let mut streams = Vec::new();
    for s in &args.services {
        match Stream::parse(s.trim()) {
            Some(x) => streams.push(x),
            None => bail!("unknown service `{s}`: expected telemetry, can or events"),
        }
    }
    if streams.is_empty() {
        streams = match args.format {
            Format::Csv => vec![Stream::Telemetry, Stream::Events],
            Format::Candump => vec![Stream::Can, Stream::Events],
            Format::Mf4 => Stream::ALL.to_vec(),
        };
    }
    let cfg = TelemetryConfig::with_prefix(&args.prefix);
    let node = TelemetryNode::create("bench-log").context("setting up telemetry")?;
    let mut tel = streams
        .contains(&Stream::Telemetry)
        .then(|| TelemetrySubscriber::<TelemetrySample>::create(&node, &cfg))
        .transpose()?;
    let mut can = streams
        .contains(&Stream::Can)
        .then(|| TelemetrySubscriber::<CanSample>::create(&node, &cfg))
        .transpose()?;
    let mut events = streams
        .contains(&Stream::Events)
        .then(|| TelemetrySubscriber::<EventSample>::create(&node, &cfg))
        .transpose()?;

    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let out = BufWriter::with_capacity(1 << 16, file);
    let mut writer = match args.format {
        Format::Csv => Writer::Csv(CsvWriter::new(out)?),
        Format::Candump => Writer::Candump(CandumpWriter::new(out), args.timestamps),
        Format::Mf4 => Writer::Mf4(Box::new(Mdf4Writer::new(out, wall_ns())?)),
    };
    tracing::info!(prefix = %args.prefix, out = %args.out.display(), "bench log subscribed");

    let mut run_stopped = false;
    // Whether a publisher was seen on any of the services (the bench's run).
    let mut publisher_seen = false;
    // Events received, by kind name.
    let mut event_kinds: std::collections::BTreeMap<&'static str, u64> = Default::default();
    let reason = loop {
        let mut got = 0usize;
        if let Some(sub) = tel.as_mut() {
            while let Some(s) = sub.receive()? {
                writer.telemetry(&s)?;
                got += 1;
            }
        }
        if let Some(sub) = can.as_mut() {
            while let Some(c) = sub.receive()? {
                writer.can(&c)?;
                got += 1;
            }
        }
        if let Some(sub) = events.as_mut() {
            while let Some(e) = sub.receive()? {
                tracing::info!(
                    kind = e.kind().map_or("unknown", EventKind::name),
                    t_s = e.t_ns as f64 * 1e-9,
                    text = e.text(),
                    "event"
                );
                *event_kinds
                    .entry(e.kind().map_or("unknown", EventKind::name))
                    .or_default() += 1;
                run_stopped |= e.kind() == Some(EventKind::RunStop);
                got += 1;
            }
        }
        if got == 0 {
            // Everything published before the run-stop event has been drained.
            if run_stopped {
                break "run-stop";
            }
            if stop.is_stop_requested() {
                break "signal";
            }
            // A publisher that left without a run-stop event (a bench that failed, or one whose
            // node was cleaned up after a kill): nothing more will come.
            let publishers = tel.as_ref().map_or(0, |s| s.publishers())
                + can.as_ref().map_or(0, |s| s.publishers())
                + events.as_ref().map_or(0, |s| s.publishers());
            if publishers > 0 {
                publisher_seen = true;
            } else if publisher_seen {
                tracing::warn!("the publisher left without a run-stop event");
                break "publisher-gone";
            }
            std::thread::sleep(IDLE_SLEEP);
        }
    };
    writer.finish().context("closing the output file")?;
    let summary = serde_json::json!({
        "stop_reason": reason,
        "telemetry": report("telemetry", tel.as_ref().map(|s| s.loss())),
        "can": report("can", can.as_ref().map(|s| s.loss())),
        "events": report("events", events.as_ref().map(|s| s.loss())),
        "event_kinds": event_kinds,
    });
    tracing::info!(%summary, "bench log closed its file");
    outln!("{summary}");
    Ok(ExitCode::SUCCESS)
}
