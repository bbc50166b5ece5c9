//! Issue 3: per-window timing figures of a real-time run (`RtConfig::timing_window_ms`). A task
//! busy-waits 3 ms on tick 10 of a 100-tick run of 1 ms ticks, so ticks 11 and 12 are logically
//! forced to start late; the windows must put those overruns in the window of ticks 10..20 and
//! add up to the run's totals. Nothing else about wall time is asserted.

use plant_rt::executive::{
    monotonic_ns, Clock, ExecError, ExecutiveBuilder, OverrunPolicy, RtConfig, RunSummary, Task,
};

const TICKS: u64 = 100;
const SLOW_TICK: u64 = 10;
const BUSY_NS: u64 = 3_000_000;

/// Busy-waits `BUSY_NS` on the first tick it runs from `SLOW_TICK` on.
struct Slow {
    done: bool,
}

impl Task<()> for Slow {
    fn name(&self) -> &str {
        "slow"
    }
    fn step(&mut self, tick: u64, _w: &mut ()) {
        if tick >= SLOW_TICK && !self.done {
            self.done = true;
            let t0 = monotonic_ns();
            while monotonic_ns() - t0 < BUSY_NS {
                std::hint::spin_loop();
            }
        }
    }
}

fn run(policy: OverrunPolicy, window_ms: u64) -> RunSummary {
    ExecutiveBuilder::new(())
        .clock(Clock::RealTime(RtConfig {
            timing_window_ms: Some(window_ms),
            ..RtConfig::default()
        }))
        .overrun_policy(policy)
        .end_tick(TICKS)
        .task(Slow { done: false })
        .build()
        .unwrap()
        .run()
        .unwrap()
}

fn assert_windows_add_up(s: &RunSummary) {
    let w = &s.timing_windows;
    assert_eq!(w.iter().map(|w| w.ticks_run).sum::<u64>(), s.ticks_run);
    assert_eq!(w.iter().map(|w| w.overruns).sum::<u64>(), s.overruns);
    let latency = s.wake_latency.unwrap();
    assert_eq!(
        w.iter().map(|w| w.wake_latency_ns_max).max(),
        Some(latency.max_ns)
    );
    assert!(w.windows(2).all(|p| p[0].start_tick < p[1].start_tick));
    assert_eq!(s.timing_windows_not_kept, 0);
}

#[test]
fn catch_up_windows_cover_every_tick_and_hold_the_forced_overruns() {
    let s = run(OverrunPolicy::CatchUp, 10);
    assert_eq!(s.ticks_run, TICKS);
    let w = &s.timing_windows;
    assert_eq!(w.len(), 10);
    for (i, window) in w.iter().enumerate() {
        assert_eq!(window.start_tick, i as u64 * 10);
        assert_eq!(window.ticks_run, 10, "window {i}");
        assert_eq!(
            window.start_monotonic_ns - w[0].start_monotonic_ns,
            i as u64 * 10_000_000,
            "window {i} starts at its first tick's deadline"
        );
        assert!(window.wake_latency_ns_p50 <= window.wake_latency_ns_p99);
        assert!(window.wake_latency_ns_p99 <= window.wake_latency_ns_p999);
        assert!(window.wake_latency_ns_p999 <= window.wake_latency_ns_max);
    }
    assert!(w[1].overruns >= 2, "ticks 11 and 12: {:?}", w[1]);
    assert!(w[1].wake_latency_ns_max >= 2_000_000);
    assert!(w[1].exec_ns_p99 >= BUSY_NS, "the slow tick is 1 of 10");
    assert_windows_add_up(&s);
}

#[test]
fn skip_windows_add_up_to_the_run() {
    let s = run(OverrunPolicy::Skip, 25);
    assert!(s.ticks_skipped >= 2);
    assert!(s.timing_windows.len() <= 4);
    assert_eq!(s.timing_windows[0].start_tick, 0);
    assert_windows_add_up(&s);
}

#[test]
fn no_windows_unless_asked_for() {
    let s = ExecutiveBuilder::new(())
        .clock(Clock::RealTime(RtConfig::default()))
        .end_tick(5)
        .build()
        .unwrap()
        .run()
        .unwrap();
    assert!(s.timing_windows.is_empty());
    let json = serde_json::to_string(&s).unwrap();
    assert!(!json.contains("timing_windows"), "{json}");
}

#[test]
fn a_window_shorter_than_a_tick_is_refused_with_both_figures() {
    for window_ms in [0, 1] {
        let err = ExecutiveBuilder::new(())
            .tick_ns(2_000_000)
            .clock(Clock::RealTime(RtConfig {
                timing_window_ms: Some(window_ms),
                ..RtConfig::default()
            }))
            .build()
            .err()
            .expect("refused");
        assert!(matches!(err, ExecError::TimingWindowTooShort { .. }));
        let message = err.to_string();
        assert!(
            message.contains(&format!("{window_ms} ms")) && message.contains("2000000 ns"),
            "{message}"
        );
    }
}
