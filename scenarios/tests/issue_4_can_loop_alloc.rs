//! Guards issue 4: the CAN loop's tick allocates nothing after warm-up (counting allocator; this
//! binary holds only this test).

use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::driver::DriverParams;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::HybridParams;
use scenarios::can_loop::CanLoop;
use scenarios::cycles::DriveCycle;
use scenarios::direct::DriverInput;

mod common;

#[test]
fn can_loop_tick_allocates_nothing() {
    let nedc = DriveCycle::named("nedc_100").unwrap();
    let mut sim = CanLoop::new(
        HybridParams::minibus(),
        HybridInit::default(),
        StrategyParams::default(),
    )
    .unwrap();
    let env = Environment::default();
    let preview = DriverParams::default().preview_s;
    let input = |t: f64| DriverInput::Track {
        target_m_s: nedc.speed_m_s(t),
        target_ahead_m_s: nedc.speed_m_s(t + preview),
    };
    // Warm-up: the first ECE cycle.
    for k in 0..195_000u64 {
        sim.step(input(k as f64 * 1e-3), &env);
    }
    let frames_before = sim.bus.frames_on_bus();
    // The second ECE cycle (start, electric drive, engine start, hybrid, regeneration).
    let ((), allocations) = common::allocations_during(|| {
        for k in 195_000..390_000u64 {
            sim.step(input(k as f64 * 1e-3), &env);
        }
    });
    assert!(sim.bus.frames_on_bus() - frames_before > 100_000);
    assert_eq!(sim.frames_lost(), 0);
    assert_eq!(allocations, 0, "allocations in the CAN loop tick");
}
