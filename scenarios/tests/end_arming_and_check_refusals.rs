//! Stop 22's review of end conditions and checks: a run that an end condition ended at its
//! first tick, a check window after the run's end found only at the end, check names that
//! broke the summary and junit.xml (docs/bad-input.md, "Fixed later (stop 22)").

use std::path::Path;

use scenarios::runner::{refusals, run};
use scenarios::scenario::{parse, Scenario};

fn scenario(text: &str) -> Scenario {
    parse("s.toml", text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

/// ECE-15 starts with 11 s at rest, accelerates to 15 km/h, holds it and is back at rest at
/// 23..28 s: `vehicle_speed_kmh below 1` holds at t = 0.
const AT_REST_ENDS: &str = "name = \"r\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 60.0\n\
                            signal = \"vehicle_speed_kmh\"\nbelow = 1.0\n\
                            [[check]]\nname = \"speed\"\nkind = \"signal_range\"\n\
                            signal = \"vehicle_speed_kmh\"\nmax = 14.0\n";

#[test]
fn an_end_condition_that_holds_at_the_start_is_armed_once_it_has_not_held() {
    // Before: the run ended at its first tick (0.001 s, end reason `end condition`) and the
    // check (max 14 km/h on a cycle that drives 15) passed, having judged one millisecond.
    let out = run(&scenario(AT_REST_ENDS), &|_| {}).unwrap_or_else(|e| panic!("{e}"));
    let sum = &out.result.summary;
    assert_eq!(sum.end_reason, "end condition");
    assert!(
        (20.0..30.0).contains(&sum.end_t_s),
        "the run should end when the bus is back at rest after the first hill: {sum:?}"
    );
    assert!(sum.speed_max_kmh > 14.5, "{sum:?}");
    let c = &out.result.checks[0];
    assert!(!c.pass, "the check judged the drive: {}", c.message);
    let note = sum.end_condition_note.as_deref().unwrap_or("");
    assert!(
        note.starts_with("the end condition held at the start; it was armed at 11."),
        "{note}"
    );
    // result.json says so.
    let json = scenarios::report::result_json(&out.result);
    assert!(json.contains("\"end_condition_note\""), "{json}");
}

#[test]
fn an_end_condition_that_holds_throughout_runs_to_the_time_bound_and_says_so() {
    let out = run(
        &scenario(
            "name = \"r\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 5.0\n\
             signal = \"vehicle_speed_kmh\"\nbelow = 1.0\n",
        ),
        &|_| {},
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let sum = &out.result.summary;
    assert_eq!(sum.end_reason, "time");
    assert_eq!(sum.ticks, 5000);
    let note = sum.end_condition_note.as_deref().unwrap_or("");
    assert!(
        note.starts_with("the end condition held from the start to the end (5.000 s)"),
        "{note}"
    );
    let table = scenarios::report::summary_table(&[&out.result]);
    assert!(table.contains("note: r: the end condition held"), "{table}");
}

#[test]
fn an_end_condition_false_at_the_start_ends_the_run_as_before() {
    // The common case is unchanged and says nothing more: 0-60 km/h ends above 60.
    let out = run(
        &scenario(
            "name = \"r\"\n[drive]\n[[drive.segment]]\nkind = \"full_accelerator\"\n\
             duration_s = 100.0\n[end]\nsignal = \"vehicle_speed_kmh\"\nabove = 60.0\n",
        ),
        &|_| {},
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let sum = &out.result.summary;
    assert_eq!(sum.end_reason, "end condition");
    assert!(sum.end_t_s > 10.0 && sum.end_t_s < 40.0, "{sum:?}");
    assert_eq!(sum.end_condition_note, None);
    assert!(!scenarios::report::result_json(&out.result).contains("end_condition_note"));
}

#[test]
fn a_check_whose_window_starts_at_or_after_the_end_is_refused_before_the_run() {
    // Before: accepted; the run ran its 30 s and only then failed the check.
    let text = "name = \"r\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 30.0\n\
                [[check]]\nname = \"early\"\nkind = \"signal_range\"\n\
                signal = \"vehicle_speed_kmh\"\nmax = 60.0\nfrom = 29.0\n\
                \n[[check]]\nname = \"late\"\nkind = \"signal_range\"\n\
                signal = \"vehicle_speed_kmh\"\nmax = 60.0\nfrom = 45.0\n\
                \n[[check]]\nname = \"edge\"\nkind = \"frame_rate\"\n\
                message = \"BMS_Limits\"\nmin_hz = 40\nfrom = 30.0\n";
    let s = scenario(text);
    let refused = refusals(&s);
    let texts: Vec<String> = refused.iter().map(|e| e.to_string()).collect();
    assert_eq!(refused.len(), 2, "{texts:#?}");
    assert!(
        texts[0].starts_with(
            "s.toml:13:1: check `late` (#2) starts at 45 s (`from`), but the run ends by 30 s"
        ),
        "{}",
        texts[0]
    );
    assert!(
        texts[1].starts_with(
            "s.toml:20:1: check `edge` (#3) starts at 30 s (`from`), but the run ends by 30 s"
        ),
        "{}",
        texts[1]
    );
    // run() refuses it too, before running anything.
    let e = run(&s, &|_| panic!("nothing may run")).unwrap_err();
    assert_eq!(e.0, refused);
    // The drive's own length bounds the run when `[end]` has no time: ECE-15 lasts 195 s.
    let s = scenario(
        "name = \"r\"\n[drive]\ncycle = \"ece15\"\n\
         [[check]]\nname = \"late\"\nkind = \"jerk_max\"\nmax_m_s3 = 5.0\nfrom = 200.0\n",
    );
    let e = refusals(&s);
    assert!(
        e.len() == 1 && e[0].message.contains("the run ends by 195 s"),
        "{e:?}"
    );
}

#[test]
fn check_names_that_are_blank_or_hold_control_characters_are_refused_at_their_position() {
    // Before: accepted; a newline split the summary row and the junit test case.
    let with_name = |name: &str| {
        format!(
            "name = \"r\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 5.0\n\
             [[check]]\nname = \"ok\"\nkind = \"jerk_max\"\nmax_m_s3 = 5.0\n\
             [[check]]\nname = {name}\nkind = \"jerk_max\"\nmax_m_s3 = 5.0\n"
        )
    };
    for (name, says) in [
        ("\"\"", "check #2 has a blank name (\"\")"),
        ("\"   \"", "check #2 has a blank name (\"   \")"),
        (
            "\"two\\nlines\"",
            "check #2's name \"two\\nlines\" holds a control character (U+000A)",
        ),
        (
            "\"tab\\there\"",
            "check #2's name \"tab\\there\" holds a control character (U+0009)",
        ),
        (
            "\"\"\"\nmulti\nline\"\"\"",
            "check #2's name \"multi\\nline\" holds a control character (U+000A)",
        ),
        (
            "\"bell\\u0007\"",
            "check #2's name \"bell\\u{7}\" holds a control character (U+0007)",
        ),
    ] {
        let s = scenario(&with_name(name));
        let e = refusals(&s);
        assert_eq!(e.len(), 1, "{name}: {e:?}");
        assert_eq!(
            e[0].to_string().lines().next().unwrap(),
            format!("s.toml:10:1: {says}"),
            "{name}"
        );
    }
    // A name with spaces and non-ASCII letters is fine.
    assert!(refusals(&scenario(&with_name("\"Ruck, max – 1 ½\""))).is_empty());
}
