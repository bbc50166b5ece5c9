//! The fixed-step executive: tasks, clocks, timing statistics.
//!
//! One tick (see `ARCHITECTURE.md`, "One tick") runs every registered [`Task`] that is due, in
//! registration order, then the optional observer and state hash. The same tick code runs under
//! both clocks: [`Clock::Lockstep`] (virtual time, as fast as the CPU allows, bit-for-bit
//! reproducible) and [`Clock::RealTime`] (absolute deadlines on CLOCK_MONOTONIC).
//!
//! Nothing in the tick allocates, locks or blocks: task scheduling is a modulo per task,
//! statistics go into preallocated HDR histograms, the stop request is one atomic load, and data
//! from and to I/O threads goes through the preallocated [`spsc_ring`]s.
//!
//! ```
//! use plant_rt::executive::{ExecutiveBuilder, Task};
//!
//! struct Counter;
//! impl Task<u64> for Counter {
//!     fn name(&self) -> &str { "counter" }
//!     fn period_ticks(&self) -> u32 { 10 }
//!     fn step(&mut self, _tick: u64, world: &mut u64) { *world += 1; }
//! }
//!
//! let mut exec = ExecutiveBuilder::new(0u64).task(Counter).end_tick(1000).build().unwrap();
//! let summary = exec.run().unwrap();
//! assert_eq!(summary.ticks_run, 1000);
//! assert_eq!(*exec.world(), 100);
//! ```

mod clock;
mod hash;
mod policy;
mod ring;
mod stats;
mod stop;
mod task;

pub use clock::{monotonic_ns, sleep_until_ns, Clock, RtConfig, RtReport};
pub use hash::{Fnv1a, StateHash};
pub use policy::{OverrunPolicy, ParsePolicyError};
pub use ring::{spsc_ring, RingReceiver, RingSender};
pub use stats::{
    Distribution, RunSummary, StopReason, TimingStats, TimingWindow, HISTOGRAM_MAX_NS,
    HISTOGRAM_SIGFIG, MAX_TIMING_WINDOWS,
};
pub use stop::StopHandle;
pub use task::{is_due, Task};

use clock::TickCounter;
use task::Slot;

/// The default tick: 1 ms.
pub const DEFAULT_TICK_NS: u64 = 1_000_000;

/// Errors of building or running an executive.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// The tick length was zero.
    #[error("tick length is 0 ns; it must be at least 1 ns")]
    ZeroTick,
    /// A task declared a period of zero ticks.
    #[error("task `{task}` has a period of 0 ticks; a period is at least 1 tick")]
    ZeroPeriod {
        /// The task's name.
        task: String,
    },
    /// The run duration was negative, NaN or too long to count in ticks.
    #[error("run duration {duration_s} s is not a finite, non-negative number of ticks")]
    InvalidDuration {
        /// The duration asked for, s.
        duration_s: f64,
    },
    /// The timing window was shorter than one tick.
    #[error("timing window of {window_ms} ms is shorter than the {tick_ns} ns tick")]
    TimingWindowTooShort {
        /// The window asked for, ms.
        window_ms: u64,
        /// The tick length, ns.
        tick_ns: u64,
    },
    /// `run` was called a second time.
    #[error("this executive has already run; build a new one for another run")]
    AlreadyRun,
    /// The [`OverrunPolicy::HaltAfter`] limit was exceeded.
    #[error(
        "overrun limit exceeded at tick {tick} (t = {t_s:.3} s): {overruns} overruns, limit {limit}"
    )]
    OverrunLimit {
        /// The tick whose missed deadline exceeded the limit.
        tick: u64,
        /// Its sim time, s.
        t_s: f64,
        /// Overruns counted when the run halted.
        overruns: u64,
        /// The limit `N` of `halt-after=N`.
        limit: u64,
        /// The run's report up to the halt.
        summary: Box<RunSummary>,
    },
}

/// The end of a run as configured.
#[derive(Clone, Copy, Debug)]
enum End {
    Never,
    Tick(u64),
    Seconds(f64),
}

type Observer<W> = Box<dyn FnMut(u64, &W) + Send>;

