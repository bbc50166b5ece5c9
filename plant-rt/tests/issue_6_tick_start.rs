//! Issue 6: a real-time run hands each tick's start (deadline, wake-up time, overruns so far) to
//! the world through `ExecutiveBuilder::on_tick_start`, before the tick's tasks; lockstep runs
//! never call it. A task busy-waits 3 ms on tick 10 so that overruns are logically forced; no
//! wall-clock duration is asserted.

use plant_rt::executive::{
    monotonic_ns, Clock, ExecutiveBuilder, OverrunPolicy, RtConfig, Task, TickStart,
};

#[derive(Default)]
struct World {
    starts: Vec<TickStart>,
    ticks: Vec<u64>,
}

struct Rec;

impl Task<World> for Rec {
    fn name(&self) -> &str {
        "rec"
    }
    fn step(&mut self, tick: u64, w: &mut World) {
        w.ticks.push(tick);
        if tick == 10 {
            let t0 = monotonic_ns();
            while monotonic_ns() - t0 < 3_000_000 {
                std::hint::spin_loop();
            }
        }
    }
}

fn record(w: &mut World, s: TickStart) {
    w.starts.push(s);
}

fn run(clock: Clock) -> World {
    let mut exec = ExecutiveBuilder::new(World {
        starts: Vec::with_capacity(64),
        ticks: Vec::with_capacity(64),
    })
    .clock(clock)
    .overrun_policy(OverrunPolicy::Skip)
    .end_tick(40)
    .task(Rec)
    .on_tick_start(record)
    .build()
    .unwrap();
    let summary = exec.run().unwrap();
    let w = exec.into_world();
    if let Some(last) = w.starts.last() {
        // Overruns counted after the last tick that ran are those of a late wake-up whose
        // skipped ticks reached the end tick (`Skip` counts one overrun per skipped tick): on a
        // loaded machine, the final tick's window can pass too.
        assert_eq!(
            summary.overruns - last.overruns,
            summary.ticks_skipped - last.ticks_skipped,
            "{last:?}, {summary:?}"
        );
    }
    w
}

#[test]
fn real_time_ticks_report_their_start_before_the_tasks_run() {
    let w = run(Clock::RealTime(RtConfig::default()));
    let ticks: Vec<u64> = w.starts.iter().map(|s| s.tick).collect();
    assert_eq!(ticks, w.ticks, "one start per tick that ran, in order");
    for s in &w.starts {
        assert!(s.wake_ns >= s.due_ns, "{s:?}");
    }
    // Tick 10 took 3 ms: the next tick's window passed, so an overrun is counted after it.
    let after = w
        .starts
        .iter()
        .find(|s| s.tick > 10)
        .expect("ticks after 10");
    assert!(after.overruns >= 1, "{after:?}");
    let mut prev = 0;
    for s in &w.starts {
        assert!(s.overruns >= prev, "overruns never decrease");
        prev = s.overruns;
    }
}

#[test]
fn lockstep_runs_never_call_the_hook() {
    let w = run(Clock::Lockstep);
    assert!(w.starts.is_empty());
    assert_eq!(w.ticks.len(), 40);
}
