//! The speed-tracking driver: feed-forward from the road-load equation plus a PI on the speed
//! error, giving accelerator and brake pedal positions 0..1 (a standard driver model for drive
//! cycle simulation, e.g. Guzzella & Sciarretta, *Vehicle Propulsion Systems*, section 2.2).
//!
//! The pedal means a fraction of the nominal force in [`PedalMap`]; the controller of each
//! vehicle interprets it with the same map, so the feed-forward is right whenever the powertrain
//! can deliver what is asked.

use crate::road_load::{self, VehicleParams};

/// Nominal meaning of the pedals: full accelerator asks for `min(full_force, full_power / v)` at
/// the wheels, full brake for `full_brake_force`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PedalMap {
    /// Wheel force at full accelerator at low speed.
    pub full_force_n: f64,
    /// Wheel power at full accelerator at speed.
    pub full_power_w: f64,
    /// Wheel braking force at full brake pedal.
    pub full_brake_force_n: f64,
}

impl Default for PedalMap {
    /// 6.5 kN (about the pure-electric launch force), 90 kW (engine plus motor at the wheels),
    /// 40 kN braking (0.8 g).
    fn default() -> Self {
        PedalMap {
            full_force_n: 6500.0,
            full_power_w: 90_000.0,
            full_brake_force_n: 40_000.0,
        }
    }
}

impl PedalMap {
    /// Wheel force that a full accelerator asks for at a speed.
    pub fn full_accelerator_force_n(&self, speed_m_s: f64) -> f64 {
        self.full_force_n
            .min(self.full_power_w / speed_m_s.abs().max(0.1))
    }

    /// Wheel force (positive drives, negative brakes) asked for by the pedals.
    pub fn demanded_force_n(&self, pedals: Pedals, speed_m_s: f64) -> f64 {
        pedals.accelerator * self.full_accelerator_force_n(speed_m_s)
            - pedals.brake * self.full_brake_force_n
    }
}

/// Pedal positions, 0..1 each.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Pedals {
    /// Accelerator.
    pub accelerator: f64,
    /// Brake.
    pub brake: f64,
}

/// Driver tuning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriverParams {
    /// Look-ahead on the target speed for the feed-forward acceleration.
    pub preview_s: f64,
    /// Proportional gain, N per m/s.
    pub kp_n_per_m_s: f64,
    /// Integral gain, N per m.
    pub ki_n_per_m: f64,
    /// The driver's estimate of the rotating-mass factor.
    pub mass_factor: f64,
    /// Brake pedal held at standstill when the target is zero.
    pub hold_brake: f64,
}

impl Default for DriverParams {
    /// Preview 0.5 s, Kp 5000 N/(m/s), Ki 800 N/m, mass factor 1.08, hold brake 0.3.
    fn default() -> Self {
        DriverParams {
            preview_s: 0.5,
            kp_n_per_m_s: 5000.0,
            ki_n_per_m: 800.0,
            mass_factor: 1.08,
            hold_brake: 0.3,
        }
    }
}

/// The driver's state (the PI integral).
#[derive(Clone, Debug)]
pub struct Driver {
    params: DriverParams,
    vehicle: VehicleParams,
    pedal_map: PedalMap,
    integral_n: f64,
}

impl Driver {
    /// A driver of the vehicle `vehicle` using `pedal_map`.
    pub fn new(params: DriverParams, vehicle: VehicleParams, pedal_map: PedalMap) -> Self {
        Driver {
            params,
            vehicle,
            pedal_map,
            integral_n: 0.0,
        }
    }

    /// The friction-brake torque at the wheels of the driver's foot at standstill
    /// (`hold_brake` of the full brake force, times the wheel radius): how a start from rest
    /// finds the vehicle.
    pub fn standstill_brake_nm(&self) -> f64 {
        self.params.hold_brake * self.pedal_map.full_brake_force_n * self.vehicle.wheel_radius_m
    }

    /// Pedals for the target speed now and `preview_s` ahead (both from the cycle), the measured
    /// speed and the grade: F = m delta a_target + F_road(v_target) + Kp e + Ki integral(e).
    pub fn step(
        &mut self,
        target_m_s: f64,
        target_ahead_m_s: f64,
        speed_m_s: f64,
        grade_pct: f64,
        dt_s: f64,
    ) -> Pedals {
        let p = &self.params;
        if target_m_s <= 0.0 && target_ahead_m_s <= 0.0 && speed_m_s.abs() < 0.5 {
            self.integral_n = 0.0;
            return Pedals {
                accelerator: 0.0,
                brake: p.hold_brake,
            };
        }
        let accel_target = (target_ahead_m_s - target_m_s) / p.preview_s;
        let feed_forward = self.vehicle.mass_kg * p.mass_factor * accel_target
            + road_load::steady_road_load_n(&self.vehicle, target_m_s.max(0.01), grade_pct);
        let error = target_m_s - speed_m_s;
        let unsaturated = feed_forward + p.kp_n_per_m_s * error + self.integral_n;
        let pedals = self.pedals_for(unsaturated, speed_m_s);
        // Anti-windup: integrate only while the pedal is not pinned in the error's direction.
        let pinned =
            (pedals.accelerator >= 1.0 && error > 0.0) || (pedals.brake >= 1.0 && error < 0.0);
        if !pinned {
            self.integral_n += p.ki_n_per_m * error * dt_s;
        }
        pedals
    }

    /// Pedals that ask for a wheel force `force_n` at `speed_m_s` through the pedal map.
    pub fn pedals_for(&self, force_n: f64, speed_m_s: f64) -> Pedals {
        if force_n >= 0.0 {
            Pedals {
                accelerator: (force_n / self.pedal_map.full_accelerator_force_n(speed_m_s))
                    .clamp(0.0, 1.0),
                brake: 0.0,
            }
        } else {
            Pedals {
                accelerator: 0.0,
                brake: (-force_n / self.pedal_map.full_brake_force_n).clamp(0.0, 1.0),
            }
        }
    }
}
