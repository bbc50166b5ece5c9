//! Checks evaluated while a scenario runs and at its end. Each keeps its worst value and the
//! time it occurred. The plant signals a check or an end condition may name are in
//! [`PLANT_SIGNALS`] (documented in `docs/scenarios.md`).

use io_adapters::hcu::strategy::StrategyOutputs;
use io_adapters::telemetry::signals::main_contactor_code;
use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::HybridSensors;
use plant_rt::units::{m_s_to_kmh, rad_s_to_rpm};

use crate::cycles::DriveCycle;
use crate::direct::{CONTROL_PERIOD_TICKS, TICK_S};
use crate::scenario::{Check, CheckSpec, Clock, SignalRef, Window};
use crate::tap::{RunEvent, RunTap};

/// Everything a check can read after one tick.
#[derive(Clone, Copy, Debug, Default)]
pub struct Sample {
    /// The plant's sensors (truth).
    pub s: HybridSensors,
    /// Accelerator pedal, 0..1.
    pub accelerator: f64,
    /// Brake pedal, 0..1.
    pub brake: f64,
    /// Pack current as sensed (after sensor faults), A.
    pub battery_current_sensed_a: f64,
    /// Pack temperature as sensed (after sensor faults), degC.
    pub battery_temp_sensed_c: f64,
    /// Discharge current limit given to the strategy, A.
    pub discharge_limit_a: f64,
    /// Charge current limit given to the strategy, A.
    pub charge_limit_a: f64,
    /// The drive's target speed (NaN when none, e.g. accelerator floored).
    pub target_speed_m_s: f64,
    /// Fuel burnt so far, kg.
    pub fuel_kg: f64,
    /// The BMS's own SOC estimate, 0..1 (NaN on the direct loop, which has no BMS).
    pub bms_soc_estimate: f64,
    /// The strategy's last decision (mode, commands, demanded force), for telemetry.
    pub strategy: StrategyOutputs,
    /// Real-time runs with external devices: the longest any external device has been silent
    /// (no frame from it on the bench's ports), ms; 0 without external devices.
    pub external_silent_ms: f64,
    /// The ignition is off (a `key_off` segment; CAN loop only).
    pub ignition_off: bool,
}

/// A signal by name, with its unit and how to read it from a [`Sample`].
pub struct PlantSignal {
    /// Name in scenario files and the telemetry CSV header.
    pub name: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Reader.
    pub get: fn(&Sample) -> f64,
}

macro_rules! sig {
    ($name:literal, $unit:literal, $f:expr) => {
        PlantSignal {
            name: $name,
            unit: $unit,
            get: $f,
        }
    };
}

/// The plant and strategy signals checks, end conditions and the telemetry CSV use.
pub const PLANT_SIGNALS: &[PlantSignal] = &[
    sig!("t_s", "s", |x| x.s.t_s),
    sig!("vehicle_speed_kmh", "km/h", |x| m_s_to_kmh(
        x.s.vehicle_speed_m_s
    )),
    sig!("target_speed_kmh", "km/h", |x| m_s_to_kmh(
        x.target_speed_m_s
    )),
    sig!("acceleration_m_s2", "m/s^2", |x| x.s.acceleration_m_s2),
    sig!("distance_m", "m", |x| x.s.distance_m),
    sig!("accelerator_pedal", "1", |x| x.accelerator),
    sig!("brake_pedal", "1", |x| x.brake),
    sig!("gear", "", |x| f64::from(x.s.gear)),
    sig!("grade_pct", "%", |x| x.s.grade_pct),
    sig!("engine_speed_rpm", "rpm", |x| rad_s_to_rpm(
        x.s.engine_speed_rad_s
    )),
    sig!("engine_torque_nm", "Nm", |x| x.s.engine_torque_nm),
    sig!("fuel_rate_g_s", "g/s", |x| x.s.fuel_rate_kg_s * 1e3),
    sig!("fuel_kg", "kg", |x| x.fuel_kg),
    sig!("motor_speed_rpm", "rpm", |x| rad_s_to_rpm(
        x.s.motor_speed_rad_s
    )),
    sig!("motor_torque_nm", "Nm", |x| x.s.motor_torque_nm),
    sig!("motor_torque_limit_nm", "Nm", |x| x.s.motor_torque_limit_nm),
    sig!("motor_winding_temp_c", "degC", |x| x.s.motor_winding_temp_c),
    sig!("motor_inverter_temp_c", "degC", |x| x
        .s
        .motor_inverter_temp_c),
    sig!("battery_voltage_v", "V", |x| x.s.battery_voltage_v),
    sig!("hv_link_voltage_v", "V", |x| x.s.hv_link_voltage_v),
    sig!("main_contactor", "", |x| main_contactor_code(&x.s)),
    sig!("battery_current_a", "A", |x| x.s.battery_current_a),
    sig!("battery_current_sensed_a", "A", |x| x
        .battery_current_sensed_a),
    sig!("battery_soc", "1", |x| x.s.battery_soc),
    sig!("battery_temp_c", "degC", |x| x.s.battery_temp_c),
    sig!("battery_temp_sensed_c", "degC", |x| x.battery_temp_sensed_c),
    sig!("discharge_limit_a", "A", |x| x.discharge_limit_a),
    sig!("charge_limit_a", "A", |x| x.charge_limit_a),
    sig!("friction_brake_nm", "Nm", |x| x.s.friction_brake_nm),
    sig!("planetary_residual_rad_s", "rad/s", |x| x
        .s
        .planetary_residual_rad_s),
    sig!("wheel_speed_rpm", "rpm", |x| rad_s_to_rpm(
        x.s.wheel_speed_rad_s
    )),
    sig!("bms_soc_estimate", "1", |x| x.bms_soc_estimate),
    sig!("external_silent_ms", "ms", |x| x.external_silent_ms),
    sig!("ignition", "", |x| if x.ignition_off { 0.0 } else { 1.0 }),
];