/// Builds an [`Executive`]. Defaults: tick 1 ms ([`DEFAULT_TICK_NS`]), [`Clock::Lockstep`],
/// [`OverrunPolicy::Skip`], no end tick (the run goes on until a stop is requested), a fresh
/// [`StopHandle`], no observer, no state hashing.
pub struct ExecutiveBuilder<W> {
    world: W,
    tick_ns: u64,
    clock: Clock,
    policy: OverrunPolicy,
    end: End,
    stop: StopHandle,
    tasks: Vec<Box<dyn Task<W>>>,
    observer: Option<Observer<W>>,
    hasher: Option<fn(&W) -> u64>,
    keep_hashes: usize,
    on_tick_start: Option<fn(&mut W, TickStart)>,
}

/// When a real-time tick started, handed to the hook set with
/// [`ExecutiveBuilder::on_tick_start`] just before the tick's tasks run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TickStart {
    /// The tick about to run.
    pub tick: u64,
    /// Its deadline on CLOCK_MONOTONIC, ns.
    pub due_ns: u64,
    /// When the executive woke for it, ns (`wake_ns - due_ns` is the wake-up latency).
    pub wake_ns: u64,
    /// Overruns so far in the run, this tick's included.
    pub overruns: u64,
    /// Ticks the skip policy dropped so far.
    pub ticks_skipped: u64,
}

impl<W> ExecutiveBuilder<W> {
    /// A builder around the world the tasks will share.
    pub fn new(world: W) -> Self {
        Self {
            world,
            tick_ns: DEFAULT_TICK_NS,
            clock: Clock::Lockstep,
            policy: OverrunPolicy::Skip,
            end: End::Never,
            stop: StopHandle::new(),
            tasks: Vec::new(),
            observer: None,
            hasher: None,
            keep_hashes: 0,
            on_tick_start: None,
        }
    }

    /// The tick length in ns. Default: 1 ms.
    pub fn tick_ns(mut self, tick_ns: u64) -> Self {
        self.tick_ns = tick_ns;
        self
    }

    /// The clock. Default: [`Clock::Lockstep`].
    pub fn clock(mut self, clock: Clock) -> Self {
        self.clock = clock;
        self
    }

    /// The overrun policy (real-time runs only). Default: [`OverrunPolicy::Skip`].
    pub fn overrun_policy(mut self, policy: OverrunPolicy) -> Self {
        self.policy = policy;
        self
    }

    /// Run ticks `0..end_tick`, then stop. Default: no end.
    pub fn end_tick(mut self, end_tick: u64) -> Self {
        self.end = End::Tick(end_tick);
        self
    }

    /// Run for this much simulated time (rounded to whole ticks), then stop. Default: no end.
    pub fn duration_s(mut self, duration_s: f64) -> Self {
        self.end = End::Seconds(duration_s);
        self
    }

    /// Use this stop handle (e.g. one a signal handler sets). Default: a fresh one, reachable
    /// through [`Executive::stop_handle`].
    pub fn stop_handle(mut self, stop: StopHandle) -> Self {
        self.stop = stop;
        self
    }

    /// Registers a task. Tasks due on the same tick run in registration order.
    pub fn task(mut self, task: impl Task<W> + 'static) -> Self {
        self.tasks.push(Box::new(task));
        self
    }

    /// Registers an already boxed task (for task lists built elsewhere).
    pub fn boxed_task(mut self, task: Box<dyn Task<W>>) -> Self {
        self.tasks.push(task);
        self
    }

    /// Registers several boxed tasks, in order.
    pub fn tasks(mut self, tasks: impl IntoIterator<Item = Box<dyn Task<W>>>) -> Self {
        self.tasks.extend(tasks);
        self
    }

    /// Calls `observer(tick, &world)` at the end of every tick that ran, inside the tick: it
    /// must not allocate, lock or block in real-time use.
    pub fn observer(mut self, observer: impl FnMut(u64, &W) + Send + 'static) -> Self {
        self.observer = Some(Box::new(observer));
        self
    }

    /// Hashes the world ([`StateHash`]) at the end of every tick: the chain of all tick hashes
    /// goes into [`RunSummary::state_hash`], and the first `keep` tick hashes are kept (in
    /// preallocated memory) for [`Executive::tick_hashes`].
    pub fn hash_each_tick(mut self, keep: usize) -> Self
    where
        W: StateHash,
    {
        self.hasher = Some(<W as StateHash>::state_hash);
        self.keep_hashes = keep;
        self
    }

