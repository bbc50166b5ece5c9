//! NiMH traction battery (paper section 4.3): the module EMF e(k) and resistance r(k)
//! polynomials, `u = e - i r`, `P = u i`, `k = k0 - integral(i dt) / Q`, and a lumped thermal state.
//!
//! Current is positive when the pack discharges.

use crate::params::{ParamError, ParamReader};

/// Pack parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct BatteryParams {
    /// Modules in series: 25 x 12 V gives the paper's 300 V pack.
    pub modules_in_series: u32,
    /// Capacity of one module (and of the pack), the paper's 15 Ah.
    pub capacity_ah: f64,
    /// Capacity of the module the polynomials were measured on: 27 Ah (section 4.3).
    pub reference_capacity_ah: f64,
    /// Lumped heat capacity of the pack.
    pub heat_capacity_j_k: f64,
    /// Thermal resistance pack to ambient (forced air).
    pub thermal_resistance_k_w: f64,
    /// Resistance grows as exp(coefficient x (T_ref - T)) below the reference temperature.
    pub resistance_temp_coeff_per_k: f64,
    /// Temperature at which r(k) holds.
    pub reference_temp_c: f64,
}

impl BatteryParams {
    /// Reads the `[battery]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(BatteryParams {
            modules_in_series: r.count("battery", "modules_in_series", 1.0..=100.0)?,
            capacity_ah: r.f64("battery", "capacity_ah", 1.0..=200.0)?,
            reference_capacity_ah: r.f64("battery", "reference_capacity_ah", 1.0..=200.0)?,
            heat_capacity_j_k: r.f64("battery", "heat_capacity_j_k", 1e3..=1e7)?,
            thermal_resistance_k_w: r.f64("battery", "thermal_resistance_k_w", 1e-3..=10.0)?,
            resistance_temp_coeff_per_k: r.f64(
                "battery",
                "resistance_temp_coeff_per_k",
                0.0..=0.1,
            )?,
            reference_temp_c: r.f64("battery", "reference_temp_c", -20.0..=60.0)?,
        })
    }
}

/// Module EMF e(k) in volts, k = state of charge 0..1 (section 4.3, 27 Ah 12 V module).
pub fn module_emf_v(soc: f64) -> f64 {
    let k = soc.clamp(0.0, 1.0);
    ((((((-61.805 * k + 246.72) * k - 358.34) * k + 246.03) * k - 85.246) * k + 15.389) * k)
        + 11.369
}

/// Module internal resistance r(k) in ohm (section 4.3, 27 Ah module).
pub fn module_resistance_ohm(soc: f64) -> f64 {
    let k = soc.clamp(0.0, 1.0);
    ((((((-0.75178 * k + 2.2681) * k - 2.6248) * k + 1.4629) * k - 0.40259) * k + 0.04957) * k)
        + 0.0083927
}

/// Result of asking the pack for a terminal power.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PowerSolution {
    /// Pack current, positive discharging.
    pub current_a: f64,
    /// Terminal voltage u = e - i r.
    pub voltage_v: f64,
    /// The power that is actually delivered (equals the demand unless clipped).
    pub power_w: f64,
    /// The demand exceeded the maximum power e^2 / 4r and was clipped.
    pub clipped: bool,
}

/// The pack: state of charge, temperature, and the parameters.
#[derive(Clone, Debug)]
pub struct Battery {
    params: BatteryParams,
    soc: f64,
    temp_c: f64,
    resistance_scale: f64,
}

impl Battery {
    /// A pack at `soc` (0..1) and `temp_c`.
    pub fn new(params: BatteryParams, soc: f64, temp_c: f64) -> Self {
        // A module of the same chemistry with 15 Ah instead of 27 Ah has 27/15 times the
        // resistance (fewer plates in parallel): docs/model.md, "Battery".
        let resistance_scale = params.reference_capacity_ah / params.capacity_ah;
        Battery {
            params,
            soc: soc.clamp(0.0, 1.0),
            temp_c,
            resistance_scale,
        }
    }

    /// Parameters.
    pub fn params(&self) -> &BatteryParams {
        &self.params
    }

