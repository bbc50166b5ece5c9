//! The service brakes at the wheels: an actuator (hydraulic or air) whose torque follows its
//! command with a first-order lag, `dT/dt = (T_cmd - T) / tau`, integrated exactly over a step:
//! `T += (T_cmd - T) (1 - e^(-dt / tau))`. With tau 0.15 s the brake reaches 75 % of a step in
//! 0.21 s, inside UN R13's 0.6 s for 75 % of the asymptotic braking.

use crate::params::ShiftElementParams;

/// Friction-brake torque state.
#[derive(Clone, Debug)]
pub struct FrictionBrake {
    applied_nm: f64,
    max_nm: f64,
    alpha: f64,
}

impl FrictionBrake {
    /// The brake of `se` (at most `friction_brake_max_nm`, lag `friction_brake_time_constant_s`),
    /// stepping at `dt_s`, applied at `applied_nm` to start with (a vehicle held on the brake, or
    /// 0 when released).
    pub fn new(se: &ShiftElementParams, dt_s: f64, applied_nm: f64) -> Self {
        let max_nm = se.friction_brake_max_nm;
        FrictionBrake {
            applied_nm: applied_nm.clamp(0.0, max_nm),
            max_nm,
            alpha: 1.0 - (-dt_s / se.friction_brake_time_constant_s).exp(),
        }
    }

    /// One step towards `command_nm` (clamped to 0 ..= max); returns the torque applied during
    /// the step.
    pub fn step(&mut self, command_nm: f64) -> f64 {
        let target = command_nm.clamp(0.0, self.max_nm);
        self.applied_nm = crate::lag::lag_step(self.applied_nm, target, self.alpha);
        self.applied_nm
    }

    /// Torque applied now.
    pub fn applied_nm(&self) -> f64 {
        self.applied_nm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::HybridParams;

    /// The minibus's brake (tau 0.15 s) with `max_nm`.
    fn brake(max_nm: f64, applied_nm: f64) -> FrictionBrake {
        let mut se = HybridParams::minibus().shift_elements;
        se.friction_brake_max_nm = max_nm;
        assert_eq!(se.friction_brake_time_constant_s, 0.15);
        FrictionBrake::new(&se, 1e-3, applied_nm)
    }

    #[test]
    fn a_step_reaches_75_percent_within_un_r13s_0_6_s() {
        let mut b = brake(25_000.0, 0.0);
        let mut t_75 = None;
        for k in 1..=1000 {
            if t_75.is_none() && b.step(10_000.0) >= 7_500.0 {
                t_75 = Some(k as f64 * 1e-3);
            }
        }
        let t_75 = t_75.unwrap();
        // tau ln 4 = 0.208 s.
        assert!((0.20..0.22).contains(&t_75), "{t_75}");
    }

    #[test]
    fn the_command_is_clamped_to_the_brakes_range() {
        // A negative command releases towards zero, never below it.
        let mut b = brake(25_000.0, 1.0);
        for _ in 0..2000 {
            assert!(b.step(-1e6) >= 0.0);
        }
        // A command above the maximum builds towards the maximum, never beyond it.
        let mut b = brake(100.0, 0.0);
        for _ in 0..2000 {
            assert!(b.step(1e6) <= 100.0);
        }
        assert!(b.applied_nm() > 99.9);
        assert_eq!(brake(100.0, 500.0).applied_nm(), 100.0);
    }
}
