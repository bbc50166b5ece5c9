//! Stop 27, found by review: a key cycle, tick by tick as the real-time runner drives it
//! (`CanRun::tick`), allocates nothing in the tick: the key-on swaps in copies of the devices'
//! power-on image made at set-up (it cloned the image in the key-on tick: 12 allocations). This
//! binary holds only this test (the allocator count is the process's).

use scenarios::can_runner::CanRun;
use scenarios::scenario::load;
use scenarios::tap::NoTap;

mod common;

#[test]
fn a_key_cycle_allocates_nothing_in_the_tick() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("library")
        .join("key_cycle.toml");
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
    assert_eq!(end, Some("drive finished"));
    assert_eq!(allocations, 0, "allocator calls over the key cycle");
    let out = run.finish("drive finished", Default::default(), &mut tap);
    let checks = &out.result.checks;
    assert!(checks.iter().all(|c| c.pass), "the run is the library's");
    assert!(
        checks
            .iter()
            .any(|c| c.name == "closed_again_as_at_the_first_key_on"),
        "it has its key-on"
    );
}
