//! Guards issue 4: the closed loop over CAN frames only. The full NEDC on the CAN loop closes its
//! energy balance, follows the trace, keeps the battery current inside the BMS's published
//! limits and burns the same fuel as the direct loop within 2 %; when the BMS falls silent the
//! HCU goes to its safe state and the minibus drives on with the engine, and the disabled
//! inverter costs nothing.

use io_adapters::hcu::strategy::{Mode, StrategyParams};
use plant_rt::driver::DriverParams;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::HybridParams;
use scenarios::can_loop::CanLoop;
use scenarios::cycles::DriveCycle;
use scenarios::design_checks::{
    run_hybrid_cycle, LoopKind, CURRENT_LIMIT_TOLERANCE_A, LOOP_AGREEMENT_PCT,
};
use scenarios::direct::DriverInput;

#[test]
fn can_loop_nedc_closes_tracks_obeys_the_bms_and_agrees_with_the_direct_loop() {
    let nedc = DriveCycle::named("nedc_100").unwrap();
    let run = |kind| {
        run_hybrid_cycle(
            kind,
            &HybridParams::minibus(),
            &StrategyParams::default(),
            HybridInit::default(),
            &nedc,
        )
    };
    let (can, direct) = std::thread::scope(|s| {
        let c = s.spawn(|| run(LoopKind::Can));
        let d = run(LoopKind::Direct);
        (c.join().unwrap(), d)
    });
    assert!(
        can.ledger.closure_error() < 1e-9,
        "{}",
        can.ledger.closure_error()
    );
    assert!((can.distance_m - nedc.distance_m()).abs() < 0.01 * nedc.distance_m());
    // The CAN loop must not follow the trace worse than the direct loop, and both within the
    // regulation's 2 km/h band.
    assert!(
        can.speed_trace_max_error_kmh <= direct.speed_trace_max_error_kmh + 0.2,
        "{} vs {}",
        can.speed_trace_max_error_kmh,
        direct.speed_trace_max_error_kmh
    );
    assert!(
        can.speed_trace_max_error_kmh <= 2.0,
        "{}",
        can.speed_trace_max_error_kmh
    );
    // Battery current inside the published DCL/CCL: beyond the tolerance for at most 1 s in all.
    assert!(
        can.current_over_limit_s <= 1.0,
        "{} s more than {CURRENT_LIMIT_TOLERANCE_A} A over the limit (max {} A)",
        can.current_over_limit_s,
        can.current_limit_excess_max_a
    );
    let diff = (can.fuel_l_per_100km - direct.fuel_l_per_100km) / direct.fuel_l_per_100km * 100.0;
    assert!(
        diff.abs() <= LOOP_AGREEMENT_PCT,
        "CAN {} vs direct {} l/100 km ({diff} %)",
        can.fuel_l_per_100km,
        direct.fuel_l_per_100km
    );
    let load = can.bus_load_max_pct.expect("CAN loop reports bus load");
    assert!(load > 5.0 && load < 40.0, "{load}");
}

#[test]
fn bms_silence_gives_the_safe_state_and_the_engine_drives_on() {
    let nedc = DriveCycle::named("nedc_100").unwrap();
    let mut sim = CanLoop::new(
        HybridParams::minibus(),
        HybridInit::default(),
        StrategyParams::default(),
    )
    .unwrap();
    let env = Environment::default();
    let preview = DriverParams::default().preview_s;
    // EUDC: 70 km/h from 841 s to 891 s; the BMS falls silent at 850 s.
    let t_fault = 850.0;
    sim.drop_bms_from_ns = Some((t_fault * 1e9) as u64);
    let timeout_s = f64::from(sim.hcu.params().bms_limits_timeout_ms) * 1e-3;
    let mut zero_at = None;
    let mut min_speed_kmh = f64::INFINITY;
    let mut engine_work_j = 0.0;
    // The motor's loss when the motor torque had been zero for 5 s (the MCU disabled).
    let mut motor_loss_at_5s_j = None;
    for k in 0..890_000u64 {
        let t = k as f64 * 1e-3;
        sim.step(
            DriverInput::Track {
                target_m_s: nedc.speed_m_s(t),
                target_ahead_m_s: nedc.speed_m_s(t + preview),
            },
            &env,
        );
        if t < t_fault {
            assert!(
                t < 845.0 || sim.hcu.bms_valid(),
                "BMS data valid before the fault"
            );
            continue;
        }
        let s = sim.plant.sensors();
        if zero_at.is_none() && !sim.hcu.bms_valid() && sim.mcu.torque_output_nm() == 0.0 {
            zero_at = Some(t);
        }
        if let Some(z) = zero_at {
            assert_eq!(sim.mcu.torque_output_nm(), 0.0, "motor torque stays zero");
            assert!(!sim.hcu.bms_valid());
            if t > z + 5.0 {
                motor_loss_at_5s_j.get_or_insert(sim.plant.ledger().motor_loss_j);
                min_speed_kmh = min_speed_kmh.min(s.vehicle_speed_m_s * 3.6);
                engine_work_j += s.engine_torque_nm * s.engine_speed_rad_s * 1e-3;
            }
        }
    }
    let z = zero_at.expect("motor torque went to zero");
    // Last BMS_Limits at most 20 ms before the fault; timeout, one HCU step, one MCU step.
    assert!(
        z - t_fault <= 0.02 + timeout_s + 0.02,
        "motor torque zero {} s after the BMS fell silent",
        z - t_fault
    );
    assert_eq!(sim.hcu.strategy_state().mode, Mode::EngineOnly);
    // Disabled, the inverter does not switch: the plant pays no controller loss (it paid the
    // 300 W standing loss whatever the MCU's state until stop 18).
    assert_eq!(
        sim.plant.ledger().motor_loss_j,
        motor_loss_at_5s_j.unwrap(),
        "motor loss grew with the MCU disabled"
    );
    assert!(min_speed_kmh > 60.0, "limp home at {min_speed_kmh} km/h");
    // 35 s at about 70 km/h: more than 8 kW on average from the engine.
    assert!(engine_work_j > 3e5, "engine work {engine_work_j} J");
}
