//! Issue 4: the `step` of the MCU, BMS and ECU allocates nothing, on slices and on a virtual-bus
//! port through `step_on_transport` (counting allocator; this binary holds only this test so no
//! other thread allocates meanwhile).

use std::cell::RefCell;
use std::rc::Rc;

use io_adapters::bms::{Bms, BmsParams};
use io_adapters::bus::{BusConfig, VirtualBus, VirtualPort};
use io_adapters::dbc::{encode, Network};
use io_adapters::device::{step_on_transport, STEP_PERIOD_NS};
use io_adapters::ecu::{Ecu, EcuParams};
use io_adapters::mcu::{Mcu, McuParams};
use io_adapters::{CanFrame, Transport};

mod common;

#[test]
fn device_steps_allocate_nothing() {
    // Set-up: may allocate.
    let net = Network::minibus().unwrap();
    let motor_cmd = net.message("HCU_MotorCmd").unwrap();
    let engine_cmd = net.message("HCU_EngineCmd").unwrap();
    let sense = net.message("PLANT_PackSense").unwrap();
    let (mp, ep) = (
        motor_cmd.protection.unwrap(),
        engine_cmd.protection.unwrap(),
    );
    let torque = motor_cmd.signal("MotorTorqueCmd").unwrap();
    let enable = motor_cmd.signal("MotorEnableCmd").unwrap();
    let direction = motor_cmd.signal("MotorDirectionCmd").unwrap();
    let dis = motor_cmd.signal("McuDischargeCurrentLimit").unwrap();
    let eng_torque = engine_cmd.signal("EngineTorqueReq").unwrap();
    let (sv, si, st, sl) = (
        sense.signal("PackVoltageSensed").unwrap(),
        sense.signal("PackCurrentSensed").unwrap(),
        sense.signal("PackTempSensed").unwrap(),
        sense.signal("LinkVoltageSensed").unwrap(),
    );
    let mut mcu = Mcu::new(McuParams::default(), &net).unwrap();
    let mut ecu = Ecu::new(EcuParams::default(), &net).unwrap();
    let mut bms = Bms::new(BmsParams::default(), &net).unwrap();
    let bus = Rc::new(RefCell::new(VirtualBus::new(BusConfig::default())));
    let mut hcu_port = VirtualPort::attach(&bus, "HCU").unwrap();
    let mut mcu_port = VirtualPort::attach(&bus, "MCU").unwrap();
    let mut sent = 0u64;

    let ((), allocations) = common::allocations_during(|| {
        for k in 0..3000u64 {
            let now = k * STEP_PERIOD_NS;
            let counter = (k % 16) as u8;
            // Commands stop for a while in the middle: watchdog paths run too.
            let commands = !(1000..1100).contains(&k);
            let mut d = [0u8; 8];
            encode(&mut d, torque, (k % 480) as f64 - 240.0);
            encode(&mut d, enable, if k % 500 < 5 { 0.0 } else { 1.0 });
            encode(&mut d, direction, 1.0);
            encode(&mut d, dis, 200.0);
            mp.seal(motor_cmd.id(), &mut d, counter);
            if commands {
                hcu_port.send(&motor_cmd.handle.frame(&d)).unwrap();
            }
            bus.borrow_mut().advance(now + 1_000_000);
            mcu.set_measurements((k % 800) as f64, 320.0, 50.0, 90.0, 70.0);
            let _ = step_on_transport(&mut mcu, now, &mut mcu_port).unwrap();
            while hcu_port.try_recv().unwrap().is_some() {}

            let mut d = [0u8; 8];
            encode(&mut d, eng_torque, (k % 250) as f64);
            ep.seal(engine_cmd.id(), &mut d, counter);
            let mut corrupt = engine_cmd.handle.frame(&d);
            corrupt.data[7] ^= 0xFF;
            let rx = [engine_cmd.handle.frame(&d), corrupt];
            ecu.step(
                now,
                if commands { &rx } else { &[] },
                &mut |_f: CanFrame| sent += 1,
            );

            let mut d = [0u8; 8];
            encode(&mut d, sv, 330.0 - (k % 100) as f64);
            encode(&mut d, si, (k % 300) as f64 - 150.0);
            encode(&mut d, st, 25.0);
            // The link precharged: the BMS closes, then its protection trips it open.
            encode(&mut d, sl, 330.0 - (k % 100) as f64);
            let rx = [sense.handle.frame(&d)];
            bms.step(
                now,
                if commands { &rx } else { &[] },
                &mut |_f: CanFrame| sent += 1,
            );
        }
    });
    assert!(sent > 3000);
    assert!(
        bms.trip().is_some_and(|t| t.opened_ns.is_some()),
        "the trip paths ran"
    );
    assert!(mcu.command_guard().accepted() > 2000);
    assert_eq!(allocations, 0, "allocations in the device steps");
}
