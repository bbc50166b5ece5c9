//! Guards the plant model of issue 2: planetary kinematics and torque ratios, coast-down against
//! the road-load equation, no NaN or infinity for any input in range.

use plant_rt::conventional::{ConventionalCommand, ConventionalPlant};
use plant_rt::driveline::RowState;
use plant_rt::engine::EngineCommand;
use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::{row, Environment, HybridCommand, HybridInit, HybridPlant};
use plant_rt::params::{ConventionalParams, HybridParams};
use plant_rt::road_load;
use proptest::prelude::*;

const DT: f64 = 1e-3;

#[test]
fn torque_ratios_are_1_to_kp_to_1_plus_kp() {
    // Pure electric at rest: sun braked, vehicle held by the friction brake, motor torque on the
    // ring. At rest no loss torque acts, so the solved constraint forces must stand in the static
    // ratio sun : ring : carrier = 1 : kp : (1 + kp) of section 4.2.
    let params = HybridParams::minibus();
    let kp = params.planetary.kp;
    let ring_nm = 50.0 * params.planetary.motor_reducer_ratio;
    let mut plant = HybridPlant::new(params, HybridInit::default(), DT);
    let cmd = HybridCommand {
        gear: 2,
        sun_brake_engage: true,
        motor_enable: true,
        motor_torque_nm: 50.0,
        friction_brake_nm: 20_000.0,
        ..HybridCommand::default()
    };
    for _ in 0..200 {
        plant.step(&cmd, &Environment::default());
    }
    let s = plant.sensors();
    assert_eq!(s.sun_brake, RowState::Locked);
    assert!(s.vehicle_speed_m_s.abs() < 1e-9, "held by the brake");
    assert!(
        (s.motor_torque_nm - 50.0).abs() < 1e-6,
        "motor settled: {}",
        s.motor_torque_nm
    );
    // The planetary row's force is the torque it puts on the sun (a = [0, 1, kp, -(1+kp), 0]):
    // the ring sees kp times it and the carrier -(1 + kp) times it.
    let sun = plant.row_force_nm(row::PLANETARY);
    assert!(
        (kp * sun + ring_nm).abs() < 1e-6 * ring_nm,
        "ring: {} vs {ring_nm}",
        kp * sun
    );
    let carrier = -(1.0 + kp) * sun;
    assert!(
        (carrier - (1.0 + kp) / kp * ring_nm).abs() < 1e-6 * ring_nm,
        "carrier {carrier}"
    );
    // The sun brake holds the sun's share, and the gear row passes the carrier torque on.
    assert!((plant.row_force_nm(row::SUN_BRAKE) + sun).abs() < 1e-6 * ring_nm);
    assert!((plant.row_force_nm(row::GEAR) + carrier).abs() < 1e-6 * ring_nm);
}

#[test]
fn planetary_constraint_holds_in_every_mode() {
    let params = HybridParams::minibus();
    let mut plant = HybridPlant::new(params, HybridInit::default(), DT);
    let env = Environment::default();
    let modes = [
        // Pure electric: sun held.
        HybridCommand {
            gear: 2,
            sun_brake_engage: true,
            motor_enable: true,
            motor_torque_nm: 200.0,
            ..Default::default()
        },
        // Engine start and coupling: both free, clutch engaging.
        HybridCommand {
            gear: 2,
            clutch_engage: true,
            motor_enable: true,
            motor_torque_nm: 60.0,
            engine: EngineCommand {
                run: true,
                torque_nm: 80.0,
            },
            ..Default::default()
        },
        // Ring held: engine alone.
        HybridCommand {
            gear: 2,
            clutch_engage: true,
            ring_brake_engage: true,
            engine: EngineCommand {
                run: true,
                torque_nm: 150.0,
            },
            ..Default::default()
        },
        // Shift to 0.26 with everything released (torque interruption).
        HybridCommand {
            gear: 3,
            clutch_engage: true,
            engine: EngineCommand {
                run: true,
                torque_nm: 50.0,
            },
            ..Default::default()
        },
        // Braking with the motor, sun held.
        HybridCommand {
            gear: 3,
            sun_brake_engage: true,
            motor_enable: true,
            motor_torque_nm: -150.0,
            friction_brake_nm: 2000.0,
            ..Default::default()
        },
    ];
    let mut worst: f64 = 0.0;
    let mut dofs = Vec::new();
    for cmd in modes {
        for _ in 0..3000 {
            plant.step(&cmd, &env);
            worst = worst.max(plant.sensors().planetary_residual_rad_s.abs());
        }
        dofs.push(plant.degrees_of_freedom());
    }
    assert!(worst < 1e-9, "planetary residual {worst}");
    // Hybrid (both brakes free, clutch locked, in gear): 2; a brake locked: 1.
    assert_eq!(dofs[0], 1, "sun held");
    assert_eq!(dofs[1], 2, "hybrid");
    assert_eq!(dofs[2], 1, "ring held");
}

