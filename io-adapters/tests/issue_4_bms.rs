//! Issue 4: the emulated BMS senses the pack only through PLANT_PackSense, counts coulombs for
//! its own SOC, publishes DCL/CCL that hold regeneration at high SOC, low temperature and high
//! voltage, detects a sensor timeout, and seals every protected frame it sends.

use io_adapters::bms::{Bms, BmsParams, ContactorState, Table};
use io_adapters::dbc::{checksum, decode, encode, MessageHandle, Network};
use io_adapters::device::STEP_PERIOD_NS;
use io_adapters::CanFrame;
use plant_rt::battery::{module_emf_v, Battery};
use plant_rt::params::HybridParams;

const MS: u64 = 1_000_000;

/// A PLANT_PackSense frame whose DC link is at the pack's voltage (a completed precharge).
fn sense(net: &Network, voltage_v: f64, current_a: f64, temp_c: f64) -> CanFrame {
    let m = net.message("PLANT_PackSense").unwrap();
    let mut d = [0u8; 8];
    encode(&mut d, m.signal("PackVoltageSensed").unwrap(), voltage_v);
    encode(&mut d, m.signal("LinkVoltageSensed").unwrap(), voltage_v);
    encode(&mut d, m.signal("PackCurrentSensed").unwrap(), current_a);
    encode(&mut d, m.signal("PackTempSensed").unwrap(), temp_c);
    m.handle.frame(&d)
}

/// The DCL and CCL of the last BMS_Limits frame in `frames`.
fn limits(net: &Network, frames: &[CanFrame]) -> (f64, f64) {
    let m = net.message("BMS_Limits").unwrap();
    let f = frames.iter().rev().find(|f| m.handle.matches(f)).unwrap();
    (
        decode(f.payload(), m.signal("DischargeCurrentLimit").unwrap()),
        decode(f.payload(), m.signal("ChargeCurrentLimit").unwrap()),
    )
}

/// Runs the BMS for `duration_ms` with a constant sensed pack, returns the frames sent.
fn run(
    bms: &mut Bms,
    net: &Network,
    t_ns: &mut u64,
    duration_ms: u64,
    pack: Option<(f64, f64, f64)>,
) -> Vec<CanFrame> {
    let mut out = Vec::new();
    let end = *t_ns + duration_ms * MS;
    while *t_ns < end {
        let rx: Vec<CanFrame> = pack
            .map(|(v, i, t)| sense(net, v, i, t))
            .into_iter()
            .collect();
        bms.step(*t_ns, &rx, &mut |f| out.push(f));
        *t_ns += STEP_PERIOD_NS;
    }
    out
}

fn limits_at(soc: f64, voltage_v: f64, current_a: f64, temp_c: f64) -> (f64, f64) {
    let net = Network::minibus().unwrap();
    let mut bms = Bms::new(BmsParams::default().with_initial_soc(soc), &net).unwrap();
    let mut t = 0;
    let frames = run(
        &mut bms,
        &net,
        &mut t,
        500,
        Some((voltage_v, current_a, temp_c)),
    );
    let l = limits(&net, &frames);
    assert!((l.0 - bms.dcl_a()).abs() < 0.05 && (l.1 - bms.ccl_a()).abs() < 0.05);
    l
}

#[test]
fn ccl_falls_at_high_soc_and_when_cold() {
    let (dcl, ccl) = limits_at(0.5, 330.0, 0.0, 25.0);
    assert!((ccl - 100.0).abs() < 0.1, "{ccl}");
    // The 150 A (10C) table value is tapered to what keeps the predicted voltage above 265 V:
    // about the paper's 125 A at mid SOC.
    assert!(dcl > 115.0 && dcl < 135.0, "{dcl}");
    // High SOC: 20 A at 0.85, 10 A at 0.9, 0 at 0.95.
    assert!((limits_at(0.85, 330.0, 0.0, 25.0).1 - 20.0).abs() < 0.5);
    assert!((limits_at(0.9, 330.0, 0.0, 25.0).1 - 10.0).abs() < 0.5);
    assert_eq!(limits_at(0.96, 330.0, 0.0, 25.0).1, 0.0);
    // Cold: 30 % at -10 degC; hot: 20 % at 55 degC.
    assert!((limits_at(0.5, 330.0, 0.0, -10.0).1 - 30.0).abs() < 0.5);
    assert!((limits_at(0.5, 330.0, 0.0, 55.0).1 - 20.0).abs() < 0.5);
    // Low SOC cuts the discharge limit.
    assert!(limits_at(0.15, 300.0, 0.0, 25.0).0 < 40.0);
}

