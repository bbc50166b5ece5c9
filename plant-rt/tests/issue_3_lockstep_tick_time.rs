//! Issue 3: lockstep ticks are timed on the time-stamp counter where it qualifies, and their
//! execution times come out in nanoseconds at the rate measured over the run. Each tick of the
//! run below spins until CLOCK_MONOTONIC has moved 200 us, so every tick lasts at least that,
//! and the ticks together last at most the run: bounds that follow from the definitions, not
//! from how fast the machine is. A count left unconverted (about 3 counts per ns) or a wrong
//! rate fails one of them.

use plant_rt::executive::{monotonic_ns, Clock, ExecutiveBuilder, Task};

const SPIN_NS: u64 = 200_000;
const TICKS: u64 = 50;

struct Spin;

impl Task<()> for Spin {
    fn name(&self) -> &str {
        "spin"
    }
    fn step(&mut self, _tick: u64, _w: &mut ()) {
        let t0 = monotonic_ns();
        while monotonic_ns() - t0 < SPIN_NS {
            std::hint::spin_loop();
        }
    }
}

#[test]
fn lockstep_tick_times_are_nanoseconds_between_the_spin_and_the_run() {
    let mut exec = ExecutiveBuilder::new(())
        .clock(Clock::Lockstep)
        .end_tick(TICKS)
        .task(Spin)
        .build()
        .unwrap();
    let run_start_ns = monotonic_ns();
    exec.run().unwrap();
    let run_ns = monotonic_ns() - run_start_ns;
    let exec_ns = exec.stats().exec_ns();
    assert_eq!(exec_ns.len(), TICKS);
    // Every tick spun 200 us; the histogram's 0.1 % resolution and the rate's 1e-4 allow
    // 0.2 % below it.
    let min_ns = exec_ns.min();
    assert!(
        min_ns as f64 >= SPIN_NS as f64 * 0.998,
        "the shortest tick took {min_ns} ns, its task spun {SPIN_NS} ns"
    );
    // At least half the ticks last the median or more, and all of them fit in the run.
    let p50_ns = exec_ns.value_at_quantile(0.5);
    assert!(
        (p50_ns * TICKS / 2) as f64 <= run_ns as f64 * 1.002,
        "median tick {p50_ns} ns in a run of {run_ns} ns for {TICKS} ticks"
    );
}
