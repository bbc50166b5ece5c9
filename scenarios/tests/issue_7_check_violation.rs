//! Issue 7: `Evaluator::violated` turns true at the tick a check's worst value first crosses its
//! limit (the publisher's check-violation event), never for end-of-run checks.

use std::path::Path;

use scenarios::checks::{Evaluator, Sample};
use scenarios::scenario;

fn evaluators(checks: &str) -> Vec<Evaluator> {
    let text = format!(
        "name = \"v\"\ndescription = \"d\"\n[drive]\ncycle = \"nedc_100\"\n[end]\ntime_s = 10.0\n{checks}"
    );
    let s = scenario::parse("v.toml", &text, Path::new(".")).expect("valid scenario");
    s.checks.iter().map(Evaluator::new).collect()
}

fn at(t_s: f64, speed_kmh: f64, soc: f64) -> Sample {
    let mut x = Sample::default();
    x.s.t_s = t_s;
    x.s.vehicle_speed_m_s = speed_kmh / 3.6;
    x.s.battery_soc = soc;
    x
}

#[test]
fn a_range_check_is_violated_from_the_first_sample_outside_and_stays_so() {
    let mut e = evaluators(
        "[[check]]\nname = \"slow\"\nkind = \"signal_range\"\nsignal = \"vehicle_speed_kmh\"\nmax = 10.0\n\
         [[check]]\nname = \"soc\"\nkind = \"soc_range\"\nmin = 0.5\nat_end = true\n",
    );
    let mut first = None;
    for (k, v) in [0.0, 5.0, 9.9, 10.5, 3.0, 2.0].into_iter().enumerate() {
        for ev in &mut e {
            ev.observe(&at(k as f64, v, 0.4), None);
        }
        if e[0].violated() && first.is_none() {
            first = Some(k);
        }
        if first.is_some() {
            assert!(e[0].violated(), "stays violated at {k}");
        }
        assert!(
            !e[1].violated(),
            "an at_end check is judged at the end only"
        );
    }
    assert_eq!(first, Some(3));
    assert_eq!(e[0].name(), "slow");
}