    /// State of charge k, 0..1.
    pub fn soc(&self) -> f64 {
        self.soc
    }

    /// Pack temperature.
    pub fn temp_c(&self) -> f64 {
        self.temp_c
    }

    /// Sets the pack temperature (a plant-side fault or a scenario's initial state).
    pub fn set_temp_c(&mut self, temp_c: f64) {
        self.temp_c = temp_c;
    }

    /// Pack EMF: modules in series times e(k).
    pub fn emf_v(&self) -> f64 {
        f64::from(self.params.modules_in_series) * module_emf_v(self.soc)
    }

    /// Pack resistance: modules in series times r(k), scaled for capacity and temperature.
    pub fn resistance_ohm(&self) -> f64 {
        let exponent = self.params.resistance_temp_coeff_per_k
            * (self.params.reference_temp_c - self.temp_c).max(0.0);
        // exp(0) is exactly 1: a pack at or above the reference temperature skips the exp.
        let cold = if exponent == 0.0 { 1.0 } else { exponent.exp() };
        f64::from(self.params.modules_in_series)
            * module_resistance_ohm(self.soc)
            * self.resistance_scale
            * cold
    }

    /// Maximum terminal power e^2 / (4 r), reached at i = e / (2 r).
    pub fn max_discharge_power_w(&self) -> f64 {
        let e = self.emf_v();
        e * e / (4.0 * self.resistance_ohm())
    }

    /// Terminal voltage at a current: u = e - i r (section 4.3).
    pub fn voltage_at_v(&self, current_a: f64) -> f64 {
        self.emf_v() - current_a * self.resistance_ohm()
    }

    /// Current for a terminal power demand, from P = (e - i r) i: the smaller root
    /// i = (e - sqrt(e^2 - 4 r P)) / (2 r). A demand above e^2 / 4r is clipped to it (no NaN).
    pub fn solve_power(&self, power_w: f64) -> PowerSolution {
        Self::solve_power_at(self.emf_v(), self.resistance_ohm(), power_w)
    }

    /// [`solve_power`](Self::solve_power) for an EMF `e` and resistance `r`.
    fn solve_power_at(e: f64, r: f64, power_w: f64) -> PowerSolution {
        let p_max = e * e / (4.0 * r);
        let (p, clipped) = if power_w > p_max {
            (p_max, true)
        } else {
            (power_w, false)
        };
        let disc = (e * e - 4.0 * r * p).max(0.0);
        // Written as 2P / (e + sqrt(disc)) to avoid cancellation at small P.
        let current_a = 2.0 * p / (e + disc.sqrt());
        PowerSolution {
            current_a,
            voltage_v: e - current_a * r,
            power_w: p,
            clipped,
        }
    }

    /// Advances SOC by k = k0 - integral(i dt) / Q (section 4.3) and the temperature by
    /// C dT/dt = i^2 r - (T - T_amb) / R_th. Returns the heat generated, i^2 r, in watts.
    pub fn step(&mut self, current_a: f64, ambient_c: f64, dt_s: f64) -> f64 {
        self.step_at(self.resistance_ohm(), current_a, ambient_c, dt_s)
    }

    /// [`step`](Self::step) with the present resistance `r`.
    fn step_at(&mut self, r: f64, current_a: f64, ambient_c: f64, dt_s: f64) -> f64 {
        let heat_w = current_a * current_a * r;
        let q_as = self.params.capacity_ah * 3600.0;
        self.soc = (self.soc - current_a * dt_s / q_as).clamp(0.0, 1.0);
        let cooling_w = (self.temp_c - ambient_c) / self.params.thermal_resistance_k_w;
        self.temp_c += (heat_w - cooling_w) * dt_s / self.params.heat_capacity_j_k;
        heat_w
    }

