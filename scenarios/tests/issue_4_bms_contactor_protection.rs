//! Issue 4, stop 23 (BMS contactor protection): on the CAN loop the emulated BMS judges its
//! precharge on the DC-link voltage the PLANT node senses, and opens the main contactor on its
//! own faults, as a real BMS does; the plant's contactor follows `BMS_State.ContactorState`.
//! Until stop 23 the BMS closed on a 300 ms timer and never opened: over-current was reported
//! only, and a lost sensing only zeroed the limits.

mod scenario_run;

use scenario_run::{check, columns, run};

/// A 12 s launch with the accelerator floored; `fault` is what the HCU is made to believe.
fn hard_acceleration(fault: &str) -> String {
    format!(
        "name = \"oc\"\n[drive]\n[[drive.segment]]\nkind = \"full_accelerator\"\n\
         duration_s = 12.0\n[output]\ntelemetry_period_ms = 1\n{fault}\
         [[check]]\nname = \"closed_first\"\nkind = \"signal_range\"\nsignal = \"main_contactor\"\n\
         from = 0.3\nto = 5.0\nmin = 2.0\n\
         [[check]]\nname = \"bms_fault\"\nkind = \"signal_range\"\n\
         signal = \"BMS_State.ContactorState\"\nat_end = true\nmin = 4.0\nmax = 4.0\n\
         [[check]]\nname = \"open_at_end\"\nkind = \"signal_range\"\nsignal = \"main_contactor\"\n\
         at_end = true\nmax = 0.0\n"
    )
}

/// The HCU receives a `BMS_Limits` whose DCL says 400 A (the BMS's own is about 130 A): on a
/// hard acceleration it lets the motor draw up to its power. The BMS's over-current (pack current
/// above its DCL + 20 A for 500 ms) sets its flag, 500 ms more trip it: its limits go to 0, which
/// the HCU does not see; the current stays above the 20 A break current, so after the 300 ms
/// emergency time the BMS opens anyway. The pack current goes to 0 and the plant's contactor
/// follows. The same run without the override never opens.
#[test]
fn an_hcu_that_ignores_the_limits_gets_its_contactor_opened_by_the_bms() {
    let out = run(&hard_acceleration(
        "[[fault]]\nkind = \"signal_override\"\nsignal = \"BMS_Limits.DischargeCurrentLimit\"\n\
         value = 400.0\nat = 0.0\n",
    ));
    for name in ["closed_first", "bms_fault", "open_at_end"] {
        assert!(check(&out, name).pass, "{}", check(&out, name).message);
    }
    let rows = columns(
        &out,
        &[
            "t_s",
            "main_contactor",
            "battery_current_a",
            "discharge_limit_a",
        ],
    );
    // The first tick the current is above the BMS's own DCL + 20 A (its over-current condition).
    let over = rows
        .iter()
        .find(|r| r[1] == 2.0 && r[2] > r[3] + 20.0)
        .expect("the motor draws beyond the BMS's DCL");
    let closed_at = rows.iter().position(|r| r[1] == 2.0).unwrap();
    let open = rows[closed_at..]
        .iter()
        .position(|r| r[1] == 0.0)
        .map(|k| closed_at + k)
        .expect("the contactor opened");
    let (t_over, t_open) = (over[0], rows[open][0]);
    // 500 ms to the flag + 500 ms more + the 300 ms emergency time; the BMS sees the current up
    // to 15 ms late (PLANT_PackSense every 10 ms, the BMS at phase 5) and the PLANT node reads
    // BMS_State at its next 10 ms step.
    let delay_s = t_open - t_over;
    assert!(
        (1.3..=1.34).contains(&delay_s),
        "opened {delay_s} s after the over-current"
    );
    // It opened under load (the HCU never saw the zero limits) ...
    let before = rows[open - 1][2];
    assert!(before > 100.0, "{before} A just before opening");
    // ... and from then the pack gives nothing.
    for r in &rows[open..] {
        assert_eq!(r[1], 0.0, "at {} s", r[0]);
        assert_eq!(r[2], 0.0, "pack current at {} s", r[0]);
    }
    // Its own DCL was 0 from the trip (300 ms before the opening) on.
    let trip_row = rows.iter().position(|r| r[0] >= t_open - 0.28).unwrap();
    assert!(rows[trip_row..].iter().all(|r| r[3] == 0.0));

    // Negative control: the HCU sees the true limits; the BMS never trips.
    let clean = run(&hard_acceleration(""));
    assert!(check(&clean, "closed_first").pass);
    assert!(
        !check(&clean, "bms_fault").pass,
        "{}",
        check(&clean, "bms_fault").message
    );
    assert!(!check(&clean, "open_at_end").pass);
}

