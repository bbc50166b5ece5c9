//! Issue 3: each overrun policy does what it says. A task busy-waits 3 ms on the first tick it
//! runs from tick 10 on (tick 10 unless the machine made the run skip it) of a short real-time
//! run with 1 ms ticks, so that tick `s` ends at least 3 ms after its deadline and ticks `s + 1`
//! and `s + 2` cannot start inside their windows: that much is logically forced. Nothing else
//! about wall time is asserted (a busy machine may add overruns of its own).

use plant_rt::executive::{
    monotonic_ns, Clock, ExecError, ExecutiveBuilder, OverrunPolicy, RtConfig, RunSummary,
    StopReason, Task,
};

const TICKS: u64 = 100;
const SLOW_TICK: u64 = 10;
const BUSY_NS: u64 = 3_000_000;

struct World {
    seen: Vec<u64>,
    slow_tick: Option<u64>,
    stopped: bool,
}

/// Records every tick it runs on; marks the world at `stop`.
struct Recorder;

impl Task<World> for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }
    fn step(&mut self, tick: u64, w: &mut World) {
        w.seen.push(tick);
    }
    fn stop(&mut self, w: &mut World) {
        w.stopped = true;
    }
}

/// Busy-waits `BUSY_NS` on the first tick it runs from `SLOW_TICK` on.
struct Slow;

impl Task<World> for Slow {
    fn name(&self) -> &str {
        "slow"
    }
    fn step(&mut self, tick: u64, w: &mut World) {
        if tick >= SLOW_TICK && w.slow_tick.is_none() {
            w.slow_tick = Some(tick);
            let t0 = monotonic_ns();
            while monotonic_ns() - t0 < BUSY_NS {
                std::hint::spin_loop();
            }
        }
    }
}

fn run(clock: Clock, policy: OverrunPolicy) -> (Result<RunSummary, ExecError>, World) {
    let mut exec = ExecutiveBuilder::new(World {
        seen: Vec::with_capacity(TICKS as usize),
        slow_tick: None,
        stopped: false,
    })
    .clock(clock)
    .overrun_policy(policy)
    .end_tick(TICKS)
    .task(Recorder)
    .task(Slow)
    .build()
    .unwrap();
    let result = exec.run();
    (result, exec.into_world())
}

fn realtime() -> Clock {
    Clock::RealTime(RtConfig::default())
}

/// The slow tick, which must have run.
fn slow_tick(w: &World) -> u64 {
    w.slow_tick.expect("the slow task ran")
}

fn assert_forced_timing(s: &RunSummary, w: &World) {
    // The slow tick executed for at least 3 ms; the next tick woke at least 2 ms late.
    assert!(s.exec.max_ns >= BUSY_NS, "exec max {} ns", s.exec.max_ns);
    let latency = s.wake_latency.expect("real-time runs time the wake-up");
    assert!(
        latency.max_ns >= 2_000_000,
        "latency max {} ns",
        latency.max_ns
    );
    assert!(s.first_overrun_tick.unwrap() <= slow_tick(w) + 1);
}

#[test]
fn skip_drops_the_missed_ticks_and_keeps_wall_time() {
    let (result, w) = run(realtime(), OverrunPolicy::Skip);
    let s = result.unwrap();
    assert_eq!(s.stop_reason, StopReason::EndTick);
    let slow = slow_tick(&w);
    assert!(!w.seen.contains(&(slow + 1)) && !w.seen.contains(&(slow + 2)));
    assert!(w.seen.windows(2).all(|p| p[0] < p[1]), "ticks out of order");
    assert_eq!(w.seen.len() as u64, s.ticks_run);
    assert_eq!(s.ticks_run + s.ticks_skipped, TICKS);
    assert!(s.ticks_skipped >= 2);
    assert_eq!(
        s.overruns, s.ticks_skipped,
        "each dropped tick is one overrun"
    );
    assert_forced_timing(&s, &w);
    assert!(w.stopped);
}

#[test]
fn catch_up_runs_every_tick_back_to_back() {
    let (result, w) = run(realtime(), OverrunPolicy::CatchUp);
    let s = result.unwrap();
    assert_eq!(s.stop_reason, StopReason::EndTick);
    assert_eq!(w.seen, (0..TICKS).collect::<Vec<_>>());
    assert_eq!(s.ticks_run, TICKS);
    assert_eq!(s.ticks_skipped, 0);
    assert_eq!(w.slow_tick, Some(SLOW_TICK));
    assert!(
        s.overruns >= 2,
        "ticks 11 and 12 both start late: {}",
        s.overruns
    );
    assert_forced_timing(&s, &w);
}

#[test]
fn halt_after_zero_stops_with_an_error_naming_the_tick() {
    let (result, w) = run(realtime(), OverrunPolicy::HaltAfter(0));
    let Err(err) = result else {
        panic!("tick {} must overrun and halt the run", SLOW_TICK + 1)
    };
    let message = err.to_string();
    let ExecError::OverrunLimit {
        tick,
        overruns,
        limit,
        summary,
        ..
    } = err
    else {
        panic!("expected OverrunLimit, got {message}")
    };
    if let Some(slow) = w.slow_tick {
        assert!(
            tick <= slow + 1,
            "tick {} cannot start in time; halted at {tick}",
            slow + 1
        );
    }
    assert_eq!(limit, 0);
    assert!(overruns >= 1);
    assert!(message.contains(&format!("tick {tick}")), "{message}");
    // Everything before the named tick ran, nothing after it.
    assert_eq!(w.seen, (0..tick).collect::<Vec<_>>());
    assert_eq!(summary.stop_reason, StopReason::OverrunLimit);
    assert_eq!(summary.first_overrun_tick, Some(tick));
    assert!(w.stopped, "tasks are stopped after a halt too");
}

#[test]
fn halt_after_a_high_limit_behaves_like_skip() {
    let (result, w) = run(realtime(), OverrunPolicy::HaltAfter(1000));
    let s = result.unwrap();
    assert!(!w.seen.contains(&(slow_tick(&w) + 1)));
    assert_eq!(s.ticks_run + s.ticks_skipped, TICKS);
    assert!(s.overruns >= 2);
}

#[test]
fn lockstep_never_overruns() {
    let (result, w) = run(Clock::Lockstep, OverrunPolicy::HaltAfter(0));
    let s = result.unwrap();
    assert_eq!(w.seen, (0..TICKS).collect::<Vec<_>>());
    assert_eq!((s.overruns, s.ticks_skipped), (0, 0));
    assert!(s.wake_latency.is_none());
    assert!(s.exec.max_ns >= BUSY_NS);
}
