//! Runs a validated scenario on the CAN loop ([`CanLoop`]) in lockstep: the drive feeds the
//! driver of the PLANT node, the scenario's CAN faults act on the frames crossing the virtual
//! bus ([`FaultEngine`]), `over_temperature` acts on the plant, pack sensor faults
//! ([`SensorFaults`]) change what the PLANT node sends in PLANT_PackSense, a listen-only
//! monitor node records every frame on the bus (`can.log`, candump format) and feeds the bus checks
//! ([`CanEvaluator`]); the plant checks read the same [`Sample`] as on the direct loop, with
//! the BMS's own DCL/CCL as the limits.
//!
//! [`crate::runner::run`] chooses this loop when a scenario has a CAN fault or a bus check.

use io_adapters::candump::{CandumpWriter, LogFrame};
use io_adapters::dbc::Network;
use io_adapters::hcu::node::HcuTestSwitches;
use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::hybrid::{Environment, HybridInit};

use crate::can_checks::CanEvaluator;
use crate::can_loop::CanLoop;
use crate::checks::{Evaluator, RunEnd, Sample, PLANT_SIGNALS};
use crate::direct::TICK_S;
use crate::faults::{FaultEngine, SensorFaults};
use crate::report::{ScenarioResult, Summary};
use crate::runner::{push_row, telemetry_header, RunOutput};
use crate::scenario::{
    Component, FaultKind, FaultTarget, Pos, Scenario, ScenarioError, ScenarioErrors,
};
use crate::tap::{FaultWindows, RunEvent, RunTap};

/// Deliberate defects of the reference controllers, for negative-control tests only ("a check
/// must be able to fail"). [`Default`] is the reference controller as shipped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TestSwitches {
    /// HCU defects.
    pub hcu: HcuTestSwitches,
    /// The MCU's watchdog never trips.
    pub mcu_ignore_watchdog: bool,
}

/// The interface name in `can.log`.
pub const LOG_INTERFACE: &str = "can0";

fn runtime_error(s: &Scenario, message: String) -> ScenarioErrors {
    ScenarioErrors(vec![ScenarioError {
        file: s.file.clone(),
        pos: Pos { line: 1, column: 1 },
        message,
        hint: "a bug in the bench: please report it with the scenario".into(),
    }])
}

