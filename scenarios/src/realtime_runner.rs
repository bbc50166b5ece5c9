//! Runs a validated scenario on the CAN loop in real time: the executive's real-time clock
//! (absolute 1 ms deadlines on CLOCK_MONOTONIC, SCHED_FIFO / CPU pinning / spin tail when asked
//! and permitted, the overrun policy) paces the same tick as the lockstep runner
//! ([`CanRun::tick`]), so a real controller on a bench port can take an emulated device's place.
//!
//! - **External devices**: each node in [`RealtimeOptions::external`] is not stepped; the
//!   [`Gateway`] queues the frames from the ports on the virtual bus and sends every bus frame
//!   out on the ports (see `io_adapters::bus::gateway`).
//! - **A missing external device**: one is *missing* while none of its DBC messages (exactly:
//!   `can_loop::sender_of_frame`) has come through the ports' faults for [`MISSING_AFTER_MS`]
//!   (from the start of the run when it never sent one). The monitor thread logs a `tracing`
//!   warning within 100 ms of that, each time the device goes missing (and an info line when
//!   it is back); `result.json` lists every interval under `realtime.external[].missing`, and
//!   the plant signal `external_silent_ms`
//!   (the longest silence of any external device so far, per tick) lets a scenario's checks
//!   judge it, e.g. `signal_range` with `max = 500`.
//! - **Timing**: each tick's wake-up latency, execution time and overruns go to the tap
//!   ([`RunTap::tick_timing`]) and into the result (`realtime` in `result.json`, and
//!   `summary.overruns` for the `no_overruns` check).
//! - **Stopping**: the tap's stop request (every simulated second) or [`RealtimeOptions::stop`]
//!   (a signal handler's flag, every tick) ends the run with end reason `stopped`; the result
//!   is built from what ran. `halt-after=N` ends it with end reason `overrun limit`.
//!
//! Threads: the calling thread is the tick thread (the executive applies the real-time settings
//! to it for the run); a monitor thread reads the tick's atomics ([`LiveStatus`]) every 50 ms
//! for the warnings and the caller's status line. Nothing in the tick locks or logs.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use io_adapters::bus::gateway::{Gateway, GatewayPort};
use plant_rt::executive::{
    Clock, Distribution, ExecError, ExecutiveBuilder, OverrunPolicy, RtConfig, RtReport,
    RunSummary, StopHandle, Task, TickStart,
};

use crate::can_loop::{BMS, ECU, HCU, MCU, NODE_NAMES};
use crate::can_runner::{CanRun, RtTickStart, RunTiming, TestSwitches};
use crate::host_steal::{quiet_windows, window_figures, QuietWindows, StealSampler, WindowFigures};
use crate::runner::RunOutput;
use crate::scenario::{DeviceMode, Pos, Scenario, ScenarioError, ScenarioErrors};
use crate::tap::RunTap;

/// An external device is missing after this long without a frame from it, ms.
pub const MISSING_AFTER_MS: u64 = 500;
/// Most missing/back transitions recorded per device in the result.
const MAX_INTERVALS: usize = 64;

/// The status-line callback of [`RealtimeOptions::status`].
pub type StatusFn = Box<dyn FnMut(&LiveSnapshot) + Send>;

/// How a real-time run is set up.
pub struct RealtimeOptions {
    /// Scheduling, pinning, spin tail, memory locking.
    pub rt: RtConfig,
    /// What to do on an overrun.
    pub policy: OverrunPolicy,
    /// Set from outside (SIGINT/SIGTERM) to end the run cleanly; looked at every tick.
    pub stop: StopHandle,
    /// The bench ports the gateway joins to the bus (none: the bus stays closed).
    pub ports: Vec<GatewayPort>,
    /// Nodes a real device plays, by [`NODE_NAMES`] index (HCU, MCU, ECU, BMS), in addition to
    /// the scenario's `[devices]` marked `external`.
    pub external: Vec<usize>,
    /// A candump log replayed onto the bus at its recorded times (empty: none).
    pub replay: Vec<io_adapters::candump::LogEntry>,
    /// Before the clock starts, wait up to this long until every external device has sent a
    /// frame (frames before the start are discarded); then start anyway. Zero: start at once.
    pub wait_external: Duration,
    /// Called by the monitor thread about every 250 ms with the run's live figures (e.g. to
    /// draw a status line), and once at the end.
    pub status: Option<StatusFn>,
}

