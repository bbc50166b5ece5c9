//! Prints a time series of a hybrid or conventional run, for model debugging:
//! `cargo run --release -p scenarios --example trace -- hybrid|conventional accel|nedc|climb GRADE`.

use plant_rt::driver::Pedals;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::{ConventionalParams, HybridParams};
use scenarios::cycles::DriveCycle;
use scenarios::direct::{ConventionalDirectLoop, DriverInput, HybridDirectLoop};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let vehicle = args.get(1).map(String::as_str).unwrap_or("hybrid");
    let what = args.get(2).map(String::as_str).unwrap_or("accel");
    let grade: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let every: u64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(500);
    let nedc = DriveCycle::named("nedc_100").unwrap();
    let env = Environment {
        grade_pct: grade,
        ..Environment::default()
    };
    let duration = match what {
        "nedc" => 1180.0,
        "climb" => 60.0,
        _ => 60.0,
    };
    let input = |t: f64| match what {
        "nedc" => DriverInput::Track {
            target_m_s: nedc.speed_m_s(t),
            target_ahead_m_s: nedc.speed_m_s(t + 0.5),
        },
        "climb" => {
            let f = |t: f64| ((t - 2.0_f64).clamp(0.0, 5.0) * 2.0) / 3.6;
            DriverInput::Track {
                target_m_s: f(t),
                target_ahead_m_s: f(t + 0.5),
            }
        }
        _ => DriverInput::Pedals(Pedals {
            accelerator: 1.0,
            brake: 0.0,
        }),
    };
    let n = (duration * 1000.0) as u64;
    if vehicle == "hybrid" {
        let mut sim = HybridDirectLoop::new(
            HybridParams::minibus(),
            HybridInit::default(),
            Default::default(),
        );
        for k in 0..n {
            let t = k as f64 * 1e-3;
            sim.step(input(t), &env);
            if k % every == 0 {
                let s = sim.plant.sensors();
                println!(
                    "t={:7.2} v={:6.2} tgt={:6.2} acc={:.2} brk={:.2} mode={:?} gear={} ing={} cl={:?} sb={:?} rb={:?} ne={:5.0} Te={:6.1} nm={:6.0} Tm={:6.1} Tlim={:5.1} V={:5.1} I={:6.1} soc={:.4} Fw={:7.0} fb={:6.0} res={:.1e}",
                    s.t_s, s.vehicle_speed_m_s * 3.6, match input(t) { DriverInput::Track { target_m_s, .. } => target_m_s * 3.6, _ => 0.0 },
                    sim.pedals().accelerator, sim.pedals().brake, sim.mode(), s.gear, s.in_gear as u8, s.clutch, s.sun_brake, s.ring_brake,
                    s.engine_speed_rad_s * 30.0 / std::f64::consts::PI, s.engine_torque_nm,
                    s.motor_speed_rad_s * 30.0 / std::f64::consts::PI, s.motor_torque_nm, s.motor_torque_limit_nm,
                    s.battery_voltage_v, s.battery_current_a, s.battery_soc, s.wheel_drive_torque_nm / 0.348, s.friction_brake_nm, s.planetary_residual_rad_s,
                );
            }
        }
        let l = sim.plant.ledger();
        println!("{l:#?}\nclosure {:e}", l.closure_error());
    } else {
        let mut sim = ConventionalDirectLoop::new(ConventionalParams::minibus());
        for k in 0..n {
            let t = k as f64 * 1e-3;
            sim.step(input(t), &env);
            if k % every == 0 {
                let s = sim.plant.sensors();
                println!(
                    "t={:7.2} v={:6.2} acc={:.2} brk={:.2} gear={} ing={} cl={:?} ne={:5.0} nin={:5.0} Te={:6.1} fuel={:.3} Fw={:7.0}",
                    s.t_s, s.vehicle_speed_m_s * 3.6, sim.pedals().accelerator, sim.pedals().brake, s.gear, s.in_gear as u8, s.clutch,
                    s.engine_speed_rad_s * 30.0 / std::f64::consts::PI, s.input_speed_rad_s * 30.0 / std::f64::consts::PI, s.engine_torque_nm, s.fuel_rate_kg_s * 1000.0, s.wheel_drive_torque_nm / 0.348,
                );
            }
        }
        let l = sim.plant.ledger();
        println!("{l:#?}\nclosure {:e}", l.closure_error());
    }
}