    /// Real-time runs only: calls `hook(&mut world, start)` right before each tick's tasks, with
    /// the tick's deadline, wake-up time and the overruns so far, so that the world can hand
    /// them on (e.g. to a live display). Runs inside the tick: it must not allocate, lock or
    /// block. Lockstep runs never call it.
    pub fn on_tick_start(mut self, hook: fn(&mut W, TickStart)) -> Self {
        self.on_tick_start = Some(hook);
        self
    }

    /// Checks the configuration and preallocates everything the tick needs.
    pub fn build(self) -> Result<Executive<W>, ExecError> {
        if self.tick_ns == 0 {
            return Err(ExecError::ZeroTick);
        }
        let end_tick = match self.end {
            End::Never => u64::MAX,
            End::Tick(n) => n,
            End::Seconds(s) => {
                let ticks = (s * 1e9 / self.tick_ns as f64).round();
                if !(ticks >= 0.0 && ticks < u64::MAX as f64) {
                    return Err(ExecError::InvalidDuration { duration_s: s });
                }
                ticks as u64
            }
        };
        let mut tasks = Vec::with_capacity(self.tasks.len());
        for task in self.tasks {
            if task.period_ticks() == 0 {
                return Err(ExecError::ZeroPeriod {
                    task: task.name().to_owned(),
                });
            }
            tasks.push(Slot::new(task));
        }
        let keep = if self.hasher.is_some() {
            self.keep_hashes
        } else {
            0
        };
        let any_preprocess = tasks.iter().any(|t| t.preprocesses);
        let stats = match &self.clock {
            Clock::RealTime(RtConfig {
                timing_window_ms: Some(window_ms),
                ..
            }) => {
                let window_ticks = window_ms.saturating_mul(1_000_000) / self.tick_ns;
                if window_ticks == 0 {
                    return Err(ExecError::TimingWindowTooShort {
                        window_ms: *window_ms,
                        tick_ns: self.tick_ns,
                    });
                }
                let windows = end_tick.div_ceil(window_ticks);
                let windows = usize::try_from(windows).unwrap_or(usize::MAX);
                TimingStats::with_windows(window_ticks, self.tick_ns, windows)
            }
            _ => TimingStats::new(),
        };
        Ok(Executive {
            world: self.world,
            any_preprocess,
            tick_ns: self.tick_ns,
            clock: self.clock,
            policy: self.policy,
            end_tick,
            stop: self.stop,
            tasks,
            observer: self.observer,
            hasher: self.hasher,
            on_tick_start: self.on_tick_start,
            hash_chain: hash::Fnv1a::new(),
            tick_hashes: Vec::with_capacity(keep),
            keep_hashes: keep,
            stats,
            tick_counter: TickCounter::detect(),
            has_run: false,
        })
    }
}

/// How the timed loop ended.
enum LoopEnd {
    EndTick,
    StopRequested,
    Halted { tick: u64 },
}

/// The fixed-step executive: owns the world and the tasks, runs ticks under a clock, keeps the
/// timing statistics. Built by [`ExecutiveBuilder`]; runs once.
pub struct Executive<W> {
    world: W,
    tick_ns: u64,
    clock: Clock,
    policy: OverrunPolicy,
    end_tick: u64,
    stop: StopHandle,
    tasks: Vec<Slot<W>>,
    /// Whether any task has a `preprocess` (else the tick skips that loop).
    any_preprocess: bool,
    observer: Option<Observer<W>>,
    hasher: Option<fn(&W) -> u64>,
    on_tick_start: Option<fn(&mut W, TickStart)>,
    hash_chain: Fnv1a,
    tick_hashes: Vec<u64>,
    keep_hashes: usize,
    stats: TimingStats,
    /// What lockstep ticks are timed with (chosen when the executive is built).
    tick_counter: TickCounter,
    has_run: bool,
}

impl<W> Executive<W> {
    /// The shared world.
    pub fn world(&self) -> &W {
        &self.world
    }

    /// The shared world, mutably (between runs only: the tick has it during a run).
    pub fn world_mut(&mut self) -> &mut W {
        &mut self.world
    }

    /// Takes the world out.
    pub fn into_world(self) -> W {
        self.world
    }

    /// A handle that stops the run before its next tick.
    pub fn stop_handle(&self) -> StopHandle {
        self.stop.clone()
    }

    /// The registered tasks' names, in run order.
    pub fn task_names(&self) -> impl Iterator<Item = &str> {
        self.tasks.iter().map(|s| s.task.name())
    }

    /// The end tick (`u64::MAX` when the run has no end).
    pub fn end_tick(&self) -> u64 {
        self.end_tick
    }

