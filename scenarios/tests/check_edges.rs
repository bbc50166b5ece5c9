//! Stop 21's review of the checks: runs that judged nothing and passed, and a held temperature
//! that read beside its value. Each test is one of the reviewer's inputs (docs/bad-input.md,
//! "Fixed later (stop 21, checks)").

use std::path::Path;

use scenarios::checks::CheckResult;
use scenarios::runner::{refusals, run};
use scenarios::scenario::{parse, Scenario};

fn scenario(text: &str) -> Scenario {
    parse("s.toml", text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

fn checks(text: &str) -> Vec<CheckResult> {
    run(&scenario(text), &|_| {})
        .unwrap_or_else(|e| panic!("{e}"))
        .result
        .checks
}

#[test]
fn frame_rate_judges_the_last_second_of_a_window_that_ends_with_the_run() {
    // BMS_Limits (50 Hz) stops at 13 s; the run ends at 14 s. The second 13..14 is whole and
    // must be judged, both with the window open to the end and with `to = 14`.
    let results = checks(
        "name = \"r\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 14.0\n\
         [[fault]]\nkind = \"silence\"\nnode = \"BMS\"\nat = 13.0\n\
         [[check]]\nname = \"open\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\n\
         from = 10.0\nmin_hz = 49\n\
         [[check]]\nname = \"to\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\n\
         from = 10.0\nto = 14.0\nmin_hz = 49\n",
    );
    for c in &results {
        assert!(!c.pass, "{}", c.message);
        assert_eq!(c.measured, 0.0, "{}", c.message);
        assert_eq!(c.at_s, Some(13.0), "{}", c.message);
        assert!(
            c.message.contains("4 seconds seen 0 .. 50 Hz"),
            "{}",
            c.message
        );
    }
}

#[test]
fn frame_rate_does_not_judge_a_partial_last_second() {
    let results = checks(
        "name = \"r\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 13.5\n\
         [[fault]]\nkind = \"silence\"\nnode = \"BMS\"\nat = 13.0\n\
         [[check]]\nname = \"open\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\n\
         from = 10.0\nmin_hz = 49\n",
    );
    assert!(results[0].pass, "{}", results[0].message);
    assert!(
        results[0].message.contains("3 seconds seen 50 .. 50 Hz"),
        "{}",
        results[0].message
    );
}

#[test]
fn signal_range_on_a_signal_that_is_nan_throughout_fails_and_says_why() {
    let results = checks(
        "name = \"n\"\n[drive]\n[[drive.segment]]\nkind = \"full_accelerator\"\n\
         duration_s = 10.0\n\
         [[check]]\nname = \"target\"\nkind = \"signal_range\"\n\
         signal = \"target_speed_kmh\"\nmax = 1.0\n\
         [[check]]\nname = \"target_end\"\nkind = \"signal_range\"\n\
         signal = \"target_speed_kmh\"\nmax = 1.0\nat_end = true\n",
    );
    let c = &results[0];
    assert!(!c.pass, "{}", c.message);
    assert_eq!(
        c.message,
        "target: `target_speed_kmh` had no finite value in the check's window (it is NaN where \
         the drive has no target speed: `full_accelerator` segments)"
    );
    assert!(!results[1].pass, "{}", results[1].message);
    assert!(
        results[1]
            .message
            .contains("had no finite value at the end of the run"),
        "{}",
        results[1].message
    );
}

#[test]
fn signal_range_skips_nan_samples_among_finite_ones() {
    // Idle 2 s (target 0), then floored (target NaN): the finite samples are judged.
    let results = checks(
        "name = \"n\"\n[drive]\n[[drive.segment]]\nkind = \"idle\"\nduration_s = 2.0\n\
         [[drive.segment]]\nkind = \"full_accelerator\"\nduration_s = 2.0\n\
         [[check]]\nname = \"target\"\nkind = \"signal_range\"\n\
         signal = \"target_speed_kmh\"\nmax = 1.0\n",
    );
    assert!(results[0].pass, "{}", results[0].message);
    assert_eq!(results[0].measured, 0.0, "{}", results[0].message);
}

#[test]
fn bms_soc_estimate_on_the_direct_loop_is_refused_at_its_position() {
    let s = scenario(
        "name = \"b\"\n[drive]\ncycle = \"ece15\"\n[end]\nsignal = \"bms_soc_estimate\"\n\
         below = 0.5\n\
         [[check]]\nname = \"bms_soc\"\nkind = \"signal_range\"\n\
         signal = \"bms_soc_estimate\"\nmin = 0.99\n",
    );
    let e = refusals(&s);
    assert_eq!(e.len(), 2, "{e:?}");
    assert_eq!((e[0].pos.line, e[0].pos.column), (5, 10), "{}", e[0]);
    assert!(
        e[0].message.contains("end condition on `bms_soc_estimate`"),
        "{}",
        e[0]
    );
    assert_eq!((e[1].pos.line, e[1].pos.column), (7, 1), "{}", e[1]);
    assert!(
        e[1].message
            .contains("check `bms_soc` on `bms_soc_estimate`, which is NaN on the direct loop"),
        "{}",
        e[1]
    );
    assert!(e[1].hint.contains("no BMS"), "{}", e[1]);
    // On the CAN loop (a bus check) the BMS estimates it: not refused.
    let s = scenario(
        "name = \"b\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 5.0\n\
         [[check]]\nname = \"bms_soc\"\nkind = \"signal_range\"\n\
         signal = \"bms_soc_estimate\"\nmin = 0.5\n\
         [[check]]\nname = \"rate\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\n\
         min_hz = 49\n",
    );
    assert!(refusals(&s).is_empty(), "{:?}", refusals(&s));
    let results = checks(
        "name = \"b\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 5.0\n\
         [[check]]\nname = \"bms_soc\"\nkind = \"signal_range\"\n\
         signal = \"bms_soc_estimate\"\nmin = 0.5\n\
         [[check]]\nname = \"rate\"\nkind = \"frame_rate\"\nmessage = \"BMS_Limits\"\n\
         min_hz = 49\n",
    );
    assert!(results[0].pass, "{}", results[0].message);
}

/// `over_temperature` holding `temp_c`, on the loop `extra` (a fault or nothing) puts it on.
fn held(extra: &str) -> Vec<CheckResult> {
    checks(&format!(
        "name = \"o\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 12.0\n\
         [[fault]]\nkind = \"over_temperature\"\ncomponent = \"motor\"\nfrom = 10.0\n\
         temp_c = 170.0\n\
         [[fault]]\nkind = \"over_temperature\"\ncomponent = \"battery\"\nfrom = 10.0\n\
         temp_c = 55.0\n{extra}\
         [[check]]\nname = \"winding\"\nkind = \"signal_range\"\n\
         signal = \"motor_winding_temp_c\"\nfrom = 10.0\nmin = 170\nmax = 170\n\
         [[check]]\nname = \"pack\"\nkind = \"signal_range\"\n\
         signal = \"battery_temp_c\"\nfrom = 10.0\nmin = 55\nmax = 55\n"
    ))
}

#[test]
fn over_temperature_holds_exactly_temp_c_on_both_loops() {
    for (loop_name, extra) in [
        ("direct", ""),
        (
            "can",
            "[[fault]]\nkind = \"sensor_offset\"\nsensor = \"pack_current\"\nfrom = 11.0\n\
             value = 0.0\n",
        ),
    ] {
        for c in held(extra) {
            assert!(c.pass, "{loop_name} loop: {}", c.message);
        }
    }
}

#[test]
fn speed_trace_says_how_long_it_did_not_judge_a_floored_accelerator() {
    // On a 30 % grade from 40 s the minibus cannot follow the ECE's accelerations: the
    // accelerator is floored and those samples are not judged, but the message says how long and
    // how far the speed fell short then.
    let c = checks(
        "name = \"t\"\n[drive]\ncycle = \"ece15\"\n\
         [drive.grade]\nover = \"time\"\npoints = [[0.0, 0.0], [40.0, 0.0], [45.0, 30.0]]\n\
         [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\n",
    );
    let m = &c[0].message;
    let note = m
        .split("not judged with the accelerator floored and the speed rising (the vehicle at its limit): ")
        .nth(1)
        .unwrap_or_else(|| panic!("no note: {m}"));
    let seconds: f64 = note.split(" s,").next().unwrap().parse().unwrap();
    assert!(seconds > 1.0, "{m}");
    let worst: f64 = note
        .split("worst ")
        .nth(1)
        .and_then(|w| w.split(' ').next())
        .unwrap()
        .parse()
        .unwrap();
    assert!(worst > 2.0, "the floored samples fell short: {m}");
    // On the flat the accelerator is floored for a few seconds of the third acceleration, and
    // the speed keeps to the cycle then too.
    let flat = checks(
        "name = \"t\"\n[drive]\ncycle = \"ece15\"\n\
         [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\n",
    );
    let m = &flat[0].message;
    assert!(flat[0].pass, "{m}");
    let flat_worst: f64 = m
        .split("worst ")
        .nth(2)
        .and_then(|w| w.split(' ').next())
        .unwrap_or_else(|| panic!("no note: {m}"))
        .parse()
        .unwrap();
    assert!(flat_worst < 2.0, "{m}");
}
