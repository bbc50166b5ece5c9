//! Runs a validated scenario in lockstep: a conventional-minibus scenario on its own loop
//! ([`crate::conventional_runner`]); a hybrid one on the CAN loop ([`crate::can_runner`]) when
//! it has a CAN fault, a sensor or contactor fault or a check that needs the bus
//! ([`uses_can_loop`]), on the direct loop ([`HybridDirectLoop`]) otherwise. The drive source
//! feeds the driver, faults act
//! each tick, the checks observe each tick and judge at the end. [`refusals`] names what no loop
//! runs in lockstep (real-time clock, external devices, port targets), [`refusals_for`] the same
//! for a real-time run ([`crate::realtime_runner::run_realtime`]), and [`run`] refuses such a
//! scenario before running anything.
//!
//! Plant-side faults:
//! - `sensor_offset` / `sensor_stuck` on `pack_current` / `pack_temp` change the *sensed* values
//!   ([`crate::faults::SensorFaults`]: `battery_current_sensed_a`, `battery_temp_sensed_c`).
//!   They put a scenario on the CAN loop, where the PLANT node sends the faulty readings in
//!   PLANT_PackSense, so the BMS (and through it the HCU) reacts to them: the direct loop has no
//!   BMS, and there they would show in telemetry only.
//! - `over_temperature` holds the motor winding or the battery pack at `temp_c` through
//!   `HybridPlant::hold_temperatures` each tick of its window, before and after the step: the
//!   motor derates, the strategy sees the lower torque limit and the reading is `temp_c`.
//! - `contactor_open` / `contactor_welded` on the `main_contactor` act on its contacts
//!   ([`contact_fault`], `plant_rt::hv_bus::contacts`): open whatever the BMS tells them, or
//!   closed once closed. They put a scenario on the CAN loop, whose BMS drives the contactor.

use std::sync::atomic::AtomicBool;

use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::hv_bus::ContactFault;
use plant_rt::hybrid::{Environment, HybridInit};

use crate::checks::{Evaluator, RunEnd, Sample, ViolationWatch, PLANT_SIGNALS};
use crate::direct::{HybridDirectLoop, TICK_S};
use crate::faults::SensorFaults;
use crate::report::{ScenarioResult, Summary};
use crate::scenario::{
    CheckSpec, Clock, Component, Fault, FaultKind, FaultTarget, Pos, Scenario, ScenarioError,
    ScenarioErrors, SignalRef,
};
use crate::tap::{FaultWindows, RunEvent, RunTap, StopFlag};

/// What a run produced.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The verdicts and figures (`result.json`).
    pub result: ScenarioResult,
    /// Telemetry, one row every `telemetry_period_ms` (`telemetry.csv`).
    pub telemetry_csv: String,
    /// CAN frames in candump format (`can.log`): empty on the direct loop, which has no bus.
    pub can_log: Vec<u8>,
    /// Every frame a CAN fault touched (`faults.log`): candump line + fault, kind, action.
    pub fault_log: String,
}

/// The scenario runs on the CAN loop: it has a CAN-level fault, a sensor fault (only the CAN
/// loop has a BMS that reads the sensed values), a contactor fault (only the CAN loop has a BMS
/// that drives the contactor; the direct loop's runs closed), a check that needs the bus, or a
/// `key_off` segment (the ignition switches the CAN loop's devices).
pub fn uses_can_loop(s: &Scenario) -> bool {
    s.faults
        .iter()
        .any(|f| f.kind.is_can() || f.kind.is_sensor() || f.kind.is_contactor())
        || s.checks.iter().any(|c| c.spec.needs_can())
        || s.drive.key_off_pos.is_some()
}

fn refuse(s: &Scenario, pos: Pos, what: String, hint: &str) -> ScenarioError {
    ScenarioError {
        file: s.file.clone(),
        pos,
        message: what,
        hint: hint.to_string(),
    }
}

/// The clock a run is asked for (the scenario's `clock`, or `bench run --realtime`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunClock {
    /// Virtual time ([`run`]).
    Lockstep,
    /// Wall time ([`crate::realtime_runner::run_realtime`]); `ports` bench ports are open.
    Realtime {
        /// Bench ports given (`--socketcand`, `--port`).
        ports: usize,
    },
}

