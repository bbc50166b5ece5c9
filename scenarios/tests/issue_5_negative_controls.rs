//! Issue 5, "checks must be able to fail": every safety check of the CAN library scenarios is
//! run twice, with the reference controllers as shipped (it passes) and with them deliberately
//! broken through the CAN loop's test-only switches (it fails, with the message that says why).
//! The MCU scenarios' recovery checks (the HCU clears the MCU's watchdog latch) are held to the
//! same pattern.

use std::path::{Path, PathBuf};

use io_adapters::hcu::node::HcuTestSwitches;
use scenarios::can_runner::{run_can, TestSwitches};
use scenarios::checks::CheckResult;
use scenarios::scenario::{load, parse, Scenario};

fn library(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("library")
        .join(format!("{name}.toml"))
}

fn scenario(name: &str) -> Scenario {
    load(&library(name)).unwrap_or_else(|e| panic!("{e}"))
}

fn checks(s: &Scenario, switches: TestSwitches) -> Vec<CheckResult> {
    run_can(s, switches, &|_| {}, &mut scenarios::tap::NoTap)
        .unwrap_or_else(|e| panic!("{e}"))
        .result
        .checks
}

fn check<'a>(results: &'a [CheckResult], name: &str) -> &'a CheckResult {
    results
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no check `{name}`"))
}

/// Runs `name` as shipped and broken: every check passes first; then each check in `failing`
/// fails with a message containing its text. A safe-state failure reads either "never reached
/// after fault #1 opened at T s" or "N ms after fault #1 opened at T s, allowed M ms" (the
/// broken controller may reach zero torque by chance, e.g. standing still, much later).
fn passes_then_fails(name: &str, broken: TestSwitches, failing: &[(&str, &str)]) {
    let s = scenario(name);
    let good = checks(&s, TestSwitches::default());
    for c in &good {
        assert!(c.pass, "{name} as shipped: {}", c.message);
    }
    let bad = checks(&s, broken);
    for (check_name, expect) in failing {
        let c = check(&bad, check_name);
        assert!(
            !c.pass,
            "{name} broken: `{check_name}` still passes: {}",
            c.message
        );
        assert!(
            c.message.contains(expect),
            "{name} broken: `{check_name}` fails for another reason: {}",
            c.message
        );
    }
}

/// The reference controllers as shipped: no test switch on.
const SHIPPED: TestSwitches = TestSwitches {
    hcu: HcuTestSwitches {
        ignore_bms_timeout: false,
        ignore_bms_limits: false,
        skip_mcu_fault_clear: false,
        drive_on_unusable_battery: false,
    },
    mcu_ignore_watchdog: false,
    mcu_no_active_discharge: false,
    ignition_unwired: false,
    bms_forgets_weld: false,
};

const IGNORE_BMS_TIMEOUT: TestSwitches = TestSwitches {
    hcu: HcuTestSwitches {
        ignore_bms_timeout: true,
        ..SHIPPED.hcu
    },
    ..SHIPPED
};

const IGNORE_WATCHDOG: TestSwitches = TestSwitches {
    mcu_ignore_watchdog: true,
    ..SHIPPED
};

#[test]
fn bms_timeout_safe_state_fails_when_the_hcu_ignores_the_bms_timeout() {
    passes_then_fails(
        "bms_timeout_safe_state",
        IGNORE_BMS_TIMEOUT,
        &[
            ("safe_state", "after fault #1 opened at 322.000 s"),
            ("motor_disabled", "outside <= 0"),
        ],
    );
}

#[test]
fn bms_counter_stuck_fails_when_the_hcu_ignores_the_bms_validity() {
    passes_then_fails(
        "bms_counter_stuck",
        IGNORE_BMS_TIMEOUT,
        &[
            ("safe_state", "after fault #1 opened at 322.000 s"),
            ("motor_disabled", "outside <= 0"),
        ],
    );
}

#[test]
fn can_bus_off_recovery_fails_when_the_hcu_ignores_the_bms_timeout() {
    passes_then_fails(
        "can_bus_off_recovery",
        IGNORE_BMS_TIMEOUT,
        &[("safe_state", "after fault #1 opened at 125.000 s")],
    );
}

#[test]
fn mcu_watchdog_fails_without_the_watchdog() {
    passes_then_fails(
        "mcu_watchdog",
        IGNORE_WATCHDOG,
        &[
            ("safe_state", "after fault #1 opened at 125.000 s"),
            ("watchdog_trips", "outside >= 1"),
        ],
    );
}