/// Plant signals only the hybrid has (motor, battery, BMS, planetary): a conventional scenario
/// cannot check them, and its telemetry leaves them empty.
pub const HYBRID_ONLY_SIGNALS: &[&str] = &[
    "motor_speed_rpm",
    "motor_torque_nm",
    "motor_torque_limit_nm",
    "motor_winding_temp_c",
    "motor_inverter_temp_c",
    "battery_voltage_v",
    "hv_link_voltage_v",
    "main_contactor",
    "battery_current_a",
    "battery_current_sensed_a",
    "battery_soc",
    "battery_temp_c",
    "battery_temp_sensed_c",
    "discharge_limit_a",
    "charge_limit_a",
    "planetary_residual_rad_s",
    "bms_soc_estimate",
];

/// Plant signals renamed (old name, new name) so that a quantity has one name in scenario files,
/// `telemetry.csv` and the loggers' files (stop 21); an old name is refused with its new one.
pub const RENAMED_SIGNALS: &[(&str, &str)] = &[
    ("accelerator", "accelerator_pedal"),
    ("brake", "brake_pedal"),
];

/// The ticks whose largest limit `bms_current_limit` judges a tick against: the tick itself
/// and the `reaction_ms` (1 ms ticks) before it, so a limit that falls at tick k is judged in
/// full from tick k + reaction_ms on; 1 (the tick alone) for every other check.
fn reaction_window_ticks(spec: &CheckSpec) -> u64 {
    match spec {
        CheckSpec::BmsCurrentLimit { reaction_ms, .. } => {
            (reaction_ms / (TICK_S * 1e3)).round() as u64 + 1
        }
        _ => 1,
    }
}

/// Whether the speed trace may leave a sample unjudged: the accelerator floored and the vehicle
/// still gaining speed, at its limit (the cycle regulations allow a vehicle at full load to fall
/// behind the trace). A vehicle that stands or slows with the accelerator floored has lost its
/// drive, not met its limit, and is judged.
pub fn at_its_limit(accelerator: f64, acceleration_m_s2: f64) -> bool {
    accelerator >= 0.999 && acceleration_m_s2 > 0.0
}

/// Index of a plant signal by name.
pub fn plant_signal(name: &str) -> Option<usize> {
    PLANT_SIGNALS.iter().position(|s| s.name == name)
}

/// What the run ended with (for end-of-run checks).
#[derive(Clone, Copy, Debug)]
pub struct RunEnd {
    /// The final sample.
    pub last: Sample,
    /// Net chemical energy drawn from the battery, J (positive = drawn down).
    pub battery_chemical_j: f64,
    /// Fuel density, kg/l.
    pub fuel_density_kg_l: f64,
    /// Fuel lower heating value, J/kg.
    pub fuel_lhv_j_kg: f64,
    /// Overruns counted by the clock (0 in lockstep).
    pub overruns: u64,
    /// The clock the run ran on (what `no_overruns` says an overrun is).
    pub clock: Clock,
}

/// One check's verdict.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CheckResult {
    /// Check name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// Passed.
    pub pass: bool,
    /// The measured worst value (null when nothing was measured).
    pub measured: f64,
    /// Its unit.
    pub unit: String,
    /// The requirement, in words.
    pub limit: String,
    /// When the worst value occurred (null for end-of-run figures).
    pub at_s: Option<f64>,
    /// One line for people: what was measured against what.
    pub message: String,
}

