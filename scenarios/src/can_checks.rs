//! The checks that need the bus, evaluated on the CAN loop: `safe_state_within`, `frame_rate`
//! and `signal_range` on a DBC signal. They read the frames a listen-only monitor node receives
//! (what a logger on the bus sees, faults included) and the controllers' state each tick.
//!
//! - `safe_state_within`: the **safe state** is the motor torque the MCU applies at zero
//!   (|T| < [`SAFE_TORQUE_NM`]): what the HCU's BMS-timeout limp home and the MCU's watchdog
//!   both end in. For every CAN fault whose window opens inside the check's window, the latency
//!   from the opening to the first tick in the safe state is measured; the check fails when a
//!   latency exceeds `within_ms`, when the safe state is never reached while the fault is open,
//!   or when the torque leaves the safe state again before the fault's window closes.
//! - `frame_rate`: frames of the message counted in every whole second of the check's window
//!   (blocks from its start); the worst block against `min_hz` / `max_hz`.
//! - `signal_range` on `Message.Signal`: the signal decoded from every frame of the message the
//!   monitor sees, sampled each tick while it is **fresh**: the last frame arrived at most
//!   [`stale_after_s`] before the tick (3 cycle times of the message, [`STALE_CYCLES`], or
//!   [`STALE_WITHOUT_CYCLE_S`] for a message without `GenMsgCycleTime`). A stale value is not
//!   judged (a dead sender's last word is not a measurement, as in CANoe's signal checks); the
//!   message says how long the signal was stale, and a window in which it was never fresh
//!   judged nothing and fails.

use io_adapters::dbc::{decode, MessageHandle, MessageInfo, Network, SignalHandle};
use io_adapters::CanFrame;

use crate::checks::{why_nothing, window_text, CheckResult};
use crate::direct::TICK_S;
use crate::scenario::{Check, CheckSpec, Fault, SignalRef};

/// Motor torque below which the MCU counts as in its safe state, Nm.
pub const SAFE_TORQUE_NM: f64 = 0.5;

/// A DBC signal's value is stale once its message has missed this many cycle times
/// (`GenMsgCycleTime`): one late frame is jitter, three missing ones a sender gone.
pub const STALE_CYCLES: f64 = 3.0;

/// The staleness limit of a message without `GenMsgCycleTime` (event-only), s.
pub const STALE_WITHOUT_CYCLE_S: f64 = 1.0;

/// How old a value of message `m` may be and still be judged, s.
pub fn stale_after_s(m: &MessageInfo) -> f64 {
    m.cycle_time_ms.map_or(STALE_WITHOUT_CYCLE_S, |ms| {
        STALE_CYCLES * f64::from(ms) * 1e-3
    })
}

/// Where a `signal_range` check on a DBC signal stands: the value, when it arrived, what was
/// judged and how long the value was stale inside the window.
#[derive(Clone, Debug)]
struct Fresh {
    handle: MessageHandle,
    signal: SignalHandle,
    unit: String,
    stale_after_s: f64,
    /// The last decoded value (NaN before the first frame).
    value: f64,
    /// When the frame that carried it arrived (-inf before the first).
    frame_t_s: f64,
    /// Frames of the message that arrived inside the window.
    frames: u64,
    lo: (f64, f64),
    hi: (f64, f64),
    /// Ticks inside the window.
    ticks: u64,
    /// Ticks inside the window with a fresh value (the judged ones).
    judged: u64,
    stale_ticks: u64,
    /// The current stale stretch: its first tick and its length in ticks.
    stale_run: (f64, u64),
    /// The longest stale stretch: its first tick and its length in ticks.
    longest_stale: (f64, u64),
    /// The window's last tick so far and whether its value was fresh (`at_end`).
    last_tick: (f64, bool),
}

#[derive(Clone, Debug)]
struct Opening {
    fault: usize,
    from_s: f64,
    to_s: f64,
    latency_ms: Option<f64>,
    left_at_s: Option<f64>,
}