#[test]
fn mcu_checksum_error_fails_without_the_watchdog() {
    passes_then_fails(
        "mcu_checksum_error",
        IGNORE_WATCHDOG,
        &[
            ("safe_state", "after fault #1 opened at 125.000 s"),
            ("watchdog_trips", "outside >= 1"),
        ],
    );
}

#[test]
fn bms_regen_ccl_limit_fails_when_the_hcu_ignores_the_bms_limits() {
    passes_then_fails(
        "bms_regen_ccl_limit",
        TestSwitches {
            hcu: HcuTestSwitches {
                ignore_bms_limits: true,
                ..SHIPPED.hcu
            },
            ..SHIPPED
        },
        &[
            ("bms_limits", "worst excess over the limits"),
            ("regen_current", "outside >= -40"),
        ],
    );
}

/// The same scenario with its text changed (`from` -> `to`): a fault made worse or removed.
fn variant(name: &str, from: &str, to: &str) -> Scenario {
    let path = library(name);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains(from), "{name} has no `{from}`");
    let text = text.replace(from, to);
    parse(&path.display().to_string(), &text, path.parent().unwrap())
        .unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn babbling_node_frame_rates_fail_when_the_babble_floods_the_bus() {
    // Without `period_ms` the babbler keeps its queue full: 100 % of the bus at identifier 1.
    let s = variant("babbling_node", "period_ms = 0.29\n", "");
    let r = checks(&s, TestSwitches::default());
    for name in ["motor_cmd_rate", "bms_limits_rate", "engine_status_rate"] {
        let c = check(&r, name);
        assert!(!c.pass, "{}", c.message);
        assert!(c.message.contains("outside"), "{}", c.message);
    }
}

#[test]
fn babbling_node_starvation_checks_fail_without_the_babble() {
    // The lowest-priority frames starve because of the babble: with a 1 ms babble they keep
    // their 10 Hz, and the starvation checks see it.
    let s = variant(
        "babbling_node",
        "from = 100.0\nto = 160.0",
        "from = 100.0\nto = 100.001",
    );
    let r = checks(&s, TestSwitches::default());
    for name in ["thermal_starved", "cells_starved"] {
        let c = check(&r, name);
        assert!(!c.pass, "{}", c.message);
        assert!(c.message.contains("outside"), "{}", c.message);
    }
    for name in ["thermal_back", "cells_back"] {
        assert!(check(&r, name).pass, "{}", check(&r, name).message);
    }
}

#[test]
fn signal_override_pack_current_soc_check_fails_without_the_override() {
    // The frozen BMS estimate is the fault's doing: with true sensing the estimate moves.
    let s = variant(
        "signal_override_pack_current",
        "kind = \"signal_override\"\nsignal = \"PLANT_PackSense.PackCurrentSensed\"\nvalue = 0.0\n",
        "kind = \"signal_override\"\nsignal = \"PLANT_PackSense.PackTempSensed\"\nvalue = 25.0\n",
    );
    let r = checks(&s, TestSwitches::default());
    let c = check(&r, "bms_soc_frozen");
    assert!(!c.pass, "{}", c.message);
    assert!(c.message.contains("outside 64 ..= 66"), "{}", c.message);
    // A current that explains the voltage is not flagged, and the limits stay up.
    let c = check(&r, "implausible_current_flagged");
    assert!(!c.pass, "{}", c.message);
    assert!(c.message.contains("outside >= 1"), "{}", c.message);
    let c = check(&r, "limits_ramped_to_zero");
    assert!(!c.pass, "{}", c.message);
    assert!(c.message.contains("outside <= 0"), "{}", c.message);
}

#[test]
fn signal_override_pack_current_fails_when_the_hcu_drives_on_an_unusable_battery() {
    // With both limits at 0 and no limp home, the strategy waits for motor torque that never
    // comes: the minibus stands still from its next stop on.
    passes_then_fails(
        "signal_override_pack_current",
        TestSwitches {
            hcu: HcuTestSwitches {
                drive_on_unusable_battery: true,
                ..SHIPPED.hcu
            },
            ..SHIPPED
        },
        &[("engine_drives_on", "worst speed error")],
    );
}

const SKIP_MCU_FAULT_CLEAR: TestSwitches = TestSwitches {
    hcu: HcuTestSwitches {
        skip_mcu_fault_clear: true,
        ..SHIPPED.hcu
    },
    ..SHIPPED
};

