//! Issue 4 (stop 24): contactors that do not do what they are told. `contactor_open` keeps the
//! contacts open (a contactor that drops out under load, or never closes), `contactor_welded`
//! keeps them closed once closed. The BMS learns of either only through what it senses: the link
//! voltage leaving the pack's while Closed is a dropout (a trip, `BmsFaultContactor`), current
//! with the link at the pack's voltage after it opened is a weld (`ContactorState` Welded). Until
//! stop 24 the plant's contactor was whatever the BMS reported, so neither could be tested.

mod scenario_run;

use scenario_run::{check, columns, run};

/// A 12 s launch with the accelerator floored, with `faults` and `checks`.
fn launch(faults: &str, checks: &str) -> String {
    format!(
        "name = \"c\"\n[drive]\n[[drive.segment]]\nkind = \"full_accelerator\"\n\
         duration_s = 12.0\n[output]\ntelemetry_period_ms = 1\n{faults}{checks}"
    )
}

fn range(name: &str, signal: &str, window: &str, min: f64, max: f64) -> String {
    format!(
        "[[check]]\nname = \"{name}\"\nkind = \"signal_range\"\nsignal = \"{signal}\"\n{window}\
         min = {min}\nmax = {max}\n"
    )
}

const COLUMNS: [&str; 6] = [
    "t_s",
    "main_contactor",
    "battery_current_a",
    "motor_torque_nm",
    "hv_link_voltage_v",
    "vehicle_speed_kmh",
];

/// The contactor drops out at 5 s under a floored launch (about 120 A), for 3 s. The inverter
/// empties the link to its 200 V cutoff within a step; the BMS sees the link 15 V from the pack
/// for 50 ms and trips: `BmsFaultContactor`, state Fault, latched, so the contactor stays open
/// after the fault's window closes. The HCU goes to its engine-only limp home and the minibus
/// keeps accelerating. Without the fault the BMS reports nothing of the kind.
#[test]
fn a_contactor_that_drops_out_under_load_is_found_by_the_bms_within_100_ms() {
    let checks = [
        range(
            "closed_before",
            "BMS_State.ContactorState",
            "from = 0.3\nto = 5.0\n",
            2.0,
            2.0,
        ),
        range(
            "no_flag_before",
            "BMS_State.BmsFaultContactor",
            "to = 5.0\n",
            0.0,
            0.0,
        ),
        range(
            "fault_after",
            "BMS_State.ContactorState",
            "from = 5.1\n",
            4.0,
            4.0,
        ),
        range(
            "flag_after",
            "BMS_State.BmsFaultContactor",
            "from = 5.1\n",
            1.0,
            1.0,
        ),
    ]
    .concat();
    let out = run(&launch(
        "[[fault]]\nkind = \"contactor_open\"\ncomponent = \"main_contactor\"\nfrom = 5.0\nto = 8.0\n",
        &checks,
    ));
    for name in [
        "closed_before",
        "no_flag_before",
        "fault_after",
        "flag_after",
    ] {
        assert!(
            check(&out, name).pass,
            "{name}: {}",
            check(&out, name).message
        );
    }
    let rows = columns(&out, &COLUMNS);
    let at = |t: f64| rows.iter().position(|r| r[0] >= t - 1e-9).unwrap();
    let drop = at(5.001);
    assert!(rows[drop - 1][2] > 100.0, "{} A before", rows[drop - 1][2]);
    // Open from the dropout to the end: the pack gives nothing.
    for r in &rows[drop..] {
        assert_eq!((r[1], r[2]), (0.0, 0.0), "at {} s", r[0]);
    }
    // The inverter on the link alone: at its under-voltage cutoff within two steps.
    assert!(rows[drop + 1][4] <= 200.1, "link {} V", rows[drop + 1][4]);
    // Limp home: the motor gives nothing from 200 ms after the dropout, the engine drives.
    assert!(rows[at(5.2)..].iter().all(|r| r[3] == 0.0));
    let (v_drop, v_end) = (rows[drop][5], rows.last().unwrap()[5]);
    assert!(v_end > v_drop + 10.0, "{v_drop} -> {v_end} km/h");

    // Negative control: the same launch without the fault.
    let clean = run(&launch("", &checks));
    assert!(check(&clean, "no_flag_before").pass);
    assert!(!check(&clean, "fault_after").pass);
    assert!(!check(&clean, "flag_after").pass);
}