    /// The timing statistics so far (raw histograms, for custom quantiles).
    pub fn stats(&self) -> &TimingStats {
        &self.stats
    }

    /// The world hash after each of the first `keep` ticks that ran (see
    /// [`ExecutiveBuilder::hash_each_tick`]).
    pub fn tick_hashes(&self) -> &[u64] {
        &self.tick_hashes
    }

    /// Runs the life cycle: every task's `start`, the timed loop until the end tick, a stop
    /// request or the overrun limit, then every task's `stop`; returns the run's report.
    ///
    /// A real-time run applies its [`RtConfig`] to the calling thread for the duration of the
    /// loop and restores the thread's settings afterwards.
    pub fn run(&mut self) -> Result<RunSummary, ExecError> {
        if self.has_run {
            return Err(ExecError::AlreadyRun);
        }
        self.has_run = true;
        for slot in &mut self.tasks {
            slot.task.start(&mut self.world);
        }
        let clock = self.clock.clone();
        let t_start_ns = monotonic_ns();
        let (outcome, next_tick, rt) = match &clock {
            Clock::Lockstep => {
                let (end, next) = self.run_lockstep();
                (end, next, None)
            }
            Clock::RealTime(cfg) => {
                let guard = clock::RtGuard::apply(cfg);
                let spin_ns = u64::from(cfg.spin_us) * 1_000;
                let (end, next) = self.run_realtime(spin_ns);
                self.stats.close_window();
                let report = guard.report().clone();
                drop(guard);
                (end, next, Some(report))
            }
        };
        let wall_time_s = (monotonic_ns() - t_start_ns) as f64 * 1e-9;
        for slot in &mut self.tasks {
            slot.task.stop(&mut self.world);
        }
        let stop_reason = match outcome {
            LoopEnd::EndTick => StopReason::EndTick,
            LoopEnd::StopRequested => StopReason::StopRequested,
            LoopEnd::Halted { .. } => StopReason::OverrunLimit,
        };
        let summary = self.summary(&clock, stop_reason, next_tick, wall_time_s, rt);
        tracing::info!(
            clock = %summary.clock,
            ticks_run = summary.ticks_run,
            ticks_skipped = summary.ticks_skipped,
            overruns = summary.overruns,
            wall_time_s = summary.wall_time_s,
            stop_reason = ?summary.stop_reason,
            "executive run ended"
        );
        if summary.overruns > 0 {
            tracing::warn!(
                overruns = summary.overruns,
                first_overrun_tick = summary.first_overrun_tick,
                policy = %summary.policy,
                "ticks overran their deadline"
            );
        }
        match outcome {
            LoopEnd::Halted { tick } => {
                let OverrunPolicy::HaltAfter(limit) = self.policy else {
                    unreachable!("only halt-after halts")
                };
                Err(ExecError::OverrunLimit {
                    tick,
                    t_s: tick as f64 * self.tick_ns as f64 * 1e-9,
                    overruns: summary.overruns,
                    limit,
                    summary: Box::new(summary),
                })
            }
            _ => Ok(summary),
        }
    }

    fn summary(
        &self,
        clock: &Clock,
        stop_reason: StopReason,
        next_tick: u64,
        wall_time_s: f64,
        rt: Option<RtReport>,
    ) -> RunSummary {
        let realtime = matches!(clock, Clock::RealTime(_));
        RunSummary {
            clock: if realtime { "real-time" } else { "lockstep" }.to_owned(),
            policy: self.policy,
            tick_ns: self.tick_ns,
            stop_reason,
            ticks_run: self.stats.ticks_run(),
            ticks_skipped: self.stats.ticks_skipped(),
            next_tick,
            sim_time_s: next_tick as f64 * self.tick_ns as f64 * 1e-9,
            wall_time_s,
            overruns: self.stats.overruns(),
            first_overrun_tick: self.stats.first_overrun_tick(),
            wake_latency: realtime
                .then(|| Distribution::from_histogram(self.stats.wake_latency_ns())),
            exec: Distribution::from_histogram(self.stats.exec_ns()),
            worst_latency_tick: self.stats.worst_latency_tick(),
            worst_exec_tick: self.stats.worst_exec_tick(),
            rt,
            state_hash: self.hasher.map(|_| self.hash_chain.value()),
            timing_windows: self.stats.windows().to_vec(),
            timing_windows_not_kept: self.stats.windows_not_kept(),
        }
    }