impl Default for RealtimeOptions {
    fn default() -> Self {
        RealtimeOptions {
            rt: RtConfig::default(),
            policy: OverrunPolicy::Skip,
            stop: StopHandle::new(),
            ports: Vec::new(),
            external: Vec::new(),
            replay: Vec::new(),
            wait_external: Duration::ZERO,
            status: None,
        }
    }
}

/// The tick's live figures, written with relaxed atomics every 10 ticks.
#[derive(Debug, Default)]
pub struct LiveStatus {
    t_ms: AtomicU64,
    max_ms: AtomicU64,
    speed_kmh_bits: AtomicU64,
    overruns: AtomicU64,
    wake_max_ns: AtomicU64,
    to_bus: AtomicU64,
    from_bus: AtomicU64,
    silent_ms: [AtomicU64; 5],
    done: AtomicBool,
}

/// What [`RealtimeOptions::status`] gets.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LiveSnapshot {
    /// Simulated time, s.
    pub t_s: f64,
    /// The scenario's time bound, s.
    pub max_s: f64,
    /// Vehicle speed, km/h.
    pub speed_kmh: f64,
    /// Overruns so far.
    pub overruns: u64,
    /// Largest wake-up latency so far, µs.
    pub wake_max_us: f64,
    /// Frames from the ports queued on the bus.
    pub frames_from_ports: u64,
    /// Bus frames sent to the ports.
    pub frames_to_ports: u64,
    /// External devices missing now (names).
    pub missing: Vec<&'static str>,
}

impl LiveStatus {
    fn snapshot(&self, external: &[usize]) -> LiveSnapshot {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LiveSnapshot {
            t_s: r(&self.t_ms) as f64 * 1e-3,
            max_s: r(&self.max_ms) as f64 * 1e-3,
            speed_kmh: f64::from_bits(r(&self.speed_kmh_bits)),
            overruns: r(&self.overruns),
            wake_max_us: r(&self.wake_max_ns) as f64 * 1e-3,
            frames_from_ports: r(&self.to_bus),
            frames_to_ports: r(&self.from_bus),
            missing: external
                .iter()
                .filter(|&&n| r(&self.silent_ms[n]) >= MISSING_AFTER_MS)
                .map(|&n| NODE_NAMES[n])
                .collect(),
        }
    }
}

/// A time interval in which an external device was missing.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct MissingInterval {
    /// Simulated time it was declared missing (MISSING_AFTER_MS after its last frame), s.
    pub from_s: f64,
    /// When its next frame came (None: still missing at the end), s.
    pub to_s: Option<f64>,
}

/// One external device in the result.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ExternalDevice {
    /// `hcu`, `mcu`, `ecu` or `bms`.
    pub device: String,
    /// Frames from the ports that are this device's DBC messages (standard or extended
    /// identifier as the DBC's, data frames, the DBC's DLC).
    pub frames: u64,
    /// Frames from the ports with one of this device's identifiers that are not its DBC
    /// messages (an extended identifier for a standard one, a remote frame, another DLC): the
    /// bus carries them, but they do not count as the device being there.
    pub frames_not_counted: u64,
    /// The first of them in candump form (`00000110#`, `110#R`, `110#0102`), if any.
    pub first_not_counted: Option<String>,
    /// Simulated time of its first frame, s (None: it never sent one).
    pub first_frame_s: Option<f64>,
    /// It sent no frame in the whole run (then it was missing from `missing_after_ms` to the
    /// end).
    pub never_seen: bool,
    /// How long it was missing in all, s: the sum of the `missing` intervals, an open one up
    /// to the end of the run.
    pub missing_s: f64,
    /// When it was missing (no frame for `missing_after_ms`).
    pub missing: Vec<MissingInterval>,
}

/// One quantile set in µs.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LatencyUs {
    /// Samples.
    pub count: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Largest, µs.
    pub max_us: f64,
}

impl From<&Distribution> for LatencyUs {
    fn from(d: &Distribution) -> Self {
        LatencyUs {
            count: d.count,
            p50_us: d.p50_ns as f64 * 1e-3,
            p99_us: d.p99_ns as f64 * 1e-3,
            max_us: d.max_ns as f64 * 1e-3,
        }
    }
}