impl CheckResult {
    /// The verdict of `check` when it judged nothing: it fails, measured null, and its message
    /// reads `NAME: judged nothing: WHY` (the plant checks and the bus checks alike).
    pub(crate) fn judged_nothing(check: &Check, unit: &str, limit: String, why: &str) -> Self {
        CheckResult {
            name: check.name.clone(),
            kind: check.spec.kind().to_string(),
            pass: false,
            measured: f64::NAN,
            unit: unit.to_string(),
            limit,
            at_s: None,
            message: format!("{}: judged nothing: {why}", check.name),
        }
    }
}

/// A check's window in words: `10 .. 20 s`, `from 10 s`.
pub(crate) fn window_text(w: Window) -> String {
    match w.to_s {
        Some(to) => format!("{} .. {to} s", w.from_s),
        None => format!("from {} s", w.from_s),
    }
}

#[derive(Clone, Copy, Debug)]
struct Extreme {
    value: f64,
    t_s: f64,
}

impl Extreme {
    const MIN: Extreme = Extreme {
        value: f64::INFINITY,
        t_s: f64::NAN,
    };
    const MAX: Extreme = Extreme {
        value: f64::NEG_INFINITY,
        t_s: f64::NAN,
    };
    fn below(&mut self, v: f64, t: f64) {
        if v < self.value {
            *self = Extreme { value: v, t_s: t };
        }
    }
    fn above(&mut self, v: f64, t: f64) {
        if v > self.value {
            *self = Extreme { value: v, t_s: t };
        }
    }
}

/// Which checks were announced as violated, so that the runner announces each once
/// ([`RunEvent::CheckViolation`]); preallocated at set-up, nothing allocates in the tick.
#[derive(Clone, Debug)]
pub struct ViolationWatch {
    announced: Vec<bool>,
}

impl ViolationWatch {
    /// A watch over a scenario's `checks` checks, none announced yet.
    pub fn new(checks: usize) -> Self {
        ViolationWatch {
            announced: vec![false; checks],
        }
    }

    /// Announces check `check` on `tap` at `t_s` the first tick its evaluator `e` is violated.
    pub fn note(&mut self, check: usize, e: &Evaluator, t_s: f64, tap: &mut dyn RunTap) {
        if let Some(done) = self.announced.get_mut(check) {
            if !*done && e.violated() {
                *done = true;
                tap.event(t_s, RunEvent::CheckViolation { check });
            }
        }
    }
}

/// Why a check with `ticks` ticks inside `window` judged nothing: the run ended (at `end_t_s`)
/// before the window opened, or the window held less of the run than the check needs (`needs`,
/// e.g. "a tick (1 ms)").
pub(crate) fn why_nothing(window: Window, ticks: u64, end_t_s: f64, needs: &str) -> String {
    let text = window_text(window);
    if ticks == 0 && end_t_s < window.from_s {
        format!("the run ended at {end_t_s:.3} s, before the check's window ({text}) opens")
    } else if ticks == 0 {
        format!(
            "the check's window ({text}) held no tick of the run (ticks are 1 ms apart); it \
             needs {needs}"
        )
    } else {
        format!(
            "the check's window ({text}) held {:.3} s of the run; it needs {needs}",
            ticks as f64 * TICK_S
        )
    }
}

/// The running state of one check.
#[derive(Clone, Debug)]
pub struct Evaluator {
    check: Check,
    lo: Extreme,
    hi: Extreme,
    last: f64,
    jerk_sum: f64,
    jerk_n: u32,
    jerk_prev: f64,
    ticks: u64,
    /// Ticks whose value was not NaN (`signal_range` on a plant signal, `soc_range`): a check
    /// that saw none measured nothing and must not pass.
    finite: u64,
    /// `speed_trace`: samples not judged because the accelerator was floored (the vehicle at its
    /// limit), and the worst error among them, reported so that an underpowered vehicle does not
    /// hide behind the exclusion.
    floored_samples: u64,
    floored_worst: Extreme,
    /// `bms_current_limit`: ticks not judged because the main contactor was not closed (the
    /// limits bound the loads, which draw only with it closed; the current then is the BMS's own
    /// precharge), and the largest current among them, reported beside the result.
    contactor_open_ticks: u64,
    contactor_open_worst: Extreme,
    /// `bms_current_limit` with `reaction_ms`: the largest discharge and charge limits of the
    /// last `reaction_ms` ticks, the limits a controller that reacts within that time obeys.
    recent_discharge_limit: RecentMax,
    recent_charge_limit: RecentMax,
    /// The limits the worst excess was judged against.
    worst_limits_a: (f64, f64),
}