#[derive(Clone, Debug)]
enum State {
    Safe {
        within_ms: f64,
        openings: Vec<Opening>,
    },
    Rate {
        handle: MessageHandle,
        block_start_s: f64,
        count: u64,
        lo: (f64, f64),
        hi: (f64, f64),
        blocks: u64,
    },
    Dbc(Box<Fresh>),
}

impl Fresh {
    /// The staleness limit in words: `60 ms`.
    fn limit_text(&self) -> String {
        format!("{} ms", seconds(self.stale_after_s * 1e3))
    }

    /// Why the check judged nothing (None when it judged a value).
    fn why_nothing(&self, check: &Check, message: &str, end_t_s: f64) -> Option<String> {
        let window = window_text(check.window);
        let last = if self.frame_t_s.is_finite() {
            format!("the last arrived at {:.3} s", self.frame_t_s)
        } else {
            "none arrived in the run".to_string()
        };
        if self.ticks == 0 {
            let needs = format!("a fresh {message} value");
            return Some(why_nothing(check.window, 0, end_t_s, &needs));
        }
        if self.judged == 0 && self.frames == 0 {
            return Some(format!(
                "no {message} frame in the window ({window}); {last}, and a value older than {} is stale",
                self.limit_text()
            ));
        }
        if self.judged == 0 {
            return Some(format!(
                "no {message} value fresher than {} at any tick of the window ({window}); {last}",
                self.limit_text()
            ));
        }
        if check.at_end && !self.last_tick.1 {
            return Some(format!(
                "no {message} frame in the last {} of the window (its last tick {:.3} s); {last}",
                self.limit_text(),
                self.last_tick.0
            ));
        }
        None
    }

    /// How long the judged signal was stale inside the window (empty when never).
    fn stale_note(&self, message: &str) -> String {
        if self.stale_ticks == 0 {
            return String::new();
        }
        format!(
            "; not judged with no fresh {message} value (none yet, or its last frame older than {}): {:.3} s, the longest {:.3} s from {:.3} s",
            self.limit_text(),
            self.stale_ticks as f64 * TICK_S,
            self.longest_stale.1 as f64 * TICK_S,
            self.longest_stale.0
        )
    }
}

/// The running state of one bus check.
#[derive(Clone, Debug)]
pub struct CanEvaluator {
    check: Check,
    state: State,
}

impl CanEvaluator {
    /// An evaluator for `check` when it needs the bus (None otherwise). Set-up; allocates.
    pub fn new(check: &Check, faults: &[Fault], net: &Network) -> Option<Self> {
        let state = match &check.spec {
            CheckSpec::SafeStateWithin { within_ms } => State::Safe {
                within_ms: *within_ms,
                openings: faults
                    .iter()
                    .enumerate()
                    .filter(|(_, f)| f.kind.is_can() && check.window.contains(f.window.from_s))
                    .map(|(i, f)| Opening {
                        fault: i,
                        from_s: f.window.from_s,
                        to_s: f.window.to_s.unwrap_or(f64::INFINITY),
                        latency_ms: None,
                        left_at_s: None,
                    })
                    .collect(),
            },
            CheckSpec::FrameRate { message, .. } => State::Rate {
                handle: net.message(message).ok()?.handle,
                block_start_s: check.window.from_s,
                count: 0,
                lo: (f64::INFINITY, f64::NAN),
                hi: (f64::NEG_INFINITY, f64::NAN),
                blocks: 0,
            },
            CheckSpec::SignalRange {
                signal: SignalRef::Dbc { message, signal },
                ..
            } => {
                let info = net.message(message).ok()?;
                let sig = info.signal_info(signal).ok()?;
                State::Dbc(Box::new(Fresh {
                    handle: info.handle,
                    signal: sig.handle,
                    unit: sig.unit.clone(),
                    stale_after_s: stale_after_s(info),
                    value: f64::NAN,
                    frame_t_s: f64::NEG_INFINITY,
                    frames: 0,
                    lo: (f64::INFINITY, f64::NAN),
                    hi: (f64::NEG_INFINITY, f64::NAN),
                    ticks: 0,
                    judged: 0,
                    stale_ticks: 0,
                    stale_run: (f64::NAN, 0),
                    longest_stale: (f64::NAN, 0),
                    last_tick: (f64::NAN, false),
                }))
            }
            _ => return None,
        };
        Some(CanEvaluator {
            check: check.clone(),
            state,
        })
    }

