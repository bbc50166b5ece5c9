//! `bench perf`: executive timing figures. A lockstep run the length of the NEDC (1,180,000 ticks
//! of 1 ms) for speed, then a real-time run of `--rt-seconds` for wake-up latency, execution
//! time and overruns. `--rt-tasks none` runs the real-time part with no task registered: the
//! control experiment (what cyclictest measures) that tells the host's stalls from the tick's.

use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use io_adapters::telemetry::{Delivery, TelemetryConfig};
use plant_rt::executive::{
    monotonic_ns, Clock, ExecError, ExecutiveBuilder, RunSummary, StopHandle, StopReason, Task,
};
use scenarios::can_loop::{CanCycleWorld, CanLoopTickTask};
use scenarios::checks::Sample;
use scenarios::cycles::DriveCycle;
use scenarios::host_steal::{
    quiet_windows, window_figures, QuietWindows, StealSampler, WindowFigures,
};
use scenarios::report::PublishedTelemetry;
use scenarios::tap::{FrameOrigin, RunEvent, RunTap, TickTiming};
use serde::Serialize;

use crate::publish::PublishTap;
use crate::rt_args::{stop_on_signals, RtArgs};

/// Ticks of the NEDC limited to 100 km/h: 1180 s at 1 ms.
const NEDC_TICKS: u64 = 1_180_000;
const TICK_NS: u64 = 1_000_000;

#[derive(clap::Args)]
pub struct Args {
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Length of the real-time run, s (0 skips it).
    #[arg(
        long,
        value_name = "N",
        default_value_t = 30.0,
        value_parser = crate::rt_args::seconds,
        allow_negative_numbers = true
    )]
    rt_seconds: f64,
    #[command(flatten)]
    rt: RtArgs,
    /// What the real-time run registers: `closed-loop` (the whole CAN loop on the NEDC, as the
    /// lockstep run) or `none` (no task: the executive's wake-ups alone, what the host gives
    /// any 1 kHz thread; the lockstep run is the closed loop either way).
    #[arg(long, value_enum, value_name = "TASKS", default_value_t = RtTasks::ClosedLoop)]
    rt_tasks: RtTasks,
    /// Publish the real-time run on the telemetry services (PREFIX/telemetry, /can, /events) as
    /// a real-time `bench run` does, and measure what publishing costs inside the tick.
    #[arg(long)]
    publish: bool,
    /// Service name prefix for `--publish`.
    #[arg(long, value_name = "P", default_value = "minibus")]
    prefix: String,
}

/// The tasks of `bench perf`'s real-time run (`--rt-tasks`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
enum RtTasks {
    /// The closed loop, as in the lockstep run.
    ClosedLoop,
    /// No task: every tick wakes up, finds nothing to run and sleeps again.
    None,
}

impl RtTasks {
    /// The flag's value.
    fn as_str(self) -> &'static str {
        match self {
            RtTasks::ClosedLoop => "closed-loop",
            RtTasks::None => "none",
        }
    }
}

/// What the publishing task measured and sent (`--publish`).
#[derive(Clone, Debug, Serialize)]
struct PublishFigures {
    /// Cost of one `PublishTap::tick` (fill the sample and queue it for the bridge), ns.
    tap_tick_ns_p50: u64,
    tap_tick_ns_p99: u64,
    tap_tick_ns_p999: u64,
    tap_tick_ns_max: u64,
    published: PublishedTelemetry,
}

/// The last task of a publishing real-time run: gives the tick's frames and its sample to a
/// [`PublishTap`], like a runner does.
struct PublishTask {
    tap: Option<PublishTap>,
    out: Arc<Mutex<Option<PublishFigures>>>,
    first_wake_ns: Option<u64>,
    last_tick: Option<u64>,
    overruns: u64,
}

impl Task<CanCycleWorld> for PublishTask {
    fn name(&self) -> &str {
        "publish"
    }

    fn start(&mut self, _w: &mut CanCycleWorld) {
        if let Some(tap) = self.tap.as_mut() {
            RunTap::event(tap, 0.0, RunEvent::Start);
        }
    }

    fn preprocesses(&self) -> bool {
        true
    }

    fn preprocess(&mut self, _tick: u64, _w: &mut CanCycleWorld) {
        if let Some(tap) = self.tap.as_mut() {
            tap.prefetch();
        }
    }