/// The gateway's figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GatewayFigures {
    /// The ports, by name.
    pub ports: Vec<String>,
    /// Frames from the ports queued on the bus.
    pub frames_from_ports: u64,
    /// Frames from the ports the bus refused.
    pub frames_refused: u64,
    /// Bus frames sent out on the ports.
    pub frames_to_ports: u64,
    /// Frames a port could not take (its queue full).
    pub port_tx_errors: u64,
    /// Arrival on a port to being queued on the virtual bus (the bench's own delay).
    pub queue_latency: LatencyUs,
    /// Arrival on a port to delivery into the emulated devices' inboxes (adds the bus's
    /// arbitration and transmission at 500 kbit/s).
    pub delivery_latency: LatencyUs,
}

/// What a real-time run adds to `result.json` (`realtime`). Wall-clock figures: they differ
/// from run to run.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RealtimeFigures {
    /// The overrun policy.
    pub policy: String,
    /// Wall time of the run, s.
    pub wall_time_s: f64,
    /// Ticks whose deadline passed before they could start.
    pub overruns: u64,
    /// Ticks the skip policy dropped (simulated time then lags wall time by as many ms).
    pub ticks_skipped: u64,
    /// Wake-up latency (start minus deadline).
    pub wake_latency: LatencyUs,
    /// Execution time per tick.
    pub exec: LatencyUs,
    /// What the operating system granted (SCHED_FIFO priority, CPU, locked memory).
    pub granted: RtReport,
    /// The external devices (empty: all emulated).
    pub external: Vec<ExternalDevice>,
    /// No external device missing for [`MISSING_AFTER_MS`] at any time.
    pub external_ok: bool,
    /// The external devices that sent no frame in the whole run (names): the run's checks
    /// decide what that means, but a result must not look like a bench test with a
    /// controller when none was there.
    pub never_seen: Vec<String>,
    /// The gateway, when the run had ports.
    pub gateway: Option<GatewayFigures>,
    /// Entries of `can.log` and `faults.log` the writer thread had no room for: the files are
    /// then incomplete (0 in a healthy run; the tick never waits for the writer).
    pub log_entries_lost: u64,
    /// The timing figures of each window, with `--timing-window-ms` (left out otherwise), and
    /// the host's steal of the tick's CPU during each.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub timing_windows: Vec<WindowFigures>,
    /// The windows in which the host took under 1 % of the tick's CPU, summed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quiet_windows: Option<QuietWindows>,
}

/// The device name (`hcu`...) of a node index.
pub fn device_name(node: usize) -> &'static str {
    match node {
        HCU => "hcu",
        MCU => "mcu",
        ECU => "ecu",
        BMS => "bms",
        _ => "plant",
    }
}

/// The node index of a device name (`hcu`, `mcu`, `ecu`, `bms`).
pub fn device_node(name: &str) -> Option<usize> {
    match name.to_ascii_lowercase().as_str() {
        "hcu" => Some(HCU),
        "mcu" => Some(MCU),
        "ecu" => Some(ECU),
        "bms" => Some(BMS),
        _ => None,
    }
}