#[test]
fn voltage_taper_keeps_the_predicted_pack_voltage_inside_250_400_v() {
    let p = BmsParams::default();
    let flat = BmsParams {
        ccl_soc_a: Table::new(&[(0.0, 200.0)]),
        dcl_soc_a: Table::new(&[(0.0, 300.0)]),
        ..BmsParams::default()
    };
    for soc in [0.3, 0.5, 0.7, 0.85, 0.9] {
        for temp_c in [-10.0, 25.0] {
            for params in [&p, &flat] {
                let (e, r) = params.pack_model(soc, temp_c);
                let (dcl, ccl) = params.limits_a(soc, temp_c);
                assert!(e + r * ccl <= 400.0, "soc {soc} T {temp_c}: CCL {ccl}");
                assert!(e - r * dcl >= 250.0, "soc {soc} T {temp_c}: DCL {dcl}");
            }
        }
    }
    // With the flat table the taper is what binds: at SOC 0.85 the paper's 165 A would give
    // over 400 V; the CCL puts the pack inside the 385-400 V taper.
    let (e, r) = flat.pack_model(0.85, 25.0);
    assert!(e + 165.0 * r > 400.0);
    let ccl = flat.limits_a(0.85, 25.0).1;
    assert!(ccl < 165.0 && e + r * ccl > 385.0, "{ccl}");
    // With the default tables the paper's -165 A is held to 100 A at mid SOC: about 368 V.
    assert_eq!(p.limits_a(0.5, 25.0).1, 100.0);
}

#[test]
fn ccl_holds_regeneration_below_400_v_in_closed_loop() {
    // A flat 200 A SOC table, so only the voltage taper acts; the regenerating drive asks for
    // the paper's 165 A and takes min(165, CCL).
    let net = Network::minibus().unwrap();
    let params = BmsParams {
        ccl_soc_a: Table::new(&[(0.0, 200.0)]),
        ..BmsParams::default()
    }
    .with_initial_soc(0.85);
    let mut bms = Bms::new(params, &net).unwrap();
    let mut pack = Battery::new(HybridParams::minibus().battery, 0.85, 25.0);
    let unlimited_v = pack.voltage_at_v(-165.0);
    assert!(unlimited_v > 400.0, "test premise: {unlimited_v}");
    let mut ccl = 0.0;
    let mut max_v: f64 = 0.0;
    let mut min_current: f64 = 0.0;
    for k in 0..3000u64 {
        let t = k * STEP_PERIOD_NS;
        let i = if t >= 500 * MS {
            -(165.0f64).min(ccl)
        } else {
            0.0
        };
        let v = pack.voltage_at_v(i);
        bms.step(t, &[sense(&net, v, i, 25.0)], &mut |_| {});
        ccl = bms.ccl_a();
        pack.step(i, 25.0, 0.01);
        max_v = max_v.max(v);
        min_current = min_current.min(i);
    }
    assert!(max_v <= 400.0, "pack reached {max_v} V");
    assert!(min_current > -165.0 && min_current < -50.0, "{min_current}");
}