    fn step(&mut self, tick: u64, w: &mut CanCycleWorld) {
        let Some(tap) = self.tap.as_mut() else { return };
        // This task runs last in the tick: its start is later than the tick's wake-up by the
        // other tasks' time; the executive keeps the exact figures to itself.
        let now = monotonic_ns();
        let first = *self.first_wake_ns.get_or_insert(now);
        if let Some(last) = self.last_tick {
            self.overruns += tick.saturating_sub(last + 1);
        }
        self.last_tick = Some(tick);
        tap.tick_timing(
            tick,
            TickTiming {
                wake_latency_ns: now.saturating_sub(first + tick * TICK_NS),
                exec_ns: 0,
                overruns: self.overruns,
                now_ns: now,
            },
        );
        for seen in w.sim.seen() {
            tap.frame(seen.t_ns, &seen.frame, FrameOrigin::default());
        }
        w.sim.clear_seen();
        let sim = &w.sim;
        let sensors = *sim.plant.sensors();
        let pedals = sim.pedals();
        let sample = Sample {
            s: sensors,
            accelerator: pedals.accelerator,
            brake: pedals.brake,
            battery_current_sensed_a: sensors.battery_current_a,
            battery_temp_sensed_c: sensors.battery_temp_c,
            discharge_limit_a: sim.bms.dcl_a(),
            charge_limit_a: sim.bms.ccl_a(),
            target_speed_m_s: w.cycle.speed_m_s(sensors.t_s),
            fuel_kg: sim.plant.ledger().fuel_kg,
            bms_soc_estimate: sim.bms.soc_estimate().unwrap_or(f64::NAN),
            strategy: *sim.hcu.outputs(),
            external_silent_ms: 0.0,
            ignition_off: false,
        };
        tap.tick(tick, &sample);
    }

    fn stop(&mut self, w: &mut CanCycleWorld) {
        let Some(mut tap) = self.tap.take() else {
            return;
        };
        let t_s = w.sim.plant.sensors().t_s;
        RunTap::event(&mut tap, t_s, RunEvent::Stop { reason: "time" });
        let (published, cost) = tap.finish();
        let q = |h: &Option<hdrhistogram::Histogram<u64>>, p: f64| {
            h.as_ref().map_or(0, |h| h.value_at_quantile(p))
        };
        *self.out.lock().unwrap_or_else(|e| e.into_inner()) = Some(PublishFigures {
            tap_tick_ns_p50: q(&cost, 0.5),
            tap_tick_ns_p99: q(&cost, 0.99),
            tap_tick_ns_p999: q(&cost, 0.999),
            tap_tick_ns_max: cost.as_ref().map_or(0, |h| h.max()),
            published,
        });
    }
}

/// The world and the task list of the closed loop: the CAN loop (frames in; the driver and
/// PLANT node, HCU, MCU, ECU and BMS at their phases; plant step; frames out) on the NEDC
/// limited to 100 km/h, as one task ([`CanLoopTickTask`]: the stages of `CanLoopTask::all` in
/// the same order and schedule, without eight task slots a tick).
fn closed_loop_tasks() -> (CanCycleWorld, Vec<Box<dyn Task<CanCycleWorld>>>) {
    let cycle = DriveCycle::named("nedc_100").expect("nedc_100 is a named cycle");
    (
        CanCycleWorld::minibus(cycle),
        vec![Box::new(CanLoopTickTask)],
    )
}

/// The `bench perf` report (`--json` prints it as one object).
#[derive(Serialize)]
struct PerfReport {
    lockstep_ticks: u64,
    lockstep_nedc_wall_s: f64,
    lockstep_realtime_factor: f64,
    tick_ns_p50: u64,
    tick_ns_p99: u64,
    rt_seconds: Option<f64>,
    /// What the real-time run registered (`--rt-tasks`).
    rt_tasks: RtTasks,
    rt_ticks: Option<u64>,
    rt_ticks_skipped: Option<u64>,
    rt_overruns: Option<u64>,
    rt_wake_latency_us_p50: Option<f64>,
    rt_wake_latency_us_p99: Option<f64>,
    rt_wake_latency_us_p999: Option<f64>,
    rt_wake_latency_us_max: Option<f64>,
    rt_exec_us_p99: Option<f64>,
    rt_stop_reason: Option<StopReason>,
    rt_error: Option<String>,
    rt_publish: Option<PublishFigures>,
    /// With `--timing-window-ms`: every window, with the host's steal of the tick's CPU (all
    /// CPUs when not pinned) during it.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    rt_timing_windows: Vec<WindowFigures>,
    /// The windows in which the host took under 1 % of that CPU: the run as a quiet host
    /// would have given it.
    rt_quiet_windows: Option<QuietWindows>,
    max_rss_mb: f64,
    lockstep: RunSummary,
    realtime: Option<RunSummary>,
}

fn us(ns: u64) -> f64 {
    ns as f64 * 1e-3
}