/// Everything in `s` the lockstep runner cannot execute (empty = it runs).
pub fn refusals(s: &Scenario) -> Vec<ScenarioError> {
    refusals_for(s, RunClock::Lockstep, &[])
}

/// Everything in `s` the runner of `clock` cannot execute, with `extra_external` devices (node
/// indices, `bench run --external`) on top of the scenario's `[devices]` (empty = it runs).
pub fn refusals_for(s: &Scenario, clock: RunClock, extra_external: &[usize]) -> Vec<ScenarioError> {
    let mut out = Vec::new();
    if s.clock == Clock::Realtime && clock == RunClock::Lockstep {
        out.push(refuse(
            s,
            s.clock_pos,
            "`clock = \"realtime\"` runs only on the real-time runner (it paces the run by the \
             wall clock)"
                .into(),
            "run it with `bench run` or `bench serve`, or set `clock = \"lockstep\"`",
        ));
    }
    let external = crate::realtime_runner::external_nodes(s, extra_external);
    if !external.is_empty() {
        let names = external
            .iter()
            .map(|&n| crate::realtime_runner::device_name(n))
            .collect::<Vec<_>>()
            .join(", ");
        match clock {
            RunClock::Lockstep => out.push(refuse(
                s,
                s.devices_pos,
                format!(
                    "external device(s) {names} need the real-time clock: a real controller runs \
                     on wall time and cannot follow the lockstep clock's virtual time"
                ),
                "run with `bench run --realtime` (or `clock = \"realtime\"`) and give the \
                 device's port with --socketcand ADDR:PORT or --port URI",
            )),
            RunClock::Realtime { ports: 0 } => out.push(refuse(
                s,
                s.devices_pos,
                format!("external device(s) {names} but no bench port for them"),
                "give the port with --socketcand ADDR:PORT or --port URI",
            )),
            RunClock::Realtime { .. } => {}
        }
        if let Some(pos) = s.drive.key_off_pos {
            out.push(refuse(
                s,
                pos,
                format!(
                    "a `key_off` segment with external device(s) {names}: the ignition reaches \
                     only the emulated devices (the bench has no ignition output for a real one)"
                ),
                "emulate every device for a key cycle, or switch the real device's supply \
                 yourself and leave the key_off segment out",
            ));
        }
    }
    if s.conventional.is_some() && clock != RunClock::Lockstep {
        out.push(refuse(
            s,
            s.clock_pos,
            "the conventional minibus runs only in lockstep (its loop has no CAN bus for \
             real-time devices)"
                .into(),
            "run it without --realtime, with `clock = \"lockstep\"`",
        ));
    }
    if clock == RunClock::Lockstep && s.conventional.is_none() && !uses_can_loop(s) {
        out.extend(direct_loop_nan(s));
    }
    out.extend(check_refusals(s));
    for f in &s.faults {
        if f.kind.is_can() && !crate::faults::implemented(f.kind) {
            out.push(refuse(
                s,
                f.pos,
                format!(
                    "fault `{}` needs the CAN loop, which does not implement it yet",
                    f.kind.name()
                ),
                "see docs/scenarios.md for the fault kinds the CAN loop runs",
            ));
        }
        if let FaultTarget::Port(p) = &f.target {
            if !crate::faults::PORT_KINDS.contains(&f.kind) {
                out.push(refuse(
                    s,
                    f.pos,
                    format!(
                        "fault `{}` on port `{p}`: only {} act on a bench port",
                        f.kind.name(),
                        crate::faults::port_kind_names()
                    ),
                    "target the DBC node or message instead",
                ));
            } else if !matches!(clock, RunClock::Realtime { ports } if ports > 0) {
                out.push(refuse(
                    s,
                    f.pos,
                    format!(
                        "fault `{}` on port `{p}` needs a real-time run with that bench port",
                        f.kind.name()
                    ),
                    "run with `bench run --realtime --socketcand ADDR:PORT` (port `socketcand`) \
                     or `--port URI` (port named by its interface or bus, or `port1`, `port2`, \
                     ...)",
                ));
            }
        }
    }
    out
}

