//! The run tap: events in order, one tick call per tick, frames on the CAN loop only,
//! overrides reach the plant, a stop request ends the run on either loop.

use std::path::Path;

use io_adapters::CanFrame;
use scenarios::checks::Sample;
use scenarios::runner::run_tapped;
use scenarios::scenario::parse;
use scenarios::tap::{FaultSwitches, FrameOrigin, Overrides, RunEvent, RunTap};

#[derive(Default)]
struct Recorder {
    events: Vec<(f64, RunEvent)>,
    ticks: u64,
    frames: u64,
    frames_fault_injected: u64,
    grade_pct: Option<f64>,
    stop_after_ticks: Option<u64>,
    max_speed_m_s: f64,
    /// The time of the first sample faster than [`FAST_KMH`].
    first_fast_t_s: Option<f64>,
    /// (from tick, to tick, switches) held in that span.
    switches: Vec<(u64, u64, FaultSwitches)>,
}

impl RunTap for Recorder {
    fn tick(&mut self, _k: u64, sample: &Sample) {
        self.ticks += 1;
        self.max_speed_m_s = self.max_speed_m_s.max(sample.s.vehicle_speed_m_s);
        if sample.s.vehicle_speed_m_s * 3.6 > FAST_KMH && self.first_fast_t_s.is_none() {
            self.first_fast_t_s = Some(sample.s.t_s);
        }
    }
    fn frame(&mut self, _t_ns: u64, _frame: &CanFrame, origin: FrameOrigin) {
        self.frames += 1;
        self.frames_fault_injected += u64::from(origin.fault_injected);
    }
    fn event(&mut self, t_s: f64, event: RunEvent) {
        self.events.push((t_s, event));
    }
    fn overrides(&mut self) -> Overrides {
        let k = self.ticks;
        let faults = self
            .switches
            .iter()
            .find(|(from, to, _)| (*from..*to).contains(&k))
            .map(|s| s.2)
            .unwrap_or_default();
        Overrides {
            grade_pct: self.grade_pct,
            faults,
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

/// The speed limit of the checks in [`a_violated_check_is_announced_once_at_its_first_tick`].
const FAST_KMH: f64 = 10.0;

/// Check 1 (index 0) is violated when the minibus first passes 10 km/h; check 2 holds; check 3
/// fails but is judged at the end only. On either loop the runner announces check 1 once, at the tick of
/// the first sample above 10 km/h, and nothing else.
#[test]
fn a_violated_check_is_announced_once_at_its_first_tick() {
    let checks = format!(
        "[[check]]\nname = \"slow\"\nkind = \"signal_range\"\nsignal = \"vehicle_speed_kmh\"\nmax = {FAST_KMH:.1}\n\
         [[check]]\nname = \"soc\"\nkind = \"soc_range\"\nmin = 0.1\n\
         [[check]]\nname = \"fast_at_end\"\nkind = \"signal_range\"\nsignal = \"vehicle_speed_kmh\"\nmin = 200.0\nat_end = true\n"
    );
    for (name, text) in [("tap_can.toml", CAN), ("tap_direct.toml", DIRECT)] {
        let s = parse(name, &format!("{text}{checks}"), Path::new(".")).expect("valid");
        let mut tap = Recorder::default();
        let out = run_tapped(&s, &|_| {}, &mut tap).expect("runs");
        let violations: Vec<(f64, RunEvent)> = tap
            .events
            .iter()
            .copied()
            .filter(|e| matches!(e.1, RunEvent::CheckViolation { .. }))
            .collect();
        let first_fast = tap.first_fast_t_s.expect("the minibus passes 10 km/h");
        assert_eq!(
            violations,
            vec![(first_fast, RunEvent::CheckViolation { check: 0 })],
            "{name}"
        );
        let verdicts: Vec<bool> = out.result.checks.iter().map(|c| c.pass).collect();
        assert_eq!(verdicts, vec![false, true, false], "{name}");
    }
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

/// A fault switched by hand (what `PUT /signals/fault_N` does): held active outside its window
/// it acts (frames dropped, open/close events at the switch times), held inactive inside its
/// window it does not; given back, its window decides again.
#[test]
fn a_fault_switched_by_hand_acts_outside_its_window_and_not_inside() {
    let s = parse("tap_can.toml", CAN, Path::new(".")).expect("valid");
    let dropped_between = |log: &str, from: f64, to: f64| {
        log.lines()
            .filter(|l| l.ends_with("action=dropped"))
            .filter_map(|l| {
                l.trim_start_matches('(')
                    .split(')')
                    .next()?
                    .parse::<f64>()
                    .ok()
            })
            .filter(|t| (from..to).contains(t))
            .count()
    };
    let plain = run_tapped(&s, &|_| {}, &mut Recorder::default()).expect("runs");
    assert!(dropped_between(&plain.fault_log, 10.0, 12.0) >= 15);
    assert_eq!(dropped_between(&plain.fault_log, 3.0, 5.0), 0);

    // On from 3 s to 5 s (before the window), off from 9 s to 11 s (half of it).
    let on = FaultSwitches { on: 1, off: 0 };
    let off = FaultSwitches { on: 0, off: 1 };
    let mut tap = Recorder {
        switches: vec![(3_000, 5_000, on), (9_000, 11_000, off)],
        ..Recorder::default()
    };
    let out = run_tapped(&s, &|_| {}, &mut tap).expect("runs");
    // BMS_Limits every 100 ms: about 20 frames in 2 s.
    assert!(
        dropped_between(&out.fault_log, 3.0, 5.0) >= 15,
        "{}",
        out.fault_log
    );
    assert_eq!(dropped_between(&out.fault_log, 5.01, 9.99), 0);
    assert_eq!(dropped_between(&out.fault_log, 10.0, 11.0), 0);
    assert!(dropped_between(&out.fault_log, 11.0, 12.0) >= 8);
    let opens: Vec<(f64, RunEvent)> = tap
        .events
        .iter()
        .copied()
        .filter(|e| {
            matches!(
                e.1,
                RunEvent::FaultOpen { .. } | RunEvent::FaultClose { .. }
            )
        })
        .collect();
    let times: Vec<f64> = opens
        .iter()
        .map(|e| (e.0 * 1000.0).round() / 1000.0)
        .collect();
    assert_eq!(times, vec![3.0, 5.0, 11.0, 12.0], "{opens:?}");
}
