//! The inverter on the DC link alone: a main contactor opened under load leaves the inverter
//! switching on what the link capacitor holds (`plant_rt::hv_bus`), so the link collapses to the
//! inverter's under-voltage cutoff within milliseconds when motoring and rises to its
//! over-voltage cutoff (and no further) when regenerating, with the energy bookkeeping closed.

use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::{Environment, HybridCommand, HybridInit, HybridPlant};
use plant_rt::params::HybridParams;

const DT: f64 = 1e-3;

/// Electric drive in the 0.352 gear (sun braked), motor at `torque_nm`, contactor as given.
fn electric(torque_nm: f64, main_contactor: MainContactor) -> HybridCommand {
    HybridCommand {
        gear: 2,
        sun_brake_engage: true,
        motor_enable: true,
        motor_torque_nm: torque_nm,
        main_contactor,
        ..HybridCommand::default()
    }
}

/// A plant at 40 km/h that has driven 300 ms at `torque_nm` with the contactor closed.
fn loaded_plant(torque_nm: f64) -> (HybridPlant, Environment) {
    let params = HybridParams::minibus();
    let init = HybridInit {
        speed_m_s: 40.0 / 3.6,
        ..HybridInit::default()
    };
    let mut plant = HybridPlant::new(params, init, DT);
    let env = Environment::default();
    for _ in 0..300 {
        plant.step(&electric(torque_nm, MainContactor::Closed), &env);
    }
    (plant, env)
}

fn assert_energy_closes(plant: &HybridPlant) {
    let l = plant.ledger();
    assert!(
        l.closure_error() < 1e-9,
        "energy closure {}",
        l.closure_error()
    );
}

#[test]
fn opened_while_motoring_the_link_empties_to_the_cutoff_within_milliseconds() {
    let (mut plant, env) = loaded_plant(200.0);
    let before = *plant.sensors();
    assert!(
        before.motor_dc_power_w > 20_000.0,
        "the motor draws {} W before the contactor opens",
        before.motor_dc_power_w
    );
    let v_min = plant.params().motor.cutoff_voltage_min_v;
    let open = electric(200.0, MainContactor::Open);
    let mut collapsed_after_ms = None;
    for k in 1..=50 {
        plant.step(&open, &env);
        let s = plant.sensors();
        assert!(
            s.battery_current_a == 0.0,
            "{k} ms: pack current {} A",
            s.battery_current_a
        );
        if collapsed_after_ms.is_none() && s.hv_link_voltage_v <= v_min {
            collapsed_after_ms = Some(k);
        }
    }
    // From about 320 V at 20-30 kW, the 1 mF link holds C (V^2 - V_min^2) / 2 = 31 J: one or two
    // 1 ms steps. With the old interlock (torque cut at once, link bleeding through 10 kohm) it
    // stayed above 300 V for seconds.
    let ms = collapsed_after_ms.expect("the link reached the under-voltage cutoff");
    assert!(ms <= 3, "the link reached {v_min} V only after {ms} ms");
    let s = plant.sensors();
    assert!(s.hv_link_voltage_v > 0.0 && s.hv_link_voltage_v <= v_min);
    assert_eq!(
        s.motor_torque_nm, 0.0,
        "the inverter is gated off below its window"
    );
    assert_eq!(s.motor_dc_power_w, 0.0);
    assert_energy_closes(&plant);
}

#[test]
fn opened_while_regenerating_the_link_reaches_the_over_voltage_cutoff_and_no_further() {
    let (mut plant, env) = loaded_plant(-150.0);
    assert!(plant.sensors().motor_dc_power_w < -10_000.0);
    let v_max = plant.params().motor.cutoff_voltage_max_v;
    let open = electric(-150.0, MainContactor::Open);
    let mut v_peak: f64 = 0.0;
    for _ in 0..200 {
        plant.step(&open, &env);
        let s = plant.sensors();
        assert_eq!(s.battery_current_a, 0.0);
        v_peak = v_peak.max(s.hv_link_voltage_v);
    }
    // The generating torque is cut to what the capacitor can take up to 0.1 V past 450 V
    // (`hv_bus::PROTECTION_OVERSHOOT_V`), at the step's start speed: the link reaches the cutoff
    // the MCU judges (`V >= V_max`), and passes it only by that and the DC power's change over
    // one step.
    assert!(v_peak >= v_max, "the link rose to {v_peak} V only");
    assert!(
        v_peak < v_max + 0.5,
        "the link rose to {v_peak} V, above the cutoff"
    );
    // Gated off at the cutoff, and switching again only while the bleeder takes the link below
    // it: almost no generating torque.
    let s = plant.sensors();
    assert!(
        s.motor_torque_nm.abs() < 5.0,
        "generating torque {} Nm on an open contactor",
        s.motor_torque_nm
    );
    assert_energy_closes(&plant);
}

#[test]
fn closing_again_onto_the_collapsed_link_draws_the_inrush_and_torque_returns() {
    let (mut plant, env) = loaded_plant(200.0);
    for _ in 0..20 {
        plant.step(&electric(200.0, MainContactor::Open), &env);
    }
    let collapsed_v = plant.sensors().hv_link_voltage_v;
    let v_min = plant.params().motor.cutoff_voltage_min_v;
    assert!(collapsed_v <= v_min, "the link held {collapsed_v} V");
    let charged_before_j = plant.ledger().link_charge_j;
    plant.step(&electric(200.0, MainContactor::Closed), &env);
    let charged_j = plant.ledger().link_charge_j - charged_before_j;
    let closed_v = plant.sensors().hv_link_voltage_v;
    // The pack charges the link from ~200 V through its own 0.46 ohm (r C = 0.46 ms): most of
    // the way in the first 1 ms step, the capacitor's energy gain C (V1^2 - V0^2) / 2 and the
    // resistance's heat booked as link charge.
    let stored_j = 0.5
        * plant.params().hv_bus.link_capacitance_f
        * (closed_v * closed_v - collapsed_v * collapsed_v);
    assert!(
        closed_v > 280.0,
        "the link at {closed_v} V 1 ms after closing"
    );
    assert!(
        charged_j >= stored_j && stored_j > 15.0,
        "closing at {collapsed_v} V booked {charged_j} J of link charge, stored {stored_j} J"
    );
    for _ in 0..100 {
        plant.step(&electric(200.0, MainContactor::Closed), &env);
    }
    let s = plant.sensors();
    assert!(
        s.motor_torque_nm > 150.0,
        "torque {} Nm after closing",
        s.motor_torque_nm
    );
    assert!((s.hv_link_voltage_v - s.battery_voltage_v).abs() < 1e-9);
}
