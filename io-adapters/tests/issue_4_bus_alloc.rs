//! Issue 4: queue, advance, receive and the DBC codec allocate nothing (counting allocator;
//! this binary holds only this test so no other thread allocates meanwhile).

use io_adapters::bus::{BusConfig, VirtualBus};
use io_adapters::dbc::{checksum, decode, encode, Network};
use io_adapters::CanFrame;

mod common;

#[test]
fn tick_path_allocates_nothing() {
    // Set-up: may allocate.
    let net = Network::minibus().unwrap();
    let cmd = net.message("HCU_MotorCmd").unwrap();
    let torque = cmd.signal("MotorTorqueCmd").unwrap();
    let protection = cmd.protection.unwrap();
    let handle = cmd.handle;
    let mut bus = VirtualBus::new(BusConfig::default());
    let hcu = bus.attach("HCU").unwrap();
    let mcu = bus.attach("MCU").unwrap();
    let bms = bus.attach("BMS").unwrap();
    let flood = CanFrame::standard(0x001, &[0; 8]);

    let mut received = 0u64;
    let ((), allocations) = common::allocations_during(|| {
        for k in 0..5000u64 {
            let mut data = [0u8; 8];
            encode(&mut data, torque, (k % 600) as f64 - 300.0);
            protection.seal(handle.id, &mut data, (k % 16) as u8);
            let _ = bus.queue(hcu, &handle.frame(&data));
            if k % 7 == 0 {
                for _ in 0..40 {
                    let _ = bus.queue(bms, &flood); // overflows on purpose
                }
            }
            if k == 2000 {
                bus.inject_tx_errors(bms, 40).unwrap(); // through bus-off and recovery
            }
            bus.advance((k + 1) * 1_000_000);
            while let Some(f) = bus.receive(mcu).unwrap() {
                if handle.matches(&f.frame) {
                    assert!(checksum::verify(f.frame.id, &f.frame.data));
                    let _ = decode(f.frame.payload(), torque);
                    let _ = net.message_for_frame(&f.frame);
                }
                received += 1;
            }
            while bus.receive(hcu).unwrap().is_some() {}
        }
    });
    assert!(received > 1000);
    assert!(bus.stats(bms).unwrap().tx_overflow > 0);
    assert_eq!(bus.stats(bms).unwrap().bus_off_count, 1);
    assert_eq!(allocations, 0, "allocations in the tick path");
}