    /// A frame the monitor received at `t_s`. No allocation.
    pub fn observe_frame(&mut self, t_s: f64, frame: &CanFrame) {
        let w = self.check.window;
        match &mut self.state {
            State::Rate {
                handle,
                block_start_s,
                count,
                lo,
                hi,
                blocks,
            } => {
                if !handle.matches(frame) || !w.contains(t_s) {
                    return;
                }
                while t_s >= *block_start_s + 1.0 {
                    close_block(w.from_s, block_start_s, count, lo, hi, blocks);
                }
                *count += 1;
            }
            State::Dbc(f) => {
                // The same frames `frame_rate` counts, when they are long enough to carry it.
                if f.handle.matches(frame) && frame.len >= f.handle.dlc {
                    f.value = decode(frame.payload(), f.signal);
                    f.frame_t_s = t_s;
                    if w.contains(t_s) {
                        f.frames += 1;
                    }
                }
            }
            State::Safe { .. } => {}
        }
    }

    /// One tick ending at `t_s` with the motor torque the MCU applies. No allocation.
    ///
    /// `t_s` must lie on the tick grid (`k * TICK_S`, as the plants' clock is), not be a sum of
    /// tick lengths: a `frame_rate` block closes at the first tick at or after its end, and a
    /// summed clock that lags the grid misses the end of the run's last second.
    pub fn observe_tick(&mut self, t_s: f64, motor_torque_nm: f64) {
        let w = self.check.window;
        let at_end = self.check.at_end;
        match &mut self.state {
            State::Safe { openings, .. } => {
                let safe = motor_torque_nm.abs() < SAFE_TORQUE_NM;
                for o in openings.iter_mut() {
                    if t_s < o.from_s || t_s >= o.to_s {
                        continue;
                    }
                    match o.latency_ms {
                        None if safe => o.latency_ms = Some((t_s - o.from_s) * 1e3),
                        Some(_) if !safe && o.left_at_s.is_none() => o.left_at_s = Some(t_s),
                        _ => {}
                    }
                }
            }
            State::Rate {
                block_start_s,
                count,
                lo,
                hi,
                blocks,
                ..
            } => {
                // Blocks close on time too, so a message that stops shows as 0 Hz; a block
                // counts only when it lies wholly inside the window.
                while t_s >= w.from_s
                    && t_s >= *block_start_s + 1.0
                    && w.to_s.is_none_or(|to| *block_start_s + 1.0 <= to + 1e-9)
                {
                    close_block(w.from_s, block_start_s, count, lo, hi, blocks);
                }
            }
            State::Dbc(f) => {
                if !w.contains(t_s) {
                    return;
                }
                f.ticks += 1;
                // Frames are stamped inside the tick that ends at `t_s`; the margin absorbs
                // the rounding of ns to s.
                let fresh = t_s - f.frame_t_s <= f.stale_after_s + 1e-9;
                f.last_tick = (t_s, fresh);
                if !fresh {
                    f.stale_ticks += 1;
                    if f.stale_run.1 == 0 {
                        f.stale_run.0 = t_s;
                    }
                    f.stale_run.1 += 1;
                    if f.stale_run.1 > f.longest_stale.1 {
                        f.longest_stale = f.stale_run;
                    }
                    return;
                }
                f.stale_run.1 = 0;
                f.judged += 1;
                let v = f.value;
                if at_end {
                    f.lo = (v, t_s);
                    f.hi = f.lo;
                } else {
                    if v < f.lo.0 {
                        f.lo = (v, t_s);
                    }
                    if v > f.hi.0 {
                        f.hi = (v, t_s);
                    }
                }
            }
        }
    }