/// What in `s`'s checks no run can judge or report, each at its `[[check]]`: a name that is
/// blank or holds a control character (a newline split the summary table's row, junit.xml's
/// test case and report.html's table), and a window that starts at or after the run's longest
/// possible end ([`Scenario::max_duration_s`]), which would only fail once the whole run had
/// run, having judged nothing. (Here with the other refusals that every command checks before
/// anything runs; the same rule as a fault's window, refused at validation.)
pub fn check_refusals(s: &Scenario) -> Vec<ScenarioError> {
    let mut out = Vec::new();
    let max_s = s.max_duration_s();
    for (i, ch) in s.checks.iter().enumerate() {
        let n = i + 1;
        if ch.name.trim().is_empty() {
            out.push(refuse(
                s,
                ch.pos,
                format!("check #{n} has a blank name ({:?})", ch.name),
                "name it: the name is its row in the summary and its test case in junit.xml",
            ));
        } else if let Some(c) = ch.name.chars().find(|c| c.is_control()) {
            out.push(refuse(
                s,
                ch.pos,
                format!(
                    "check #{n}'s name {:?} holds a control character (U+{:04X})",
                    ch.name,
                    u32::from(c)
                ),
                "a check name is one line of printable text: it is a row of the summary and a \
                 test case of junit.xml (use the description for more)",
            ));
        }
        if let Some(max_s) = max_s.filter(|&m| ch.window.from_s >= m) {
            out.push(refuse(
                s,
                ch.pos,
                format!(
                    "check `{}` (#{n}) starts at {} s (`from`), but the run ends by {max_s} s",
                    ch.name.escape_debug(),
                    ch.window.from_s
                ),
                &format!(
                    "the check would judge nothing; give `from` below {max_s} s (the drive's \
                     length or `[end] time_s`), or lengthen the run"
                ),
            ));
        }
    }
    out
}

/// The temperatures held at tick time `t`: the motor winding's and the pack's, from the
/// overrides and then the open `over_temperature` faults (later ones win). The runners hold
/// them on both sides of the plant step, so that telemetry and checks read exactly `temp_c`.
pub(crate) fn held_temperatures(
    faults: &[Fault],
    ov: &crate::tap::Overrides,
    t: f64,
) -> (Option<f64>, Option<f64>) {
    let (mut winding_c, mut battery_c) = (ov.motor_winding_temp_c, ov.battery_temp_c);
    for (i, f) in faults.iter().enumerate() {
        if f.kind == FaultKind::OverTemperature && ov.faults.is_active(i, &f.window, t) {
            let temp = f.temp_c.unwrap_or(0.0);
            match f.target {
                FaultTarget::Component(Component::Motor) => winding_c = Some(temp),
                FaultTarget::Component(Component::Battery) => battery_c = Some(temp),
                _ => {}
            }
        }
    }
    (winding_c, battery_c)
}

/// The main contactor's contact fault at tick time `t`: the last open `contactor_open` or
/// `contactor_welded` fault in the file's order, None without one. No allocation.
pub(crate) fn contact_fault(
    faults: &[Fault],
    switches: crate::tap::FaultSwitches,
    t: f64,
) -> Option<ContactFault> {
    faults
        .iter()
        .enumerate()
        .rev()
        .find(|(i, f)| f.kind.is_contactor() && switches.is_active(*i, &f.window, t))
        .map(|(_, f)| match f.kind {
            FaultKind::ContactorOpen => ContactFault::Open,
            _ => ContactFault::Welded,
        })
}

/// What a hybrid scenario on the direct loop reads that is NaN there throughout: the direct loop
/// has no BMS, so `bms_soc_estimate` never has a value; a check on it would measure nothing and
/// an end condition on it would never hold. (The refusal lives here, not in the scenario's
/// validation, because `bench run --realtime` and `--replay` run the same file on the CAN loop.)
fn direct_loop_nan(s: &Scenario) -> Vec<ScenarioError> {
    const SIGNAL: &str = "bms_soc_estimate";
    const HINT: &str = "the direct loop has no BMS: a CAN fault, a sensor fault or a bus check \
                        runs the scenario on the CAN loop, whose BMS estimates the SOC; or check \
                        `battery_soc`, the plant's own";
    let mut out = Vec::new();
    let on_signal = |i: usize| PLANT_SIGNALS[i].name == SIGNAL;
    if let Some(c) = s.end.condition.filter(|c| on_signal(c.signal)) {
        out.push(refuse(
            s,
            c.pos,
            format!(
                "end condition on `{SIGNAL}`, which is NaN on the direct loop: it would never hold"
            ),
            HINT,
        ));
    }
    for ch in &s.checks {
        if let CheckSpec::SignalRange {
            signal: SignalRef::Plant(i),
            ..
        } = ch.spec
        {
            if on_signal(i) {
                out.push(refuse(
                    s,
                    ch.pos,
                    format!(
                        "check `{}` on `{SIGNAL}`, which is NaN on the direct loop: it would measure nothing",
                        ch.name
                    ),
                    HINT,
                ));
            }
        }
    }
    out
}