/// The largest of the last `window` values pushed, one per tick (a monotone queue in a ring
/// preallocated at set-up: a push does not allocate). `window` 0 or 1: the value just pushed.
#[derive(Clone, Debug)]
struct RecentMax {
    /// (tick, value), values falling from the oldest to the newest; at most `window` entries.
    ring: Vec<(u64, f64)>,
    head: usize,
    len: usize,
    window: u64,
    tick: u64,
}

impl RecentMax {
    fn new(window: u64) -> Self {
        let window = window.max(1);
        RecentMax {
            ring: vec![(0, 0.0); window as usize],
            head: 0,
            len: 0,
            window,
            tick: 0,
        }
    }

    /// Pushes this tick's value and gives the largest of the last `window` (this one included).
    fn push(&mut self, value: f64) -> f64 {
        let cap = self.ring.len();
        // Entries older than the window leave at the front...
        while self.len > 0 && self.tick - self.ring[self.head].0 >= self.window {
            self.head = (self.head + 1) % cap;
            self.len -= 1;
        }
        // ... and those no larger than the new value at the back (they can never be the max).
        while self.len > 0 && self.ring[(self.head + self.len - 1) % cap].1 <= value {
            self.len -= 1;
        }
        let back = (self.head + self.len) % cap;
        self.ring[back] = (self.tick, value);
        self.len += 1;
        self.tick += 1;
        self.ring[self.head].1
    }
}

/// Ticks averaged for one acceleration sample of `jerk_max` (100 ms).
pub const JERK_BLOCK_TICKS: u32 = 100;

fn fmt_num(v: f64) -> String {
    if v.is_finite() {
        // A negative zero, or a value that rounds to zero from below, reads "0.000", not "-0.000".
        let text = format!("{v:.3}");
        if text == "-0.000" {
            "0.000".into()
        } else {
            text
        }
    } else {
        "none".into()
    }
}

/// `v` as [`fmt_num`] does, but in full when it lies outside `min` or `max` by less than 0.0005:
/// to 3 decimals 169.9997 against a minimum of 170 reads "170.000", which hides why it failed.
fn fmt_against(v: f64, min: Option<f64>, max: Option<f64>) -> String {
    let close_outside =
        min.is_some_and(|m| v < m && m - v < 5e-4) || max.is_some_and(|m| v > m && v - m < 5e-4);
    if close_outside {
        format!("{v}")
    } else {
        fmt_num(v)
    }
}

impl Evaluator {
    /// A fresh evaluator; the check must be one the runner executes.
    pub fn new(check: &Check) -> Self {
        Evaluator {
            check: check.clone(),
            lo: Extreme::MIN,
            hi: Extreme::MAX,
            last: f64::NAN,
            jerk_sum: 0.0,
            jerk_n: 0,
            jerk_prev: f64::NAN,
            ticks: 0,
            finite: 0,
            floored_samples: 0,
            contactor_open_ticks: 0,
            contactor_open_worst: Extreme {
                value: 0.0,
                t_s: f64::NAN,
            },
            floored_worst: Extreme::MAX,
            recent_discharge_limit: RecentMax::new(reaction_window_ticks(&check.spec)),
            recent_charge_limit: RecentMax::new(reaction_window_ticks(&check.spec)),
            worst_limits_a: (f64::NAN, f64::NAN),
        }
    }

    /// `speed_trace`'s note on what it did not judge ("; not judged with the accelerator
    /// floored (the vehicle at its limit): 88.0 s, worst 9.409 km/h at 113.120 s"), empty when
    /// nothing was floored.
    fn floored_note(&self) -> String {
        if self.floored_samples == 0 {
            return String::new();
        }
        let seconds = self.floored_samples as f64 * CONTROL_PERIOD_TICKS as f64 * TICK_S;
        format!(
            "; not judged with the accelerator floored and the speed rising (the vehicle at its \
             limit): {seconds:.1} s, worst {:.3} km/h at {:.3} s",
            self.floored_worst.value, self.floored_worst.t_s
        )
    }

    fn contactor_open_note(&self) -> String {
        if self.contactor_open_ticks == 0 {
            return String::new();
        }
        let w = self.contactor_open_worst;
        // The worst starts at 0 A with no time: a current that never left 0 A leaves it so.
        let largest = if w.t_s.is_finite() {
            format!("largest current {} A at {:.3} s", fmt_num(w.value), w.t_s)
        } else {
            "no current flowed (0 A throughout)".to_string()
        };
        format!(
            "; not judged with the main contactor open or precharging: {:.3} s, {largest}",
            self.contactor_open_ticks as f64 * TICK_S,
        )
    }

    /// Why a check judged nothing: the run ended before its window opened, or the window held
    /// less of the run than the check needs (`needs`, e.g. "a tick (1 ms)").
    fn why_nothing(&self, end_t_s: f64, needs: &str) -> String {
        why_nothing(self.window(), self.ticks, end_t_s, needs)
    }

