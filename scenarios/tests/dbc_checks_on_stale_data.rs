//! HIL review, finding A: `signal_range` on a DBC signal scored the last value held every tick,
//! so checks on `BMS_State.ContactorState` and `BMS_Limits.DischargeCurrentLimit` passed ("seen
//! 2 .. 2", "130.7 A") over a window in which the BMS, silenced from 5 s, sent no frame at all.
//! A value older than 3 cycle times of its message is stale and not judged; a window with no
//! fresh value judged nothing and fails (docs/bad-input.md, docs/scenarios.md "Checks").

mod scenario_run;

use scenario_run::{checks, judged_nothing};

const BMS_SILENT_FROM_5: &str = "name = \"e1\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 40.0\n\
     [[fault]]\nkind = \"silence\"\nnode = \"BMS\"\nfrom = 5.0\n";

#[test]
fn checks_on_a_silenced_senders_signals_judge_nothing_and_fail() {
    // /tmp/rv/bad/e1.toml of the review: both passed on the values held from before 5 s.
    let c = checks(&format!(
        "{BMS_SILENT_FROM_5}\
         [[check]]\nname = \"bms_reports_closed\"\nkind = \"signal_range\"\n\
         signal = \"BMS_State.ContactorState\"\nfrom = 10.0\nmin = 2\nmax = 2\n\
         [[check]]\nname = \"dcl_ok\"\nkind = \"signal_range\"\n\
         signal = \"BMS_Limits.DischargeCurrentLimit\"\nfrom = 10.0\nmin = 50\n"
    ));
    judged_nothing(
        &c[0],
        "no BMS_State frame in the window (from 10 s); the last arrived at 4.",
    );
    assert!(
        c[0].message.contains("older than 300 ms is stale"),
        "{}",
        c[0].message
    );
    judged_nothing(
        &c[1],
        "no BMS_Limits frame in the window (from 10 s); the last arrived at 4.9",
    );
    assert!(
        c[1].message.contains("older than 60 ms is stale"),
        "{}",
        c[1].message
    );
}

#[test]
fn a_gap_in_the_senders_frames_is_reported_as_stale_time() {
    // BMS silent for 0.5 s: BMS_Limits (20 ms cycle) is stale from 60 ms after its last frame
    // until the next, about 0.44 s; the fresh values around it are judged and pass.
    let c = checks(
        "name = \"gap\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 20.0\n\
         [[fault]]\nkind = \"silence\"\nnode = \"BMS\"\nfrom = 10.0\nto = 10.5\n\
         [[check]]\nname = \"dcl_ok\"\nkind = \"signal_range\"\n\
         signal = \"BMS_Limits.DischargeCurrentLimit\"\nfrom = 5.0\nmin = 50\n\
         [[check]]\nname = \"healthy\"\nkind = \"signal_range\"\n\
         signal = \"BMS_Limits.DischargeCurrentLimit\"\nfrom = 12.0\nmin = 50\n",
    );
    assert!(c[0].pass, "{}", c[0].message);
    let note = "; not judged with no fresh BMS_Limits value (none yet, or its last frame older \
                than 60 ms): ";
    let at = c[0]
        .message
        .find(note)
        .unwrap_or_else(|| panic!("{}", c[0].message));
    let stale_s: f64 = c[0].message[at + note.len()..]
        .split(' ')
        .next()
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("{}", c[0].message));
    assert!((0.40..=0.48).contains(&stale_s), "{}", c[0].message);
    assert!(c[0].message.contains(" from 10.0"), "{}", c[0].message);
    // A window where every frame came has no note.
    assert!(c[1].pass, "{}", c[1].message);
    assert!(!c[1].message.contains("not judged"), "{}", c[1].message);
}

#[test]
fn an_at_end_check_whose_sender_died_before_the_end_judges_nothing() {
    let c = checks(&format!(
        "{BMS_SILENT_FROM_5}\
         [[check]]\nname = \"closed_at_end\"\nkind = \"signal_range\"\n\
         signal = \"BMS_State.ContactorState\"\nmin = 2\nmax = 2\nat_end = true\n"
    ));
    judged_nothing(&c[0], "no BMS_State frame in the last 300 ms of the window");
}