/// Telemetry CSV header: every plant signal as `name [unit]` (`name` alone without a unit), as
/// the loggers write theirs.
pub fn telemetry_header() -> String {
    let cols: Vec<String> = PLANT_SIGNALS
        .iter()
        .map(|p| io_adapters::telemetry::csv::header_cell(p.name, p.unit))
        .collect();
    cols.join(",") + "\n"
}

pub(crate) fn push_row(out: &mut String, x: &Sample) {
    use std::fmt::Write;
    for (i, p) in PLANT_SIGNALS.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let v = (p.get)(x);
        if v.is_finite() {
            let _ = write!(out, "{v}");
        }
    }
    out.push('\n');
}

/// What every runner records of a run besides its checks: the telemetry rows (every
/// `telemetry_period_ms` and the last tick), the ticks run, the top speed, the SOC at the start
/// and the last sample. [`RunRecord::record`] after each tick, [`RunRecord::summary`] at the end.
pub(crate) struct RunRecord {
    period: u64,
    /// The samples of `telemetry.csv`'s rows so far (formatted by [`csv`](Self::csv) after the
    /// run: formatting is not for the tick, and the text's length is not known in advance,
    /// while the number of rows is, so this never reallocates).
    rows: Vec<Sample>,
    /// Ticks run.
    pub(crate) ticks: u64,
    speed_max_m_s: f64,
    soc_start: f64,
    /// The last tick's sample (before the first tick: the initial state).
    pub(crate) last: Sample,
    /// The end condition may end the run: it has not held at some tick (see [`EndArming`]).
    end: EndArming,
}

/// Whether the scenario's end condition may end the run. A condition is armed once it has not
/// held at a tick: one that already holds when the run starts (`below = 1` on the speed of a bus
/// at rest) would otherwise end the run at its first tick, and every check would pass having
/// judged one millisecond. Armed, the run ends at the first tick where it holds.
#[derive(Clone, Copy, Debug, PartialEq)]
enum EndArming {
    /// No tick yet.
    Start,
    /// It held at every tick so far, from the first.
    HeldFromStart,
    /// It held at the first tick and first did not at the tick ending at this time, s.
    ArmedLate(f64),
    /// It did not hold at the first tick (or there is no end condition).
    Armed,
}

impl RunRecord {
    /// The record of a run of `s` of at most `max_ticks` ticks that starts in state `first`
    /// (room for all of its rows' samples is reserved, so recording never reallocates).
    pub(crate) fn new(s: &Scenario, max_ticks: u64, soc_start: f64, first: Sample) -> Self {
        let period = s.telemetry_period_ms.max(1);
        RunRecord {
            period,
            rows: Vec::with_capacity((max_ticks / period + 2) as usize),
            ticks: 0,
            speed_max_m_s: 0.0,
            soc_start,
            last: first,
            end: EndArming::Start,
        }
    }

    /// Tick `k` ran and produced `sample` (the checks have observed it): it goes to the tap
    /// and, every period, into the telemetry. True when the scenario's end condition holds.
    pub(crate) fn record(
        &mut self,
        s: &Scenario,
        k: u64,
        sample: Sample,
        tap: &mut dyn RunTap,
    ) -> bool {
        self.ticks += 1;
        self.last = sample;
        self.speed_max_m_s = self.speed_max_m_s.max(sample.s.vehicle_speed_m_s);
        tap.tick(k, &self.last);
        if k.is_multiple_of(self.period) {
            self.rows.push(self.last);
        }
        let Some(cond) = s.end.condition else {
            return false;
        };
        let held = cond.reached(&self.last);
        self.end = match (self.end, held) {
            (EndArming::Start, true) => EndArming::HeldFromStart,
            (EndArming::Start, false) => EndArming::Armed,
            (EndArming::HeldFromStart, false) => EndArming::ArmedLate(self.last.s.t_s),
            (state, _) => state,
        };
        held && matches!(self.end, EndArming::Armed | EndArming::ArmedLate(_))
    }

