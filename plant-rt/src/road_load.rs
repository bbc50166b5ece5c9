//! Road load on the vehicle (paper section 4.1): rolling resistance, aerodynamic drag and grade.

use crate::params::{ParamError, ParamReader};

/// Chassis parameters (paper Table 1 where it gives them).
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleParams {
    /// Total mass, Table 1: 5000 kg.
    pub mass_kg: f64,
    /// Frontal area, Table 1: 4.64 m^2.
    pub frontal_area_m2: f64,
    /// Aerodynamic drag coefficient c_x, Table 1: 0.35.
    pub drag_coefficient: f64,
    /// Dynamic tyre radius r_dyn, Table 1: 0.348 m.
    pub wheel_radius_m: f64,
    /// Rolling resistance coefficient f (not in the paper; assumption, see docs/model.md).
    pub rolling_resistance: f64,
    /// Air density; 1.2256 kg/m^3 makes 0.5 rho v^2 equal the paper's v_kmh^2 / 21.15.
    pub air_density_kg_m3: f64,
    /// Gravity.
    pub gravity_m_s2: f64,
    /// All road wheels with tyres and brake discs, about the axle.
    pub wheel_inertia_kg_m2: f64,
}

impl VehicleParams {
    /// Reads the `[vehicle]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(VehicleParams {
            mass_kg: r.f64("vehicle", "mass_kg", 500.0..=40_000.0)?,
            frontal_area_m2: r.f64("vehicle", "frontal_area_m2", 0.5..=15.0)?,
            drag_coefficient: r.f64("vehicle", "drag_coefficient", 0.1..=1.5)?,
            wheel_radius_m: r.f64("vehicle", "wheel_radius_m", 0.15..=0.8)?,
            rolling_resistance: r.f64("vehicle", "rolling_resistance", 0.002..=0.05)?,
            air_density_kg_m3: r.f64("vehicle", "air_density_kg_m3", 0.5..=1.6)?,
            gravity_m_s2: r.f64("vehicle", "gravity_m_s2", 9.7..=9.9)?,
            wheel_inertia_kg_m2: r.f64("vehicle", "wheel_inertia_kg_m2", 0.0..=200.0)?,
        })
    }

    /// The vehicle mass as an inertia at the wheels: m r^2.
    pub fn mass_inertia_kg_m2(&self) -> f64 {
        self.mass_kg * self.wheel_radius_m * self.wheel_radius_m
    }
}

/// Grade angle alpha from a grade in percent (rise over run x 100).
pub fn grade_angle_rad(grade_pct: f64) -> f64 {
    (grade_pct / 100.0).atan()
}

/// Rolling resistance F_f = m g f cos(alpha) (section 4.1). Acts against the motion; at rest it
/// is a static force of at most this size.
pub fn rolling_force_n(p: &VehicleParams, grade_pct: f64) -> f64 {
    p.mass_kg * p.gravity_m_s2 * p.rolling_resistance * grade_angle_rad(grade_pct).cos()
}

/// Aerodynamic drag F_aero = c_x A v^2 / 21.15 with v in km/h (section 4.1), written in SI as
/// 0.5 rho c_x A v^2 with v in m/s; the sign follows the velocity.
pub fn aero_force_n(p: &VehicleParams, speed_m_s: f64) -> f64 {
    0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.frontal_area_m2 * speed_m_s * speed_m_s.abs()
}

/// Grade force F_g = m g sin(alpha) (section 4.1); positive uphill, against forward motion.
pub fn grade_force_n(p: &VehicleParams, grade_pct: f64) -> f64 {
    p.mass_kg * p.gravity_m_s2 * grade_angle_rad(grade_pct).sin()
}

/// Steady road load F_f + F_aero + F_g at a forward speed (section 4.1, without F_acc).
pub fn steady_road_load_n(p: &VehicleParams, speed_m_s: f64, grade_pct: f64) -> f64 {
    rolling_force_n(p, grade_pct) * speed_m_s.signum()
        + aero_force_n(p, speed_m_s)
        + grade_force_n(p, grade_pct)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minibus() -> VehicleParams {
        VehicleParams {
            mass_kg: 5000.0,
            frontal_area_m2: 4.64,
            drag_coefficient: 0.35,
            wheel_radius_m: 0.348,
            rolling_resistance: 0.012,
            air_density_kg_m3: 1.2256,
            gravity_m_s2: 9.81,
            wheel_inertia_kg_m2: 12.0,
        }
    }

    #[test]
    fn aero_matches_the_papers_km_h_form() {
        let p = minibus();
        let v_kmh: f64 = 100.0;
        let paper = p.drag_coefficient * p.frontal_area_m2 * v_kmh * v_kmh / 21.15;
        let ours = aero_force_n(&p, v_kmh / 3.6);
        assert!((paper - ours).abs() / paper < 1e-3, "{paper} vs {ours}");
    }

    #[test]
    fn grade_of_30_pct_needs_about_14_6_kn() {
        let p = minibus();
        let f = grade_force_n(&p, 30.0) + rolling_force_n(&p, 30.0);
        assert!((14_500.0..14_800.0).contains(&f), "{f}");
    }
}
