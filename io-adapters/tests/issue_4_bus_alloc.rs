//! Issue 4: queue, advance, receive and the DBC codec allocate nothing (counting allocator;
//! this binary holds only this test so no other thread allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use io_adapters::bus::{BusConfig, VirtualBus};
use io_adapters::dbc::{checksum, decode, encode, Network};
use io_adapters::CanFrame;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only this thread's allocations count: the test harness's main thread may still allocate
    // (its own bookkeeping) while the test runs, which made the count flaky under load.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count_here() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_here();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_here();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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

    COUNTING.with(|c| c.set(true));
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let mut received = 0u64;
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
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(false));
    assert!(received > 1000);
    assert!(bus.stats(bms).unwrap().tx_overflow > 0);
    assert_eq!(bus.stats(bms).unwrap().bus_off_count, 1);
    assert_eq!(after - before, 0, "allocations in the tick path");
}