/// Runs `s` on the CAN loop with the reference controllers broken as `switches` says
/// (`TestSwitches::default()` for a real run). The caller has checked [`crate::runner::refusals`].
pub fn run_can(
    s: &Scenario,
    switches: TestSwitches,
    progress: &(dyn Fn(f64) + Sync),
    tap: &mut dyn RunTap,
) -> Result<RunOutput, ScenarioErrors> {
    let net = Network::minibus().map_err(|e| runtime_error(s, e.to_string()))?;
    let init = HybridInit {
        soc: s.initial.soc,
        battery_temp_c: s.initial.battery_temp_c,
        ..HybridInit::default()
    };
    let mut sim = CanLoop::new(s.params.clone(), init, StrategyParams::default())
        .map_err(|e| runtime_error(s, e.to_string()))?;
    sim.attach_monitor()
        .map_err(|e| runtime_error(s, e.to_string()))?;
    let engine = FaultEngine::new(&s.faults, &net, s.seed).map_err(|e| runtime_error(s, e))?;
    sim.faults = Some(engine);
    let mut sensor_faults = SensorFaults::new(&s.faults);
    sim.hcu.set_test_switches(switches.hcu);
    sim.mcu
        .set_ignore_watchdog_for_test(switches.mcu_ignore_watchdog);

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
    let mut evals: Vec<Option<Evaluator>> = Vec::new();
    let mut bus_evals: Vec<Option<CanEvaluator>> = Vec::new();
    for c in &s.checks {
        match CanEvaluator::new(c, &s.faults, &net) {
            Some(e) => {
                bus_evals.push(Some(e));
                evals.push(None);
            }
            None => {
                bus_evals.push(None);
                evals.push(Some(Evaluator::new(c)));
            }
        }
    }
    let period = s.telemetry_period_ms.max(1);
    let mut csv = telemetry_header();
    csv.reserve((max_ticks / period + 2) as usize * PLANT_SIGNALS.len() * 10);
    let mut log = CandumpWriter::new(Vec::with_capacity(max_ticks as usize * 40));
    let mut fault_log = String::new();
    let mut line = Vec::with_capacity(64);
    let soc_start = sim.plant.battery().soc();
    let mut sample = Sample {
        s: *sim.plant.sensors(),
        ..Sample::default()
    };
    let mut speed_max: f64 = 0.0;
    let mut end_reason = "time";
    let mut ticks = 0u64;
    let mut windows = FaultWindows::new(s.faults.len());
    tap.event(0.0, RunEvent::Start);
    for k in 0..max_ticks {
        if k % 1000 == 0 && tap.stop_requested() {
            end_reason = "stopped";
            break;
        }
        let t = k as f64 * TICK_S;
        windows.update(t, &s.faults, tap);
        let before = *sim.plant.sensors();
        let d = src.tick(t, before.vehicle_speed_m_s);
        if d.finished {
            end_reason = "drive finished";
            break;
        }
        let ov = tap.overrides();
        env.grade_pct = ov
            .grade_pct
            .unwrap_or_else(|| src.grade_pct(t, before.distance_m));
        env.ambient_c = ov.ambient_c.unwrap_or(s.initial.ambient_c);
        if let Some(temp) = ov.battery_temp_c {
            sim.plant.battery_mut().set_temp_c(temp);
        }
        if let Some(temp) = ov.motor_winding_temp_c {
            sim.plant.motor_mut().set_winding_temp_c(temp);
        }
        for f in &s.faults {
            if f.kind == FaultKind::OverTemperature && f.window.contains(t) {
                let temp = f.temp_c.unwrap_or(0.0);
                match f.target {
                    FaultTarget::Component(Component::Motor) => {
                        sim.plant.motor_mut().set_winding_temp_c(temp)
                    }
                    FaultTarget::Component(Component::Battery) => {
                        sim.plant.battery_mut().set_temp_c(temp)
                    }
                    _ => {}
                }
            }
        }
        if !sensor_faults.is_empty() {
            // What the PLANT node reads from the pack sensors at this tick.
            let o = sensor_faults.apply(t, before.battery_current_a, before.battery_temp_c);
            sim.plant_node.set_sensor_override(o);
        }
        sim.step(d.input, &env);
        ticks += 1;
        for seen in sim.seen() {
            let ts = seen.t_ns as f64 * 1e-9;
            tap.frame(seen.t_ns, &seen.frame);
            for e in bus_evals.iter_mut().flatten() {
                e.observe_frame(ts, &seen.frame);
            }
            // Writing into a Vec cannot fail.
            let _ = log.write_frame(seen.t_ns, LOG_INTERFACE, &LogFrame::Classic(seen.frame));
        }
        sim.clear_seen();
        if let Some(fe) = sim.faults.as_mut() {
            for touched in fe.touched() {
                use std::fmt::Write;
                line.clear();
                let _ = io_adapters::candump::format_frame(
                    &mut line,
                    &LogFrame::Classic(touched.frame),
                );
                let f = &s.faults[touched.fault];
                let _ = writeln!(
                    fault_log,
                    "({}.{:06}) {LOG_INTERFACE} {} fault={} kind={} action={}",
                    touched.t_ns / 1_000_000_000,
                    (touched.t_ns / 1_000) % 1_000_000,
                    String::from_utf8_lossy(&line),
                    touched.fault + 1,
                    f.kind.name(),
                    touched.action.name()
                );
            }
            fe.clear_touched();
        }
        let sensors = *sim.plant.sensors();
        let pedals = sim.pedals();
        let sensed = sensor_faults.apply(
            sensors.t_s,
            sensors.battery_current_a,
            sensors.battery_temp_c,
        );
        sample = Sample {
            s: sensors,
            accelerator: pedals.accelerator,
            brake: pedals.brake,
            battery_current_sensed_a: sensed.pack_current_a.unwrap_or(sensors.battery_current_a),
            battery_temp_sensed_c: sensed.pack_temp_c.unwrap_or(sensors.battery_temp_c),
            discharge_limit_a: sim.bms.dcl_a(),
            charge_limit_a: sim.bms.ccl_a(),
            target_speed_m_s: d.target_m_s,
            fuel_kg: sim.plant.ledger().fuel_kg,
            bms_soc_estimate: sim.bms.soc_estimate().unwrap_or(f64::NAN),
            strategy: *sim.hcu.outputs(),
        };
        speed_max = speed_max.max(sensors.vehicle_speed_m_s);
        let torque = sim.mcu.torque_output_nm();
        for e in evals.iter_mut().flatten() {
            e.observe(&sample, cycle);
        }
        for e in bus_evals.iter_mut().flatten() {
            e.observe_tick(sensors.t_s, torque);
        }
        tap.tick(k, &sample);
        if k.is_multiple_of(period) {
            push_row(&mut csv, &sample);
        }
        if let Some(c) = s.end.condition {
            let v = (PLANT_SIGNALS[c.signal].get)(&sample);
            if c.above.is_some_and(|a| v >= a) || c.below.is_some_and(|b| v <= b) {
                end_reason = "end condition";
                break;
            }
        }
        if k % 20_000 == 0 {
            progress(k as f64 / max_ticks as f64);
        }
    }
    if ticks > 0 && !(ticks - 1).is_multiple_of(period) {
        push_row(&mut csv, &sample);
    }
    progress(1.0);
    windows.close_all(sample.s.t_s, tap);
    tap.event(sample.s.t_s, RunEvent::Stop { reason: end_reason });
    if sim.seen_lost() > 0 {
        tracing::warn!(
            lost = sim.seen_lost(),
            "bus monitor lost frames: can.log is incomplete"
        );
    }
    let ledger = *sim.plant.ledger();
    let end = RunEnd {
        last: sample,
        battery_chemical_j: ledger.battery_chemical_j,
        fuel_density_kg_l: s.params.engine.fuel_density_kg_l,
        fuel_lhv_j_kg: s.params.engine.fuel_lhv_j_kg,
        overruns: 0,
    };
    let checks: Vec<_> = evals
        .iter()
        .zip(&bus_evals)
        .map(|(e, b)| match (e, b) {
            (Some(e), _) => e.finish(&end),
            (None, Some(b)) => b.finish(sample.s.t_s),
            (None, None) => unreachable!("every check has one evaluator"),
        })
        .collect();
    let pass = checks.iter().all(|c| c.pass);
    let summary = Summary {
        end_reason: end_reason.to_string(),
        end_t_s: sample.s.t_s,
        ticks,
        distance_m: sample.s.distance_m,
        speed_max_kmh: plant_rt::units::m_s_to_kmh(speed_max),
        fuel_kg: ledger.fuel_kg,
        soc_start,
        soc_end: sample.s.battery_soc,
        overruns: 0,
    };
    let mut result = ScenarioResult::new(s, summary, checks, pass);
    result.loop_kind = "can".into();
    Ok(RunOutput {
        result,
        telemetry_csv: csv,
        can_log: log.into_inner(),
        fault_log,
    })
}
