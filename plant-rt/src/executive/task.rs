//! Tasks: the units of work the executive runs in each tick, with a copper-rs style life cycle.

/// A unit of work run by the [`Executive`](super::Executive) on a fixed schedule.
///
/// Life cycle (copper-rs style): the task is built outside the executive, [`Task::start`] runs
/// once before the first tick, [`Task::step`] runs on every tick the task is due, and
/// [`Task::stop`] runs once after the last tick (also when the run halts with an error). Only
/// `step` is on the hot path: it must not allocate, lock or block; do all set-up in the
/// constructor or in `start`.
///
/// A task runs on tick `k` when `k >= phase_ticks()` and `(k - phase_ticks()) % period_ticks() == 0`.
/// Tasks due on the same tick run in registration order. The schedule is read once, when the task
/// is registered.
///
/// `W` is the world the tasks share (plant state, bus, signals).
pub trait Task<W>: Send {
    /// A short name for logs and errors.
    fn name(&self) -> &str;

    /// The task's period in ticks (at least 1). Default: 1, every tick.
    fn period_ticks(&self) -> u32 {
        1
    }

    /// The first tick the task runs on (its phase), in ticks. Default: 0.
    fn phase_ticks(&self) -> u32 {
        0
    }

    /// Called once before the first tick, outside the timed loop. Default: nothing.
    fn start(&mut self, _world: &mut W) {}

    /// Whether the task has a [`preprocess`](Self::preprocess) (read once at registration, so
    /// that tasks without one cost nothing). Default: false.
    fn preprocesses(&self) -> bool {
        false
    }

    /// Called at the start of every tick the task is due, before any task's `step` (copper-rs's
    /// `preprocess`): for work that must be early in the tick, such as bringing into the cache
    /// what `step` will write once the other tasks are done. Only called when
    /// [`preprocesses`](Self::preprocesses) is true. Must not allocate, lock or block.
    fn preprocess(&mut self, _tick: u64, _world: &mut W) {}

    /// Called on every tick the task is due; `tick` is the tick number (sim time
    /// `tick * tick_ns`). Must not allocate, lock or block.
    fn step(&mut self, tick: u64, world: &mut W);

    /// Called once after the last tick, outside the timed loop. Default: nothing.
    fn stop(&mut self, _world: &mut W) {}
}

/// A registered task with its schedule, read once at registration.
pub(crate) struct Slot<W> {
    pub(crate) task: Box<dyn Task<W>>,
    pub(crate) period_ticks: u64,
    pub(crate) phase_ticks: u64,
    pub(crate) preprocesses: bool,
}

impl<W> Slot<W> {
    pub(crate) fn new(task: Box<dyn Task<W>>) -> Self {
        let period_ticks = u64::from(task.period_ticks());
        let phase_ticks = u64::from(task.phase_ticks());
        let preprocesses = task.preprocesses();
        Self {
            task,
            period_ticks,
            phase_ticks,
            preprocesses,
        }
    }

    /// Whether the task is due on `tick`.
    #[inline]
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    pub(crate) fn is_due(&self, tick: u64) -> bool {
        tick >= self.phase_ticks && (tick - self.phase_ticks) % self.period_ticks == 0
    }
}

/// Whether a task with this period and phase is due on `tick` (the executive's scheduling rule,
/// exposed for tests and tools that predict a schedule).
#[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
pub fn is_due(period_ticks: u32, phase_ticks: u32, tick: u64) -> bool {
    let (period, phase) = (u64::from(period_ticks.max(1)), u64::from(phase_ticks));
    tick >= phase && (tick - phase) % period == 0
}
