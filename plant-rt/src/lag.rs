//! The first-order lag that the motor's and the engine's torque responses, the friction brake and
//! the motor controller's voltage measurement share.

/// A lag within this of its target has reached it (in the lagged quantity's unit: 1e-9 Nm, 1e-9
/// V). The geometric tail below it is not physics, and left alone it ends in subnormal floats
/// (below 2.2e-308), whose arithmetic takes a microcode assist on x86 CPUs for every operation:
/// a reviewer found the motor's torque subnormal in 24 % of the NEDC's ticks and the friction
/// brake's in 11 %, and flushing them made the lockstep NEDC about 6 % faster.
pub const LAG_SETTLED: f64 = 1e-9;

/// One step of a first-order lag, `y + (target - y) alpha` with `alpha = 1 - exp(-dt / tau)`
/// (the exact step response over `dt`), or `target` once the result is within [`LAG_SETTLED`]
/// of it.
#[inline]
pub fn lag_step(y: f64, target: f64, alpha: f64) -> f64 {
    let next = y + (target - y) * alpha;
    if (target - next).abs() <= LAG_SETTLED {
        target
    } else {
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lag_decaying_to_zero_reaches_zero_and_never_goes_subnormal() {
        let alpha = 1.0 - (-1e-3f64 / 0.02).exp();
        let mut y = 240.0;
        let mut steps = 0;
        while y != 0.0 {
            y = lag_step(y, 0.0, alpha);
            assert!(y == 0.0 || y.is_normal(), "{y:e} after {steps} steps");
            steps += 1;
            assert!(steps < 10_000, "still {y:e}");
        }
        // 240 Nm to 1e-9 Nm with tau = 20 ms: ln(2.4e11) x 20 = 526 ms.
        assert!((500..560).contains(&steps), "{steps} steps");
    }

    #[test]
    fn away_from_its_target_a_lag_step_is_the_plain_formula() {
        let (y, target, alpha) = (10.0, 50.0, 0.3);
        assert_eq!(lag_step(y, target, alpha), y + (target - y) * alpha);
        assert_eq!(lag_step(50.0 - 1e-10, 50.0, 0.3), 50.0);
    }
}
