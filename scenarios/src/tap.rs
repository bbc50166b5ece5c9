//! What a running scenario shows to the outside and takes from it, tick by tick: the samples,
//! the frames on the bus, the run's events (for telemetry publishers, the server's live streams
//! and loggers), the overrides an operator writes (ASAM XIL "write variable"), and a stop
//! request.
//!
//! Both runners ([`crate::runner`] on the direct loop, [`crate::can_runner`] on the CAN loop)
//! call a [`RunTap`] from inside the tick. An implementation must therefore not block, lock or
//! allocate there: it pushes into preallocated rings that an I/O thread drains.

use std::sync::atomic::{AtomicBool, Ordering};

use io_adapters::CanFrame;

use crate::checks::Sample;

/// Something that happened in a run, at a simulated time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RunEvent {
    /// The first tick is about to run.
    Start,
    /// The run ended (after its last tick); `reason` is the summary's end reason.
    Stop {
        /// `time`, `drive finished`, `end condition`, `stopped`.
        reason: &'static str,
    },
    /// A fault's window opened (index into the scenario's faults).
    FaultOpen {
        /// Index into `Scenario::faults`.
        fault: usize,
    },
    /// A fault's window closed.
    FaultClose {
        /// Index into `Scenario::faults`.
        fault: usize,
    },
    /// A plant check's first violation: the tick its worst value first went past its limit
    /// ([`crate::checks::Evaluator::violated`]). Once per check and run; end-of-run checks and
    /// the checks on the bus's frames are judged at the end only and never announced.
    CheckViolation {
        /// Index into `Scenario::checks`.
        check: usize,
    },
}

/// Values written into a running plant from outside; `None` leaves the scenario's value.
/// Applied before each tick's plant step, held until cleared.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Overrides {
    /// Road grade, % (instead of the scenario's grade profile).
    pub grade_pct: Option<f64>,
    /// Ambient temperature, degC.
    pub ambient_c: Option<f64>,
    /// Battery pack temperature, degC (held each tick, as `over_temperature` does).
    pub battery_temp_c: Option<f64>,
    /// Motor winding temperature, degC (held each tick, as `over_temperature` on the motor does).
    pub motor_winding_temp_c: Option<f64>,
    /// Faults switched on or off by hand, whatever their windows.
    pub faults: FaultSwitches,
}

/// Faults switched by hand while a run goes (`PUT /signals/fault_N`): bit i of `on` holds fault
/// i (the scenario's `[[fault]]` order, from 0) active, bit i of `off` holds it inactive,
/// whatever its window; neither bit: its window decides. Only the first [`FaultSwitches::MAX`]
/// faults can be switched.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultSwitches {
    /// Held active.
    pub on: u64,
    /// Held inactive (wins over `on`).
    pub off: u64,
}

impl FaultSwitches {
    /// Faults that can be switched.
    pub const MAX: usize = 64;

    /// Fault `i` held active (`Some(true)`), inactive (`Some(false)`) or left to its window.
    pub fn forced(self, i: usize) -> Option<bool> {
        if i >= Self::MAX {
            None
        } else if self.off >> i & 1 == 1 {
            Some(false)
        } else if self.on >> i & 1 == 1 {
            Some(true)
        } else {
            None
        }
    }

    /// Fault `i` with `window` acts at `t_s`.
    pub fn is_active(self, i: usize, window: &crate::scenario::Window, t_s: f64) -> bool {
        self.forced(i).unwrap_or_else(|| window.contains(t_s))
    }
}

/// How one real-time tick went (what the executive's timing statistics count). Lockstep runs
/// never report it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TickTiming {
    /// Actual start minus deadline, ns.
    pub wake_latency_ns: u64,
    /// Execution time of the tick, ns.
    pub exec_ns: u64,
    /// Overruns so far in the run.
    pub overruns: u64,
    /// CLOCK_MONOTONIC when the timing was taken, ns: at the end of the tick's work, just
    /// before [`RunTap::tick`] (a tap can date its sample from it without another clock read).
    pub now_ns: u64,
}

/// Where a frame passed to [`RunTap::frame`] was seen, and whether a fault touched it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameOrigin {
    /// 0: the virtual bus; 1, 2, ...: the bench's ports in the order given (real-time runs).
    pub port: u8,
    /// The bench received it from the port (false on the bus, where the nodes send).
    pub rx: bool,
    /// A CAN fault changed, delayed, duplicated, reordered or made up this frame
    /// ([`crate::faults::FaultEngine::take_mark`]).
    pub fault_injected: bool,
}

/// The hooks a runner calls while it runs. Every method has a do-nothing default.
pub trait RunTap {
    /// At the start of tick `k`, before its work: for what must be early in the tick (the
    /// publishing tap brings the ring slot [`tick`](Self::tick) will write into the cache).
    fn tick_start(&mut self, _k: u64) {}
    /// After tick `k` ran; `sample` is what the plant checks saw.
    fn tick(&mut self, _k: u64, _sample: &Sample) {}
    /// Real-time runs only: the timing of tick `k`, reported before [`tick`](Self::tick).
    fn tick_timing(&mut self, _k: u64, _timing: TickTiming) {}
    /// A frame on the bus or on a bench port (CAN loop only): `t_ns` of bus time, at its end
    /// of transmission on the bus, at the tick that moved it on a port.
    fn frame(&mut self, _t_ns: u64, _frame: &CanFrame, _origin: FrameOrigin) {}
    /// An event at simulated time `t_s`.
    fn event(&mut self, _t_s: f64, _event: RunEvent) {}
    /// The overrides for the coming tick.
    fn overrides(&mut self) -> Overrides {
        Overrides::default()
    }
    /// True once the run should stop (end reason `stopped`); asked every simulated second.
    fn stop_requested(&mut self) -> bool {
        false
    }
}

/// A tap that sees nothing and never stops the run.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoTap;

impl RunTap for NoTap {}

/// A tap that only stops the run once the flag is set.
#[derive(Debug)]
pub struct StopFlag<'a>(pub &'a AtomicBool);

impl RunTap for StopFlag<'_> {
    fn stop_requested(&mut self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Tracks which fault windows are open and reports the changes as events.
#[derive(Clone, Debug, Default)]
pub(crate) struct FaultWindows {
    open: Vec<bool>,
}

impl FaultWindows {
    /// Set-up: one flag per fault.
    pub(crate) fn new(faults: usize) -> Self {
        FaultWindows {
            open: vec![false; faults],
        }
    }

    /// At simulated time `t_s`, reports every fault that became active or inactive since the
    /// last call (its window, or `switches`).
    pub(crate) fn update(
        &mut self,
        t_s: f64,
        faults: &[crate::scenario::Fault],
        switches: FaultSwitches,
        tap: &mut dyn RunTap,
    ) {
        for (i, (f, open)) in faults.iter().zip(self.open.iter_mut()).enumerate() {
            let now = switches.is_active(i, &f.window, t_s);
            if now != *open {
                *open = now;
                let e = if now {
                    RunEvent::FaultOpen { fault: i }
                } else {
                    RunEvent::FaultClose { fault: i }
                };
                tap.event(t_s, e);
            }
        }
    }

    /// Closes every window still open (at the end of a run).
    pub(crate) fn close_all(&mut self, t_s: f64, tap: &mut dyn RunTap) {
        for (i, open) in self.open.iter_mut().enumerate() {
            if *open {
                *open = false;
                tap.event(t_s, RunEvent::FaultClose { fault: i });
            }
        }
    }
}