    /// The verdict at the end of the run (at `end_t_s`).
    pub fn finish(&self, end_t_s: f64) -> CheckResult {
        let name = &self.check.name;
        let result =
            |pass, measured: f64, unit: &str, limit: String, at_s: Option<f64>, message| {
                CheckResult {
                    name: name.clone(),
                    kind: self.check.spec.kind().to_string(),
                    pass,
                    measured,
                    unit: unit.to_string(),
                    limit,
                    at_s: at_s.filter(|t| t.is_finite()),
                    message,
                }
            };
        match (&self.state, &self.check.spec) {
            (
                State::Safe {
                    within_ms,
                    openings,
                },
                _,
            ) => {
                let limit = format!(
                    "motor torque below {SAFE_TORQUE_NM} Nm within {within_ms} ms of each CAN fault opening, held while it is open"
                );
                if openings.is_empty() {
                    return result(
                        false,
                        f64::NAN,
                        "ms",
                        limit,
                        None,
                        format!("{name}: no CAN fault opens inside the check's window"),
                    );
                }
                let mut worst = f64::NEG_INFINITY;
                let mut worst_at = f64::NAN;
                let mut failure: Option<String> = None;
                for o in openings {
                    match o.latency_ms {
                        // An end condition can stop the run before a fault's window starts.
                        None if o.from_s >= end_t_s => {
                            worst = f64::INFINITY;
                            worst_at = o.from_s;
                            failure.get_or_insert(format!(
                                "{name}: fault #{} never opened (its window starts at {} s; the run ended at {} s)",
                                o.fault + 1,
                                seconds(o.from_s),
                                seconds(end_t_s)
                            ));
                        }
                        None => {
                            worst = f64::INFINITY;
                            worst_at = o.from_s;
                            failure.get_or_insert(format!(
                                "{name}: safe state never reached after fault #{} opened at {:.3} s (run ended at {end_t_s:.3} s)",
                                o.fault + 1,
                                o.from_s
                            ));
                        }
                        Some(l) => {
                            if l > worst {
                                worst = l;
                                worst_at = o.from_s;
                            }
                            if l > *within_ms {
                                failure.get_or_insert(format!(
                                    "{name}: safe state {l:.0} ms after fault #{} opened at {:.3} s, allowed {within_ms} ms",
                                    o.fault + 1,
                                    o.from_s
                                ));
                            }
                            if let Some(t) = o.left_at_s {
                                failure.get_or_insert(format!(
                                    "{name}: safe state reached in {l:.0} ms but left at {t:.3} s while fault #{} was still open",
                                    o.fault + 1
                                ));
                            }
                        }
                    }
                }
                let pass = failure.is_none();
                let message = failure.unwrap_or_else(|| {
                    format!(
                        "{name}: safe state within {worst:.0} ms (worst of {} fault openings, at {worst_at:.3} s), allowed {within_ms} ms",
                        openings.len()
                    )
                });
                result(pass, worst, "ms", limit, Some(worst_at), message)
            }
            (
                State::Rate { lo, hi, blocks, .. },
                CheckSpec::FrameRate {
                    message,
                    min_hz,
                    max_hz,
                },
            ) => {
                let limit = range_text(*min_hz, *max_hz) + " Hz (every whole second)";
                if *blocks == 0 {
                    return result(
                        false,
                        f64::NAN,
                        "Hz",
                        limit,
                        None,
                        format!("{name}: no whole second of {message} inside the check's window"),
                    );
                }
                let lo_margin = min_hz.map_or(f64::INFINITY, |m| lo.0 - m);
                let hi_margin = max_hz.map_or(f64::INFINITY, |m| m - hi.0);
                let (worst, margin) = if lo_margin <= hi_margin {
                    (*lo, lo_margin)
                } else {
                    (*hi, hi_margin)
                };
                let pass = margin >= 0.0;
                result(
                    pass,
                    worst.0,
                    "Hz",
                    limit.clone(),
                    Some(worst.1),
                    format!(
                        "{name}: {message} at {} Hz in the second from {:.3} s ({} {limit}; {blocks} seconds seen {} .. {} Hz)",
                        worst.0,
                        worst.1,
                        if pass { "within" } else { "outside" },
                        lo.0,
                        hi.0
                    ),
                )
            }
            (
                State::Dbc(f),
                CheckSpec::SignalRange {
                    signal: SignalRef::Dbc { message, signal },
                    min,
                    max,
                },
            ) => {
                let limit = range_text(*min, *max);
                let unit = f.unit.as_str();
                if let Some(why) = f.why_nothing(&self.check, message, end_t_s) {
                    return CheckResult::judged_nothing(&self.check, unit, limit, &why);
                }
                let lo_margin = min.map_or(f64::INFINITY, |m| f.lo.0 - m);
                let hi_margin = max.map_or(f64::INFINITY, |m| m - f.hi.0);
                let (worst, margin) = if lo_margin <= hi_margin {
                    (f.lo, lo_margin)
                } else {
                    (f.hi, hi_margin)
                };
                let pass = margin >= 0.0;
                result(
                    pass,
                    worst.0,
                    unit,
                    limit.clone(),
                    Some(worst.1),
                    format!(
                        "{name}: {message}.{signal} {} {unit} at {:.3} s ({} {limit}; seen {} .. {}){}",
                        worst.0,
                        worst.1,
                        if pass { "within" } else { "outside" },
                        f.lo.0,
                        f.hi.0,
                        f.stale_note(message)
                    ),
                )
            }
            _ => result(
                false,
                f64::NAN,
                "",
                String::new(),
                None,
                format!("{name}: not a bus check"),
            ),
        }
    }
}

