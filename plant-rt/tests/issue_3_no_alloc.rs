//! Issue 3: nothing in the tick allocates. A counting global allocator (per thread) shows zero
//! allocations over 1000 ticks after warm-up, with all tasks registered, the observer and the
//! per-tick state hash on, under both clocks.

mod common;

use std::sync::atomic::{AtomicU64, Ordering};

use common::{synth_tasks, SynthWorld};
use plant_rt::alloc_probe::{calls_so_far, CountingAllocator};
use plant_rt::executive::{Clock, ExecutiveBuilder, OverrunPolicy, RtConfig, Task};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const WARM_UP_TICK: u64 = 100;
const MEASURED_TICKS: u64 = 1000;

/// Registered last: reads the allocation counter at the warm-up tick and 1000 ticks later, so
/// the window spans everything the executive does between and in those ticks.
struct Probe {
    at_warm: &'static AtomicU64,
    at_end: &'static AtomicU64,
    warm_seen: bool,
    end_seen: bool,
}

impl Task<SynthWorld> for Probe {
    fn name(&self) -> &str {
        "alloc-probe"
    }
    fn step(&mut self, tick: u64, _w: &mut SynthWorld) {
        if !self.warm_seen && tick >= WARM_UP_TICK {
            self.warm_seen = true;
            self.at_warm.store(calls_so_far(), Ordering::Relaxed);
        }
        if !self.end_seen && tick >= WARM_UP_TICK + MEASURED_TICKS {
            self.end_seen = true;
            self.at_end.store(calls_so_far(), Ordering::Relaxed);
        }
    }
}

/// Allocates once, on tick 500, to show the probe catches it.
struct Allocates;

impl Task<SynthWorld> for Allocates {
    fn name(&self) -> &str {
        "allocates"
    }
    fn step(&mut self, tick: u64, w: &mut SynthWorld) {
        if tick == 500 {
            let v = std::hint::black_box(vec![1u8; 16]);
            w.frames_sent += u64::from(v[0]) - 1;
        }
    }
}

fn allocs_in_window(clock: Clock, tick_ns: u64, extra: Option<Box<dyn Task<SynthWorld>>>) -> u64 {
    static AT_WARM: AtomicU64 = AtomicU64::new(u64::MAX);
    static AT_END: AtomicU64 = AtomicU64::new(u64::MAX);
    AT_WARM.store(u64::MAX, Ordering::Relaxed);
    AT_END.store(u64::MAX, Ordering::Relaxed);
    let mut observed_sum_m = 0.0f64;
    let mut builder = ExecutiveBuilder::new(SynthWorld::new(1.0))
        .tasks(synth_tasks())
        .tick_ns(tick_ns)
        .clock(clock)
        .overrun_policy(OverrunPolicy::CatchUp)
        .end_tick(WARM_UP_TICK + MEASURED_TICKS + 50)
        .hash_each_tick(2000)
        .observer(move |_tick, w| {
            observed_sum_m += w.pos_m;
            std::hint::black_box(observed_sum_m);
        });
    if let Some(task) = extra {
        builder = builder.boxed_task(task);
    }
    let mut exec = builder
        .task(Probe {
            at_warm: &AT_WARM,
            at_end: &AT_END,
            warm_seen: false,
            end_seen: false,
        })
        .build()
        .unwrap();
    exec.run().unwrap();
    let (warm, end) = (
        AT_WARM.load(Ordering::Relaxed),
        AT_END.load(Ordering::Relaxed),
    );
    assert!(warm != u64::MAX && end != u64::MAX, "probe did not run");
    end - warm
}

#[test]
fn lockstep_tick_does_not_allocate() {
    assert_eq!(allocs_in_window(Clock::Lockstep, 1_000_000, None), 0);
}

#[test]
fn realtime_tick_does_not_allocate() {
    // 1150 ticks of 250 µs: under 0.3 s. Timer slack and the other settings are applied once,
    // before the loop; the loop itself (sleep, clock reads, histograms) must not allocate.
    let clock = Clock::RealTime(RtConfig {
        spin_us: 20,
        ..RtConfig::default()
    });
    assert_eq!(allocs_in_window(clock, 250_000, None), 0);
}

#[test]
fn the_counter_sees_an_allocating_task() {
    assert!(allocs_in_window(Clock::Lockstep, 1_000_000, Some(Box::new(Allocates))) >= 2);
}

#[test]
fn realtime_tick_with_timing_windows_does_not_allocate() {
    // Windows of 1 ms are 4 ticks of 250 µs: about 250 windows close inside the measured span.
    let clock = Clock::RealTime(RtConfig {
        timing_window_ms: Some(1),
        ..RtConfig::default()
    });
    assert_eq!(allocs_in_window(clock, 250_000, None), 0);
}