#[test]
fn coast_down_follows_the_road_load_equation() {
    // Neutral, engine off, no brake: the deceleration is (F_f + F_aero) / (m delta_b).
    let params = HybridParams::minibus();
    let vehicle = params.vehicle.clone();
    let init = HybridInit {
        speed_m_s: 80.0 / 3.6,
        gear: 0,
        ..HybridInit::default()
    };
    let mut plant = HybridPlant::new(params, init, DT);
    let env = Environment::default();
    let cmd = HybridCommand::default();
    plant.step(&cmd, &env);
    for _ in 0..5 {
        let v0 = plant.sensors().vehicle_speed_m_s;
        let delta = plant.rotating_mass_factor();
        let n = 2000;
        let mut expected_v = v0;
        for _ in 0..n {
            let f = road_load::steady_road_load_n(&vehicle, expected_v, 0.0);
            expected_v -= f / (vehicle.mass_kg * delta) * DT;
            plant.step(&cmd, &env);
        }
        let v = plant.sensors().vehicle_speed_m_s;
        assert!(
            (v - expected_v).abs() < 0.01 * (v0 - expected_v),
            "{v} vs {expected_v} from {v0}"
        );
    }
    // Rotating mass factor in neutral: wheels and propeller shaft only, a little above 1.
    let delta = plant.rotating_mass_factor();
    assert!((1.01..1.1).contains(&delta), "{delta}");
}

#[test]
fn rotating_mass_factor_depends_on_gear_and_mode() {
    let params = HybridParams::minibus();
    let mut deltas = Vec::new();
    for gear in [1u8, 2, 3] {
        let init = HybridInit {
            speed_m_s: 5.0,
            gear,
            ..HybridInit::default()
        };
        let plant = HybridPlant::new(params.clone(), init, DT);
        deltas.push(plant.rotating_mass_factor());
    }
    // The motor spins fastest relative to the wheels in the climbing ratio.
    assert!(deltas[0] > deltas[1] && deltas[1] > deltas[2], "{deltas:?}");
}

#[test]
fn engine_cranked_against_a_locked_clutch_stays_finite() {
    // Found by the plant-step benchmark: cranking with the clutch locked drags the crankshaft
    // backwards; friction that did not follow the direction of motion ran it away to infinity
    // after 90 s. Friction must brake the motion whichever way it goes.
    let cmd = HybridCommand {
        gear: 2,
        clutch_engage: true,
        motor_enable: true,
        motor_torque_nm: 60.0,
        engine: EngineCommand {
            run: true,
            torque_nm: 120.0,
        },
        ..HybridCommand::default()
    };
    let init = HybridInit {
        speed_m_s: 10.0,
        ..HybridInit::default()
    };
    let mut plant = HybridPlant::new(HybridParams::minibus(), init, DT);
    for _ in 0..150_000 {
        plant.step(&cmd, &Environment::default());
    }
    let s = plant.sensors();
    assert!(
        s.engine_speed_rad_s.is_finite() && s.vehicle_speed_m_s.is_finite(),
        "{s:?}"
    );
    assert!(plant.ledger().closure_error() < 1e-9);
}

