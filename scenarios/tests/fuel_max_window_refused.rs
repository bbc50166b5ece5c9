//! Stop 22's review, finding 4: `fuel_max` accepted `from`/`to` and judged the whole run anyway
//! (`fuel_idle_only`, 0..10 s of ECE-15 at rest, reported the run's 12.170 l/100 km). The
//! figure is the run's fuel, SOC-corrected by the run's net battery energy, over the run's
//! distance; a window is refused at its position (docs/bad-input.md, "Fixed later (stop 22)").

use std::path::Path;

use scenarios::scenario::parse;

const FUELWIN: &str = "name = \"fuelwin\"\n[drive]\ncycle = \"ece15\"\n\
                       [[check]]\nname = \"fuel_all\"\nkind = \"fuel_max\"\n\
                       max_l_per_100km = 30\n\
                       [[check]]\nname = \"fuel_idle_only\"\nkind = \"fuel_max\"\n\
                       max_l_per_100km = 30\nfrom = 0.0\nto = 10.0\n";

#[test]
fn a_fuel_max_window_is_refused_at_its_from_and_its_to() {
    let Err(e) = parse("fuelwin.toml", FUELWIN, Path::new(".")) else {
        panic!("a fuel_max window must be refused");
    };
    let e = e.to_string();
    for at in ["fuelwin.toml:12:8: ", "fuelwin.toml:13:6: "] {
        assert!(
            e.contains(&format!(
                "{at}a `fuel_max` check takes no window: it judges the whole run's fuel over \
                 the whole run's distance"
            )),
            "{e}"
        );
    }
    assert!(e.contains("hint: remove `from`/`to`"), "{e}");
}

#[test]
fn a_fuel_max_check_without_a_window_is_accepted() {
    let first = FUELWIN
        .split("[[check]]\nname = \"fuel_idle")
        .next()
        .unwrap();
    let s = parse("fuelwin.toml", first, Path::new(".")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.checks.len(), 1);
}

/// The same review's helper found `no_overruns` taking a window it ignored too: the overrun
/// count is the clock's at the run's end.
#[test]
fn a_no_overruns_window_is_refused_at_its_from() {
    let text = "name = \"ov\"\n[drive]\ncycle = \"ece15\"\n\
                [[check]]\nname = \"ov\"\nkind = \"no_overruns\"\nfrom = 5.0\n";
    let Err(e) = parse("ov.toml", text, Path::new(".")) else {
        panic!("a no_overruns window must be refused");
    };
    let e = e.to_string();
    assert!(
        e.contains(
            "ov.toml:7:8: a `no_overruns` check takes no window: it judges the overruns the \
             clock counted over the whole run"
        ),
        "{e}"
    );
}
