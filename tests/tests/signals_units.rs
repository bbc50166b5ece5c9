//! `GET /signals` of `bench serve` gives a quantity the unit it has everywhere else
//! (docs/telemetry.md, "One name and unit per quantity": codes have none). Until stop 22 it gave
//! `engine_state`, `clutch_state`, the brake states and `driveline_mode` the unit `code`, while
//! `gear` and `main_contactor` in the same answer and the loggers' CSV and MF4 had none.

mod issue_8_common;

use std::collections::BTreeMap;

use issue_8_common::Server;

#[test]
fn signals_have_the_units_of_the_telemetry_csv_and_the_loggers() {
    let s = Server::start("signals_units", &[]);
    let r = s.get("/signals");
    assert_eq!(r.status, 200, "{}", r.text());
    let served: BTreeMap<String, String> = r.json()["signals"]
        .as_array()
        .expect("signals")
        .iter()
        .map(|v| {
            (
                v["name"].as_str().unwrap().to_string(),
                v["unit"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let elsewhere = scenarios::checks::PLANT_SIGNALS
        .iter()
        .map(|p| ("telemetry.csv", p.name, p.unit))
        .chain(
            io_adapters::telemetry::SIGNALS
                .iter()
                .map(|p| ("the loggers", p.name, p.unit)),
        );
    let mut shared = 0;
    for (where_, name, unit) in elsewhere {
        if let Some(u) = served.get(name) {
            assert_eq!(
                u, unit,
                "`{name}`: unit `{u}` in /signals, `{unit}` in {where_}"
            );
            shared += 1;
        }
    }
    // The state codes the loggers carry are among them (not a test that compares nothing).
    for name in [
        "engine_state",
        "clutch_state",
        "sun_brake_state",
        "ring_brake_state",
    ] {
        assert!(
            io_adapters::telemetry::SIGNALS
                .iter()
                .any(|p| p.name == name),
            "{name}"
        );
    }
    assert!(shared > 30, "{shared} names compared");
    // Codes alike within the answer: the driveline mode (only here) as gear and the contactor.
    for code in ["driveline_mode", "gear", "main_contactor", "engine_state"] {
        assert_eq!(served[code], "", "`{code}` is a code: no unit");
    }
}
