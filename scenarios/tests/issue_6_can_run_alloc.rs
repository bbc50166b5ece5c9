//! Guards issues 3 and 6: a whole CAN-loop scenario run, tick by tick as the real-time runner
//! drives it (`CanRun::tick`), allocates nothing in the tick after warm-up, with a babbling node
//! that doubles the bus traffic, and over a key cycle (the allocator counts each thread's own
//! calls, so the tests do not see each other's). The `can.log` text used to grow in the tick
//! and, past its reserve (40 bytes a tick), reallocate and copy megabytes inside a 1 ms tick;
//! it is now written by a thread (`scenarios::run_logs`).

use scenarios::can_runner::CanRun;
use scenarios::runner::RunOutput;
use scenarios::scenario::load;
use scenarios::tap::NoTap;

mod common;

/// Runs the library scenario `name` tick by tick: how it ended, the allocations after a warm-up
/// of 2 s, its ticks, and its output.
fn allocations_after_warm_up(name: &str) -> (Option<&'static str>, u64, u64, RunOutput) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("library")
        .join(format!("{name}.toml"));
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
    let out = run.finish(end.unwrap_or("time"), Default::default(), &mut tap);
    (end, allocations, max_ticks, out)
}

#[test]
fn a_whole_babbling_can_loop_run_allocates_nothing_in_the_tick() {
    let (end, allocations, max_ticks, out) = allocations_after_warm_up("babbling_node");
    assert_eq!(end, None, "the run goes to its time bound");
    assert_eq!(allocations, 0, "allocator calls in {max_ticks} ticks");
    // The log is complete: more than the old 40-bytes-a-tick reserve.
    assert!(
        out.can_log.len() as u64 > 40 * max_ticks,
        "{}",
        out.can_log.len()
    );
}

/// Stop 27, found by review: the key-on swaps in copies of the devices' power-on image made at
/// set-up (it cloned the image in the key-on tick: 12 allocations).
#[test]
fn a_key_cycle_allocates_nothing_in_the_tick() {
    let (end, allocations, _, out) = allocations_after_warm_up("key_cycle");
    assert_eq!(end, Some("drive finished"));
    assert_eq!(allocations, 0, "allocator calls over the key cycle");
    let checks = &out.result.checks;
    assert!(checks.iter().all(|c| c.pass), "the run is the library's");
    assert!(
        checks
            .iter()
            .any(|c| c.name == "closed_again_as_at_the_first_key_on"),
        "it has its key-on"
    );
}