    /// One tick: the due tasks' `preprocess` (those that have one), then their `step`, in
    /// registration order, then the observer and the state hash.
    #[inline]
    fn tick(&mut self, tick: u64) {
        if self.any_preprocess {
            for slot in &mut self.tasks {
                if slot.preprocesses && slot.is_due(tick) {
                    slot.task.preprocess(tick, &mut self.world);
                }
            }
        }
        for slot in &mut self.tasks {
            if slot.is_due(tick) {
                slot.task.step(tick, &mut self.world);
            }
        }
        if let Some(observer) = &mut self.observer {
            observer(tick, &self.world);
        }
        if let Some(hasher) = self.hasher {
            let h = hasher(&self.world);
            self.hash_chain.write_bytes(&h.to_le_bytes());
            if self.tick_hashes.len() < self.keep_hashes {
                self.tick_hashes.push(h);
            }
        }
    }

    /// Virtual time: ticks back to back. Returns how the loop ended and the next tick.
    fn run_lockstep(&mut self) -> (LoopEnd, u64) {
        let mut k = 0u64;
        // One counter read per tick: a tick's time runs from the end of the previous one, so it
        // also holds the loop's own few nanoseconds (stop check, recording). Two reads per tick
        // were 6 % of the CAN loop's lockstep NEDC. The counter is the time-stamp counter where
        // it qualifies ([`TickCounter`]); the execution times are recorded in its counts and
        // converted to ns at the end, at the rate measured over the run.
        let counter = self.tick_counter;
        let (start_ns, start_count) = (monotonic_ns(), counter.read());
        let mut t0 = start_count;
        let end = loop {
            if k >= self.end_tick {
                break LoopEnd::EndTick;
            }
            if self.stop.is_stop_requested() {
                break LoopEnd::StopRequested;
            }
            self.tick(k);
            let t1 = counter.read();
            self.stats.record_exec(k, t1.saturating_sub(t0));
            t0 = t1;
            k += 1;
        };
        self.stats
            .rescale_exec(counter.ns_per_count(start_ns, start_count));
        (end, k)
    }

    /// Wall time: tick `k` starts at `t0 + k * tick_ns`, `t0` one tick after the loop starts.
    fn run_realtime(&mut self, spin_ns: u64) -> (LoopEnd, u64) {
        let tick_ns = self.tick_ns;
        let t0 = monotonic_ns() + tick_ns;
        let mut k = 0u64;
        loop {
            if k >= self.end_tick {
                return (LoopEnd::EndTick, k);
            }
            if self.stop.is_stop_requested() {
                return (LoopEnd::StopRequested, k);
            }
            let due_ns = t0 + k * tick_ns;
            self.stats.roll_window(k, due_ns);
            let wake_ns = sleep_until_ns(due_ns, spin_ns);
            let late_ns = wake_ns - due_ns;
            self.stats.record_latency(k, late_ns);
            if late_ns >= tick_ns {
                // Tick k could not start before tick k+1's deadline: an overrun.
                match self.policy {
                    OverrunPolicy::CatchUp => self.stats.record_overruns(k, 1),
                    OverrunPolicy::Skip | OverrunPolicy::HaltAfter(_) => {
                        // Ticks k .. k+missed-1 all saw their window pass.
                        let missed = (late_ns / tick_ns).min(self.end_tick - k);
                        let before = self.stats.overruns();
                        self.stats.record_overruns(k, missed);
                        if let OverrunPolicy::HaltAfter(limit) = self.policy {
                            if self.stats.overruns() > limit {
                                return (
                                    LoopEnd::Halted {
                                        tick: k + (limit - before),
                                    },
                                    k,
                                );
                            }
                        }
                        self.stats.record_skipped(missed);
                        k += missed;
                        if k >= self.end_tick {
                            return (LoopEnd::EndTick, k);
                        }
                    }
                }
            }
            if let Some(hook) = self.on_tick_start {
                let start = TickStart {
                    tick: k,
                    due_ns: t0 + k * tick_ns,
                    wake_ns,
                    overruns: self.stats.overruns(),
                    ticks_skipped: self.stats.ticks_skipped(),
                };
                hook(&mut self.world, start);
            }
            self.tick(k);
            let done_ns = monotonic_ns();
            self.stats.record_exec(k, done_ns - wake_ns);
            k += 1;
        }
    }
}
