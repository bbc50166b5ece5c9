//! Guards issue 4: two lockstep runs of the CAN loop over the full NEDC give bit-identical state
//! after every tick.

use plant_rt::executive::ExecutiveBuilder;
use scenarios::can_loop::{CanCycleWorld, CanLoopTask};
use scenarios::cycles::DriveCycle;

fn run() -> (u64, Vec<u64>) {
    let cycle = DriveCycle::named("nedc_100").unwrap();
    let mut exec = ExecutiveBuilder::new(CanCycleWorld::minibus(cycle))
        .tasks(CanLoopTask::all())
        .end_tick(1_180_000)
        .hash_each_tick(1000)
        .build()
        .unwrap();
    let summary = exec.run().unwrap();
    (
        summary.state_hash.expect("hashing on"),
        exec.tick_hashes().to_vec(),
    )
}

#[test]
fn full_nedc_can_loop_lockstep_runs_are_bit_identical() {
    let ((a, ta), (b, tb)) = std::thread::scope(|s| {
        let h = s.spawn(run);
        let b = run();
        (h.join().unwrap(), b)
    });
    assert_eq!(ta.len(), 1000);
    assert_eq!(ta, tb);
    assert_eq!(a, b);
}