    /// What `result.json` and the summary say of an end condition that held when the run
    /// started (None when it did not, or there is none).
    fn end_condition_note(&self) -> Option<String> {
        match self.end {
            EndArming::HeldFromStart => Some(format!(
                "the end condition held from the start to the end ({:.3} s), so it never ended \
                 the run: it is armed only once it has not held",
                self.last.s.t_s
            )),
            EndArming::ArmedLate(t) => Some(format!(
                "the end condition held at the start; it was armed at {t:.3} s, when it first \
                 did not hold"
            )),
            EndArming::Start | EndArming::Armed => None,
        }
    }

    /// `telemetry.csv`: the header and a row for each recorded sample.
    pub(crate) fn csv(&self) -> String {
        let mut csv = telemetry_header();
        // About 16 characters a cell.
        csv.reserve(self.rows.len() * PLANT_SIGNALS.len() * 16);
        for row in &self.rows {
            push_row(&mut csv, row);
        }
        csv
    }

    /// The run's summary (after the last tick; writes its row if the period skipped it).
    pub(crate) fn summary(&mut self, end_reason: &str, fuel_kg: f64, overruns: u64) -> Summary {
        if self.ticks > 0 && !(self.ticks - 1).is_multiple_of(self.period) {
            self.rows.push(self.last);
        }
        Summary {
            end_reason: end_reason.to_string(),
            end_t_s: self.last.s.t_s,
            ticks: self.ticks,
            distance_m: self.last.s.distance_m,
            speed_max_kmh: plant_rt::units::m_s_to_kmh(self.speed_max_m_s),
            fuel_kg,
            soc_start: self.soc_start,
            soc_end: self.last.s.battery_soc,
            overruns,
            end_condition_note: self.end_condition_note(),
        }
    }
}

/// Runs `s` in lockstep, on the CAN loop when [`uses_can_loop`], on the direct loop otherwise;
/// `progress` gets the fraction done (0..1) now and then. Refuses (before running) a scenario
/// with anything [`refusals`] lists.
pub fn run(s: &Scenario, progress: &(dyn Fn(f64) + Sync)) -> Result<RunOutput, ScenarioErrors> {
    run_until(s, progress, &AtomicBool::new(false))
}

/// [`run`] that also ends (end reason `stopped`, checks judged on what ran) once `stop` is set;
/// it is looked at every simulated second.
pub fn run_until(
    s: &Scenario,
    progress: &(dyn Fn(f64) + Sync),
    stop: &AtomicBool,
) -> Result<RunOutput, ScenarioErrors> {
    run_tapped(s, progress, &mut StopFlag(stop))
}

