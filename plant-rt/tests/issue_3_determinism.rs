//! Issue 3: two lockstep runs of the same inputs are bit-identical, tick by tick; and the
//! real-time clock runs the very same tick code (same bits when no tick is skipped).

mod common;

use common::{synth_tasks, SynthWorld};
use plant_rt::executive::{Clock, ExecutiveBuilder, OverrunPolicy, RtConfig, RunSummary};

const TICKS: u64 = 120_000; // two minutes of sim time

fn lockstep_run(gain: f64, ticks: u64) -> (Vec<u64>, RunSummary, SynthWorld) {
    let mut exec = ExecutiveBuilder::new(SynthWorld::new(gain))
        .tasks(synth_tasks())
        .end_tick(ticks)
        .hash_each_tick(ticks as usize)
        .build()
        .unwrap();
    let summary = exec.run().unwrap();
    let hashes = exec.tick_hashes().to_vec();
    (hashes, summary, exec.into_world())
}

fn first_difference(a: &[u64], b: &[u64]) -> Option<usize> {
    a.iter().zip(b).position(|(x, y)| x != y)
}

#[test]
fn two_lockstep_runs_hash_identically_every_tick() {
    let (a, sa, wa) = lockstep_run(1.0, TICKS);
    let (b, sb, _) = lockstep_run(1.0, TICKS);
    assert_eq!(a.len(), TICKS as usize);
    assert_eq!(
        first_difference(&a, &b),
        None,
        "lockstep runs diverged at this tick"
    );
    assert_eq!(a, b);
    assert!(sa.state_hash.is_some());
    assert_eq!(sa.state_hash, sb.state_hash);
    // The workload is nontrivial: the vehicle moved, frames went through the ring.
    assert!(
        wa.pos_m > 100.0,
        "synthetic vehicle barely moved: {}",
        wa.pos_m
    );
    assert_eq!(wa.frames_sent, TICKS / 10);
    assert!(wa.frames_received > 0);
}

#[test]
fn one_ulp_of_input_changes_the_hashes() {
    // Guards the guard: the hash must see a one-ulp change of an input.
    let (a, sa, _) = lockstep_run(1.0, 20_000);
    let (b, sb, _) = lockstep_run(f64::from_bits(1.0f64.to_bits() + 1), 20_000);
    assert!(first_difference(&a, &b).is_some());
    assert_ne!(sa.state_hash, sb.state_hash);
}

#[test]
fn realtime_catch_up_run_matches_lockstep_bit_for_bit() {
    // 400 ticks of 250 µs: 0.1 s of wall time. Catch-up runs every tick, so the tick sequence,
    // and therefore every tick's state, must equal the lockstep run's.
    let ticks = 400;
    let (lockstep, ls, _) = lockstep_run(1.0, ticks);
    let mut exec = ExecutiveBuilder::new(SynthWorld::new(1.0))
        .tasks(synth_tasks())
        .tick_ns(250_000)
        .clock(Clock::RealTime(RtConfig::default()))
        .overrun_policy(OverrunPolicy::CatchUp)
        .end_tick(ticks)
        .hash_each_tick(ticks as usize)
        .build()
        .unwrap();
    let rt = exec.run().unwrap();
    assert_eq!(rt.ticks_run, ticks);
    assert_eq!(first_difference(exec.tick_hashes(), &lockstep), None);
    assert_eq!(exec.tick_hashes(), &lockstep[..]);
    assert_eq!(rt.state_hash, ls.state_hash);
}
