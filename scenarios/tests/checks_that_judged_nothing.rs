//! Stop 22's review, findings 1 and 5: `bms_current_limit`, `jerk_max` and `speed_trace` passed
//! with no sample in their window (the run ended before it; a window narrower than the check's
//! sampling), measuring `none`/`0.000` "at NaN s"; and the contactor note printed "largest
//! current 0.000 A at NaN s" when no current flowed. A check that judged nothing fails and says
//! why (docs/bad-input.md, "Fixed later (stop 22)").

mod scenario_run;

use scenario_run::{checks, judged_nothing};

#[test]
fn a_window_after_the_end_conditions_end_judges_nothing_and_fails() {
    // late2.toml: 0-30 km/h at full accelerator ends at 10.58 s, the checks' windows open at 30.
    let c = checks(
        "name = \"late2\"\n[drive]\n[[drive.segment]]\nkind = \"full_accelerator\"\n\
         until_kmh = 60.0\nduration_s = 40.0\n[end]\nsignal = \"vehicle_speed_kmh\"\n\
         above = 30.0\n\
         [[check]]\nname = \"jerk\"\nkind = \"jerk_max\"\nmax_m_s3 = 5.0\nfrom = 30.0\n\
         [[check]]\nname = \"limit\"\nkind = \"bms_current_limit\"\nfrom = 30.0\n",
    );
    for c in &c {
        judged_nothing(c, "the run ended at 10.");
        assert!(
            c.message
                .contains("before the check's window (from 30 s) opens"),
            "{}",
            c.message
        );
    }
}

#[test]
fn a_window_narrower_than_the_checks_sampling_judges_nothing_and_fails() {
    // tiny_win.toml: ECE-15 for 30 s, windows of 0.8 ms (no tick, no 10 ms trace sample) and
    // 150 ms (one 100 ms jerk block, a jerk needs two).
    let c = checks(
        "name = \"tiny_win\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 30.0\n\
         [[check]]\nname = \"limit\"\nkind = \"bms_current_limit\"\nfrom = 15.0001\n\
         to = 15.0009\n\
         [[check]]\nname = \"jerk\"\nkind = \"jerk_max\"\nmax_m_s3 = 0.001\nfrom = 15.0\n\
         to = 15.15\n\
         [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\ntolerance_kmh = 0.0001\n\
         from = 15.0001\nto = 15.0009\n",
    );
    judged_nothing(&c[0], "(15.0001 .. 15.0009 s) held no tick of the run");
    judged_nothing(
        &c[1],
        "(15 .. 15.15 s) held 0.150 s of the run; it needs two whole 100 ms blocks",
    );
    judged_nothing(&c[2], "it needs a whole controller period (10 ms)");
}

#[test]
fn windows_just_wide_enough_are_judged() {
    // The counterpart: two 100 ms blocks give one jerk, ten ticks one trace sample, one tick a
    // current; with tolerances this tight each then fails on what it measured.
    let c = checks(
        "name = \"w\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 30.0\n\
         [[check]]\nname = \"limit\"\nkind = \"bms_current_limit\"\nfrom = 15.0\nto = 15.0011\n\
         [[check]]\nname = \"jerk\"\nkind = \"jerk_max\"\nmax_m_s3 = 1e-9\nfrom = 11.5\n\
         to = 11.7005\n\
         [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\ntolerance_kmh = 1e-9\n\
         time_tolerance_s = 0.0\nfrom = 15.0\nto = 15.0105\n",
    );
    assert!(c[0].pass && c[0].measured.is_finite(), "{c:?}");
    for c in &c[1..] {
        assert!(!c.pass && c.measured > 0.0, "{c:?}");
        assert!(!c.message.contains("judged nothing"), "{}", c.message);
    }
}

#[test]
fn a_speed_trace_whose_every_sample_was_excused_at_its_limit_judged_nothing() {
    // Decided: a sample excused because the vehicle was at its limit (accelerator floored,
    // speed rising) is not judged, so a window of only such samples judged nothing and fails,
    // with the excused figures in the note. ECE-15's first acceleration on a 25 % grade: the
    // bus is floored and still gaining speed from 11 s to the end at 16 s.
    let c = checks(
        "name = \"g25\"\n[drive]\ncycle = \"ece15\"\n[drive.grade]\n\
         points = [[0.0, 25.0], [2000.0, 25.0]]\n[end]\ntime_s = 16.0\n\
         [[check]]\nname = \"trace\"\nkind = \"speed_trace\"\nfrom = 11.5\n\
         [[check]]\nname = \"whole\"\nkind = \"speed_trace\"\n",
    );
    judged_nothing(
        &c[0],
        "every speed-trace sample in the window was excused; not judged with the accelerator \
         floored and the speed rising (the vehicle at its limit): 4.5 s",
    );
    // Over the whole run it judged the 11 s at rest, and passes on them as before.
    assert!(c[1].pass && c[1].measured.is_finite(), "{:?}", c[1]);
    assert!(
        c[1].message
            .contains("not judged with the accelerator floored"),
        "{:?}",
        c[1]
    );
}

#[test]
fn the_contactor_note_says_no_current_flowed_instead_of_a_nan_time() {
    // bms_silent0.toml: the BMS silenced from t = 0, the contactor never closes, no current.
    let c = checks(
        "name = \"bms_silent0\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 5.0\n\
         [[fault]]\nkind = \"silence\"\nnode = \"BMS\"\nat = 0.0\n\
         [[check]]\nname = \"limit\"\nkind = \"bms_current_limit\"\n",
    );
    judged_nothing(&c[0], "the main contactor was never closed in the window");
    assert!(
        c[0].message.ends_with(
            "not judged with the main contactor open or precharging: 5.000 s, no current \
             flowed (0 A throughout)"
        ),
        "{}",
        c[0].message
    );
}
