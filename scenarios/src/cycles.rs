//! Drive cycles: speed over time, piecewise linear between breakpoints.
//!
//! NEDC (UN ECE R83/R101): four ECE-15 urban cycles (195 s each) and one EUDC (400 s), 1180 s.
//! The paper runs "NEDC with top speed limited to 100 km/h": the EUDC's 120 km/h section clipped
//! to 100 km/h (breakpoints in ../shared/design/ARCHITECTURE.md, "Reading the paper").

use plant_rt::units::kmh_to_m_s;

/// ECE-15 breakpoints (s, km/h).
const ECE15: &[(f64, f64)] = &[
    (0.0, 0.0),
    (11.0, 0.0),
    (15.0, 15.0),
    (23.0, 15.0),
    (25.0, 10.0),
    (28.0, 0.0),
    (49.0, 0.0),
    (54.0, 15.0),
    (56.0, 15.0),
    (61.0, 32.0),
    (85.0, 32.0),
    (93.0, 10.0),
    (96.0, 0.0),
    (117.0, 0.0),
    (122.0, 15.0),
    (124.0, 15.0),
    (133.0, 35.0),
    (135.0, 35.0),
    (143.0, 50.0),
    (155.0, 50.0),
    (163.0, 35.0),
    (176.0, 35.0),
    (178.0, 32.0),
    (185.0, 10.0),
    (188.0, 0.0),
    (195.0, 0.0),
];

/// EUDC breakpoints (s, km/h).
const EUDC: &[(f64, f64)] = &[
    (0.0, 0.0),
    (20.0, 0.0),
    (25.0, 15.0),
    (27.0, 15.0),
    (36.0, 35.0),
    (38.0, 35.0),
    (46.0, 50.0),
    (48.0, 50.0),
    (61.0, 70.0),
    (111.0, 70.0),
    (119.0, 50.0),
    (188.0, 50.0),
    (201.0, 70.0),
    (251.0, 70.0),
    (286.0, 100.0),
    (316.0, 100.0),
    (336.0, 120.0),
    (346.0, 120.0),
    (362.0, 80.0),
    (370.0, 50.0),
    (380.0, 0.0),
    (400.0, 0.0),
];

/// A speed trace: breakpoints of time (s) and speed (m/s), linear in between.
#[derive(Clone, Debug, PartialEq)]
pub struct DriveCycle {
    /// Name for reports.
    pub name: String,
    time_s: Vec<f64>,
    speed_m_s: Vec<f64>,
}

/// The standard cycles by name.
pub const NAMED_CYCLES: &[&str] = &["nedc", "nedc_100", "ece15", "eudc", "eudc_100"];

impl DriveCycle {
    /// From breakpoints (time s, speed m/s); times must increase.
    pub fn from_points(name: &str, points: &[(f64, f64)]) -> Self {
        DriveCycle {
            name: name.to_string(),
            time_s: points.iter().map(|p| p.0).collect(),
            speed_m_s: points.iter().map(|p| p.1).collect(),
        }
    }

    fn build(name: &str, parts: &[(&[(f64, f64)], f64)], cap_kmh: f64) -> Self {
        let mut points: Vec<(f64, f64)> = Vec::new();
        let mut t0 = 0.0;
        for (part, duration) in parts {
            for &(t, v) in part.iter() {
                let p = (t0 + t, kmh_to_m_s(v.min(cap_kmh)));
                if points.last().is_some_and(|last| last.0 >= p.0) {
                    continue;
                }
                points.push(p);
            }
            t0 += duration;
        }
        Self::from_points(name, &points)
    }

    /// A standard cycle by name: `nedc`, `nedc_100` (EUDC clipped to 100 km/h, the paper's),
    /// `ece15`, `eudc`, `eudc_100`.
    pub fn named(name: &str) -> Option<Self> {
        let ece4: [(&[(f64, f64)], f64); 4] = [(ECE15, 195.0); 4];
        let nedc: Vec<(&[(f64, f64)], f64)> = ece4.iter().copied().chain([(EUDC, 400.0)]).collect();
        Some(match name {
            "nedc" => Self::build(name, &nedc, f64::INFINITY),
            "nedc_100" => Self::build(name, &nedc, 100.0),
            "ece15" => Self::build(name, &[(ECE15, 195.0)], f64::INFINITY),
            "eudc" => Self::build(name, &[(EUDC, 400.0)], f64::INFINITY),
            "eudc_100" => Self::build(name, &[(EUDC, 400.0)], 100.0),
            _ => return None,
        })
    }

    /// Duration (time of the last breakpoint).
    pub fn duration_s(&self) -> f64 {
        *self.time_s.last().unwrap_or(&0.0)
    }

    /// Target speed at time `t_s` (held at the ends).
    pub fn speed_m_s(&self, t_s: f64) -> f64 {
        plant_rt::engine::interpolate(&self.time_s, &self.speed_m_s, t_s)
    }

    /// Distance of the trace, by exact integration of the linear segments.
    pub fn distance_m(&self) -> f64 {
        self.time_s
            .windows(2)
            .zip(self.speed_m_s.windows(2))
            .map(|(t, v)| (t[1] - t[0]) * 0.5 * (v[0] + v[1]))
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nedc_lengths_match_the_regulation() {
        let nedc = DriveCycle::named("nedc").unwrap();
        assert_eq!(nedc.duration_s(), 1180.0);
        // R83: ECE-15 1.013 km, EUDC 6.955 km, NEDC 11.007 km.
        assert!(
            (nedc.distance_m() - 11_007.0).abs() < 15.0,
            "{}",
            nedc.distance_m()
        );
        let capped = DriveCycle::named("nedc_100").unwrap();
        assert!(
            (capped.distance_m() - 10_880.0).abs() < 20.0,
            "{}",
            capped.distance_m()
        );
        assert!((capped.speed_m_s(1120.0) - kmh_to_m_s(100.0)).abs() < 1e-12);
    }
}