/// Both plants apply their friction brake through its lag (tau 0.15 s), from the state a start
/// gives them: released at speed, held at rest.
#[test]
fn both_plants_apply_the_friction_brake_through_its_lag() {
    let env = Environment::default();
    let brake = |friction_brake_nm| HybridCommand {
        gear: 2,
        sun_brake_engage: true,
        friction_brake_nm,
        ..HybridCommand::default()
    };
    let init = HybridInit {
        speed_m_s: 10.0,
        ..HybridInit::default()
    };
    let mut plant = HybridPlant::new(HybridParams::minibus(), init, DT);
    plant.step(&brake(4000.0), &env);
    let first = plant.sensors().friction_brake_nm;
    // One 1 ms step: 1 - e^(-1/150) of the way.
    assert!((20.0..35.0).contains(&first), "{first}");
    for _ in 0..999 {
        plant.step(&brake(4000.0), &env);
    }
    assert!(plant.sensors().friction_brake_nm > 3990.0);
    // Held at rest: the brake starts applied and releases through the lag.
    let held = HybridInit {
        friction_brake_nm: 4000.0,
        ..HybridInit::default()
    };
    let mut plant = HybridPlant::new(HybridParams::minibus(), held, DT);
    plant.step(&brake(0.0), &env);
    assert!(plant.sensors().friction_brake_nm > 3960.0);

    let mut conventional =
        ConventionalPlant::new(ConventionalParams::minibus(), DT).held_on_brake(4000.0);
    let release = ConventionalCommand::default();
    conventional.step(&release, &env);
    assert!(conventional.sensors().friction_brake_nm > 3960.0);
    for _ in 0..999 {
        conventional.step(&release, &env);
    }
    assert!(conventional.sensors().friction_brake_nm < 10.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn no_input_in_range_gives_nan_or_infinity(
        motor in -400.0f64..400.0,
        engine in -50.0f64..400.0,
        gear in 0u8..4,
        clutch: bool, sun: bool, ring: bool, run: bool, enable: bool, active_discharge: bool,
        brake in 0.0f64..30_000.0,
        grade in -40.0f64..40.0,
        ambient in -30.0f64..50.0,
        soc in 0.0f64..1.0,
        speed in -5.0f64..35.0,
        contactor in 0usize..3,
        key_on: bool,
    ) {
        let main_contactor = [MainContactor::Open, MainContactor::Precharge, MainContactor::Closed][contactor];
        let init = HybridInit { soc, speed_m_s: speed, main_contactor_closed: !key_on, ..HybridInit::default() };
        let mut plant = HybridPlant::new(HybridParams::minibus(), init, DT);
        let cmd = HybridCommand {
            motor_torque_nm: motor, motor_enable: enable,
            engine: EngineCommand { run, torque_nm: engine },
            gear, clutch_engage: clutch, sun_brake_engage: sun, ring_brake_engage: ring,
            friction_brake_nm: brake, clutch_torque_limit_nm: 0.0, main_contactor,
            active_discharge,
        };
        let env = Environment { grade_pct: grade, ambient_c: ambient };
        for _ in 0..2000 {
            plant.step(&cmd, &env);
            let s = plant.sensors();
            for x in [s.vehicle_speed_m_s, s.engine_speed_rad_s, s.ring_speed_rad_s, s.battery_current_a,
                      s.battery_voltage_v, s.battery_soc, s.motor_torque_nm, s.engine_torque_nm,
                      s.battery_temp_c, s.motor_winding_temp_c, s.hv_link_voltage_v] {
                prop_assert!(x.is_finite(), "non-finite value in {:?}", s);
            }
            // Judged on all the energy that flowed: in these short runs fuel and battery can both
            // be near zero while the brakes take the kinetic energy.
            let l = plant.ledger();
            prop_assert!(l.imbalance_j().abs() <= 1e-9 * (l.throughput_j() + 1.0), "{:?}", l);
        }
        let _ = row::PLANETARY;
    }
}