    /// The verdict of a check that judged nothing: it fails, measured null.
    fn judged_nothing(&self, unit: &str, limit: String, why: String) -> CheckResult {
        CheckResult::judged_nothing(&self.check, unit, limit, &why)
    }

    fn window(&self) -> Window {
        self.check.window
    }

    /// Observes one tick (the sample after the plant step). No allocation.
    pub fn observe(&mut self, x: &Sample, cycle: Option<&DriveCycle>) {
        let t = x.s.t_s;
        // The limits' history runs from the start of the run, so a limit that fell just before
        // the window opens still has its reaction time inside it.
        let (dcl, ccl) = if matches!(self.check.spec, CheckSpec::BmsCurrentLimit { .. }) {
            (
                self.recent_discharge_limit.push(x.discharge_limit_a),
                self.recent_charge_limit.push(x.charge_limit_a),
            )
        } else {
            (f64::NAN, f64::NAN)
        };
        if !self.window().contains(t) {
            return;
        }
        self.ticks += 1;
        match &self.check.spec {
            CheckSpec::BmsCurrentLimit { .. } => {
                let i = x.s.battery_current_a;
                if x.s.main_contactor != MainContactor::Closed {
                    self.contactor_open_ticks += 1;
                    if i.abs() > self.contactor_open_worst.value {
                        self.contactor_open_worst = Extreme {
                            value: i.abs(),
                            t_s: t,
                        };
                    }
                    return;
                }
                let excess = (i - dcl).max(-ccl - i);
                if excess > self.hi.value {
                    self.hi = Extreme {
                        value: excess,
                        t_s: t,
                    };
                    self.last = i;
                    self.worst_limits_a = (dcl, ccl);
                }
            }
            CheckSpec::SpeedTrace {
                time_tolerance_s, ..
            } => {
                // Evaluated at the controller period: the closest the cycle comes to the speed
                // within t +- time_tolerance_s (sampled every 50 ms), outside floored accelerator.
                if !self.ticks.is_multiple_of(CONTROL_PERIOD_TICKS) {
                    return;
                }
                let Some(c) = cycle else { return };
                let v = m_s_to_kmh(x.s.vehicle_speed_m_s);
                let n = (time_tolerance_s / 0.05).round() as i32;
                let mut best = f64::INFINITY;
                for k in -n..=n {
                    let target = m_s_to_kmh(c.speed_m_s(t + f64::from(k) * 0.05));
                    best = best.min((v - target).abs());
                }
                if at_its_limit(x.accelerator, x.s.acceleration_m_s2) {
                    self.floored_samples += 1;
                    self.floored_worst.above(best, t);
                } else {
                    self.hi.above(best, t);
                }
            }
            CheckSpec::SignalRange {
                signal: SignalRef::Plant(i),
                ..
            } => {
                let v = (PLANT_SIGNALS[*i].get)(x);
                self.observe_value(v, t);
            }
            CheckSpec::SocRange { .. } => self.observe_value(x.s.battery_soc, t),
            CheckSpec::JerkMax { .. } => {
                self.jerk_sum += x.s.acceleration_m_s2;
                self.jerk_n += 1;
                if self.jerk_n == JERK_BLOCK_TICKS {
                    let mean = self.jerk_sum / f64::from(JERK_BLOCK_TICKS);
                    if self.jerk_prev.is_finite() {
                        let block_s = f64::from(JERK_BLOCK_TICKS) * 1e-3;
                        self.hi.above(((mean - self.jerk_prev) / block_s).abs(), t);
                    }
                    self.jerk_prev = mean;
                    self.jerk_sum = 0.0;
                    self.jerk_n = 0;
                }
            }
            _ => {}
        }
    }

    /// The check's name.
    pub fn name(&self) -> &str {
        &self.check.name
    }

    /// True once what was observed so far already violates the check (a check judged over the
    /// run: current limit, speed trace, signal or SOC range, jerk). End-of-run checks (`at_end`,
    /// fuel, overruns) are never violated before the end. Worst values only grow, so this turns
    /// true once and stays true: the tick it turns is when the violation started.
    pub fn violated(&self) -> bool {
        if self.check.at_end || self.ticks == 0 {
            return false;
        }
        match &self.check.spec {
            CheckSpec::BmsCurrentLimit { margin_a, .. } => self.hi.value > *margin_a,
            CheckSpec::SpeedTrace { tolerance_kmh, .. } => self.hi.value > *tolerance_kmh,
            CheckSpec::JerkMax { max_m_s3 } => self.hi.value > *max_m_s3,
            CheckSpec::SignalRange {
                signal: SignalRef::Plant(_),
                min,
                max,
            }
            | CheckSpec::SocRange { min, max } => {
                min.is_some_and(|m| self.lo.value < m) || max.is_some_and(|m| self.hi.value > m)
            }
            _ => false,
        }
    }