    /// What a plant step does: [`solve_power`](Self::solve_power) for `power_w`, then
    /// [`step`](Self::step) with that current. The EMF and the resistance (with its
    /// temperature `exp`) depend only on SOC and temperature, which only the step changes, so
    /// they are evaluated once for both; the results are those of the two calls. Returns the
    /// solution, the heat generated (W) and the EMF before the step.
    pub fn solve_and_step(
        &mut self,
        power_w: f64,
        ambient_c: f64,
        dt_s: f64,
    ) -> (PowerSolution, f64, f64) {
        let e = self.emf_v();
        let r = self.resistance_ohm();
        let solution = Self::solve_power_at(e, r, power_w);
        let heat_w = self.step_at(r, solution.current_a, ambient_c, dt_s);
        (solution, heat_w, e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn pack() -> Battery {
        Battery::new(
            BatteryParams {
                modules_in_series: 25,
                capacity_ah: 15.0,
                reference_capacity_ah: 27.0,
                heat_capacity_j_k: 75_000.0,
                thermal_resistance_k_w: 0.02,
                resistance_temp_coeff_per_k: 0.02,
                reference_temp_c: 25.0,
            },
            0.6,
            25.0,
        )
    }

    #[test]
    fn solve_and_step_is_bit_for_bit_solve_power_then_step() {
        let (mut a, mut b) = (pack(), pack());
        a.set_temp_c(5.0);
        b.set_temp_c(5.0);
        for k in 0..20_000 {
            let power_w = 60e3 * ((k as f64) * 0.37).sin() + if k % 7 == 0 { 1e6 } else { 0.0 };
            let (solution, heat_w, emf) = a.solve_and_step(power_w, 20.0, 1e-3);
            let emf_b = b.emf_v();
            let solution_b = b.solve_power(power_w);
            let heat_b = b.step(solution_b.current_a, 20.0, 1e-3);
            assert_eq!(solution, solution_b);
            assert_eq!(heat_w.to_bits(), heat_b.to_bits());
            assert_eq!(emf.to_bits(), emf_b.to_bits());
            assert_eq!(a.soc().to_bits(), b.soc().to_bits());
            assert_eq!(a.temp_c().to_bits(), b.temp_c().to_bits());
        }
    }

    #[test]
    fn polynomials_at_known_points() {
        // Evaluated by hand from the section 4.3 coefficients.
        assert!((module_emf_v(0.0) - 11.369).abs() < 1e-12);
        assert!((module_resistance_ohm(0.0) - 0.0083927).abs() < 1e-12);
        let e1 = -61.805 + 246.72 - 358.34 + 246.03 - 85.246 + 15.389 + 11.369;
        assert!((module_emf_v(1.0) - e1).abs() < 1e-9);
        let e_half = -61.805 / 64.0 + 246.72 / 32.0 - 358.34 / 16.0 + 246.03 / 8.0 - 85.246 / 4.0
            + 15.389 / 2.0
            + 11.369;
        assert!((module_emf_v(0.5) - e_half).abs() < 1e-9);
        assert!((module_emf_v(0.5) - 12.8538).abs() < 1e-3);
        assert!((module_resistance_ohm(0.6) - 0.01031).abs() < 1e-4);
    }

    #[test]
    fn pack_at_mid_soc_is_about_323_v_and_0_46_ohm() {
        let b = pack();
        assert!((b.emf_v() - 322.9).abs() < 0.5, "{}", b.emf_v());
        assert!(
            (b.resistance_ohm() - 0.464).abs() < 0.01,
            "{}",
            b.resistance_ohm()
        );
    }

    #[test]
    fn power_solution_satisfies_p_equals_u_i() {
        let b = pack();
        for p in [-60e3, -10e3, 0.0, 1.0, 20e3, 40e3] {
            let s = b.solve_power(p);
            assert!(!s.clipped);
            assert!((s.voltage_v * s.current_a - p).abs() < 1e-6 * p.abs().max(1.0));
        }
    }

    #[test]
    fn demand_above_maximum_is_clipped_not_nan() {
        let b = pack();
        let s = b.solve_power(1e7);
        assert!(s.clipped);
        assert!(s.current_a.is_finite() && s.voltage_v.is_finite());
        assert!((s.power_w - b.max_discharge_power_w()).abs() < 1e-6);
    }

    #[test]
    fn one_hour_at_one_c_empties_the_capacity() {
        let mut b = pack();
        for _ in 0..3600 {
            b.step(15.0 * 0.5, 25.0, 1.0);
        }
        assert!((b.soc() - 0.1).abs() < 1e-9, "{}", b.soc());
    }
}
