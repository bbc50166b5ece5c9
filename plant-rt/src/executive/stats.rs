//! Timing statistics as HIL users know them: wake-up latency (actual start minus deadline),
//! execution time per tick (Simulink Real-Time's TET), overruns (dSPACE's overrun count, NI
//! VeriStand's HP count of late iterations), kept in preallocated HDR histograms.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

use super::clock::RtReport;
use super::policy::OverrunPolicy;

/// Largest value the histograms track, in ns (60 s); larger values are clamped to it.
pub const HISTOGRAM_MAX_NS: u64 = 60_000_000_000;
/// Significant decimal digits of the histograms (0.1 % resolution).
pub const HISTOGRAM_SIGFIG: u8 = 3;

fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, HISTOGRAM_SIGFIG)
        .expect("constant histogram bounds are valid")
}

/// The raw timing record of a run. Recording never allocates: the histograms are sized when the
/// executive is built and never resize (out-of-range values are clamped).
#[derive(Debug, Clone)]
pub struct TimingStats {
    wake_latency_ns: Histogram<u64>,
    exec_ns: Histogram<u64>,
    overruns: u64,
    ticks_run: u64,
    ticks_skipped: u64,
    worst_latency_tick: Option<u64>,
    worst_exec_tick: Option<u64>,
    first_overrun_tick: Option<u64>,
}

impl Default for TimingStats {
    fn default() -> Self {
        Self::new()
    }
}

impl TimingStats {
    /// Empty statistics with preallocated histograms.
    pub fn new() -> Self {
        Self {
            wake_latency_ns: new_histogram(),
            exec_ns: new_histogram(),
            overruns: 0,
            ticks_run: 0,
            ticks_skipped: 0,
            worst_latency_tick: None,
            worst_exec_tick: None,
            first_overrun_tick: None,
        }
    }

    /// Records the wake-up latency (start minus deadline) of the tick that was due.
    #[inline]
    pub(crate) fn record_latency(&mut self, tick: u64, latency_ns: u64) {
        if self.wake_latency_ns.is_empty() || latency_ns > self.wake_latency_ns.max() {
            self.worst_latency_tick = Some(tick);
        }
        self.wake_latency_ns.saturating_record(latency_ns);
    }

    /// Records the execution time of a tick that ran.
    #[inline]
    pub(crate) fn record_exec(&mut self, tick: u64, exec_ns: u64) {
        if self.exec_ns.is_empty() || exec_ns > self.exec_ns.max() {
            self.worst_exec_tick = Some(tick);
        }
        self.exec_ns.saturating_record(exec_ns);
        self.ticks_run += 1;
    }

    /// Counts `n` ticks whose window passed before they could start, the first of them `tick`.
    #[inline]
    pub(crate) fn record_overruns(&mut self, tick: u64, n: u64) {
        if self.first_overrun_tick.is_none() {
            self.first_overrun_tick = Some(tick);
        }
        self.overruns += n;
    }

    /// Counts `n` ticks dropped by the skip policy.
    #[inline]
    pub(crate) fn record_skipped(&mut self, n: u64) {
        self.ticks_skipped += n;
    }

    /// Wake-up latency per tick in ns (empty for lockstep runs).
    pub fn wake_latency_ns(&self) -> &Histogram<u64> {
        &self.wake_latency_ns
    }

    /// Execution time per tick in ns (all tasks due, the observer and the state hash).
    pub fn exec_ns(&self) -> &Histogram<u64> {
        &self.exec_ns
    }

    /// Ticks that could not start before the next tick's deadline.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Ticks that ran.
    pub fn ticks_run(&self) -> u64 {
        self.ticks_run
    }

    /// Ticks dropped by the skip policy (never run).
    pub fn ticks_skipped(&self) -> u64 {
        self.ticks_skipped
    }

    /// The tick that woke up latest, if any was timed.
    pub fn worst_latency_tick(&self) -> Option<u64> {
        self.worst_latency_tick
    }

    /// The tick that took longest to execute, if any ran.
    pub fn worst_exec_tick(&self) -> Option<u64> {
        self.worst_exec_tick
    }

    /// The first tick that overran, if any.
    pub fn first_overrun_tick(&self) -> Option<u64> {
        self.first_overrun_tick
    }
}

/// Quantiles of one timing distribution, in ns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Distribution {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample, ns.
    pub min_ns: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 90th percentile, ns.
    pub p90_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest sample, ns (clamped to [`HISTOGRAM_MAX_NS`]).
    pub max_ns: u64,
    /// Mean, ns.
    pub mean_ns: f64,
}

impl Distribution {
    /// The quantiles of a histogram of ns values (all zero when it is empty).
    pub fn from_histogram(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            min_ns: h.min(),
            p50_ns: h.value_at_quantile(0.50),
            p90_ns: h.value_at_quantile(0.90),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            max_ns: h.max(),
            mean_ns: h.mean(),
        }
    }
}

/// Why a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopReason {
    /// It reached its end tick.
    EndTick,
    /// A stop was requested through the [`StopHandle`](super::StopHandle) (or a signal that sets it).
    StopRequested,
    /// The overrun limit of [`OverrunPolicy::HaltAfter`] was exceeded.
    OverrunLimit,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StopReason::EndTick => "end-tick",
            StopReason::StopRequested => "stop-requested",
            StopReason::OverrunLimit => "overrun-limit",
        })
    }
}

/// The report of one run, serializable. Produced at the end of every run, including one that
/// halted on its overrun limit (inside the error).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// `"lockstep"` or `"real-time"`.
    pub clock: String,
    /// The overrun policy in force.
    pub policy: OverrunPolicy,
    /// Tick length, ns.
    pub tick_ns: u64,
    /// Why the run ended.
    pub stop_reason: StopReason,
    /// Ticks that ran.
    pub ticks_run: u64,
    /// Ticks dropped by the skip policy.
    pub ticks_skipped: u64,
    /// The tick number the run would have run next (ticks `0..next_tick` were run or skipped).
    pub next_tick: u64,
    /// Simulated time covered, `next_tick * tick_ns`, in s.
    pub sim_time_s: f64,
    /// Wall time of the timed loop, s.
    pub wall_time_s: f64,
    /// Ticks that could not start before the next tick's deadline.
    pub overruns: u64,
    /// The first tick that overran.
    pub first_overrun_tick: Option<u64>,
    /// Wake-up latency (start minus deadline); `None` for lockstep runs.
    pub wake_latency: Option<Distribution>,
    /// Execution time per tick (TET).
    pub exec: Distribution,
    /// The tick that woke up latest.
    pub worst_latency_tick: Option<u64>,
    /// The tick that took longest to execute.
    pub worst_exec_tick: Option<u64>,
    /// What the OS granted a real-time run; `None` for lockstep runs.
    pub rt: Option<RtReport>,
    /// FNV-1a chain of the world's hash after every tick, when hashing was enabled.
    pub state_hash: Option<u64>,
}

impl RunSummary {
    /// The real-time factor: simulated time over wall time (∞ when no wall time passed).
    pub fn realtime_factor(&self) -> f64 {
        if self.wall_time_s > 0.0 {
            self.sim_time_s / self.wall_time_s
        } else {
            f64::INFINITY
        }
    }
}