    fn observe_value(&mut self, v: f64, t: f64) {
        if !v.is_nan() {
            self.finite += 1;
        }
        if self.check.at_end {
            self.last = v;
            self.lo = Extreme { value: v, t_s: t };
            self.hi = self.lo;
        } else {
            self.lo.below(v, t);
            self.hi.above(v, t);
        }
    }

    fn range(&self, min: Option<f64>, max: Option<f64>, signal: &str, unit: &str) -> CheckResult {
        let name = &self.check.name;
        // Nothing measured fails: no sample in the window, or (NaN never moves an extreme, so
        // a signal that is NaN throughout would leave both margins infinite and pass) no finite
        // one.
        let nothing = if self.ticks == 0 {
            Some(format!("{name}: no sample inside the check's window"))
        } else {
            let when = if self.check.at_end {
                self.lo.value.is_nan().then_some("at the end of the run")
            } else {
                (self.finite == 0).then_some("in the check's window")
            };
            when.map(|when| {
                format!(
                    "{name}: `{signal}` had no finite value {when} ({})",
                    why_nan(signal)
                )
            })
        };
        if let Some(message) = nothing {
            return self.result(false, f64::NAN, unit, range_text(min, max), None, message);
        }
        // The worst value: the extreme with the smallest (most negative) margin to its bound.
        let lo_margin = min.map_or(f64::INFINITY, |m| self.lo.value - m);
        let hi_margin = max.map_or(f64::INFINITY, |m| m - self.hi.value);
        let (worst, margin) = if lo_margin <= hi_margin {
            (self.lo, lo_margin)
        } else {
            (self.hi, hi_margin)
        };
        let pass = margin >= 0.0;
        let when = if self.check.at_end {
            "at the end"
        } else {
            "at"
        };
        let num = |v| fmt_against(v, min, max);
        let message = format!(
            "{name}: {} {unit} {when} {:.3} s ({}; seen {} .. {})",
            num(worst.value),
            worst.t_s,
            if pass { "within" } else { "outside" }.to_string() + " " + &range_text(min, max),
            num(self.lo.value),
            num(self.hi.value),
        );
        self.result(
            pass,
            worst.value,
            unit,
            range_text(min, max),
            Some(worst.t_s),
            message,
        )
    }

    fn result(
        &self,
        pass: bool,
        measured: f64,
        unit: &str,
        limit: String,
        at_s: Option<f64>,
        message: String,
    ) -> CheckResult {
        CheckResult {
            name: self.check.name.clone(),
            kind: self.check.spec.kind().to_string(),
            pass,
            measured,
            unit: unit.to_string(),
            limit,
            at_s: at_s.filter(|t| t.is_finite()),
            message,
        }
    }

