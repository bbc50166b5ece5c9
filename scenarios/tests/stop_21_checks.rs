//! Stop 21's review of the checks: runs that judged nothing and passed, and a held temperature
//! that read beside its value. Each test is one of the reviewer's inputs (docs/bad-input.md,
//! "Fixed later (stop 21, checks)").

use std::path::Path;

use scenarios::checks::CheckResult;
use scenarios::runner::run;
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
