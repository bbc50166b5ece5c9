//! The cost of one 1 ms step of the whole hybrid plant (issue 2: well under a microsecond), in
//! the operating modes the NEDC visits. `cargo bench -p plant-rt --bench plant_step`.

use criterion::{criterion_group, criterion_main, Criterion};
use plant_rt::engine::EngineCommand;
use plant_rt::hybrid::{Environment, HybridCommand, HybridInit, HybridPlant};
use plant_rt::params::HybridParams;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let env = Environment::default();
    let cases = [
        (
            "electric",
            HybridCommand {
                gear: 2,
                sun_brake_engage: true,
                motor_enable: true,
                motor_torque_nm: 120.0,
                ..HybridCommand::default()
            },
        ),
        (
            "hybrid",
            HybridCommand {
                gear: 2,
                clutch_engage: true,
                motor_enable: true,
                motor_torque_nm: 60.0,
                engine: EngineCommand {
                    run: true,
                    torque_nm: 120.0,
                },
                ..HybridCommand::default()
            },
        ),
    ];
    for (name, cmd) in cases {
        let init = HybridInit {
            speed_m_s: 10.0,
            ..HybridInit::default()
        };
        let mut plant = HybridPlant::new(HybridParams::minibus(), init, 1e-3);
        // Warm up into the mode (engine start, clutch lock-up).
        for _ in 0..3000 {
            plant.step(&cmd, &env);
        }
        c.bench_function(&format!("hybrid_plant_step_{name}"), |b| {
            b.iter(|| plant.step(black_box(&cmd), black_box(&env)))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
