//! Issue 3: run control. A run stops cleanly at its end tick and on a stop request (from a task,
//! from another thread, or before it starts), always going through the tasks' life cycle.

use std::time::Duration;

use plant_rt::executive::{
    Clock, ExecError, ExecutiveBuilder, RtConfig, StopHandle, StopReason, Task,
};

#[derive(Default)]
struct World {
    starts: u32,
    steps: u64,
    stops: u32,
    step_before_start: bool,
    step_after_stop: bool,
}

struct LifeCycle {
    stop_at: Option<(u64, StopHandle)>,
}

impl Task<World> for LifeCycle {
    fn name(&self) -> &str {
        "life-cycle"
    }
    fn start(&mut self, w: &mut World) {
        w.starts += 1;
    }
    fn step(&mut self, tick: u64, w: &mut World) {
        w.step_before_start |= w.starts == 0;
        w.step_after_stop |= w.stops > 0;
        w.steps += 1;
        if let Some((at, handle)) = &self.stop_at {
            if tick == *at {
                handle.request_stop();
            }
        }
    }
    fn stop(&mut self, w: &mut World) {
        w.stops += 1;
    }
}

fn assert_life_cycle(w: &World) {
    assert_eq!((w.starts, w.stops), (1, 1));
    assert!(!w.step_before_start && !w.step_after_stop);
}

#[test]
fn stop_request_from_a_task_ends_the_run_after_that_tick() {
    let stop = StopHandle::new();
    let mut exec = ExecutiveBuilder::new(World::default())
        .stop_handle(stop.clone())
        .task(LifeCycle {
            stop_at: Some((5000, stop)),
        })
        .build()
        .unwrap();
    let s = exec.run().unwrap();
    assert_eq!(s.stop_reason, StopReason::StopRequested);
    assert_eq!(s.ticks_run, 5001);
    assert_eq!(s.next_tick, 5001);
    assert_eq!(exec.world().steps, 5001);
    assert_life_cycle(exec.world());
}

#[test]
fn stop_request_from_another_thread_ends_an_endless_realtime_run() {
    let mut exec = ExecutiveBuilder::new(World::default())
        .clock(Clock::RealTime(RtConfig::default()))
        .task(LifeCycle { stop_at: None })
        .build()
        .unwrap();
    let stop = exec.stop_handle();
    let stopper = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(50));
        stop.request_stop();
    });
    let s = exec.run().unwrap();
    stopper.join().unwrap();
    assert_eq!(s.stop_reason, StopReason::StopRequested);
    assert_eq!(exec.world().steps, s.ticks_run);
    assert_life_cycle(exec.world());
}

#[test]
fn stop_requested_before_the_run_runs_no_tick() {
    let mut exec = ExecutiveBuilder::new(World::default())
        .task(LifeCycle { stop_at: None })
        .build()
        .unwrap();
    exec.stop_handle().request_stop();
    let s = exec.run().unwrap();
    assert_eq!((s.ticks_run, s.stop_reason), (0, StopReason::StopRequested));
    assert_life_cycle(exec.world());
}

#[test]
fn end_tick_ends_the_run_and_a_second_run_is_refused() {
    let mut exec = ExecutiveBuilder::new(World::default())
        .task(LifeCycle { stop_at: None })
        .end_tick(1234)
        .build()
        .unwrap();
    let s = exec.run().unwrap();
    assert_eq!((s.ticks_run, s.stop_reason), (1234, StopReason::EndTick));
    assert_life_cycle(exec.world());
    assert!(matches!(exec.run(), Err(ExecError::AlreadyRun)));
    // The summary serializes (it is the end-of-run report).
    let json = serde_json::to_string(&s).unwrap();
    assert!(json.contains("\"stop_reason\":\"end-tick\""), "{json}");
}