/// A contactor that never closes: the precharge cannot charge the link, the BMS ends it in
/// Fault after 1 s with `BmsFaultPrecharge` (not `BmsFaultContactor`: it never saw it closed).
#[test]
fn a_contactor_that_never_closes_ends_the_precharge_in_fault() {
    let checks = [
        range(
            "fault",
            "BMS_State.ContactorState",
            "from = 1.1\n",
            4.0,
            4.0,
        ),
        range(
            "precharge_flag",
            "BMS_State.BmsFaultPrecharge",
            "from = 1.1\n",
            1.0,
            1.0,
        ),
        range(
            "no_contactor_flag",
            "BMS_State.BmsFaultContactor",
            "",
            0.0,
            0.0,
        ),
    ]
    .concat();
    let out = run(&launch(
        "[[fault]]\nkind = \"contactor_open\"\ncomponent = \"main_contactor\"\nat = 0.0\n",
        &checks,
    ));
    for name in ["fault", "precharge_flag", "no_contactor_flag"] {
        assert!(
            check(&out, name).pass,
            "{name}: {}",
            check(&out, name).message
        );
    }
    for r in columns(&out, &COLUMNS) {
        assert_eq!(
            (r[1], r[2], r[3], r[4]),
            (0.0, 0.0, 0.0, 0.0),
            "at {} s",
            r[0]
        );
    }
}

/// The HCU is made to believe a 400 A DCL; the BMS trips on over-current and opens the contactor
/// under load, but its contacts are welded: they stay closed. The BMS sees the auxiliaries'
/// current still flowing with the link at the pack's voltage and reports Welded within 200 ms
/// (+ a sensing frame) of opening, with `BmsFaultContactor`; the HCU, seeing Welded, keeps the
/// motor off. Without the weld the same run reports Fault and the pack gives nothing.
#[test]
fn welded_contacts_keep_the_pack_connected_and_the_bms_reports_the_weld() {
    let lie =
        "[[fault]]\nkind = \"signal_override\"\nsignal = \"BMS_Limits.DischargeCurrentLimit\"\n\
               value = 400.0\nat = 0.0\n";
    let weld = "[[fault]]\nkind = \"contactor_welded\"\ncomponent = \"main_contactor\"\nat = 0.0\n";
    let checks = [
        range(
            "welded_at_end",
            "BMS_State.ContactorState",
            "at_end = true\n",
            3.0,
            3.0,
        ),
        range(
            "flag_at_end",
            "BMS_State.BmsFaultContactor",
            "at_end = true\n",
            1.0,
            1.0,
        ),
        range(
            "closed_at_end",
            "main_contactor",
            "at_end = true\n",
            2.0,
            2.0,
        ),
    ]
    .concat();
    let out = run(&launch(&format!("{lie}{weld}"), &checks));
    for name in ["welded_at_end", "flag_at_end", "closed_at_end"] {
        assert!(
            check(&out, name).pass,
            "{name}: {}",
            check(&out, name).message
        );
    }
    let rows = columns(&out, &COLUMNS);
    // The contacts never opened after closing.
    let closed = rows.iter().position(|r| r[1] == 2.0).unwrap();
    assert!(rows[closed..].iter().all(|r| r[1] == 2.0));
    // At the end the motor is off and the pack feeds the 12 V net's DC/DC (1 kW, about 3 A).
    let end = rows.last().unwrap();
    assert_eq!(end[3], 0.0);
    assert!((2.5..4.0).contains(&end[2]), "{} A at the end", end[2]);

    // Negative control: the same trip without the weld is a plain Fault, and the pack is cut.
    let clean = run(&launch(lie, &checks));
    assert!(!check(&clean, "welded_at_end").pass);
    assert!(!check(&clean, "flag_at_end").pass);
    assert!(!check(&clean, "closed_at_end").pass);
    assert_eq!(columns(&clean, &COLUMNS).last().unwrap()[2], 0.0);
}
