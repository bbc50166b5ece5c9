//! The publishing tap: a [`RunTap`] that puts a scenario run on the telemetry services
//! (`P/telemetry` one sample a tick, `P/can` every frame, `P/events` run start/stop, fault
//! windows and check violations) through a [`TelemetryBridge`].
//!
//! Inside the tick it only computes the sample (a pure function of the runner's [`Sample`] and
//! the tick's timing) and copies it into the bridge's preallocated rings: no allocation, no lock,
//! no system call but the vDSO clock. Everything that needs text (fault labels, check names) is
//! prepared when the tap is made.
//!
//! Lockstep runs use [`Delivery::LOSSLESS`] (the run waits for the loggers, nothing is lost);
//! real-time runs use [`Delivery::DropWhenFull`] (nothing ever waits; a full ring drops the
//! sample and counts it, a logger sees the gap). Plugging it into a real-time runner:
//!
//! ```ignore
//! let mut tap = PublishTap::new(&cfg, &scenario, Delivery::DropWhenFull, Some(stop.clone()))?;
//! let out = realtime_runner(&scenario, ..., &mut tap);   // calls tap.tick_timing + tap.tick
//! let published = tap.finish();                          // -> result.telemetry
//! ```

use hdrhistogram::Histogram;
use io_adapters::telemetry::{
    direction, fill_sample, wall_ns, BmsView, BridgeCapacity, BridgeStats, CanSample, Delivery,
    EventKind, EventSample, TelemetryBridge, TelemetryConfig, TelemetryError, TelemetryInputs,
    TickTiming,
};
use io_adapters::CanFrame;
use plant_rt::driver::Pedals;
use plant_rt::executive::{monotonic_ns, StopHandle};
use scenarios::checks::Sample;
use scenarios::report::PublishedTelemetry;
use scenarios::scenario::{FaultTarget, Scenario};
use scenarios::tap::{self, FrameOrigin, RunEvent, RunTap};

/// A [`RunTap`] that publishes the run. See the module documentation.
pub struct PublishTap {
    bridge: TelemetryBridge,
    stop: Option<StopHandle>,
    timing: TickTiming,
    wheel_radius_m: f64,
    check_labels: Vec<String>,
    fault_labels: Vec<String>,
    run_label: String,
    seq: u64,
    counts: PublishedTelemetry,
    cost_ns: Option<Histogram<u64>>,
    /// Real-time runs: the tick's CLOCK_MONOTONIC time from [`RunTap::tick_timing`] (0: none,
    /// lockstep) and the wall clock's offset from it, so that the sample's wall time takes no
    /// clock read of its own.
    tick_now_ns: u64,
    wall_offset: WallOffset,
}

/// CLOCK_REALTIME minus CLOCK_MONOTONIC, read on the first use and again every
/// [`WallOffset::RESYNC_TICKS`] uses, so that a wall clock slewed by NTP is followed within a
/// second.
#[derive(Clone, Copy, Debug, Default)]
struct WallOffset {
    offset_ns: i64,
    /// Uses since the offset was read, modulo `RESYNC_TICKS` (0: read it now).
    age_ticks: u32,
}

impl WallOffset {
    const RESYNC_TICKS: u32 = 1000;

    /// Wall time (ns since the epoch) of the monotonic time `mono_ns`.
    fn wall_ns(&mut self, mono_ns: u64) -> u64 {
        if self.age_ticks == 0 {
            self.offset_ns = wall_ns() as i64 - monotonic_ns() as i64;
        }
        self.age_ticks = (self.age_ticks + 1) % Self::RESYNC_TICKS;
        (mono_ns as i64 + self.offset_ns) as u64
    }
}

/// Text of a fault window event: `fault N KIND on TARGET`.
fn fault_label(i: usize, s: &Scenario) -> String {
    let f = &s.faults[i];
    let target = match &f.target {
        FaultTarget::Message(m) => m.clone(),
        FaultTarget::Signal { message, signal } => format!("{message}.{signal}"),
        FaultTarget::Node(n) => n.clone(),
        FaultTarget::Port(p) => format!("port {p}"),
        FaultTarget::Sensor(x) => format!("{x:?}"),
        #[allow(unreachable_patterns)]
        other => format!("{other:?}"),
    };
    format!("fault {} {} on {target}", i + 1, f.kind.name())
}

