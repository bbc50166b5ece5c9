//! Gradeability is a range, not a point: the minibus starts on and climbs every grade up to its
//! gradeability, on both loops. A bisection alone hid that it stayed on the hill-hold brake on
//! 10-15 % grades while it climbed 18-35 %.

use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::hybrid::HybridInit;
use plant_rt::params::{ConventionalParams, HybridParams};
use scenarios::design_checks::{climb, climb_conventional, LoopKind};

#[test]
fn the_minibus_starts_on_and_climbs_every_grade_from_5_to_30_percent() {
    let params = HybridParams::minibus();
    let strategy = StrategyParams::default();
    for kind in [LoopKind::Direct, LoopKind::Can] {
        for grade_pct in [5.0, 10.0, 12.5, 15.0, 20.0, 25.0, 30.0] {
            let r = climb(kind, &params, &strategy, HybridInit::default(), grade_pct);
            assert!(
                r.holds,
                "{kind:?} loop, {grade_pct} % grade: crawl {:.2} km/h, lowest {:.2} km/h",
                r.crawl_speed_kmh, r.min_speed_kmh
            );
        }
    }
}

/// The conventional baseline starts on a grade as a driver would: the hill hold keeps the brake on
/// until the clutch carries the grade, and on steep grades the launch revs to the peak-torque
/// speed. Before, it rolled back 2 km/h on 10 % and could not start on 30 %.
#[test]
fn the_conventional_minibus_starts_on_and_climbs_every_grade_from_5_to_30_percent() {
    let params = ConventionalParams::minibus();
    for grade_pct in [5.0, 10.0, 15.0, 20.0, 25.0, 30.0] {
        let r = climb_conventional(&params, grade_pct);
        assert!(
            r.holds,
            "{grade_pct} % grade: crawl {:.2} km/h, lowest {:.2} km/h",
            r.crawl_speed_kmh, r.min_speed_kmh
        );
    }
}
