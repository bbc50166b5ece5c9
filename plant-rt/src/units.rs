//! Unit conversions used across the model.

/// rpm to rad/s.
pub fn rpm_to_rad_s(rpm: f64) -> f64 {
    rpm * std::f64::consts::PI / 30.0
}

/// rad/s to rpm.
pub fn rad_s_to_rpm(rad_s: f64) -> f64 {
    rad_s * 30.0 / std::f64::consts::PI
}

/// km/h to m/s.
pub fn kmh_to_m_s(kmh: f64) -> f64 {
    kmh / 3.6
}

/// m/s to km/h.
pub fn m_s_to_kmh(m_s: f64) -> f64 {
    m_s * 3.6
}