impl PublishTap {
    /// Creates the services for `scenario` (cleaning up what dead nodes left) and starts the
    /// bridge's I/O thread. `stop`, if given, ends the run (end reason `stopped`) once set.
    /// Fails with [`TelemetryError::Busy`] when another run already publishes under the prefix.
    pub fn new(
        cfg: &TelemetryConfig,
        scenario: &Scenario,
        delivery: Delivery,
        stop: Option<StopHandle>,
    ) -> Result<Self, TelemetryError> {
        let bridge = TelemetryBridge::spawn_with(cfg, BridgeCapacity::default(), delivery)?;
        Ok(PublishTap {
            bridge,
            stop,
            timing: TickTiming::default(),
            wheel_radius_m: scenario.params.vehicle.wheel_radius_m,
            check_labels: scenario
                .checks
                .iter()
                .enumerate()
                .map(|(i, c)| format!("check {} {} violated", i + 1, c.name))
                .collect(),
            fault_labels: (0..scenario.faults.len())
                .map(|i| fault_label(i, scenario))
                .collect(),
            run_label: scenario.name.clone(),
            seq: 0,
            counts: PublishedTelemetry::default(),
            cost_ns: None,
            tick_now_ns: 0,
            wall_offset: WallOffset::default(),
        })
    }

    /// Also measures what each [`RunTap::tick`] call costs (a preallocated histogram; two
    /// clock reads a tick), for `bench perf --publish`.
    pub fn measure_cost(mut self) -> Self {
        self.cost_ns = Some(
            Histogram::new_with_bounds(1, 1_000_000_000, 3).expect("constant histogram bounds"),
        );
        self
    }

    /// A tap for a run without a scenario (`bench perf --publish`): no checks, no faults, the
    /// minibus's wheel radius.
    pub fn bare(cfg: &TelemetryConfig, delivery: Delivery) -> Result<Self, TelemetryError> {
        Ok(PublishTap {
            bridge: TelemetryBridge::spawn_with(cfg, BridgeCapacity::default(), delivery)?,
            stop: None,
            timing: TickTiming::default(),
            wheel_radius_m: plant_rt::params::HybridParams::minibus()
                .vehicle
                .wheel_radius_m,
            check_labels: Vec::new(),
            fault_labels: Vec::new(),
            run_label: "bench perf".to_owned(),
            seq: 0,
            counts: PublishedTelemetry::default(),
            cost_ns: None,
            tick_now_ns: 0,
            wall_offset: WallOffset::default(),
        })
    }

    /// Early in a tick: brings the ring slot that [`RunTap::tick`] will write into the cache.
    pub fn prefetch(&mut self) {
        self.bridge.prefetch_telemetry_slot();
    }

    /// The dead nodes whose stale resources were removed at set-up.
    pub fn cleaned_dead_nodes(&self) -> u64 {
        self.bridge.cleaned_dead_nodes()
    }

    /// Publishes what is still queued, stops the I/O thread and says what was sent and lost.
    pub fn finish(self) -> (PublishedTelemetry, Option<Histogram<u64>>) {
        let mut counts = self.counts;
        let stats: BridgeStats = self.bridge.close();
        counts.dropped = stats.dropped_in_ring;
        counts.failed_sends = stats.failed_sends;
        (counts, self.cost_ns)
    }

    fn event(&mut self, t_s: f64, kind: EventKind, code: u32, text: &str) {
        let mut e = EventSample::new(sim_ns(t_s), kind, code, text);
        e.wall_ns = wall_ns();
        self.counts.events += 1;
        self.bridge.publish_event(e);
    }
}

