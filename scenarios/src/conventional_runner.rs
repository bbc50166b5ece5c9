//! Runs a validated conventional-minibus scenario (`vehicle = "minibus_conventional"`, or a
//! parameter file with `powertrain = "conventional"`) in lockstep: the paper's baseline (section
//! 5.5: the same chassis and engine with a clutch and a five-speed manual gearbox) with its
//! reference controller, the manual-shift control of [`ConventionalDirectLoop`] (the same one
//! `bench validate` drives over the NEDC). The drive feeds the driver, the checks observe each
//! tick and judge at the end.
//!
//! The conventional minibus has no motor, no battery and no CAN nodes, so validation refuses
//! CAN faults, bus checks, sensor and over-temperature faults, battery checks and checks or end
//! conditions on hybrid-only signals ([`crate::checks::HYBRID_ONLY_SIGNALS`]); those signals
//! are empty in its telemetry. The plant signals it has are mapped onto the [`Sample`] the
//! hybrid uses: acceleration is the speed's change over the tick, the wheel speed the vehicle
//! speed over the wheel radius, the friction brake the shift control's command.

use plant_rt::driveline::RowState;
use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::{Environment, HybridSensors};

use crate::checks::{Evaluator, RunEnd, Sample, ViolationWatch};
use crate::direct::{ConventionalDirectLoop, TICK_S};
use crate::report::ScenarioResult;
use crate::runner::{RunOutput, RunRecord};
use crate::scenario::{Clock, Pos, Scenario, ScenarioError, ScenarioErrors};
use crate::tap::{RunEvent, RunTap};

/// The conventional plant's sensors in the hybrid's shape; what it does not have is NaN.
fn hybrid_view(
    s: &plant_rt::conventional::ConventionalSensors,
    acceleration_m_s2: f64,
    grade_pct: f64,
    friction_brake_nm: f64,
    wheel_radius_m: f64,
) -> HybridSensors {
    let nan = f64::NAN;
    HybridSensors {
        t_s: s.t_s,
        vehicle_speed_m_s: s.vehicle_speed_m_s,
        acceleration_m_s2,
        distance_m: s.distance_m,
        engine_speed_rad_s: s.engine_speed_rad_s,
        sun_speed_rad_s: nan,
        ring_speed_rad_s: nan,
        carrier_speed_rad_s: nan,
        motor_speed_rad_s: nan,
        wheel_speed_rad_s: s.vehicle_speed_m_s / wheel_radius_m,
        engine_torque_nm: s.engine_torque_nm,
        engine_state: s.engine_state,
        fuel_rate_kg_s: s.fuel_rate_kg_s,
        motor_torque_nm: nan,
        motor_torque_limit_nm: nan,
        motor_dc_power_w: nan,
        motor_winding_temp_c: nan,
        motor_inverter_temp_c: nan,
        battery_voltage_v: nan,
        hv_link_voltage_v: nan,
        main_contactor: MainContactor::Open,
        battery_current_a: nan,
        battery_soc: nan,
        battery_temp_c: nan,
        battery_power_clipped: false,
        gear: s.gear,
        in_gear: s.in_gear,
        clutch: s.clutch,
        sun_brake: RowState::Open,
        ring_brake: RowState::Open,
        wheel_drive_torque_nm: s.wheel_drive_torque_nm,
        friction_brake_nm,
        grade_pct,
        planetary_residual_rad_s: nan,
    }
}

/// Runs the conventional scenario `s` (its [`Scenario::conventional`] parameters). The caller
/// has checked [`crate::runner::refusals`]; validation has refused what the conventional minibus
/// cannot run.
pub fn run_conventional(
    s: &Scenario,
    progress: &(dyn Fn(f64) + Sync),
    tap: &mut dyn RunTap,
) -> Result<RunOutput, ScenarioErrors> {
    let Some(params) = s.conventional.clone() else {
        return Err(ScenarioErrors(vec![ScenarioError {
            file: s.file.clone(),
            pos: Pos::START,
            message: "not a conventional-minibus scenario".into(),
            hint: "a bug in the bench: please report it with the scenario".into(),
        }]));
    };
    let wheel_radius_m = params.vehicle.wheel_radius_m;
    let (density, lhv) = (params.engine.fuel_density_kg_l, params.engine.fuel_lhv_j_kg);
    let mut sim = ConventionalDirectLoop::new(params);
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
    let mut evals: Vec<Evaluator> = s.checks.iter().map(Evaluator::new).collect();
    let mut watch = ViolationWatch::new(evals.len());
    let nan = f64::NAN;
    let first = *sim.plant.sensors();
    let first = Sample {
        s: hybrid_view(&first, 0.0, 0.0, 0.0, wheel_radius_m),
        battery_current_sensed_a: nan,
        battery_temp_sensed_c: nan,
        discharge_limit_a: nan,
        charge_limit_a: nan,
        target_speed_m_s: nan,
        bms_soc_estimate: nan,
        ..Sample::default()
    };
    // No battery: the SOC is NaN at the start and (through the sample) at the end.
    let mut record = RunRecord::new(s, max_ticks, nan, first);
    let mut end_reason = "time";
    tap.event(0.0, RunEvent::Start);
    for k in 0..max_ticks {
        if k % 1000 == 0 && tap.stop_requested() {
            end_reason = "stopped";
            break;
        }
        let t = k as f64 * TICK_S;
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
        sim.step(d.input, &env);
        let after = *sim.plant.sensors();
        let acceleration = (after.vehicle_speed_m_s - before.vehicle_speed_m_s) / TICK_S;
        let pedals = sim.pedals();
        let sample = Sample {
            s: hybrid_view(
                &after,
                acceleration,
                env.grade_pct,
                after.friction_brake_nm,
                wheel_radius_m,
            ),
            accelerator: pedals.accelerator,
            brake: pedals.brake,
            target_speed_m_s: d.target_m_s,
            fuel_kg: sim.plant.ledger().fuel_kg,
            ..record.last
        };
        for (i, e) in evals.iter_mut().enumerate() {
            e.observe(&sample, cycle);
            watch.note(i, e, sample.s.t_s, tap);
        }
        if record.record(s, k, sample, tap) {
            end_reason = "end condition";
            break;
        }
        if k % 20_000 == 0 {
            progress(k as f64 / max_ticks as f64);
        }
    }
    progress(1.0);
    tap.event(record.last.s.t_s, RunEvent::Stop { reason: end_reason });
    let ledger = *sim.plant.ledger();
    let end = RunEnd {
        last: record.last,
        battery_chemical_j: 0.0,
        fuel_density_kg_l: density,
        fuel_lhv_j_kg: lhv,
        overruns: 0,
        clock: Clock::Lockstep,
    };
    let checks: Vec<_> = evals.iter().map(|e| e.finish(&end)).collect();
    let pass = checks.iter().all(|c| c.pass);
    let summary = record.summary(end_reason, ledger.fuel_kg, 0);
    let mut result = ScenarioResult::new(s, summary, checks, pass);
    result.loop_kind = "conventional".into();
    Ok(RunOutput {
        result,
        telemetry_csv: record.csv(),
        can_log: Vec::new(),
        fault_log: String::new(),
    })
}