    /// The verdict at the end of the run.
    pub fn finish(&self, end: &RunEnd) -> CheckResult {
        let name = &self.check.name;
        match &self.check.spec {
            CheckSpec::BmsCurrentLimit {
                margin_a,
                reaction_ms,
            } => {
                let limit = if *reaction_ms > 0.0 {
                    format!(
                        "battery current inside -charge_limit .. discharge_limit + {margin_a} A, \
                         a falling limit followed within {reaction_ms} ms"
                    )
                } else {
                    format!(
                        "battery current inside -charge_limit .. discharge_limit + {margin_a} A"
                    )
                };
                if self.ticks == 0 {
                    let why = self.why_nothing(end.last.s.t_s, "at least one tick (1 ms)");
                    return self.judged_nothing("A", limit, why);
                }
                if self.ticks == self.contactor_open_ticks {
                    let why = format!(
                        "the main contactor was never closed in the window{}",
                        self.contactor_open_note()
                    );
                    return self.judged_nothing("A", limit, why);
                }
                let worst = self.hi.value;
                let pass = worst <= *margin_a;
                self.result(
                    pass,
                    worst,
                    "A",
                    limit,
                    Some(self.hi.t_s),
                    format!(
                        "{name}: worst excess over the limits {} A (current {} A; discharge limit {} A, charge limit {} A{}) at {:.3} s, allowed {margin_a} A{}",
                        fmt_num(worst),
                        fmt_num(self.last),
                        fmt_num(self.worst_limits_a.0),
                        fmt_num(self.worst_limits_a.1),
                        if *reaction_ms > 0.0 {
                            format!(", the largest of the last {reaction_ms} ms")
                        } else {
                            String::new()
                        },
                        self.hi.t_s,
                        self.contactor_open_note()
                    ),
                )
            }
            CheckSpec::SpeedTrace {
                tolerance_kmh,
                time_tolerance_s,
            } => {
                let limit =
                    format!("within +-{tolerance_kmh} km/h, +-{time_tolerance_s} s of the cycle");
                if self.hi.value == f64::NEG_INFINITY {
                    // No sample judged: none in the window, or every one excused at its limit
                    // (a window the vehicle spent floored and accelerating says nothing about
                    // how it follows the trace).
                    let why = if self.floored_samples > 0 {
                        format!(
                            "every speed-trace sample in the window was excused{}",
                            self.floored_note()
                        )
                    } else {
                        self.why_nothing(
                            end.last.s.t_s,
                            "a whole controller period (10 ms) for one speed-trace sample",
                        )
                    };
                    return self.judged_nothing("km/h", limit, why);
                }
                let worst = self.hi.value.max(0.0);
                let pass = worst <= *tolerance_kmh;
                self.result(
                    pass,
                    worst,
                    "km/h",
                    limit,
                    Some(self.hi.t_s),
                    format!(
                        "{name}: worst speed error {worst:.3} km/h at {:.3} s, allowed {tolerance_kmh} km/h{}",
                        self.hi.t_s,
                        self.floored_note()
                    ),
                )
            }
            CheckSpec::SignalRange {
                signal: SignalRef::Plant(i),
                min,
                max,
            } => self.range(*min, *max, PLANT_SIGNALS[*i].name, PLANT_SIGNALS[*i].unit),
            CheckSpec::SocRange { min, max } => self.range(*min, *max, "battery_soc", "1"),
            CheckSpec::FuelMax {
                max_l_per_100km,
                soc_corrected,
                fuel_to_battery_efficiency,
            } => {
                let s = &end.last.s;
                let correction_kg = if *soc_corrected {
                    end.battery_chemical_j / (fuel_to_battery_efficiency * end.fuel_lhv_j_kg)
                } else {
                    0.0
                };
                let litres = (end.last.fuel_kg + correction_kg) / end.fuel_density_kg_l;
                let per_100km = if s.distance_m > 1.0 {
                    litres / (s.distance_m / 1e5)
                } else {
                    f64::NAN
                };
                let pass = per_100km <= *max_l_per_100km;
                self.result(
                    pass,
                    per_100km,
                    "l/100km",
                    format!(
                        "<= {max_l_per_100km} l/100km{}",
                        if *soc_corrected {
                            format!(" (SOC-corrected at {fuel_to_battery_efficiency})")
                        } else {
                            " (no SOC correction)".to_string()
                        }
                    ),
                    None,
                    format!(
                        "{name}: {} l/100km over {:.3} km{}, allowed {max_l_per_100km}",
                        fmt_num(per_100km),
                        s.distance_m / 1e3,
                        if *soc_corrected {
                            format!(" (SOC correction {:+.4} kg)", correction_kg)
                        } else {
                            String::new()
                        }
                    ),
                )
            }
            CheckSpec::NoOverruns { max } => {
                let n = end.overruns as f64;
                self.result(
                    n <= *max,
                    n,
                    "overruns",
                    format!("<= {max} overruns"),
                    None,
                    no_overruns_message(name, n, *max, end.clock),
                )
            }
            CheckSpec::JerkMax { max_m_s3 } => {
                let limit = format!("|jerk| <= {max_m_s3} m/s^3 (100 ms mean accelerations)");
                if self.hi.value == f64::NEG_INFINITY {
                    let why = self.why_nothing(
                        end.last.s.t_s,
                        "two whole 100 ms blocks of acceleration (0.200 s) for one jerk",
                    );
                    return self.judged_nothing("m/s^3", limit, why);
                }
                let worst = self.hi.value.max(0.0);
                self.result(
                    worst <= *max_m_s3,
                    worst,
                    "m/s^3",
                    limit,
                    Some(self.hi.t_s),
                    format!(
                        "{name}: worst |jerk| {worst:.3} m/s^3 at {:.3} s, allowed {max_m_s3}",
                        self.hi.t_s
                    ),
                )
            }
            CheckSpec::SafeStateWithin { .. }
            | CheckSpec::FrameRate { .. }
            | CheckSpec::SignalRange {
                signal: SignalRef::Dbc { .. },
                ..
            } => self.result(
                false,
                f64::NAN,
                "",
                String::new(),
                None,
                format!(
                    "{name}: needs the CAN loop (the runner refuses such scenarios before running)"
                ),
            ),
        }
    }
}

