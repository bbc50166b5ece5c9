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

/// Most windows a run keeps (see [`TimingStats::with_windows`]): 16,384 windows of 10 s are
/// 45 hours. Later windows are counted, not kept.
pub const MAX_TIMING_WINDOWS: usize = 16_384;

/// The timing figures of one window of a real-time run: the ticks that were due in
/// `start_tick .. start_tick + window ticks`. A run's totals hide *when* its overruns
/// happened; windows line them up with what else ran on the machine (a logger's start, the
/// host's steal time in `/proc/stat`), like NI VeriStand's per-interval loop statistics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimingWindow {
    /// First tick of the window.
    pub start_tick: u64,
    /// That tick's deadline on CLOCK_MONOTONIC, ns (the clock `time.monotonic_ns()` reads in
    /// Python on Linux).
    pub start_monotonic_ns: u64,
    /// Ticks that ran in the window.
    pub ticks_run: u64,
    /// Overruns counted in the window.
    pub overruns: u64,
    /// Wake-up latency median, ns.
    pub wake_latency_ns_p50: u64,
    /// Wake-up latency 99th percentile, ns.
    pub wake_latency_ns_p99: u64,
    /// Wake-up latency 99.9th percentile, ns.
    pub wake_latency_ns_p999: u64,
    /// Largest wake-up latency, ns.
    pub wake_latency_ns_max: u64,
    /// Execution time (TET) 99th percentile, ns.
    pub exec_ns_p99: u64,
}

/// The window being recorded and the ones closed, preallocated.
#[derive(Debug, Clone)]
struct WindowRecorder {
    window_ticks: u64,
    tick_ns: u64,
    /// A window has been opened and not yet closed.
    open: bool,
    /// The open window's index (`start_tick / window_ticks`).
    index: u64,
    start_monotonic_ns: u64,
    ticks_run_at_start: u64,
    overruns_at_start: u64,
    wake_latency_ns: Histogram<u64>,
    exec_ns: Histogram<u64>,
    closed: Vec<TimingWindow>,
    not_kept: u64,
}

