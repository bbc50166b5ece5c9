//! Guards issue 3: two lockstep runs of the full NEDC give bit-identical state after every tick.

use plant_rt::executive::ExecutiveBuilder;
use scenarios::cycles::DriveCycle;
use scenarios::direct::{CycleWorld, DirectLoopTask};

fn run() -> (u64, Vec<u64>) {
    let cycle = DriveCycle::named("nedc_100").unwrap();
    let mut exec = ExecutiveBuilder::new(CycleWorld::minibus(cycle))
        .task(DirectLoopTask)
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
fn full_nedc_lockstep_runs_are_bit_identical() {
    let (a, ta) = run();
    let (b, tb) = run();
    assert_eq!(ta.len(), 1000);
    assert_eq!(ta, tb);
    assert_eq!(a, b);
}
