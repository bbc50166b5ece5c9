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
    /// The schedule's first due tick at or after `last_tick` (see [`Slot::is_due`]).
    next_due_tick: u64,
    /// The tick of the last [`Slot::is_due`] question.
    last_tick: u64,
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
            next_due_tick: phase_ticks,
            last_tick: 0,
        }
    }

    /// Whether the task is due on `tick`: the rule of [`is_due`], kept as the next due tick so
    /// that the executive's rising tick numbers cost a comparison instead of a 64-bit division
    /// per task and tick (a division's latency is tens of cycles). Any tick sequence gives the
    /// rule's answer: a tick past the next due one moves it on (one period, or by division after
    /// skipped ticks), a tick below the last one starts again from the rule.
    #[inline]
    pub(crate) fn is_due(&mut self, tick: u64) -> bool {
        if tick > self.next_due_tick || tick < self.last_tick {
            self.next_due_tick =
                if tick > self.next_due_tick && tick - self.next_due_tick <= self.period_ticks {
                    self.next_due_tick + self.period_ticks
                } else {
                    first_due_tick(self.period_ticks, self.phase_ticks, tick)
                };
        }
        self.last_tick = tick;
        tick == self.next_due_tick
    }
}

/// The first tick at or after `tick` on which a task with this period (at least 1) and phase
/// is due.
fn first_due_tick(period_ticks: u64, phase_ticks: u64, tick: u64) -> u64 {
    if tick <= phase_ticks {
        phase_ticks
    } else {
        phase_ticks + (tick - phase_ticks).div_ceil(period_ticks) * period_ticks
    }
}

/// Whether a task with this period and phase is due on `tick` (the executive's scheduling rule,
/// exposed for tests and tools that predict a schedule).
#[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
pub fn is_due(period_ticks: u32, phase_ticks: u32, tick: u64) -> bool {
    let (period, phase) = (u64::from(period_ticks.max(1)), u64::from(phase_ticks));
    tick >= phase && (tick - phase) % period == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Xorshift64;

    struct Every {
        period: u32,
        phase: u32,
    }

    impl Task<()> for Every {
        fn name(&self) -> &str {
            "every"
        }
        fn period_ticks(&self) -> u32 {
            self.period
        }
        fn phase_ticks(&self) -> u32 {
            self.phase
        }
        fn step(&mut self, _tick: u64, _world: &mut ()) {}
    }

    #[test]
    fn the_kept_next_due_tick_answers_as_the_rule_does_for_any_tick_sequence() {
        // A small deterministic generator (xorshift): rising ticks with repeats, skipped
        // stretches of every length and, now and then, a restart from a lower tick.
        let mut rng = Xorshift64::new(0x9E37_79B9_7F4A_7C15);
        let mut next = || rng.next_u64();
        let mut checked = 0u64;
        for period in [1u32, 2, 3, 7, 10, 100, 1000] {
            for phase in [0u32, 1, 3, 9, 250] {
                let mut slot = Slot::new(Box::new(Every { period, phase }));
                let mut tick = 0u64;
                for _ in 0..20_000 {
                    let r = next();
                    tick = match r % 16 {
                        0 => tick,                       // asked twice (preprocess, step)
                        1 => tick + 1 + (r >> 8) % 3000, // skipped ticks
                        2 => (r >> 8) % (tick + 1),      // a lower tick: a new run
                        _ => tick + 1,
                    };
                    assert_eq!(
                        slot.is_due(tick),
                        is_due(period, phase, tick),
                        "period {period}, phase {phase}, tick {tick}"
                    );
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 7 * 5 * 20_000);
    }
}