/// [`run`] with a [`RunTap`] that sees every tick, frame and event, writes overrides and may
/// stop the run (end reason `stopped`, checks judged on what ran).
pub fn run_tapped(
    s: &Scenario,
    progress: &(dyn Fn(f64) + Sync),
    tap: &mut dyn RunTap,
) -> Result<RunOutput, ScenarioErrors> {
    let refused = refusals(s);
    if !refused.is_empty() {
        return Err(ScenarioErrors(refused));
    }
    if s.conventional.is_some() {
        return crate::conventional_runner::run_conventional(s, progress, tap);
    }
    if uses_can_loop(s) {
        return crate::can_runner::run_can(
            s,
            crate::can_runner::TestSwitches::default(),
            progress,
            tap,
        );
    }
    let init = HybridInit {
        soc: s.initial.soc,
        battery_temp_c: s.initial.battery_temp_c,
        ..HybridInit::default()
    };
    let mut sim = HybridDirectLoop::new(s.params.clone(), init, StrategyParams::default());
    let mut env = Environment {
        grade_pct: 0.0,
        ambient_c: s.initial.ambient_c,
    };
    let mut src = s.drive.source();
    let cycle = s.drive.cycle();
    let max_s = s
        .max_duration_s()
        .expect("validation guarantees a time bound");
    let max_ticks = (max_s / TICK_S).round() as u64;
    let mut sensor_faults = SensorFaults::new(&s.faults);
    let mut evals: Vec<Evaluator> = s.checks.iter().map(Evaluator::new).collect();
    let mut watch = ViolationWatch::new(evals.len());
    let first = Sample {
        s: *sim.plant.sensors(),
        ..Sample::default()
    };
    let mut record = RunRecord::new(s, max_ticks, sim.plant.battery().soc(), first);
    let mut end_reason = "time";
    let report_every = 20_000u64;
    let mut windows = FaultWindows::new(s.faults.len());
    tap.event(0.0, RunEvent::Start);
    for k in 0..max_ticks {
        if k % 1000 == 0 && tap.stop_requested() {
            end_reason = "stopped";
            break;
        }
        let t = k as f64 * TICK_S;
        let ov = tap.overrides();
        windows.update(t, &s.faults, ov.faults, tap);
        let before = *sim.plant.sensors();
        let d = src.tick(t, before.vehicle_speed_m_s);
        if d.finished {
            end_reason = "drive finished";
            break;
        }
        env.grade_pct = ov
            .grade_pct
            .unwrap_or_else(|| src.grade_pct(t, before.distance_m));
        env.ambient_c = ov.ambient_c.unwrap_or(s.initial.ambient_c);
        let (winding_c, battery_c) = held_temperatures(&s.faults, &ov, t);
        sim.plant.hold_temperatures(winding_c, battery_c);
        sim.step(d.input, &env);
        // The state the step ends in is held when the fault is open at the step's end (a window
        // from 10 s holds the state at 10.000 s, the sample the check window from 10 s sees).
        let (winding_c, battery_c) = held_temperatures(&s.faults, &ov, sim.plant.sensors().t_s);
        sim.plant.hold_temperatures(winding_c, battery_c);
        let sensors = *sim.plant.sensors();
        let pedals = sim.pedals();
        let (current, temp) = (sensors.battery_current_a, sensors.battery_temp_c);
        let sensed = sensor_faults.apply(sensors.t_s, current, temp, ov.faults);
        let (current, temp) = (
            sensed.pack_current_a.unwrap_or(current),
            sensed.pack_temp_c.unwrap_or(temp),
        );
        let sample = Sample {
            s: sensors,
            accelerator: pedals.accelerator,
            brake: pedals.brake,
            battery_current_sensed_a: current,
            battery_temp_sensed_c: temp,
            discharge_limit_a: sim.limits.discharge_a,
            charge_limit_a: sim.limits.charge_a,
            target_speed_m_s: d.target_m_s,
            fuel_kg: sim.plant.ledger().fuel_kg,
            bms_soc_estimate: f64::NAN,
            strategy: *sim.outputs(),
            external_silent_ms: 0.0,
            ignition_off: false,
        };
        for (i, e) in evals.iter_mut().enumerate() {
            e.observe(&sample, cycle);
            watch.note(i, e, sample.s.t_s, tap);
        }
        if record.record(s, k, sample, tap) {
            end_reason = "end condition";
            break;
        }
        if k % report_every == 0 {
            progress(k as f64 / max_ticks as f64);
        }
    }
    progress(1.0);
    let end_t_s = record.last.s.t_s;
    windows.close_all(end_t_s, tap);
    tap.event(end_t_s, RunEvent::Stop { reason: end_reason });
    let ledger = *sim.plant.ledger();
    let end = RunEnd {
        last: record.last,
        battery_chemical_j: ledger.battery_chemical_j,
        fuel_density_kg_l: s.params.engine.fuel_density_kg_l,
        fuel_lhv_j_kg: s.params.engine.fuel_lhv_j_kg,
        overruns: 0,
        clock: Clock::Lockstep,
    };
    let checks: Vec<_> = evals.iter().map(|e| e.finish(&end)).collect();
    let pass = checks.iter().all(|c| c.pass);
    let summary = record.summary(end_reason, ledger.fuel_kg, 0);
    Ok(RunOutput {
        result: ScenarioResult::new(s, summary, checks, pass),
        telemetry_csv: record.csv(),
        can_log: Vec::new(),
        fault_log: String::new(),
    })
}