/// Judges the block from `block_start_s` and starts the next. Its start is counted from the
/// window's `from_s` (`from_s + blocks`), not summed, so a fractional start (10.3 s) does not
/// drift off its whole seconds over a long window.
fn close_block(
    from_s: f64,
    block_start_s: &mut f64,
    count: &mut u64,
    lo: &mut (f64, f64),
    hi: &mut (f64, f64),
    blocks: &mut u64,
) {
    let hz = *count as f64;
    if hz < lo.0 {
        *lo = (hz, *block_start_s);
    }
    if hz > hi.0 {
        *hi = (hz, *block_start_s);
    }
    *blocks += 1;
    *count = 0;
    *block_start_s = from_s + *blocks as f64;
}

fn range_text(min: Option<f64>, max: Option<f64>) -> String {
    match (min, max) {
        (Some(a), Some(b)) => format!("{a} ..= {b}"),
        (Some(a), None) => format!(">= {a}"),
        (None, Some(b)) => format!("<= {b}"),
        (None, None) => "any".into(),
    }
}

/// Seconds to at most 3 decimals, without trailing zeros: 5000, 195, 12.5.
fn seconds(t_s: f64) -> String {
    let s = format!("{t_s:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;

    #[test]
    fn a_fault_the_run_ends_before_is_named_as_never_opened() {
        // The end condition stops the run long before the fault's window (validation allows it:
        // the run's time bound, the cycle's 195 s, lies after the fault's start).
        let s = crate::scenario::parse(
            "s.toml",
            "name = \"t\"\n[drive]\ncycle = \"ece15\"\n\
             [end]\nsignal = \"vehicle_speed_kmh\"\nabove = 10\n\
             [[fault]]\nkind = \"drop\"\nnode = \"BMS\"\nfrom = 150\n\
             [[check]]\nname = \"safe\"\nkind = \"safe_state_within\"\nwithin_ms = 100\n",
            Path::new("."),
        )
        .unwrap();
        let net = Network::minibus().unwrap();
        let e = CanEvaluator::new(&s.checks[0], &s.faults, &net).unwrap();
        let r = e.finish(12.5);
        assert!(!r.pass);
        assert_eq!(
            r.message,
            "safe: fault #1 never opened (its window starts at 150 s; the run ended at 12.5 s)"
        );
        // A fault that opened and was never answered keeps its message.
        let mut e = CanEvaluator::new(&s.checks[0], &s.faults, &net).unwrap();
        e.observe_tick(150.0, 100.0);
        let r = e.finish(195.0);
        assert!(
            r.message
                .contains("safe state never reached after fault #1 opened at 150.000 s"),
            "{}",
            r.message
        );
    }

    #[test]
    fn seconds_trim_zeros() {
        assert_eq!(seconds(5000.0), "5000");
        assert_eq!(seconds(195.000_000_01), "195");
        assert_eq!(seconds(12.5), "12.5");
    }
}