/// The link voltage the BMS receives stays at 100 V (the override on `PLANT_PackSense`): the
/// precharge never completes; after 1 s the BMS reports Fault with `BmsFaultPrecharge`, its
/// limits stay 0, the contactor opens and the motor never drives.
#[test]
fn a_precharge_that_never_reaches_the_pack_voltage_ends_in_fault() {
    let text = "name = \"pre\"\n[drive]\n[[drive.segment]]\nkind = \"full_accelerator\"\n\
        duration_s = 3.0\n[output]\ntelemetry_period_ms = 1\n\
        [[fault]]\nkind = \"signal_override\"\nsignal = \"PLANT_PackSense.LinkVoltageSensed\"\n\
        value = 100.0\nat = 0.0\n\
        [[check]]\nname = \"precharging\"\nkind = \"signal_range\"\nsignal = \"main_contactor\"\n\
        from = 0.05\nto = 0.95\nmin = 1.0\nmax = 1.0\n\
        [[check]]\nname = \"open\"\nkind = \"signal_range\"\nsignal = \"main_contactor\"\n\
        from = 1.05\nmax = 0.0\n\
        [[check]]\nname = \"flag\"\nkind = \"signal_range\"\n\
        signal = \"BMS_State.BmsFaultPrecharge\"\nat_end = true\nmin = 1.0\n\
        [[check]]\nname = \"state\"\nkind = \"signal_range\"\nsignal = \"BMS_State.ContactorState\"\n\
        from = 1.05\nmin = 4.0\nmax = 4.0\n\
        [[check]]\nname = \"dcl\"\nkind = \"signal_range\"\n\
        signal = \"BMS_Limits.DischargeCurrentLimit\"\nmax = 0.0\n\
        [[check]]\nname = \"no_motor\"\nkind = \"signal_range\"\nsignal = \"motor_torque_nm\"\n\
        min = 0.0\nmax = 0.0\n\
        [[check]]\nname = \"no_pack_current\"\nkind = \"signal_range\"\n\
        signal = \"battery_current_a\"\nfrom = 1.05\nmin = 0.0\nmax = 0.0\n";
    let out = run(text);
    for c in &out.result.checks {
        assert!(c.pass, "{}: {}", c.name, c.message);
    }
    // The plant's own link did charge: the failure is the BMS's judgement of what it received.
    let rows = columns(&out, &["t_s", "hv_link_voltage_v", "battery_voltage_v"]);
    let at_0_9 = rows.iter().find(|r| r[0] >= 0.9).unwrap();
    assert!(at_0_9[1] > 0.99 * at_0_9[2], "{:?}", at_0_9);
}

/// PLANT_PackSense dropped from 10 s (ECE-15): the BMS cannot watch its cells. The sensor fault
/// after 100 ms, the limits 0 after 200 ms more (the trip), the contactor open 300 ms after that
/// (it cannot see the current fall). A gap of 200 ms (within the timeout and grace) does not
/// open it.
#[test]
fn lost_sensing_opens_the_contactor_after_the_grace_time_and_a_short_gap_does_not() {
    let go = |to: &str| {
        run(&format!(
            "name = \"sense\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 14.0\n\
             [output]\ntelemetry_period_ms = 1\n\
             [[fault]]\nkind = \"drop\"\nmessage = \"PLANT_PackSense\"\nfrom = 10.0\n{to}\
             [[check]]\nname = \"closed_before\"\nkind = \"signal_range\"\n\
             signal = \"main_contactor\"\nfrom = 0.3\nto = 10.0\nmin = 2.0\n\
             [[check]]\nname = \"open_after\"\nkind = \"signal_range\"\n\
             signal = \"main_contactor\"\nfrom = 10.65\nmax = 0.0\n"
        ))
    };
    let lost = go("");
    for name in ["closed_before", "open_after"] {
        assert!(check(&lost, name).pass, "{}", check(&lost, name).message);
    }
    let rows = columns(&lost, &["t_s", "main_contactor", "discharge_limit_a"]);
    let open_at = rows.iter().find(|r| r[0] > 10.0 && r[1] == 0.0).unwrap()[0];
    // The last frame at 10.0 s (PLANT at phase 0, dropped from 10 s: the last one sent at
    // 9.99 s), seen by the BMS at 9.995 s; the trip beyond 300 ms, the opening 300 ms later,
    // the PLANT node's next step.
    assert!((10.59..=10.63).contains(&open_at), "opened at {open_at} s");
    let limit_zero_at = rows.iter().find(|r| r[0] > 10.0 && r[2] == 0.0).unwrap()[0];
    assert!(
        (open_at - limit_zero_at - 0.3).abs() < 0.015,
        "limits 0 at {limit_zero_at} s, open at {open_at} s"
    );

    let gap = go("to = 10.2\n");
    assert!(check(&gap, "closed_before").pass);
    let open = check(&gap, "open_after");
    assert!(
        !open.pass,
        "a 200 ms gap opened the contactor: {}",
        open.message
    );
    assert_eq!(open.measured, 2.0, "{}", open.message);
}