fn sim_ns(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

impl RunTap for PublishTap {
    fn tick_timing(&mut self, _k: u64, timing: tap::TickTiming) {
        self.timing = TickTiming {
            wake_latency_us: timing.wake_latency_ns as f64 * 1e-3,
            exec_time_us: timing.exec_ns as f64 * 1e-3,
            overruns: timing.overruns,
        };
        self.tick_now_ns = timing.now_ns;
    }

    fn tick_start(&mut self, _k: u64) {
        self.prefetch();
    }

    fn tick(&mut self, _k: u64, x: &Sample) {
        let t0 = if self.cost_ns.is_some() {
            monotonic_ns()
        } else {
            0
        };
        let bms = x.bms_soc_estimate.is_finite().then_some(BmsView {
            soc_estimate: x.bms_soc_estimate,
            dcl_a: x.discharge_limit_a,
            ccl_a: x.charge_limit_a,
        });
        let sample = fill_sample(&TelemetryInputs {
            seq: self.seq,
            wall_ns: if self.tick_now_ns > 0 {
                self.wall_offset.wall_ns(self.tick_now_ns)
            } else {
                wall_ns()
            },
            sensors: &x.s,
            strategy: &x.strategy,
            mode: x.strategy.mode,
            pedals: Pedals {
                accelerator: x.accelerator,
                brake: x.brake,
            },
            cycle_target_m_s: x.target_speed_m_s,
            bms,
            direct_loop_limits_a: (x.discharge_limit_a, x.charge_limit_a),
            wheel_radius_m: self.wheel_radius_m,
            timing: self.timing,
        });
        self.seq += 1;
        self.counts.telemetry += 1;
        self.bridge.publish_telemetry(&sample);
        if let Some(h) = self.cost_ns.as_mut() {
            h.saturating_record(monotonic_ns().saturating_sub(t0));
        }
    }

    fn frame(&mut self, t_ns: u64, frame: &CanFrame, origin: FrameOrigin) {
        // Port 0 is the virtual bus, where every frame is sent by a node (or the gateway); the
        // bench's ports have both directions.
        let dir = if origin.rx {
            direction::RX
        } else {
            direction::TX
        };
        let mut c = CanSample::from_frame(t_ns, origin.port, dir, frame);
        c.fault_injected = u8::from(origin.fault_injected);
        c.wall_ns = wall_ns();
        self.counts.can += 1;
        self.bridge.publish_can(c);
    }

    fn event(&mut self, t_s: f64, event: RunEvent) {
        match event {
            RunEvent::Start => {
                let label = std::mem::take(&mut self.run_label);
                self.event(t_s, EventKind::RunStart, 0, &label);
                self.run_label = label;
            }
            RunEvent::Stop { reason } => self.event(t_s, EventKind::RunStop, 0, reason),
            RunEvent::FaultOpen { fault } | RunEvent::FaultClose { fault } => {
                let kind = if matches!(event, RunEvent::FaultOpen { .. }) {
                    EventKind::FaultOpen
                } else {
                    EventKind::FaultClose
                };
                let label = std::mem::take(&mut self.fault_labels[fault]);
                self.event(t_s, kind, fault as u32, &label);
                self.fault_labels[fault] = label;
            }
            RunEvent::CheckViolation { check } => {
                // The runner's own evaluator judged it; the text was formatted at set-up.
                let label = std::mem::take(&mut self.check_labels[check]);
                self.event(t_s, EventKind::CheckViolation, check as u32, &label);
                self.check_labels[check] = label;
            }
        }
    }

    fn stop_requested(&mut self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(StopHandle::is_stop_requested)
    }
}

/// The tap of `bench run --publish` in lockstep: lossless delivery, stopped by SIGINT/SIGTERM
/// (the run ends with reason `stopped`, writes its files, and the loggers get the run-stop event).
pub fn lockstep_tap(prefix: &str, scenario: &Scenario) -> anyhow::Result<PublishTap> {
    let stop = crate::rt_args::stop_on_signals()?;
    let cfg = TelemetryConfig::with_prefix(prefix);
    let tap = PublishTap::new(&cfg, scenario, Delivery::LOSSLESS, Some(stop))?;
    tracing::info!(
        prefix,
        scenario = %scenario.name,
        cleaned_dead_nodes = tap.cleaned_dead_nodes(),
        "publishing the run"
    );
    Ok(tap)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tick_time_becomes_the_wall_time_of_that_moment() {
        let mut offset = WallOffset::default();
        for _ in 0..(2 * WallOffset::RESYNC_TICKS) {
            let mono = monotonic_ns();
            let wall = wall_ns();
            let derived = offset.wall_ns(mono);
            // Two clock reads apart, on a machine that may preempt the test: within 50 ms.
            assert!(derived.abs_diff(wall) < 50_000_000, "{derived} vs {wall}");
        }
        assert!(offset.age_ticks < WallOffset::RESYNC_TICKS);
    }
}
