//! Issue 4: the emulated ECU turns valid HCU_EngineCmd frames into the engine command, keeps
//! idling with zero torque request when the command goes stale, and reports ECU_Status.

use io_adapters::dbc::{checksum, decode, encode, Network};
use io_adapters::device::STEP_PERIOD_NS;
use io_adapters::ecu::{Ecu, EcuParams};
use io_adapters::CanFrame;
use plant_rt::engine::EngineState;

const MS: u64 = 1_000_000;
const START: u8 = 1;
const STOP: u8 = 2;
const NO_REQUEST: u8 = 0;

fn cmd(net: &Network, torque_nm: f64, start_stop: u8, counter: u8) -> CanFrame {
    let m = net.message("HCU_EngineCmd").unwrap();
    let mut d = [0u8; 8];
    encode(&mut d, m.signal("EngineTorqueReq").unwrap(), torque_nm);
    encode(
        &mut d,
        m.signal("EngineStartStopReq").unwrap(),
        f64::from(start_stop),
    );
    m.protection.unwrap().seal(m.id(), &mut d, counter);
    m.handle.frame(&d)
}

#[test]
fn start_torque_and_stop_requests_reach_the_engine_command() {
    let net = Network::minibus().unwrap();
    let mut ecu = Ecu::new(EcuParams::default(), &net).unwrap();
    assert!(!ecu.engine_command().run);
    ecu.step(0, &[cmd(&net, 120.0, START, 0)], &mut |_| {});
    let c = ecu.engine_command();
    assert!(c.run && (c.torque_nm - 120.0).abs() < 0.05);
    ecu.step(10 * MS, &[cmd(&net, 80.0, NO_REQUEST, 1)], &mut |_| {});
    let c = ecu.engine_command();
    assert!(c.run, "NoRequest keeps the engine running");
    assert!((c.torque_nm - 80.0).abs() < 0.05);
    ecu.step(20 * MS, &[cmd(&net, 80.0, STOP, 2)], &mut |_| {});
    assert!(!ecu.engine_command().run);
    ecu.step(30 * MS, &[cmd(&net, 0.0, NO_REQUEST, 3)], &mut |_| {});
    assert!(!ecu.engine_command().run, "NoRequest keeps it stopped");
}

#[test]
fn rejects_bad_checksum_and_counter() {
    let net = Network::minibus().unwrap();
    let mut ecu = Ecu::new(EcuParams::default(), &net).unwrap();
    ecu.step(0, &[cmd(&net, 100.0, START, 5)], &mut |_| {});
    let mut bad = cmd(&net, 200.0, NO_REQUEST, 6);
    bad.data[0] ^= 1;
    ecu.step(10 * MS, &[bad], &mut |_| {});
    assert!((ecu.engine_command().torque_nm - 100.0).abs() < 0.05);
    ecu.step(20 * MS, &[cmd(&net, 200.0, STOP, 5)], &mut |_| {});
    assert!(
        ecu.engine_command().run,
        "a repeated counter must not stop it"
    );
    assert_eq!(ecu.command_guard().rejected_checksum(), 1);
    assert_eq!(ecu.command_guard().rejected_counter(), 1);
    ecu.step(30 * MS, &[cmd(&net, 200.0, NO_REQUEST, 6)], &mut |_| {});
    assert!((ecu.engine_command().torque_nm - 200.0).abs() < 0.05);
}

#[test]
fn stale_command_zeroes_the_torque_request_and_keeps_idling() {
    let net = Network::minibus().unwrap();
    let mut ecu = Ecu::new(EcuParams::default(), &net).unwrap();
    let mut counter = 0;
    let mut t = 0;
    for _ in 0..10 {
        ecu.step(t, &[cmd(&net, 150.0, START, counter)], &mut |_| {});
        counter = checksum::next_counter(counter);
        t += STEP_PERIOD_NS;
    }
    let last = t - STEP_PERIOD_NS;
    while t <= last + 100 * MS {
        ecu.step(t, &[], &mut |_| {});
        let c = ecu.engine_command();
        assert!(c.run, "keeps running");
        if t - last <= 50 * MS {
            assert!((c.torque_nm - 150.0).abs() < 0.05 && !ecu.command_timed_out());
        } else {
            assert_eq!(c.torque_nm, 0.0, "{} ms", (t - last) / MS);
            assert!(ecu.command_timed_out());
        }
        t += STEP_PERIOD_NS;
    }
    // Not latched: the next valid command is used at once.
    ecu.step(t, &[cmd(&net, 90.0, NO_REQUEST, counter)], &mut |_| {});
    assert!((ecu.engine_command().torque_nm - 90.0).abs() < 0.05);
    assert!(!ecu.command_timed_out());
}

#[test]
fn reports_the_engine_measurements_every_10_ms() {
    let net = Network::minibus().unwrap();
    let st = net.message("ECU_Status").unwrap();
    let mut ecu = Ecu::new(EcuParams::default(), &net).unwrap();
    let w = 2000.0 * std::f64::consts::PI / 30.0;
    ecu.set_measurements(w, 180.5, 0.0072, EngineState::Running);
    let mut frames = Vec::new();
    for k in 0..50u64 {
        ecu.step(k * STEP_PERIOD_NS, &[], &mut |f| frames.push(f));
    }
    assert_eq!(frames.len(), 50);
    assert!(frames.iter().all(|f| st.handle.matches(f)));
    let d = frames[49].payload();
    assert!((decode(d, st.signal("EngineSpeed").unwrap()) - 2000.0).abs() < 0.25);
    assert!((decode(d, st.signal("EngineTorqueActual").unwrap()) - 180.5).abs() < 0.05);
    assert!((decode(d, st.signal("EngineFuelRate").unwrap()) - 7.2).abs() < 0.001);
    assert_eq!(decode(d, st.signal("EngineState").unwrap()), 2.0);
    ecu.set_measurements(30.0, 40.0, 0.0, EngineState::Cranking);
    ecu.step(50 * STEP_PERIOD_NS, &[], &mut |f| frames.push(f));
    assert_eq!(
        decode(frames[50].payload(), st.signal("EngineState").unwrap()),
        1.0
    );
}

/// Stop 27. Keyed off, the ECU stops the engine at once, even with the HCU still asking for it
/// to run with torque, reports for its 500 ms after-run and then sleeps (sends nothing).
#[test]
fn keyed_off_the_engine_stops_and_the_ecu_sleeps_after_its_after_run() {
    let net = Network::minibus().unwrap();
    let mut ecu = Ecu::new(EcuParams::default(), &net).unwrap();
    ecu.step(0, &[cmd(&net, 120.0, START, 0)], &mut |_| {});
    assert!(ecu.engine_command().run);
    ecu.set_ignition(false);
    let mut counter = 1;
    let mut t = STEP_PERIOD_NS;
    let mut last_sent = None;
    while t <= 800 * MS {
        let mut sent = 0;
        ecu.step(t, &[cmd(&net, 120.0, START, counter)], &mut |_| sent += 1);
        counter = checksum::next_counter(counter);
        let c = ecu.engine_command();
        assert!(!c.run && c.torque_nm == 0.0, "{} ms: no injection", t / MS);
        if sent > 0 {
            last_sent = Some(t);
        }
        t += STEP_PERIOD_NS;
    }
    assert!(ecu.asleep());
    assert_eq!(
        last_sent.map(|t| t / MS),
        Some(500),
        "the last ECU_Status 490 ms after the first step that saw the key off (10 ms)"
    );
}