#[test]
fn soc_follows_coulomb_counting_and_drifts_with_a_sensor_offset() {
    let net = Network::minibus().unwrap();
    for offset_a in [0.0, 5.0] {
        let mut bms = Bms::new(BmsParams::default().with_initial_soc(0.6), &net).unwrap();
        let mut pack = Battery::new(HybridParams::minibus().battery, 0.6, 25.0);
        // 30 A (2C) for 120 s: 1 Ah, 0.0667 of SOC.
        for k in 0..12_000u64 {
            let i = 30.0;
            let frame = sense(&net, pack.voltage_at_v(i), i + offset_a, 25.0);
            bms.step(k * STEP_PERIOD_NS, &[frame], &mut |_| {});
            pack.step(i, 25.0, 0.01);
        }
        let est = bms.soc_estimate().unwrap();
        let truth = pack.soc();
        assert!((truth - (0.6 - 1.0 / 15.0)).abs() < 1e-3, "{truth}");
        // The offset integrates to 5 A x 120 s / (3600 x 15 Ah) = 0.0111.
        let drift = -offset_a * 120.0 / (3600.0 * 15.0);
        assert!(
            (est - truth - drift).abs() < 2e-4,
            "offset {offset_a}: est {est} truth {truth}"
        );
    }
}

#[test]
fn initial_soc_from_open_circuit_voltage() {
    let net = Network::minibus().unwrap();
    for soc in [0.2, 0.4, 0.9] {
        let mut bms = Bms::new(BmsParams::default(), &net).unwrap();
        assert_eq!(bms.soc_estimate(), None);
        let v = 25.0 * module_emf_v(soc);
        bms.step(0, &[sense(&net, v, 0.0, 25.0)], &mut |_| {});
        let est = bms.soc_estimate().unwrap();
        assert!((est - soc).abs() < 0.01, "{soc}: {est}");
    }
}

#[test]
fn contactor_closes_after_precharge_and_limits_wait_for_it() {
    // The sensed link is at the pack's voltage from the start: the contactor closes after the
    // 100 ms minimum precharge time (the link's rise is judged in the module's unit tests).
    let net = Network::minibus().unwrap();
    let mut bms = Bms::new(BmsParams::default().with_initial_soc(0.5), &net).unwrap();
    let mut t = 0;
    run(&mut bms, &net, &mut t, 100, Some((330.0, 0.0, 25.0)));
    assert_eq!(bms.contactor(), ContactorState::Precharge);
    assert_eq!((bms.dcl_a(), bms.ccl_a()), (0.0, 0.0));
    run(&mut bms, &net, &mut t, 20, Some((330.0, 0.0, 25.0)));
    assert_eq!(bms.contactor(), ContactorState::Closed);
    assert!(bms.dcl_a() > 100.0 && bms.ccl_a() > 50.0);
}

#[test]
fn sensor_timeout_sets_the_fault_and_limits_go_to_zero_after_the_grace_time() {
    let net = Network::minibus().unwrap();
    let mut bms = Bms::new(BmsParams::default().with_initial_soc(0.5), &net).unwrap();
    let mut t = 0;
    run(&mut bms, &net, &mut t, 1000, Some((330.0, 10.0, 25.0)));
    let last_sense = t - STEP_PERIOD_NS;
    assert!(!bms.faults().sensor);
    let soc_before = bms.soc_estimate().unwrap();
    let state = net.message("BMS_State").unwrap();
    let sensor_bit = state.signal("BmsFaultSensor").unwrap();
    let mut saw_bit_on_bus = false;
    while t <= last_sense + 500 * MS {
        let frames = run(&mut bms, &net, &mut t, 10, None);
        let age = t - STEP_PERIOD_NS - last_sense;
        if age <= 100 * MS {
            assert!(!bms.faults().sensor, "at {} ms", age / MS);
        } else {
            assert!(bms.faults().sensor, "at {} ms", age / MS);
        }
        if age <= 300 * MS {
            assert!(bms.dcl_a() > 100.0, "limits held in the grace time");
        } else {
            assert_eq!((bms.dcl_a(), bms.ccl_a()), (0.0, 0.0), "{}", age / MS);
        }
        for f in frames.iter().filter(|f| state.handle.matches(f)) {
            saw_bit_on_bus |= decode(f.payload(), sensor_bit) == 1.0;
        }
    }
    assert!(saw_bit_on_bus);
    // No integration without sensing: only the last current up to the 100 ms timeout
    // (10 A x 0.1 s = 1.9e-5 of SOC).
    assert!((bms.soc_estimate().unwrap() - soc_before).abs() < 2.5e-5);
    // Beyond the grace time the BMS cannot watch its cells: it trips, and opens the contactor
    // 300 ms later (it cannot see the current fall). Sensing back clears the sensor fault; the
    // contactor stays open (Fault, latched) and the limits stay 0.
    run(&mut bms, &net, &mut t, 200, None);
    assert_eq!(bms.contactor(), ContactorState::Fault);
    run(&mut bms, &net, &mut t, 20, Some((330.0, 0.0, 25.0)));
    assert!(!bms.faults().sensor);
    assert_eq!(bms.contactor(), ContactorState::Fault);
    assert_eq!((bms.dcl_a(), bms.ccl_a()), (0.0, 0.0));
}

