//! Prints a time series of a hybrid or conventional run, for model debugging:
//! `cargo run --release -p scenarios --example trace -- hybrid|conventional accel|nedc|climb GRADE`.

use plant_rt::driver::Pedals;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::{ConventionalParams, HybridParams};
use scenarios::cycles::DriveCycle;
use scenarios::direct::{ConventionalDirectLoop, DriverInput, HybridDirectLoop};

const USAGE: &str = "usage: trace [hybrid|conventional] [accel|nedc|climb] [GRADE_PCT] [EVERY_MS]
  defaults: hybrid accel 0 500; EVERY_MS (a whole number >= 1) is the print interval";

/// The run the arguments ask for.
#[derive(Debug, PartialEq)]
struct Args {
    hybrid: bool,
    what: &'static str,
    grade_pct: f64,
    every: u64,
}

/// Reads the arguments (without the program name); an unknown one is an error naming it (they
/// fell back to a default: `trace hybrid nedc2` ran `accel`, `trace banana` the conventional).
fn parse_args(args: &[String]) -> Result<Args, String> {
    let mut a = Args {
        hybrid: true,
        what: "accel",
        grade_pct: 0.0,
        every: 500,
    };
    if let Some(v) = args.first() {
        a.hybrid = match v.as_str() {
            "hybrid" => true,
            "conventional" => false,
            _ => {
                return Err(format!(
                    "unknown vehicle `{v}`: expected `hybrid` or `conventional`"
                ))
            }
        };
    }
    if let Some(w) = args.get(1) {
        a.what = match w.as_str() {
            "accel" => "accel",
            "nedc" => "nedc",
            "climb" => "climb",
            _ => {
                return Err(format!(
                    "unknown run `{w}`: expected `accel`, `nedc` or `climb`"
                ))
            }
        };
    }
    if let Some(g) = args.get(2) {
        a.grade_pct = g
            .parse()
            .ok()
            .filter(|g: &f64| g.is_finite())
            .ok_or_else(|| format!("GRADE_PCT `{g}` is not a number"))?;
    }
    if let Some(e) = args.get(3) {
        a.every = e
            .parse()
            .ok()
            .filter(|&e| e >= 1)
            .ok_or_else(|| format!("EVERY_MS `{e}` is not a whole number >= 1"))?;
    }
    if let Some(extra) = args.get(4) {
        return Err(format!("unexpected argument `{extra}`"));
    }
    Ok(a)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!("{USAGE}");
        return;
    }
    let Args {
        hybrid,
        what,
        grade_pct: grade,
        every,
    } = match parse_args(&args) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}\n{USAGE}");
            std::process::exit(2);
        }
    };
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
    if hybrid {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Args, String> {
        parse_args(&args.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn known_arguments_and_defaults() {
        assert_eq!(
            parse(&[]).unwrap(),
            Args {
                hybrid: true,
                what: "accel",
                grade_pct: 0.0,
                every: 500
            }
        );
        assert_eq!(
            parse(&["conventional", "climb", "8", "100"]).unwrap(),
            Args {
                hybrid: false,
                what: "climb",
                grade_pct: 8.0,
                every: 100
            }
        );
    }

    #[test]
    fn unknown_arguments_are_refused_by_name() {
        for (args, what) in [
            (&["hybrid", "nedc2"][..], "unknown run `nedc2`"),
            (&["banana"][..], "unknown vehicle `banana`"),
            (&["hybrid", "nedc", "steep"][..], "GRADE_PCT `steep`"),
            (&["hybrid", "nedc", "0", "0"][..], "EVERY_MS `0`"),
            (
                &["hybrid", "nedc", "0", "10", "x"][..],
                "unexpected argument `x`",
            ),
        ] {
            let e = parse(args).unwrap_err();
            assert!(e.contains(what), "{args:?}: {e}");
        }
    }
}