/// Peak resident set size of this process, MB (getrusage; Linux reports KiB).
fn max_rss_mb() -> f64 {
    // SAFETY: `usage` is a valid, writable rusage struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return f64::NAN;
    }
    usage.ru_maxrss as f64 / 1024.0
}

fn lockstep_run(stop: &StopHandle) -> anyhow::Result<(RunSummary, f64)> {
    let (world, tasks) = closed_loop_tasks();
    let mut exec = ExecutiveBuilder::new(world)
        .tasks(tasks)
        .tick_ns(TICK_NS)
        .end_tick(NEDC_TICKS)
        .stop_handle(stop.clone())
        .build()
        .context("building the lockstep executive")?;
    tracing::info!(ticks = NEDC_TICKS, "lockstep run started");
    let t0 = Instant::now();
    let summary = exec.run().context("lockstep run")?;
    let wall_s = t0.elapsed().as_secs_f64();
    Ok((summary, wall_s))
}

fn realtime_run(
    args: &Args,
    stop: &StopHandle,
    publish: &Arc<Mutex<Option<PublishFigures>>>,
) -> anyhow::Result<Result<RunSummary, ExecError>> {
    let (mut world, mut tasks) = closed_loop_tasks();
    if args.rt_tasks == RtTasks::None {
        tasks.clear();
    }
    if args.publish {
        world
            .sim
            .attach_monitor()
            .context("attaching the bus monitor")?;
        let cfg = TelemetryConfig::with_prefix(&args.prefix);
        let tap = PublishTap::bare(&cfg, Delivery::DropWhenFull)
            .context("setting up telemetry")?
            .measure_cost();
        tracing::info!(prefix = %args.prefix, "publishing the real-time run");
        tasks.push(Box::new(PublishTask {
            tap: Some(tap),
            out: publish.clone(),
            first_wake_ns: None,
            last_tick: None,
            overruns: 0,
        }));
    }
    let mut exec = ExecutiveBuilder::new(world)
        .tasks(tasks)
        .tick_ns(TICK_NS)
        .clock(Clock::RealTime(args.rt.rt_config()))
        .overrun_policy(args.rt.overrun)
        .duration_s(args.rt_seconds)
        .stop_handle(stop.clone())
        .build()
        .context("building the real-time executive")?;
    tracing::info!(
        seconds = args.rt_seconds,
        policy = %args.rt.overrun,
        tasks = args.rt_tasks.as_str(),
        "real-time run started"
    );
    Ok(exec.run())
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.publish && args.rt_tasks == RtTasks::None {
        anyhow::bail!(
            "--publish needs the closed loop's samples; it cannot go with --rt-tasks none"
        );
    }
    let stop = stop_on_signals()?;
    let (lockstep, lockstep_wall_s) = lockstep_run(&stop)?;
    let mut rt_error = None;
    let publish = Arc::new(Mutex::new(None));
    let windowed = args.rt.timing_window_ms.is_some() && args.rt_seconds > 0.0;
    let sampler = windowed.then(StealSampler::start).flatten();
    let realtime = if args.rt_seconds > 0.0 && !stop.is_stop_requested() {
        match realtime_run(&args, &stop, &publish)? {
            Ok(summary) => Some(summary),
            Err(err) => {
                let summary = match &err {
                    ExecError::OverrunLimit { summary, .. } => Some((**summary).clone()),
                    _ => None,
                };
                rt_error = Some(err.to_string());
                summary
            }
        }
    } else {
        None
    };
    let steal = sampler.map(StealSampler::finish).unwrap_or_default();
    let rt_timing_windows = match (&realtime, args.rt.timing_window_ms) {
        (Some(summary), Some(ms)) => window_figures(summary, &steal, ms),
        _ => Vec::new(),
    };

    let report = PerfReport {
        lockstep_ticks: lockstep.ticks_run,
        lockstep_nedc_wall_s: lockstep_wall_s,
        lockstep_realtime_factor: lockstep.sim_time_s / lockstep_wall_s,
        tick_ns_p50: lockstep.exec.p50_ns,
        tick_ns_p99: lockstep.exec.p99_ns,
        rt_seconds: realtime.as_ref().map(|s| s.sim_time_s),
        rt_tasks: args.rt_tasks,
        rt_ticks: realtime.as_ref().map(|s| s.ticks_run),
        rt_ticks_skipped: realtime.as_ref().map(|s| s.ticks_skipped),
        rt_overruns: realtime.as_ref().map(|s| s.overruns),
        rt_wake_latency_us_p50: rt_latency(&realtime, |d| d.p50_ns),
        rt_wake_latency_us_p99: rt_latency(&realtime, |d| d.p99_ns),
        rt_wake_latency_us_p999: rt_latency(&realtime, |d| d.p999_ns),
        rt_wake_latency_us_max: rt_latency(&realtime, |d| d.max_ns),
        rt_exec_us_p99: realtime.as_ref().map(|s| us(s.exec.p99_ns)),
        rt_stop_reason: realtime.as_ref().map(|s| s.stop_reason),
        rt_error: rt_error.clone(),
        rt_publish: publish.lock().unwrap_or_else(|e| e.into_inner()).take(),
        rt_quiet_windows: quiet_windows(&rt_timing_windows),
        rt_timing_windows,
        max_rss_mb: max_rss_mb(),
        lockstep,
        realtime,
    };
    if args.json {
        outln!("{}", serde_json::to_string(&report)?);
    } else {
        print_table(&report);
    }
    match rt_error {
        Some(err) => anyhow::bail!("real-time run: {err}"),
        None => Ok(ExitCode::SUCCESS),
    }
}

