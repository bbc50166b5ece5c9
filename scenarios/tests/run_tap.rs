//! The run tap: events in order, one tick call per tick, frames on the CAN loop only,
//! overrides reach the plant, a stop request ends the run on either loop.

use std::path::Path;

use io_adapters::CanFrame;
use scenarios::checks::Sample;
use scenarios::runner::run_tapped;
use scenarios::scenario::parse;
use scenarios::tap::{FrameOrigin, Overrides, RunEvent, RunTap};

#[derive(Default)]
struct Recorder {
    events: Vec<(f64, RunEvent)>,
    ticks: u64,
    frames: u64,
    frames_fault_injected: u64,
    grade_pct: Option<f64>,
    stop_after_ticks: Option<u64>,
    max_speed_m_s: f64,
}

impl RunTap for Recorder {
    fn tick(&mut self, _k: u64, sample: &Sample) {
        self.ticks += 1;
        self.max_speed_m_s = self.max_speed_m_s.max(sample.s.vehicle_speed_m_s);
    }
    fn frame(&mut self, _t_ns: u64, _frame: &CanFrame, origin: FrameOrigin) {
        self.frames += 1;
        self.frames_fault_injected += u64::from(origin.fault_injected);
    }
    fn event(&mut self, t_s: f64, event: RunEvent) {
        self.events.push((t_s, event));
    }
    fn overrides(&mut self) -> Overrides {
        Overrides {
            grade_pct: self.grade_pct,
            ..Overrides::default()
        }
    }
    fn stop_requested(&mut self) -> bool {
        self.stop_after_ticks.is_some_and(|n| self.ticks >= n)
    }
}

const CAN: &str = r#"
name = "tap_can"
[drive]
cycle = "ece15"
[end]
time_s = 30.0
[[fault]]
kind = "drop"
message = "BMS_Limits"
from = 10.0
to = 12.0
"#;

/// Also a regression test: `[[drive.segment]]` without a `[drive]` header is valid TOML
/// (toml 0.8 refused it with "expected a borrowed string").
const DIRECT: &str = r#"
name = "tap_direct"
[[drive.segment]]
kind = "full_accelerator"
until_kmh = 80.0
duration_s = 60.0
[end]
time_s = 60.0
"#;

#[test]
fn can_loop_reports_events_ticks_and_frames() {
    let s = parse("tap_can.toml", CAN, Path::new(".")).expect("valid");
    let mut tap = Recorder::default();
    let out = run_tapped(&s, &|_| {}, &mut tap).expect("runs");
    assert_eq!(tap.ticks, out.result.summary.ticks);
    assert!(tap.frames > 1000, "frames {}", tap.frames);
    let kinds: Vec<RunEvent> = tap.events.iter().map(|e| e.1).collect();
    assert_eq!(
        kinds,
        vec![
            RunEvent::Start,
            RunEvent::FaultOpen { fault: 0 },
            RunEvent::FaultClose { fault: 0 },
            RunEvent::Stop { reason: "time" }
        ]
    );
    assert!((tap.events[1].0 - 10.0).abs() < 1e-9);
    assert!((tap.events[2].0 - 12.0).abs() < 1e-9);
}

#[test]
fn a_steep_grade_override_slows_the_minibus() {
    let s = parse("tap_direct.toml", DIRECT, Path::new(".")).expect("valid");
    let mut flat = Recorder::default();
    run_tapped(&s, &|_| {}, &mut flat).expect("runs");
    assert_eq!(flat.frames, 0, "the direct loop has no bus");
    let mut steep = Recorder {
        grade_pct: Some(25.0),
        ..Recorder::default()
    };
    run_tapped(&s, &|_| {}, &mut steep).expect("runs");
    assert!(
        steep.max_speed_m_s < flat.max_speed_m_s - 1.0,
        "25 % grade {} m/s vs flat {} m/s",
        steep.max_speed_m_s,
        flat.max_speed_m_s
    );
}

#[test]
fn a_stop_request_ends_either_loop() {
    for (name, text) in [("tap_can.toml", CAN), ("tap_direct.toml", DIRECT)] {
        let s = parse(name, text, Path::new(".")).expect("valid");
        let mut tap = Recorder {
            stop_after_ticks: Some(5_000),
            ..Recorder::default()
        };
        let out = run_tapped(&s, &|_| {}, &mut tap).expect("runs");
        assert_eq!(out.result.summary.end_reason, "stopped", "{name}");
        assert!(out.result.summary.ticks <= 6_000, "{name}");
        assert_eq!(
            tap.events.last().map(|e| e.1),
            Some(RunEvent::Stop { reason: "stopped" })
        );
    }
}

/// `checksum` changes every HCU_MotorCmd frame for 2 s, `duplicate` sends two extra copies of
/// MCU_Status for 1 s, `drop` removes BMS_Limits for 2 s: the frames the tap gets flagged as
/// touched by a fault are exactly the changed ones plus each duplicated frame's three copies;
/// dropped frames never reach the bus, so they are not there to flag.
#[test]
fn frames_a_fault_touched_are_flagged_once_each() {
    const FAULTED: &str = r#"
name = "tap_flags"
[drive]
cycle = "ece15"
[end]
time_s = 20.0
[[fault]]
kind = "checksum"
message = "HCU_MotorCmd"
from = 5.0
to = 7.0
[[fault]]
kind = "duplicate"
message = "MCU_Status"
count = 2
from = 8.0
to = 9.0
[[fault]]
kind = "drop"
message = "BMS_Limits"
from = 10.0
to = 12.0
"#;
    let s = parse("tap_flags.toml", FAULTED, Path::new(".")).expect("valid");
    let mut tap = Recorder::default();
    let out = run_tapped(&s, &|_| {}, &mut tap).expect("runs");
    let count = |action: &str| {
        out.fault_log
            .lines()
            .filter(|l| l.ends_with(&format!("action={action}")))
            .count() as u64
    };
    let (changed, duplicated, dropped) = (count("changed"), count("duplicated"), count("dropped"));
    // HCU_MotorCmd every 10 ms for 2 s; MCU_Status every 10 ms for 1 s; BMS_Limits every 100 ms.
    assert!(changed >= 190, "changed {changed}");
    assert!(duplicated >= 90, "duplicated {duplicated}");
    assert!(dropped >= 15, "dropped {dropped}");
    assert_eq!(tap.frames_fault_injected, changed + 3 * duplicated);
}

/// Without faults nothing is flagged.
#[test]
fn no_fault_no_flag() {
    let s = parse("tap_can.toml", CAN, Path::new(".")).expect("valid");
    let mut tap = Recorder::default();
    run_tapped(&s, &|_| {}, &mut tap).expect("runs");
    // The only fault is a drop: its frames never reach the bus.
    assert_eq!(tap.frames_fault_injected, 0);
}
