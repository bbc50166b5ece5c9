//! Issue 4: the checked-in `docs/network.md` is exactly what the DBC generates.

use io_adapters::dbc::{doc, Network};

#[test]
fn docs_network_md_matches_the_dbc() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/network.md");
    let checked_in = std::fs::read_to_string(path).expect("docs/network.md exists");
    let generated = doc::network_markdown(&Network::minibus().unwrap());
    assert!(
        checked_in == generated,
        "docs/network.md is stale: run `{}`",
        doc::REGENERATE
    );
    // And it says what a reader looks for.
    for needle in [
        "| 0x110 | HCU_MotorCmd | HCU | MCU | 10 | 8 | yes |",
        "MotorTorqueCmd",
        "0 Neutral, 1 Climb, 2 Urban, 3 Cruise",
    ] {
        assert!(generated.contains(needle), "missing {needle}");
    }
}
