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
    /// prints; the default) or `sim` (simulated time since the run started, as `bench run`'s
    /// can.log). `--format candump` only: the CSV and MF4 files carry both times.
    #[arg(long, value_enum)]
    timestamps: Option<TimeBase>,
}

impl Format {
    fn name(self) -> &'static str {
        match self {
            Format::Csv => "csv",
            Format::Candump => "candump",
            Format::Mf4 => "mf4",
        }
    }

    /// The services whose samples the format writes into the file (`events` are logged, and
    /// end the file at the run's stop, whatever the format).
    fn writes(self) -> &'static [Stream] {
        match self {
            Format::Csv => &[Stream::Telemetry],
            Format::Candump => &[Stream::Can],
            Format::Mf4 => &[Stream::Telemetry, Stream::Can],
        }
    }
}

fn names(streams: &[Stream]) -> String {
    streams
        .iter()
        .map(|s| s.name())
        .collect::<Vec<_>>()
        .join(" and ")
}

/// What contradicts the format in `--services` (`streams`, as given; empty: not given) and
/// `--timestamps`: a service the format does not write (it would be subscribed to and thrown
/// away), a list without any the format writes (the file would stay empty), `--timestamps`
/// with a file that has both times. Checked before subscribing: such a logger records nothing
/// of what was asked.
fn contradiction(
    format: Format,
    streams: &[Stream],
    timestamps: Option<TimeBase>,
) -> Option<String> {
    let writes = format.writes();
    let f = format.name();
    if let Some(s) = streams
        .iter()
        .find(|s| **s != Stream::Events && !writes.contains(s))
    {
        return Some(format!(
            "--format {f} writes the {} service{}, not {}: --services {} would be received and \
             not written; leave it out, or use --format {}",
            names(writes),
            if writes.len() == 1 { "" } else { "s" },
            s.name(),
            s.name(),
            if *s == Stream::Can {
                "candump or mf4"
            } else {
                "csv or mf4"
            },
        ));
    }
    if !streams.is_empty() && !streams.iter().any(|s| writes.contains(s)) {
        return Some(format!(
            "--services {}: --format {f} writes {}, which is not among them, so the file would \
             stay empty; add {} (or leave --services out)",
            names(streams),
            names(writes),
            names(writes),
        ));
    }
    if timestamps.is_some() && format != Format::Candump {
        return Some(format!(
            "--timestamps is for --format candump: a {f} file carries both times (t_s, the \
             simulated time, and wall_ns); leave it out"
        ));
    }
    None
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
    let mut streams = Vec::new();
    for s in &args.services {
        match Stream::parse(s.trim()) {
            Some(x) => streams.push(x),
            None => bail!("unknown service `{s}`: expected telemetry, can or events"),
        }
    }
    if let Some(e) = contradiction(args.format, &streams, args.timestamps) {
        bail!(e);
    }
    let stop = stop_on_signals()?;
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
        Format::Candump => Writer::Candump(
            CandumpWriter::new(out),
            args.timestamps.unwrap_or(TimeBase::Wall),
        ),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_service_the_format_does_not_write_is_refused_with_the_ones_it_does() {
        let e = contradiction(Format::Candump, &[Stream::Telemetry], None).unwrap();
        assert!(
            e.contains("--format candump writes the can service, not telemetry"),
            "{e}"
        );
        let e = contradiction(Format::Csv, &[Stream::Can], None).unwrap();
        assert!(
            e.contains("--format csv writes the telemetry service, not can"),
            "{e}"
        );
        assert!(e.contains("--format candump or mf4"), "{e}");
        let e = contradiction(Format::Csv, &[Stream::Events], None).unwrap();
        assert!(
            e.contains("the file would stay empty; add telemetry"),
            "{e}"
        );
    }

    #[test]
    fn timestamps_are_refused_for_a_file_that_carries_both_times() {
        for f in [Format::Csv, Format::Mf4] {
            let e = contradiction(f, &[], Some(TimeBase::Sim)).unwrap();
            assert!(e.contains("--timestamps is for --format candump"), "{e}");
        }
        assert_eq!(
            contradiction(Format::Candump, &[], Some(TimeBase::Sim)),
            None
        );
    }

    #[test]
    fn the_services_each_format_writes_are_accepted() {
        let ok = [
            (Format::Csv, vec![Stream::Telemetry, Stream::Events]),
            (Format::Candump, vec![Stream::Can]),
            (Format::Mf4, vec![Stream::Telemetry]),
            (Format::Mf4, Stream::ALL.to_vec()),
            (Format::Csv, vec![]),
        ];
        for (f, s) in ok {
            assert_eq!(contradiction(f, &s, None), None, "{f:?} {s:?}");
        }
    }
}