#[test]
fn over_temperature_fault_after_its_persistence_zeroes_the_limits() {
    let net = Network::minibus().unwrap();
    let mut bms = Bms::new(BmsParams::default().with_initial_soc(0.5), &net).unwrap();
    let mut t = 0;
    run(&mut bms, &net, &mut t, 500, Some((330.0, 0.0, 65.0)));
    assert!(!bms.faults().over_temperature, "persistence is 1 s");
    run(&mut bms, &net, &mut t, 1000, Some((330.0, 0.0, 65.0)));
    assert!(bms.faults().over_temperature);
    assert_eq!((bms.dcl_a(), bms.ccl_a()), (0.0, 0.0));
    // Over-current: charging far above the CCL for more than 500 ms.
    let mut bms = Bms::new(BmsParams::default().with_initial_soc(0.9), &net).unwrap();
    let mut t = 0;
    run(&mut bms, &net, &mut t, 1200, Some((380.0, -100.0, 25.0)));
    assert!(bms.faults().over_current);
}

#[test]
fn every_frame_carries_a_valid_counter_and_checksum_at_its_rate() {
    let net = Network::minibus().unwrap();
    let mut bms = Bms::new(BmsParams::default().with_initial_soc(0.5), &net).unwrap();
    let mut t = 0;
    let frames = run(&mut bms, &net, &mut t, 2000, Some((330.0, -20.0, 25.0)));
    let count = |h: MessageHandle| frames.iter().filter(|f| h.matches(f)).count();
    let lim = net.message("BMS_Limits").unwrap();
    let st = net.message("BMS_State").unwrap();
    let cells = net.message("BMS_Cells").unwrap();
    assert_eq!(count(lim.handle), 100, "20 ms");
    assert_eq!(count(st.handle), 20, "100 ms");
    assert_eq!(count(cells.handle), 20, "100 ms");
    for m in [lim, st] {
        let p = m.protection.unwrap();
        let mut expected = 0u8;
        for f in frames.iter().filter(|f| m.handle.matches(f)) {
            assert!(checksum::verify(f.id, &f.data), "{}", m.name);
            assert_eq!(p.check(f.id, &f.data), (expected, true), "{}", m.name);
            expected = checksum::next_counter(expected);
        }
    }
    let s = frames.iter().rev().find(|f| st.handle.matches(f)).unwrap();
    let soc_pct = decode(s.payload(), st.signal("Soc").unwrap());
    assert!((soc_pct - 100.0 * bms.soc_estimate().unwrap()).abs() <= 0.25);
    assert_eq!(
        decode(s.payload(), st.signal("ContactorState").unwrap()),
        2.0
    );
    assert!((decode(s.payload(), st.signal("PackCurrent").unwrap()) + 20.0).abs() < 0.05);
    let c = frames
        .iter()
        .rev()
        .find(|f| cells.handle.matches(f))
        .unwrap();
    let vmin = decode(c.payload(), cells.signal("ModuleVoltageMin").unwrap());
    let vmax = decode(c.payload(), cells.signal("ModuleVoltageMax").unwrap());
    assert!(vmin < 330.0 / 25.0 && 330.0 / 25.0 < vmax && vmax - vmin < 0.1);
}