#[test]
fn mcu_watchdog_recovery_fails_when_the_hcu_does_not_clear_the_latch() {
    // Without the enable-low step the MCU stays latched off after the commands return.
    passes_then_fails(
        "mcu_watchdog",
        SKIP_MCU_FAULT_CLEAR,
        &[
            ("watchdog_cleared", "outside <= 0"),
            ("motor_back", "outside >= 50"),
        ],
    );
}

#[test]
fn mcu_checksum_error_recovery_fails_when_the_hcu_does_not_clear_the_latch() {
    passes_then_fails(
        "mcu_checksum_error",
        SKIP_MCU_FAULT_CLEAR,
        &[
            ("watchdog_cleared", "outside <= 0"),
            ("motor_back", "outside >= 50"),
        ],
    );
}

#[test]
fn bms_limit_falls_hot_pack_fails_without_a_reaction_time() {
    // The same run judged against the limit of the same millisecond: the current that was
    // drawn before the limit fell is over it for the tens of ms the controllers take.
    let s = scenario("bms_limit_falls_hot_pack");
    let good = checks(&s, TestSwitches::default());
    for c in &good {
        assert!(c.pass, "as shipped: {}", c.message);
    }
    let s = variant("bms_limit_falls_hot_pack", "reaction_ms = 100\n", "");
    let c = checks(&s, TestSwitches::default());
    let c = check(&c, "limit_followed_within_100_ms");
    assert!(!c.pass, "{}", c.message);
    assert!(c.measured > 50.0, "{}", c.message);
    assert!(
        c.message.contains("discharge limit 30.000 A") && !c.message.contains("the largest of"),
        "{}",
        c.message
    );
}

const NO_ACTIVE_DISCHARGE: TestSwitches = TestSwitches {
    mcu_no_active_discharge: true,
    ..SHIPPED
};

/// Stop 26: the three scenarios in which the BMS opens the contactor judge the MCU's active
/// discharge. With an MCU that never discharges, the links keep their charge (near 300 V, the
/// bleeder's 10 s) and the welded pack feeds only the DC/DC, with no discharge fault.
#[test]
fn the_active_discharge_checks_fail_without_the_discharge() {
    passes_then_fails(
        "bms_overcurrent_opens_contactor",
        NO_ACTIVE_DISCHARGE,
        &[("link_discharged", "outside <= 60")],
    );
    passes_then_fails(
        "contactor_dropout_under_load",
        NO_ACTIVE_DISCHARGE,
        &[("link_discharged", "outside <= 60")],
    );
    passes_then_fails(
        "contactor_welded_after_trip",
        NO_ACTIVE_DISCHARGE,
        &[
            ("pack_feeds_the_discharge_resistor", "outside 5.5 ..= 7"),
            ("discharge_fails_on_the_weld", "outside >= 1"),
        ],
    );
}

/// Stop 27: the key cycle's checks fail on a bench whose ignition reaches no device (a
/// `key_off` segment then changes nothing: the contactor stays closed, the link charged, every
/// device awake, a BMS trip latched), and the weld's checks after the key-on fail with a BMS that forgets the weld
/// (it precharges onto the welded contacts, closes and gives current again).
#[test]
fn the_key_cycle_checks_fail_without_the_ignition_or_the_weld_memory() {
    passes_then_fails(
        "key_cycle",
        TestSwitches {
            ignition_unwired: true,
            ..SHIPPED
        },
        &[
            ("contactor_opens_at_key_off", "outside <= 0"),
            ("bms_reports_open", "outside <= 0"),
            ("link_discharged", "outside <= 60"),
            ("hcu_asleep", "outside <= 0 Hz"),
            ("mcu_asleep", "outside <= 0 Hz"),
            ("ecu_asleep", "outside <= 0 Hz"),
            ("bms_asleep", "outside <= 0 Hz"),
        ],
    );
    passes_then_fails(
        "key_cycle_clears_bms_trip",
        TestSwitches {
            ignition_unwired: true,
            ..SHIPPED
        },
        &[
            ("engine_stops_at_key_off", "outside <= 0"),
            ("closed_after_key_on", "outside 2 ..= 2"),
            ("motor_drives_again", "outside >= 100"),
        ],
    );
    passes_then_fails(
        "contactor_welded_at_key_off",
        TestSwitches {
            bms_forgets_weld: true,
            ..SHIPPED
        },
        &[
            ("bms_reports_welded", "outside 3 ..= 3"),
            ("no_current_after_key_on", "outside <= 0"),
            ("motor_off_after_key_on", "outside 0 ..= 0"),
        ],
    );
}
