//! HIL review, finding B: `signal_override` took values no sender could produce and overrides
//! that did nothing. `value = 2.5` on `BMS_State.ContactorState` ran and went on the wire as 3
//! ("Welded", the codec rounds); an override of `BMS_Limits.Checksum` or `RollingCounter` ran,
//! "touched" 750 frames, and the re-sealing overwrote it. Each is now refused at its position
//! before anything runs (docs/bad-input.md, docs/scenarios.md "Faults").

use std::path::Path;

use scenarios::scenario::{parse, Scenario, ScenarioError};

const BASE: &str = "name = \"t\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 20.0\n";

fn with_override(signal: &str, value: &str) -> String {
    format!("{BASE}[[fault]]\nkind = \"signal_override\"\nsignal = \"{signal}\"\nvalue = {value}\nfrom = 5.0\n")
}

fn parsed(text: &str) -> Scenario {
    parse("s.toml", text, Path::new(".")).unwrap_or_else(|e| panic!("{e}"))
}

fn one_error(text: &str) -> ScenarioError {
    let e = parse("s.toml", text, Path::new("."))
        .err()
        .unwrap_or_else(|| panic!("accepted:\n{text}"))
        .0;
    assert_eq!(e.len(), 1, "{e:?}");
    e.into_iter().next().unwrap()
}

#[test]
fn a_value_outside_a_signals_value_table_is_refused_with_the_table() {
    // b1.toml of the review.
    let e = one_error(&with_override("BMS_State.ContactorState", "2.5"));
    assert_eq!((e.pos.line, e.pos.column), (9, 9), "{e}");
    assert_eq!(
        e.message,
        "`value` = 2.5 is not a value of `BMS_State.ContactorState`; its DBC value table: \
         0 \"Open\", 1 \"Precharge\", 2 \"Closed\", 3 \"Welded\", 4 \"Fault\""
    );
    assert!(e.to_string().starts_with("s.toml:9:9: "), "{e}");
    // An integer the table does not hold is refused too.
    let e = one_error(&with_override("HCU_MotorCmd.MotorDirectionCmd", "3"));
    assert!(
        e.message
            .contains("0 \"Neutral\", 1 \"Forward\", 2 \"Reverse\""),
        "{e}"
    );
}

#[test]
fn a_value_of_the_table_is_accepted_by_number_or_by_name() {
    for (value, physical) in [
        ("2", 2.0),
        ("\"Closed\"", 2.0),
        ("\"Open\"", 0.0),
        ("4.0", 4.0),
    ] {
        let s = parsed(&with_override("BMS_State.ContactorState", value));
        assert_eq!(s.faults[0].value, Some(physical), "{value}");
    }
    let e = one_error(&with_override("BMS_State.ContactorState", "\"Opened\""));
    assert!(
        e.message
            .starts_with("`value` = \"Opened\" is not a value of"),
        "{e}"
    );
    assert_eq!(e.hint, "did you mean `Open`?");
    // A name needs a value table; a sensor fault's value is a number.
    let e = one_error(&with_override(
        "BMS_Limits.DischargeCurrentLimit",
        "\"High\"",
    ));
    assert!(e.message.contains("has no value table"), "{e}");
    let e = one_error(&format!(
        "{BASE}[[fault]]\nkind = \"sensor_stuck\"\nsensor = \"pack_temp\"\nvalue = \"Open\"\nfrom = 5.0\n"
    ));
    assert!(
        e.message
            .contains("a `sensor_stuck` fault's value is a number"),
        "{e}"
    );
}

#[test]
fn a_value_off_the_signals_grid_is_refused_with_the_nearest_values() {
    let e = one_error(&with_override("BMS_Limits.DischargeCurrentLimit", "0.123"));
    assert_eq!(
        e.message,
        "`value` = 0.123 is not a value `BMS_Limits.DischargeCurrentLimit` can carry: \
         the nearest are 0.1 and 0.2"
    );
    // Offset -40, factor 1.
    let e = one_error(&with_override("PLANT_PackSense.PackTempSensed", "25.5"));
    assert!(e.message.ends_with("the nearest are 25 and 26"), "{e}");
    // On the grid: accepted (130.7 A is raw 1307 at 0.1 A; 0.01 V steps).
    for (signal, value) in [
        ("BMS_Limits.DischargeCurrentLimit", "130.7"),
        ("BMS_Limits.DischargeCurrentLimit", "400"),
        ("PLANT_PackSense.PackVoltageSensed", "321.01"),
        ("PLANT_PackSense.PackTempSensed", "-40"),
    ] {
        parsed(&with_override(signal, value));
    }
    // Outside the DBC range is still refused as before.
    let e = one_error(&with_override("BMS_Limits.DischargeCurrentLimit", "400.1"));
    assert!(e.message.contains("is outside 0 ..= 400"), "{e}");
}

#[test]
fn overriding_a_protected_messages_checksum_or_counter_is_refused() {
    // b2.toml of the review: the re-sealing overwrote the override.
    for sig in [
        "BMS_Limits.Checksum",
        "BMS_Limits.RollingCounter",
        "HCU_MotorCmd.Checksum",
    ] {
        let e = one_error(&with_override(sig, "0"));
        assert_eq!((e.pos.line, e.pos.column), (8, 10), "{e}");
        assert!(
            e.message
                .starts_with(&format!("a `signal_override` cannot set `{sig}`")),
            "{e}"
        );
        assert!(
            e.hint.contains("kind = \"checksum\"") && e.hint.contains("kind = \"counter\""),
            "{e}"
        );
    }
}
