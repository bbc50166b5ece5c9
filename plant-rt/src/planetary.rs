//! Planetary gear kinematics and torque ratios (paper section 4.2):
//! `w1 + kp w2 - (1 + kp) w3 = 0` with 1 = sun (engine through the clutch), 2 = ring (PM motor
//! through the 3.8 reducer), 3 = carrier (output to the three-speed gearbox).

use crate::params::{ParamError, ParamReader};

/// Planetary set and motor reducer parameters (Table 1).
#[derive(Clone, Debug, PartialEq)]
pub struct PlanetaryParams {
    /// Basic ratio kp = ring teeth / sun teeth, Table 1: 2.98.
    pub kp: f64,
    /// Reducer between PM motor and ring, Table 1: 3.8 (motor speed / ring speed).
    pub motor_reducer_ratio: f64,
    /// Efficiency of the mesh in the carrier frame (the paper's substitute loss coefficients
    /// eta_1..3 folded into one basic efficiency; docs/model.md).
    pub mesh_efficiency: f64,
    /// Efficiency of the 3.8 motor reducer.
    pub motor_reducer_efficiency: f64,
    /// Sun gear with the clutch's driven plate.
    pub sun_inertia_kg_m2: f64,
    /// Ring gear with the reducer's output wheel (the motor rotor is added reflected).
    pub ring_inertia_kg_m2: f64,
    /// Carrier with planets and the gearbox input shaft.
    pub carrier_inertia_kg_m2: f64,
    /// Bearing and churning drag on each of sun, ring and carrier, Nm per rad/s.
    pub drag_nm_s_rad: f64,
}

impl PlanetaryParams {
    /// Reads the `[planetary]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(PlanetaryParams {
            kp: r.f64("planetary", "kp", 1.2..=10.0)?,
            motor_reducer_ratio: r.f64("planetary", "motor_reducer_ratio", 0.2..=20.0)?,
            mesh_efficiency: r.f64("planetary", "mesh_efficiency", 0.8..=1.0)?,
            motor_reducer_efficiency: r.f64("planetary", "motor_reducer_efficiency", 0.8..=1.0)?,
            sun_inertia_kg_m2: r.f64("planetary", "sun_inertia_kg_m2", 1e-4..=5.0)?,
            ring_inertia_kg_m2: r.f64("planetary", "ring_inertia_kg_m2", 1e-4..=5.0)?,
            carrier_inertia_kg_m2: r.f64("planetary", "carrier_inertia_kg_m2", 1e-4..=5.0)?,
            drag_nm_s_rad: r.f64("planetary", "drag_nm_s_rad", 0.0..=1.0)?,
        })
    }
}

/// Residual of the kinematic constraint `w1 + kp w2 - (1 + kp) w3` (section 4.2): zero when the
/// speeds are compatible.
pub fn constraint_residual(kp: f64, sun_rad_s: f64, ring_rad_s: f64, carrier_rad_s: f64) -> f64 {
    sun_rad_s + kp * ring_rad_s - (1.0 + kp) * carrier_rad_s
}

/// Sun speed from ring and carrier: `w1 = (1 + kp) w3 - kp w2`.
pub fn sun_speed_rad_s(kp: f64, ring_rad_s: f64, carrier_rad_s: f64) -> f64 {
    (1.0 + kp) * carrier_rad_s - kp * ring_rad_s
}

/// Ring speed from sun and carrier: `w2 = ((1 + kp) w3 - w1) / kp`.
pub fn ring_speed_rad_s(kp: f64, sun_rad_s: f64, carrier_rad_s: f64) -> f64 {
    ((1.0 + kp) * carrier_rad_s - sun_rad_s) / kp
}

/// Static torque split for a sun torque: (sun, ring, carrier) = (1, kp, -(1 + kp)) times it, the
/// fixed ratio 1 : 2.98 : 3.98 (section 4.2 at zero acceleration, losses aside).
pub fn torque_split_nm(kp: f64, sun_torque_nm: f64) -> (f64, f64, f64) {
    (
        sun_torque_nm,
        kp * sun_torque_nm,
        -(1.0 + kp) * sun_torque_nm,
    )
}