/// `no_overruns`'s message for a run on `clock`: a lockstep run says why it has none; a
/// real-time run says what an overrun is.
fn no_overruns_message(name: &str, overruns: f64, max: f64, clock: Clock) -> String {
    let why = match clock {
        Clock::Lockstep => "a lockstep run never overruns: virtual time has no deadline to miss",
        Clock::Realtime => "ticks whose wall-clock deadline passed before they could start",
    };
    format!("{name}: {overruns} overruns, allowed {max} ({why})")
}

/// Why a plant signal can be NaN, for the message of a check that saw only NaN.
fn why_nan(signal: &str) -> &'static str {
    match signal {
        "bms_soc_estimate" => {
            "it is NaN without a BMS: on the direct loop, which runs a scenario without CAN \
             faults, sensor faults or bus checks"
        }
        "target_speed_kmh" => {
            "it is NaN where the drive has no target speed: `full_accelerator` segments"
        }
        _ => "the signal is NaN in this run",
    }
}

fn range_text(min: Option<f64>, max: Option<f64>) -> String {
    match (min, max) {
        (Some(a), Some(b)) => format!("{a} ..= {b}"),
        (Some(a), None) => format!(">= {a}"),
        (None, Some(b)) => format!("<= {b}"),
        (None, None) => "any".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A limit that falls from 100 to 30 A at 0.100 s with `reaction_ms = 10`: a current that is
    /// down to 30 A at 0.110 s passes; one that is down only at 0.111 s exceeds by 70 A at
    /// 0.110 s. Without a reaction time the first exceeds by 70 A at once.
    #[test]
    fn a_falling_limit_is_followed_within_reaction_ms_to_the_millisecond() {
        let worst = |reaction_ms: f64, down_at_ms: u32| {
            let check = Check {
                name: "x".into(),
                spec: CheckSpec::BmsCurrentLimit {
                    margin_a: 0.0,
                    reaction_ms,
                },
                window: Window::ALL,
                at_end: false,
                pos: Default::default(),
            };
            let mut e = Evaluator::new(&check);
            for k in 1..=300u32 {
                let mut x = Sample::default();
                x.s.t_s = f64::from(k) * 1e-3;
                x.s.main_contactor = MainContactor::Closed;
                x.discharge_limit_a = if k < 100 { 100.0 } else { 30.0 };
                x.charge_limit_a = 50.0;
                x.s.battery_current_a = if k < down_at_ms { 100.0 } else { 30.0 };
                e.observe(&x, None);
            }
            (e.hi.value, e.hi.t_s)
        };
        assert_eq!(worst(10.0, 110).0, 0.0);
        assert_eq!(worst(10.0, 111), (70.0, 0.11));
        assert_eq!(worst(0.0, 110), (70.0, 0.1));
        assert_eq!(worst(0.0, 100).0, 0.0);
    }

    /// The monotone queue gives the largest of the last `window` values, as a scan of them does,
    /// over random steps up and down (with repeats) for several windows.
    #[test]
    fn recent_max_is_the_largest_of_the_last_window_values() {
        let mut rng = plant_rt::test_rng::Xorshift64::new(0x5EED_0F11_A1A1);
        for window in [0u64, 1, 2, 3, 7, 100] {
            let mut q = RecentMax::new(window);
            let mut seen = Vec::new();
            for _ in 0..5000 {
                let v = f64::from((rng.next_u64() % 9) as u8) * 12.5;
                seen.push(v);
                let w = window.max(1) as usize;
                let expect = seen[seen.len().saturating_sub(w)..]
                    .iter()
                    .copied()
                    .fold(f64::NEG_INFINITY, f64::max);
                assert_eq!(q.push(v), expect, "window {window}");
            }
        }
    }

    #[test]
    fn zero_is_printed_without_a_sign() {
        assert_eq!(fmt_num(-0.0), "0.000");
        assert_eq!(fmt_num(-0.0004), "0.000");
        assert_eq!(fmt_num(-0.0006), "-0.001");
        assert_eq!(fmt_num(0.0), "0.000");
    }

    #[test]
    fn no_missing_interval_is_a_positive_zero() {
        let total = crate::realtime_runner::missing_s(&[], 10.0);
        assert!(total == 0.0 && total.is_sign_positive(), "{total}");
    }

    #[test]
    fn a_value_just_outside_its_bound_is_printed_in_full() {
        let v = 169.999_7;
        assert_eq!(fmt_against(v, Some(170.0), Some(170.0)), "169.9997");
        assert_eq!(fmt_against(170.000_3, None, Some(170.0)), "170.0003");
        // Inside, or outside by more than the 3 decimals show: as before.
        assert_eq!(fmt_against(170.0, Some(170.0), Some(170.0)), "170.000");
        assert_eq!(fmt_against(169.9, Some(170.0), None), "169.900");
        assert_eq!(fmt_against(f64::NAN, Some(170.0), None), "none");
    }
}
