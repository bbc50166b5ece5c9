//! Issue 4: every signal of every message of the project DBC survives encode -> decode over its
//! whole range, and encoding one signal never disturbs the others.

use io_adapters::dbc::{decode, encode, Clamp, Network};

#[test]
fn every_signal_round_trips_over_its_range() {
    let net = Network::minibus().expect("project DBC loads");
    assert_eq!(net.messages().len(), 13);
    let mut checked = 0;
    for msg in net.messages() {
        for sig in &msg.signals {
            let h = sig.handle;
            let (lo, hi) = (sig.min_physical, sig.max_physical);
            assert!(lo < hi, "{}.{} has an empty range", msg.name, sig.name);
            let half_step = sig.factor.abs() / 2.0 + 1e-9;
            let mut values = vec![lo, hi];
            for k in 1..20 {
                values.push(lo + (hi - lo) * f64::from(k) / 20.0);
            }
            values.push(lo + sig.factor.abs() * 0.4); // rounds down to min
            values.push(hi - sig.factor.abs() * 0.4); // rounds up to max
            if lo < 0.0 && hi > 0.0 {
                values.push(0.0);
            }
            for &v in &values {
                let mut data = [0u8; 8];
                let clamp = encode(&mut data, h, v);
                assert_eq!(clamp, Clamp::None, "{}.{} = {v}", msg.name, sig.name);
                let back = decode(&data[..usize::from(msg.dlc())], h);
                assert!(
                    (back - v).abs() <= half_step,
                    "{}.{}: encoded {v}, decoded {back}",
                    msg.name,
                    sig.name
                );
                // Only this signal's bits are set: every other signal still reads raw zero.
                for other in msg.signals.iter().filter(|o| o.name != sig.name) {
                    assert_eq!(
                        decode(&data, other.handle),
                        decode(&[0u8; 8], other.handle),
                        "{}.{} overlaps {}",
                        msg.name,
                        sig.name,
                        other.name
                    );
                }
            }
            checked += 1;
        }
    }
    assert!(checked > 60, "only {checked} signals checked");
}

#[test]
fn out_of_range_values_are_clamped_and_reported() {
    let net = Network::minibus().unwrap();
    for msg in net.messages() {
        for sig in &msg.signals {
            let mut data = [0u8; 8];
            let span = sig.max_physical - sig.min_physical;
            assert_eq!(
                encode(&mut data, sig.handle, sig.max_physical + span),
                Clamp::High
            );
            assert!((decode(&data, sig.handle) - sig.max_physical).abs() <= sig.factor.abs() / 2.0);
            assert_eq!(
                encode(&mut data, sig.handle, sig.min_physical - span),
                Clamp::Low
            );
            assert!((decode(&data, sig.handle) - sig.min_physical).abs() <= sig.factor.abs() / 2.0);
        }
    }
}

#[test]
fn ranges_cover_the_physics() {
    let net = Network::minibus().unwrap();
    let range = |m: &str, s: &str| {
        let i = net.message(m).unwrap().signal_info(s).unwrap().clone();
        (i.min_physical, i.max_physical, i.unit)
    };
    // Motor 240 Nm peak, engine 269 Nm, pack 275..400 V and -165..125 A on NEDC.
    assert_eq!(
        range("HCU_MotorCmd", "MotorTorqueCmd"),
        (-300.0, 300.0, "Nm".into())
    );
    assert_eq!(
        range("MCU_Status", "MotorSpeed"),
        (-10000.0, 10000.0, "rpm".into())
    );
    assert_eq!(
        range("ECU_Status", "EngineSpeed"),
        (0.0, 5000.0, "rpm".into())
    );
    assert_eq!(
        range("PLANT_PackSense", "PackVoltageSensed"),
        (0.0, 500.0, "V".into())
    );
    assert_eq!(
        range("BMS_State", "PackCurrent"),
        (-400.0, 400.0, "A".into())
    );
    assert_eq!(
        range("HCU_DrivelineCmd", "FrictionBrakeTorqueCmd"),
        (0.0, 30000.0, "Nm".into())
    );
    // Every cyclic message has a cycle time, every signal a receiver.
    for m in net.messages() {
        assert!(
            m.cycle_time_ms.is_some(),
            "{} has no GenMsgCycleTime",
            m.name
        );
        assert!(!m.sender.is_empty());
        for s in &m.signals {
            assert!(
                !s.receivers.is_empty(),
                "{}.{} has no receiver",
                m.name,
                s.name
            );
        }
    }
}