fn rt_latency(
    realtime: &Option<RunSummary>,
    pick: impl Fn(&plant_rt::executive::Distribution) -> u64,
) -> Option<f64> {
    realtime
        .as_ref()
        .and_then(|s| s.wake_latency.as_ref())
        .map(|d| us(pick(d)))
}

fn print_table(r: &PerfReport) {
    let opt = |v: Option<f64>, digits: usize| match v {
        Some(v) => format!("{v:.digits$}"),
        None => "-".to_owned(),
    };
    outln!("bench perf");
    outln!("  lockstep ({} ticks of 1 ms)", r.lockstep_ticks);
    outln!(
        "    wall time                 {:>12.3} s",
        r.lockstep_nedc_wall_s
    );
    outln!(
        "    real-time factor          {:>12.0} x",
        r.lockstep_realtime_factor
    );
    outln!(
        "    tick time p50 / p99       {:>12} / {} ns",
        r.tick_ns_p50,
        r.tick_ns_p99
    );
    match &r.realtime {
        None => outln!("  real-time                   not run"),
        Some(s) => {
            let rt = s.rt.clone().unwrap_or_default();
            outln!(
                "  real-time ({} policy, tasks: {})",
                s.policy,
                r.rt_tasks.as_str()
            );
            outln!(
                "    duration                  {:>12.3} s ({})",
                s.sim_time_s,
                s.stop_reason
            );
            outln!(
                "    ticks run / skipped       {:>12} / {}",
                s.ticks_run,
                s.ticks_skipped
            );
            outln!("    overruns                  {:>12}", s.overruns);
            outln!(
                "    wake latency p50/p99/p99.9/max {:>7} / {} / {} / {} us",
                opt(r.rt_wake_latency_us_p50, 1),
                opt(r.rt_wake_latency_us_p99, 1),
                opt(r.rt_wake_latency_us_p999, 1),
                opt(r.rt_wake_latency_us_max, 1)
            );
            outln!(
                "    exec time (TET) p99       {:>12} us",
                opt(r.rt_exec_us_p99, 1)
            );
            if !s.timing_windows.is_empty() {
                outln!(
                    "    timing windows            {:>12} (in --json)",
                    s.timing_windows.len()
                );
            }
            if let Some(q) = &r.rt_quiet_windows {
                outln!(
                    "    quiet windows (steal < {} %) {:>7}: {} overruns in {} ticks, wake p99 median {:.1} us, max {:.1} us",
                    q.steal_below_pct,
                    q.windows,
                    q.overruns,
                    q.ticks,
                    q.wake_latency_us_p99_median,
                    q.wake_latency_us_max
                );
            }
            outln!(
                "    SCHED_FIFO / CPU / mlock  {:>12} / {} / {}",
                rt.sched_fifo_priority
                    .map_or("no".to_owned(), |p| p.to_string()),
                rt.pinned_cpu.map_or("no".to_owned(), |c| c.to_string()),
                if rt.memory_locked { "yes" } else { "no" }
            );
        }
    }
    if let Some(p) = &r.rt_publish {
        outln!(
            "  publishing: tap tick p50/p99/p99.9/max {} / {} / {} / {} ns",
            p.tap_tick_ns_p50,
            p.tap_tick_ns_p99,
            p.tap_tick_ns_p999,
            p.tap_tick_ns_max
        );
        outln!(
            "    published {} samples, {} frames, {} events; {} dropped, {} failed sends",
            p.published.telemetry,
            p.published.can,
            p.published.events,
            p.published.dropped,
            p.published.failed_sends
        );
    }
    if let Some(err) = &r.rt_error {
        outln!("  real-time error             {err}");
    }
    outln!("  max RSS                     {:>12.1} MB", r.max_rss_mb);
}
