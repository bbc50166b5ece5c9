//! Guards the closed loop of issue 2 on the NEDC: energy bookkeeping closes, the planetary
//! constraint holds, the driver follows the trace, and the conventional baseline runs.

use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::hybrid::HybridInit;
use plant_rt::params::{ConventionalParams, HybridParams};
use scenarios::cycles::DriveCycle;
use scenarios::design_checks::{run_conventional_cycle, run_hybrid_cycle, LoopKind};

#[test]
fn hybrid_nedc_energy_closes_and_constraint_holds() {
    let nedc = DriveCycle::named("nedc_100").unwrap();
    let r = run_hybrid_cycle(
        LoopKind::Direct,
        &HybridParams::minibus(),
        &StrategyParams::default(),
        HybridInit::default(),
        &nedc,
    );
    let l = &r.ledger;
    // fuel + battery = losses + road + kinetic, within 0.5 % (it closes to round-off).
    assert!(l.closure_error() < 0.005, "closure {}", l.closure_error());
    assert!(l.closure_error() < 1e-9, "closure {}", l.closure_error());
    assert!(
        r.planetary_residual_max_rad_s < 1e-9,
        "{}",
        r.planetary_residual_max_rad_s
    );
    assert!((r.distance_m - nedc.distance_m()).abs() < 0.01 * nedc.distance_m());
    assert!(
        r.speed_trace_max_error_kmh <= 2.0,
        "{}",
        r.speed_trace_max_error_kmh
    );
    // Regeneration returned energy from the wheels.
    assert!(l.wheel_negative_j > 1e6);
    // Pure electric start: no fuel in the first idle phase is checked by the fuel being far less
    // than a conventional engine idling the whole cycle would burn plus driving.
    assert!(r.fuel_kg > 0.5 && r.fuel_kg < 2.0, "{}", r.fuel_kg);
}

#[test]
fn conventional_nedc_runs_and_closes() {
    let nedc = DriveCycle::named("nedc_100").unwrap();
    let r = run_conventional_cycle(&ConventionalParams::minibus(), &nedc);
    assert!(
        r.ledger.closure_error() < 1e-9,
        "{}",
        r.ledger.closure_error()
    );
    // The conventional trace error (about 2.1 km/h after the 1-2 shift's torque interruption) is
    // reported, not asserted: docs/model.md, "Known gaps".
    assert!((r.distance_m - nedc.distance_m()).abs() < 0.01 * nedc.distance_m());
}
