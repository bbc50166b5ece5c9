//! Guards issues 3 and 6: a whole CAN-loop scenario run, tick by tick as the real-time runner
//! drives it (`CanRun::tick`), allocates nothing in the tick after warm-up, with a babbling node
//! that doubles the bus traffic (this binary holds only this test). The `can.log` text used to
//! grow in the tick and, past its reserve (40 bytes a tick), reallocate and copy megabytes inside
//! a 1 ms tick; it is now written by a thread (`scenarios::run_logs`).

use scenarios::can_runner::CanRun;
use scenarios::scenario::load;
use scenarios::tap::NoTap;

mod common;

#[test]
fn a_whole_babbling_can_loop_run_allocates_nothing_in_the_tick() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("library")
        .join("babbling_node.toml");
    let s = load(&path).expect("the library scenario loads");
    let mut run = CanRun::new(&s, Default::default()).unwrap();
    let mut tap = NoTap;
    run.start(&mut tap);
    const WARM_UP: u64 = 2_000;
    for k in 0..WARM_UP {
        assert!(run.tick(k, &mut tap, None).is_none());
    }
    let max_ticks = run.max_ticks;
    let (end, allocations) = common::allocations_during(|| {
        (WARM_UP..max_ticks).find_map(|k| run.tick(k, &mut tap, None))
    });
    assert_eq!(end, None, "the run goes to its time bound");
    assert_eq!(
        allocations,
        0,
        "allocator calls in {} ticks",
        max_ticks - WARM_UP
    );
    let out = run.finish("time", Default::default(), &mut tap);
    // The log is complete: more than the old 40-bytes-a-tick reserve.
    assert!(
        out.can_log.len() as u64 > 40 * max_ticks,
        "{}",
        out.can_log.len()
    );
}