/// The nodes external in `s` (its `[devices]`) or in `extra`, sorted, without repeats.
pub fn external_nodes(s: &Scenario, extra: &[usize]) -> Vec<usize> {
    let d = s.devices;
    let mut v: Vec<usize> = [(HCU, d.hcu), (MCU, d.mcu), (ECU, d.ecu), (BMS, d.bms)]
        .into_iter()
        .filter(|(_, m)| *m == DeviceMode::External)
        .map(|(n, _)| n)
        .chain(extra.iter().copied())
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

struct Transitions {
    intervals: Vec<MissingInterval>,
    missing: bool,
}

/// The executive's world: the run, the tap and the tick's bookkeeping.
struct RtWorld<'s, 't> {
    run: CanRun<'s>,
    tap: &'t mut dyn RunTap,
    outer_stop: StopHandle,
    exec_stop: StopHandle,
    /// Ticks run so far (= simulated ms).
    j: u64,
    end: Option<&'static str>,
    start: TickStart,
    wake_max_ns: u64,
    live: Arc<LiveStatus>,
    external: Vec<usize>,
    transitions: Vec<Transitions>,
    first_frame_ns: [Option<u64>; 5],
}

fn on_tick_start(w: &mut RtWorld<'_, '_>, start: TickStart) {
    w.start = start;
}

struct RunTask;

impl<'s, 't> Task<RtWorld<'s, 't>> for RunTask {
    fn name(&self) -> &str {
        "scenario-can-loop"
    }

    fn step(&mut self, _tick: u64, w: &mut RtWorld<'s, 't>) {
        if w.end.is_some() {
            return;
        }
        let j = w.j;
        let end = if j >= w.run.max_ticks {
            Some("time")
        } else if w.outer_stop.is_stop_requested()
            || (j.is_multiple_of(1000) && w.tap.stop_requested())
        {
            Some("stopped")
        } else {
            let latency = w.start.wake_ns.saturating_sub(w.start.due_ns);
            w.wake_max_ns = w.wake_max_ns.max(latency);
            let rt = RtTickStart {
                wake_latency_ns: latency,
                wake_ns: w.start.wake_ns,
                overruns: w.start.overruns,
            };
            let r = w.run.tick(j, w.tap, Some(rt));
            w.j += 1;
            r
        };
        if let Some(reason) = end {
            w.end = Some(reason);
            w.exec_stop.request_stop();
        }
        if j.is_multiple_of(10) || end.is_some() {
            publish(w);
        }
    }
}

/// Every 10 ticks: the live figures and the external devices' state. Allocation free except
/// for a missing/back transition (at most [`MAX_INTERVALS`] per device, reserved at set-up).
fn publish(w: &mut RtWorld<'_, '_>) {
    let l = &w.live;
    let t_ns = w.j * 1_000_000;
    l.t_ms.store(w.j, Ordering::Relaxed);
    let v = plant_rt::units::m_s_to_kmh(w.run.sample().s.vehicle_speed_m_s);
    l.speed_kmh_bits.store(v.to_bits(), Ordering::Relaxed);
    l.overruns.store(w.start.overruns, Ordering::Relaxed);
    l.wake_max_ns.store(w.wake_max_ns, Ordering::Relaxed);
    if let Some(gw) = w.run.sim.gateway.as_ref() {
        let st = gw.stats();
        l.to_bus.store(st.to_bus, Ordering::Relaxed);
        l.from_bus.store(st.from_bus, Ordering::Relaxed);
    }
    for (i, &n) in w.external.iter().enumerate() {
        let last = w.run.sim.external_last_ns(n);
        if last.is_some() && w.first_frame_ns[n].is_none() {
            w.first_frame_ns[n] = last;
        }
        let silent_ns = t_ns.saturating_sub(last.unwrap_or(0));
        l.silent_ms[n].store(silent_ns / 1_000_000, Ordering::Relaxed);
        let tr = &mut w.transitions[i];
        let missing = silent_ns >= MISSING_AFTER_MS * 1_000_000;
        if missing && !tr.missing {
            tr.missing = true;
            if tr.intervals.len() < MAX_INTERVALS {
                let from_ns = last.unwrap_or(0) + MISSING_AFTER_MS * 1_000_000;
                tr.intervals.push(MissingInterval {
                    from_s: from_ns as f64 * 1e-9,
                    to_s: None,
                });
            }
        } else if !missing && tr.missing {
            tr.missing = false;
            if let Some(iv) = tr.intervals.last_mut() {
                iv.to_s = last.map(|t| t as f64 * 1e-9);
            }
        }
    }
}

/// `frame` as candump writes it (`110#0102`, `00000110#`, `110#R`).
fn candump_text(frame: &io_adapters::CanFrame) -> String {
    let mut out = Vec::new();
    match io_adapters::candump::format_frame(
        &mut out,
        &io_adapters::candump::LogFrame::Classic(*frame),
    ) {
        Ok(()) => String::from_utf8_lossy(&out).into_owned(),
        Err(_) => format!("{frame:?}"),
    }
}

fn error(s: &Scenario, message: String, hint: &str) -> ScenarioErrors {
    ScenarioErrors(vec![ScenarioError {
        file: s.file.clone(),
        pos: Pos::START,
        message,
        hint: hint.into(),
    }])
}

/// Runs `s` in real time with the options' ports, external devices and settings; `tap` sees
/// every tick (with its timing), frame and event. The caller has checked
/// [`crate::runner::refusals_for`] with the real-time clock.
pub fn run_realtime(
    s: &Scenario,
    switches: TestSwitches,
    mut opts: RealtimeOptions,
    tap: &mut dyn RunTap,
) -> Result<RunOutput, ScenarioErrors> {
    let external = external_nodes(s, &opts.external);
    if !external.is_empty() && opts.ports.is_empty() {
        return Err(error(
            s,
            format!(
                "external device(s) {} but no bench port for them",
                external
                    .iter()
                    .map(|&n| device_name(n))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            "give the port with --socketcand ADDR:PORT or --port URI",
        ));
    }
    let mut run = CanRun::new(s, switches)?;
    run.never_wait_for_the_logs();
    run.set_external(&external);
    if !opts.replay.is_empty() {
        run.set_replay(&opts.replay)?;
    }
    let fault_names: Vec<Vec<String>> = opts
        .ports
        .iter()
        .enumerate()
        .map(|(i, p)| port_fault_names(i, &p.name))
        .collect();
    if let Some(fe) = run.sim.faults.as_mut() {
        // The callers check this before anything runs (`port_refusals`); kept as the guard.
        fe.bind_ports(&fault_names).map_err(|(index, message)| {
            ScenarioErrors(vec![ScenarioError {
                file: s.file.clone(),
                pos: s.faults[index].target_pos,
                message,
                hint: PORT_NAME_HINT.into(),
            }])
        })?;
    }
    if !opts.ports.is_empty() {
        let ports = std::mem::take(&mut opts.ports);
        let names: Vec<String> = ports.iter().map(|p| p.name.clone()).collect();
        let gw = Gateway::attach(&mut run.sim.bus, "GW", ports)
            .map_err(|e| error(s, format!("bus: {e}"), "a bug in the bench: please report"))?;
        tracing::info!(ports = ?names, external = ?external.iter().map(|&n| device_name(n)).collect::<Vec<_>>(), "gateway attached");
        run.sim.gateway = Some(gw);
    }
    if !external.is_empty() && !opts.wait_external.is_zero() {
        wait_for_devices(&mut run, &external, opts.wait_external, &opts.stop);
    }
    let live = Arc::new(LiveStatus::default());
    live.max_ms.store(run.max_ticks, Ordering::Relaxed);
    let exec_stop = StopHandle::new();
    let world = RtWorld {
        run,
        tap,
        outer_stop: opts.stop.clone(),
        exec_stop: exec_stop.clone(),
        j: 0,
        end: None,
        start: TickStart::default(),
        wake_max_ns: 0,
        live: Arc::clone(&live),
        transitions: external
            .iter()
            .map(|_| Transitions {
                intervals: Vec::with_capacity(MAX_INTERVALS),
                missing: false,
            })
            .collect(),
        external: external.clone(),
        first_frame_ns: [None; 5],
    };
    let mut exec = ExecutiveBuilder::new(world)
        .clock(Clock::RealTime(opts.rt.clone()))
        .overrun_policy(opts.policy)
        .stop_handle(exec_stop)
        .task(RunTask)
        .on_tick_start(on_tick_start)
        .build()
        .map_err(|e| error(s, e.to_string(), "a bug in the bench: please report"))?;
    {
        let w = exec.world_mut();
        w.run.start(w.tap);
    }

    let status = opts.status.take();
    let monitor_live = Arc::clone(&live);
    let monitor_ext = external.clone();
    let monitor = std::thread::Builder::new()
        .name("rt-monitor".into())
        .spawn(move || monitor(monitor_live, monitor_ext, status))
        .map_err(|e| error(s, format!("cannot start the monitor thread: {e}"), ""))?;
    tracing::info!(
        scenario = %s.name,
        seconds = exec.world().run.max_ticks as f64 * 1e-3,
        policy = %opts.policy,
        "real-time run started"
    );
    let sampler = opts.rt.timing_window_ms.and_then(|_| StealSampler::start());
    let result = exec.run();
    let steal = sampler.map(StealSampler::finish).unwrap_or_default();
    let (summary, halted): (RunSummary, bool) = match result {
        Ok(summary) => (summary, false),
        Err(ExecError::OverrunLimit { summary, .. }) => (*summary, true),
        Err(e) => {
            live.done.store(true, Ordering::Relaxed);
            let _ = monitor.join();
            return Err(error(s, e.to_string(), "a bug in the bench: please report"));
        }
    };
    let mut w = exec.into_world();
    publish(&mut w);
    live.done.store(true, Ordering::Relaxed);
    let _ = monitor.join();
    let end_reason = if halted {
        "overrun limit"
    } else {
        // The executive only stops when the task asked or the outer stop was set before a tick.
        w.end.unwrap_or("stopped")
    };
    let devices: Vec<ExternalDevice> = w
        .external
        .iter()
        .zip(&w.transitions)
        .map(|(&n, tr)| {
            let (not_counted, first) = w.run.sim.external_not_its(n);
            ExternalDevice {
                device: device_name(n).into(),
                frames: w.run.sim.external_frames(n),
                frames_not_counted: not_counted,
                first_not_counted: first.map(|f| candump_text(&f)),
                first_frame_s: w.first_frame_ns[n].map(|t| t as f64 * 1e-9),
                never_seen: w.first_frame_ns[n].is_none(),
                // Set from the intervals once the run's end is known (below).
                missing_s: 0.0,
                missing: tr.intervals.clone(),
            }
        })
        .collect();
    let gateway = w.run.sim.gateway.as_ref().map(|gw| {
        let st = gw.stats();
        GatewayFigures {
            ports: gw.ports().iter().map(|p| p.name.clone()).collect(),
            frames_from_ports: st.to_bus,
            frames_refused: st.to_bus_refused,
            frames_to_ports: st.from_bus,
            port_tx_errors: gw.ports().iter().map(|p| p.tx_errors).sum(),
            queue_latency: (&Distribution::from_histogram(gw.queue_latency_ns())).into(),
            delivery_latency: (&Distribution::from_histogram(gw.delivery_latency_ns())).into(),
        }
    });
    let timing_windows = opts
        .rt
        .timing_window_ms
        .map_or_else(Vec::new, |ms| window_figures(&summary, &steal, ms));
    let quiet_windows = quiet_windows(&timing_windows);
    let figures = RealtimeFigures {
        policy: summary.policy.to_string(),
        wall_time_s: summary.wall_time_s,
        overruns: summary.overruns,
        ticks_skipped: summary.ticks_skipped,
        wake_latency: summary
            .wake_latency
            .as_ref()
            .map(LatencyUs::from)
            .unwrap_or_default(),
        exec: (&summary.exec).into(),
        granted: summary.rt.clone().unwrap_or_default(),
        external_ok: devices.iter().all(|d| d.missing.is_empty()),
        never_seen: devices
            .iter()
            .filter(|d| d.never_seen)
            .map(|d| d.device.clone())
            .collect(),
        external: devices,
        gateway,
        log_entries_lost: w.run.log_entries_lost(),
        timing_windows,
        quiet_windows,
    };
    for d in &figures.external {
        if d.first_frame_s.is_none() {
            tracing::warn!(device = %d.device, "external device sent no frame in the whole run");
        }
        if let Some(first) = &d.first_not_counted {
            tracing::warn!(
                device = %d.device,
                frames = d.frames_not_counted,
                first = %first,
                "frames with the external device's identifiers that are not its DBC messages \
                 (extended identifier, remote frame or another DLC): not counted as the device \
                 being there"
            );
        }
    }
    let timing = RunTiming {
        overruns: summary.overruns,
    };
    let mut out = w.run.finish(end_reason, Some(timing), w.tap);
    let mut figures = figures;
    let end_t_s = out.result.summary.end_t_s;
    for d in &mut figures.external {
        d.missing_s = missing_s(&d.missing, end_t_s);
    }
    out.result.clock = crate::scenario::Clock::Realtime;
    out.result.realtime = Some(figures);
    Ok(out)
}

/// How long the `intervals` last in all, s, an open one up to `end_t_s`.
pub fn missing_s(intervals: &[MissingInterval], end_t_s: f64) -> f64 {
    intervals
        .iter()
        .map(|i| (i.to_s.unwrap_or(end_t_s) - i.from_s).max(0.0))
        // From +0.0: the float `sum` of no interval is -0.0, which JSON printed as `-0`.
        .fold(0.0, |total, s| total + s)
}

/// Polls the ports (every ms) until a frame from each external device came, `timeout` passed
/// or a stop was asked; discards what it reads.
fn wait_for_devices(
    run: &mut CanRun<'_>,
    external: &[usize],
    timeout: Duration,
    stop: &StopHandle,
) {
    let names: Vec<&str> = external.iter().map(|&n| device_name(n)).collect();
    tracing::info!(devices = ?names, timeout_s = timeout.as_secs_f64(), "waiting for the external devices");
    let t0 = std::time::Instant::now();
    let mut seen = [false; 5];
    while t0.elapsed() < timeout && !stop.is_stop_requested() {
        let Some(mut gw) = run.sim.gateway.take() else {
            return;
        };
        let mut got = [false; 5];
        gw.drain_ports(&mut |f| {
            if let Some(n) = run.sim.sender_of(f) {
                got[n] = true;
            }
        });
        run.sim.gateway = Some(gw);
        for (s, g) in seen.iter_mut().zip(got) {
            *s |= g;
        }
        if external.iter().all(|&n| seen[n]) {
            tracing::info!(
                after_s = t0.elapsed().as_secs_f64(),
                "external devices present"
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let absent: Vec<&str> = external
        .iter()
        .filter(|&&n| !seen[n])
        .map(|&n| device_name(n))
        .collect();
    tracing::warn!(devices = ?absent, "external devices not heard from before the start; starting anyway");
}

/// The hint of an unknown port name.
const PORT_NAME_HINT: &str = "name a port `socketcand` (--socketcand), by the interface or bus \
                              of its --port URI, or `port1`, `port2`, ... in the order given";

/// The faults of `s` on a bench port that none of `ports` answers to, each at its
/// `port = "..."` (`ports`: the gateway names of the run's ports in order, as
/// [`port_fault_names`] reads them). For the commands to check every scenario before anything
/// runs: a batch with a bad port name is refused whole, not when its turn comes.
pub fn port_refusals(s: &Scenario, ports: &[String]) -> Vec<ScenarioError> {
    let names: Vec<Vec<String>> = ports
        .iter()
        .enumerate()
        .map(|(i, p)| port_fault_names(i, p))
        .collect();
    s.faults
        .iter()
        .filter_map(|f| match &f.target {
            crate::scenario::FaultTarget::Port(want)
                if crate::faults::port_index(want, &names).is_none() =>
            {
                Some(ScenarioError {
                    file: s.file.clone(),
                    pos: f.target_pos,
                    message: crate::faults::unknown_port(want, &names),
                    hint: PORT_NAME_HINT.into(),
                })
            }
            _ => None,
        })
        .collect()
}

/// The names a scenario's `port` fault target may give the `i`-th bench port (gateway port
/// name `name`): `port1`, `port2`, ... by position, `socketcand` for the bench's socketcand
/// server, the interface of `socketcan://IFACE`, the bus of `socketcand://HOST:PORT/BUS`.
pub fn port_fault_names(i: usize, name: &str) -> Vec<String> {
    let mut names = vec![format!("port{}", i + 1)];
    if name.starts_with("socketcand server") {
        names.push("socketcand".into());
    } else if let Some((_, rest)) = name.split_once("://") {
        if let Some(last) = rest.rsplit('/').next().filter(|x| !x.is_empty()) {
            names.push(last.to_string());
        }
    }
    names
}

/// The monitor thread: warnings for missing devices, the caller's status line.
fn monitor(live: Arc<LiveStatus>, external: Vec<usize>, mut status: Option<StatusFn>) {
    let mut was_missing: Vec<&'static str> = Vec::new();
    let mut n = 0u32;
    loop {
        let done = live.done.load(Ordering::Relaxed);
        let snap = live.snapshot(&external);
        for d in &snap.missing {
            if !was_missing.contains(d) {
                tracing::warn!(
                    device = device_name(NODE_NAMES.iter().position(|x| x == d).unwrap_or(0)),
                    t_s = snap.t_s,
                    "external device missing: no frame from it for {MISSING_AFTER_MS} ms"
                );
            }
        }
        for d in &was_missing {
            if !snap.missing.contains(d) {
                tracing::info!(device = %d, t_s = snap.t_s, "external device back");
            }
        }
        was_missing = snap.missing.clone();
        if let Some(f) = status.as_mut() {
            if n.is_multiple_of(5) || done {
                f(&snap);
            }
        }
        if done {
            return;
        }
        n += 1;
        std::thread::sleep(Duration::from_millis(50));
    }
}