impl WindowRecorder {
    /// Closes the open window (if it recorded anything) into `closed`, or counts it when
    /// `closed` is full. Never allocates.
    fn close(&mut self, ticks_run: u64, overruns: u64) {
        let wake = Distribution::from_histogram(&self.wake_latency_ns);
        let window = TimingWindow {
            start_tick: self.index * self.window_ticks,
            start_monotonic_ns: self.start_monotonic_ns,
            ticks_run: ticks_run - self.ticks_run_at_start,
            overruns: overruns - self.overruns_at_start,
            wake_latency_ns_p50: wake.p50_ns,
            wake_latency_ns_p99: wake.p99_ns,
            wake_latency_ns_p999: wake.p999_ns,
            wake_latency_ns_max: wake.max_ns,
            exec_ns_p99: Distribution::from_histogram(&self.exec_ns).p99_ns,
        };
        if window.ticks_run == 0 && window.overruns == 0 {
            return;
        }
        if self.closed.len() < self.closed.capacity() {
            self.closed.push(window);
        } else {
            self.not_kept += 1;
        }
    }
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
    windows: Option<Box<WindowRecorder>>,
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
            windows: None,
        }
    }

    /// Empty statistics that also keep per-window figures ([`TimingWindow`]) of
    /// `window_ticks` ticks of `tick_ns` each, with room for `max_windows` windows (at most
    /// [`MAX_TIMING_WINDOWS`]) reserved now. `window_ticks` of 0 is taken as 1.
    pub fn with_windows(window_ticks: u64, tick_ns: u64, max_windows: usize) -> Self {
        let mut stats = Self::new();
        stats.windows = Some(Box::new(WindowRecorder {
            window_ticks: window_ticks.max(1),
            tick_ns,
            open: false,
            index: 0,
            start_monotonic_ns: 0,
            ticks_run_at_start: 0,
            overruns_at_start: 0,
            wake_latency_ns: new_histogram(),
            exec_ns: new_histogram(),
            closed: Vec::with_capacity(max_windows.min(MAX_TIMING_WINDOWS)),
            not_kept: 0,
        }));
        stats
    }

    /// Before tick `tick` (due at `due_ns` on CLOCK_MONOTONIC) is waited for: when it belongs to
    /// a later window than the open one, closes that window and opens the tick's. Call it
    /// outside the timed part of the tick (closing reads quantiles and clears two histograms:
    /// tens of microseconds, once per window). Does nothing without windows.
    #[inline]
    pub(crate) fn roll_window(&mut self, tick: u64, due_ns: u64) {
        let (ticks_run, overruns) = (self.ticks_run, self.overruns);
        let Some(w) = self.windows.as_deref_mut() else {
            return;
        };
        let index = tick / w.window_ticks;
        if w.open && index == w.index {
            return;
        }
        if w.open {
            w.close(ticks_run, overruns);
            w.wake_latency_ns.reset();
            w.exec_ns.reset();
        }
        let first_tick = index * w.window_ticks;
        w.open = true;
        w.index = index;
        w.start_monotonic_ns = due_ns.saturating_sub((tick - first_tick) * w.tick_ns);
        w.ticks_run_at_start = ticks_run;
        w.overruns_at_start = overruns;
    }

    /// Closes the open window at the end of a run, so that its figures are kept.
    pub(crate) fn close_window(&mut self) {
        let (ticks_run, overruns) = (self.ticks_run, self.overruns);
        if let Some(w) = self.windows.as_deref_mut() {
            if w.open {
                w.close(ticks_run, overruns);
                w.open = false;
            }
        }
    }

    /// The closed windows, in order (empty without windows).
    pub fn windows(&self) -> &[TimingWindow] {
        self.windows.as_deref().map_or(&[], |w| &w.closed)
    }

    /// Windows that ran after the reserved room was full: counted, not kept.
    pub fn windows_not_kept(&self) -> u64 {
        self.windows.as_deref().map_or(0, |w| w.not_kept)
    }

    /// Records the wake-up latency (start minus deadline) of the tick that was due.
    #[inline]
    pub(crate) fn record_latency(&mut self, tick: u64, latency_ns: u64) {
        if self.wake_latency_ns.is_empty() || latency_ns > self.wake_latency_ns.max() {
            self.worst_latency_tick = Some(tick);
        }
        self.wake_latency_ns.saturating_record(latency_ns);
        if let Some(w) = self.windows.as_deref_mut() {
            w.wake_latency_ns.saturating_record(latency_ns);
        }
    }

    /// Records the execution time of a tick that ran.
    #[inline]
    pub(crate) fn record_exec(&mut self, tick: u64, exec_ns: u64) {
        if self.exec_ns.is_empty() || exec_ns > self.exec_ns.max() {
            self.worst_exec_tick = Some(tick);
        }
        self.exec_ns.saturating_record(exec_ns);
        if let Some(w) = self.windows.as_deref_mut() {
            w.exec_ns.saturating_record(exec_ns);
        }
        self.ticks_run += 1;
    }

    /// Converts the execution times recorded so far from counts to ns at `ns_per_count` (a
    /// lockstep run timed on the time-stamp counter, [`super::clock::TickCounter`]); 1 leaves
    /// them as they are. Each bucket's count moves to its value times the rate, rounded, so the
    /// quantiles keep the histogram's 0.1 % resolution. The windows are not converted: only
    /// real-time runs, which time on CLOCK_MONOTONIC, keep them.
    pub(crate) fn rescale_exec(&mut self, ns_per_count: f64) {
        if ns_per_count == 1.0 || self.exec_ns.is_empty() {
            return;
        }
        let mut ns = new_histogram();
        for v in self.exec_ns.iter_recorded() {
            let value_ns = (v.value_iterated_to() as f64 * ns_per_count).round() as u64;
            ns.saturating_record_n(value_ns.max(1), v.count_at_value());
        }
        self.exec_ns = ns;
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
    /// Per-window figures of a real-time run, when [`RtConfig::timing_window_ms`] asked for
    /// them.
    ///
    /// [`RtConfig::timing_window_ms`]: super::RtConfig::timing_window_ms
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub timing_windows: Vec<TimingWindow>,
    /// Windows that did not fit in the reserved room ([`MAX_TIMING_WINDOWS`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub timing_windows_not_kept: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Records tick `k` of 1 ms due at `k` ms with the given latency and execution time.
    fn tick(stats: &mut TimingStats, k: u64, latency_ns: u64, exec_ns: u64) {
        stats.roll_window(k, k * 1_000_000);
        stats.record_latency(k, latency_ns);
        stats.record_exec(k, exec_ns);
    }

    #[test]
    fn windows_hold_their_own_ticks_and_the_rest_are_counted_not_kept() {
        // Windows of 4 ticks, room for 2.
        let mut stats = TimingStats::with_windows(4, 1_000_000, 2);
        for k in 0..4 {
            tick(&mut stats, k, 1_000 * (k + 1), 10_000);
        }
        for k in 4..12 {
            if k == 5 {
                // As the executive does: the window rolls before the late tick is counted.
                stats.roll_window(k, k * 1_000_000);
                stats.record_overruns(k, 1);
            }
            tick(&mut stats, k, 50_000, 20_000);
        }
        stats.close_window();
        let w = stats.windows();
        assert_eq!(w.len(), 2);
        assert_eq!(stats.windows_not_kept(), 1);
        assert_eq!(
            (w[0].start_tick, w[0].start_monotonic_ns, w[0].ticks_run),
            (0, 0, 4)
        );
        assert_eq!((w[0].overruns, w[1].overruns), (0, 1));
        // Within the histograms' resolution (HISTOGRAM_SIGFIG = 3 digits).
        let within = |got: u64, want: u64| got.abs_diff(want) <= want / 1000;
        assert!(within(w[0].wake_latency_ns_p50, 2_000), "{:?}", w[0]);
        assert!(within(w[0].wake_latency_ns_max, 4_000), "{:?}", w[0]);
        assert!(within(w[0].exec_ns_p99, 10_000), "{:?}", w[0]);
        assert_eq!(
            (w[1].start_tick, w[1].start_monotonic_ns, w[1].ticks_run),
            (4, 4_000_000, 4)
        );
        assert!(within(w[1].wake_latency_ns_p50, 50_000), "{:?}", w[1]);
        assert!(within(w[1].exec_ns_p99, 20_000), "{:?}", w[1]);
        // The run's totals are unchanged by windowing.
        assert_eq!(stats.ticks_run(), 12);
        assert_eq!(stats.wake_latency_ns().len(), 12);
    }

    #[test]
    fn a_window_opened_mid_way_starts_at_its_first_ticks_deadline() {
        let mut stats = TimingStats::with_windows(10, 1_000_000, 4);
        tick(&mut stats, 13, 0, 1);
        stats.close_window();
        assert_eq!(stats.windows()[0].start_tick, 10);
        assert_eq!(stats.windows()[0].start_monotonic_ns, 10_000_000);
    }

    #[test]
    fn without_windows_there_are_none() {
        let mut stats = TimingStats::new();
        tick(&mut stats, 0, 1, 1);
        stats.close_window();
        assert!(stats.windows().is_empty());
        assert_eq!(stats.windows_not_kept(), 0);
    }
}
