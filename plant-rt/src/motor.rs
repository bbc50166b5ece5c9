//! PM motor and its controller, UQM SR218N with PowerPhase 75 class (paper section 4.4).
//!
//! The paper gives the dq-axis equations and says a map gives the same result within about 1 %;
//! at a 1 ms step we use the quasi-static form: a torque envelope (240 Nm, 75 kW peak, speed limit,
//! DC-voltage derating), a loss model over speed x torque in all four quadrants, a first-order
//! torque response and a two-node thermal model that derates sustained power to 30 kW.

use crate::params::{ParamError, ParamReader};

/// Motor and controller parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct MotorParams {
    /// Peak torque, Table 1: 240 Nm.
    pub peak_torque_nm: f64,
    /// Peak power, Table 1: 75 kW.
    pub peak_power_w: f64,
    /// Continuous power, Table 1: 30 kW.
    pub continuous_power_w: f64,
    /// Speed limit (not in the paper; assumption).
    pub max_speed_rpm: f64,
    /// Full power from this DC voltage (Table 1: 250 V).
    pub full_power_voltage_min_v: f64,
    /// Full power up to this DC voltage (Table 1: 400 V).
    pub full_power_voltage_max_v: f64,
    /// Under-voltage shut-off.
    pub cutoff_voltage_min_v: f64,
    /// Over-voltage shut-off.
    pub cutoff_voltage_max_v: f64,
    /// Copper loss coefficient: P_cu = k_cu T^2.
    pub copper_loss_w_per_nm2: f64,
    /// Iron loss coefficient: P_fe = k_fe w^1.5.
    pub iron_loss_coeff: f64,
    /// Windage and friction: P_w = k_w w^2.
    pub windage_loss_coeff: f64,
    /// Controller (inverter) standing loss when enabled.
    pub inverter_loss_w: f64,
    /// Rotor inertia.
    pub rotor_inertia_kg_m2: f64,
    /// First-order torque response time constant.
    pub torque_time_constant_s: f64,
    /// Winding heat capacity.
    pub heat_capacity_j_k: f64,
    /// Winding to coolant thermal resistance.
    pub thermal_resistance_k_w: f64,
    /// Coolant temperature.
    pub coolant_temp_c: f64,
    /// Derating starts at this winding temperature.
    pub derate_start_temp_c: f64,
    /// At this temperature the power limit has fallen to the continuous rating.
    pub derate_full_temp_c: f64,
}

impl MotorParams {
    /// Reads the `[motor]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        let p = MotorParams {
            peak_torque_nm: r.f64("motor", "peak_torque_nm", 10.0..=2000.0)?,
            peak_power_w: r.f64("motor", "peak_power_w", 1e3..=500e3)?,
            continuous_power_w: r.f64("motor", "continuous_power_w", 1e3..=500e3)?,
            max_speed_rpm: r.f64("motor", "max_speed_rpm", 1000.0..=20_000.0)?,
            full_power_voltage_min_v: r.f64("motor", "full_power_voltage_min_v", 50.0..=1000.0)?,
            full_power_voltage_max_v: r.f64("motor", "full_power_voltage_max_v", 50.0..=1000.0)?,
            cutoff_voltage_min_v: r.f64("motor", "cutoff_voltage_min_v", 20.0..=1000.0)?,
            cutoff_voltage_max_v: r.f64("motor", "cutoff_voltage_max_v", 50.0..=1200.0)?,
            copper_loss_w_per_nm2: r.f64("motor", "copper_loss_w_per_nm2", 0.0..=10.0)?,
            iron_loss_coeff: r.f64("motor", "iron_loss_coeff", 0.0..=10.0)?,
            windage_loss_coeff: r.f64("motor", "windage_loss_coeff", 0.0..=1.0)?,
            inverter_loss_w: r.f64("motor", "inverter_loss_w", 0.0..=5000.0)?,
            rotor_inertia_kg_m2: r.f64("motor", "rotor_inertia_kg_m2", 1e-4..=10.0)?,
            torque_time_constant_s: r.f64("motor", "torque_time_constant_s", 1e-4..=1.0)?,
            heat_capacity_j_k: r.f64("motor", "heat_capacity_j_k", 100.0..=1e6)?,
            thermal_resistance_k_w: r.f64("motor", "thermal_resistance_k_w", 1e-4..=1.0)?,
            coolant_temp_c: r.f64("motor", "coolant_temp_c", -40.0..=120.0)?,
            derate_start_temp_c: r.f64("motor", "derate_start_temp_c", 0.0..=250.0)?,
            derate_full_temp_c: r.f64("motor", "derate_full_temp_c", 0.0..=250.0)?,
        };
        if p.continuous_power_w > p.peak_power_w {
            return Err(r.inconsistent("motor.continuous_power_w exceeds motor.peak_power_w"));
        }
        if !(p.cutoff_voltage_min_v < p.full_power_voltage_min_v
            && p.full_power_voltage_min_v < p.full_power_voltage_max_v
            && p.full_power_voltage_max_v < p.cutoff_voltage_max_v)
        {
            return Err(r.inconsistent(
                "motor voltages must satisfy cutoff_voltage_min_v < full_power_voltage_min_v < \
                 full_power_voltage_max_v < cutoff_voltage_max_v",
            ));
        }
        if p.derate_full_temp_c <= p.derate_start_temp_c {
            return Err(r.inconsistent("motor.derate_full_temp_c must exceed derate_start_temp_c"));
        }
        Ok(p)
    }

    /// Base speed where the torque limit meets the power limit: P_peak / T_peak.
    pub fn base_speed_rad_s(&self) -> f64 {
        self.peak_power_w / self.peak_torque_nm
    }
}

/// Electrical-side losses of the motor and controller at a mechanical operating point
/// (loss model of docs/model.md: copper k_cu T^2, iron k_fe w^1.5, windage k_w w^2, inverter).
pub fn loss_w(p: &MotorParams, torque_nm: f64, speed_rad_s: f64, enabled: bool) -> f64 {
    if !enabled {
        return 0.0;
    }
    let w = speed_rad_s.abs();
    p.copper_loss_w_per_nm2 * torque_nm * torque_nm
        + p.iron_loss_coeff * w * w.sqrt()
        + p.windage_loss_coeff * w * w
        + p.inverter_loss_w
}

/// DC electrical power for a mechanical operating point, all four quadrants:
/// P_dc = T w + P_loss (motoring: more than the shaft power; generating: less).
pub fn electrical_power_w(p: &MotorParams, torque_nm: f64, speed_rad_s: f64, enabled: bool) -> f64 {
    torque_nm * speed_rad_s + loss_w(p, torque_nm, speed_rad_s, enabled)
}

/// The largest torque magnitudes that keep the DC power inside a window, from the loss model:
/// `P_dc = k_cu T^2 + T w + P_0(w)` with `P_0` the speed-only losses (iron, windage, inverter).
/// Motoring (`T w >= 0`): `P_dc <= motoring_w` holds for `|T| <= 2 (motoring_w - P_0) /
/// (|w| + sqrt(w^2 + 4 k_cu (motoring_w - P_0)))`, the positive root of the quadratic in the form
/// that stays exact at `k_cu = 0` and `w = 0` (0 when the losses alone exceed the window).
/// Generating (`T w < 0`): `-P_dc <= generating_w` holds for `|T|` up to the smaller root of
/// `k_cu T^2 - |w| |T| + P_0 + generating_w = 0`; with no real root the motor cannot deliver that
/// much at this speed and the window sets no bound (infinity). A generating window of 0 (or
/// less) allows no generating torque at all, though the motor could brake at zero DC current by
/// covering its own losses: a zero charge limit is a BMS's stop (over-temperature, contactor
/// open), not a request to brake at zero current. Returns `(motoring_nm, generating_nm)`, both
/// >= 0.
pub fn torque_within_dc_power_nm(
    p: &MotorParams,
    speed_rad_s: f64,
    motoring_w: f64,
    generating_w: f64,
) -> (f64, f64) {
    let w = speed_rad_s.abs();
    let k = p.copper_loss_w_per_nm2;
    let p0 = loss_w(p, 0.0, w, true);
    let room_w = motoring_w - p0;
    let motoring_nm = if room_w <= 0.0 {
        0.0
    } else {
        2.0 * room_w / (w + (w * w + 4.0 * k * room_w).sqrt())
    };
    let need_w = generating_w.max(0.0) + p0;
    let discriminant = w * w - 4.0 * k * need_w;
    let generating_nm = if generating_w <= 0.0 {
        0.0
    } else if discriminant < 0.0 || w == 0.0 {
        f64::INFINITY
    } else {
        2.0 * need_w / (w + discriminant.sqrt())
    };
    (motoring_nm, generating_nm)
}

/// Efficiency at an operating point: shaft over DC power when motoring, DC over shaft power when
/// generating; 0 where no power flows.
pub fn efficiency(p: &MotorParams, torque_nm: f64, speed_rad_s: f64) -> f64 {
    let mech = torque_nm * speed_rad_s;
    let elec = electrical_power_w(p, torque_nm, speed_rad_s, true);
    if mech > 0.0 && elec > 0.0 {
        mech / elec
    } else if mech < 0.0 && elec < 0.0 {
        elec / mech
    } else {
        0.0
    }
}

/// The envelope: the largest torque magnitude allowed at a speed, DC voltage and winding
/// temperature (Table 1: 240 Nm, 75 kW at 250-400 V; derating below 250 V and with temperature).
pub fn torque_limit_nm(
    p: &MotorParams,
    speed_rad_s: f64,
    dc_voltage_v: f64,
    winding_c: f64,
) -> f64 {
    torque_limit_with_nm(p, &Envelope::of(p), speed_rad_s, dc_voltage_v, winding_c)
}

/// The envelope's terms that depend on the parameters alone, each the same operation on the
/// same parameters as [`torque_limit_nm`] makes, so the same values: formed once per motor
/// instead of once per step (inlined into [`torque_limit_nm`], the unused ones are not
/// computed there).
#[derive(Clone, Copy, Debug)]
struct Envelope {
    /// Speed limit, `max_speed_rpm pi / 30`, rad/s.
    w_max_rad_s: f64,
    /// Width of the taper below the speed limit, `0.05 w_max`, rad/s.
    taper_band_rad_s: f64,
    /// `full_power_voltage_min_v - cutoff_voltage_min_v`.
    voltage_span_v: f64,
    /// `derate_full_temp_c - derate_start_temp_c`.
    derate_span_c: f64,
    /// `peak_power_w - continuous_power_w`.
    derate_power_w: f64,
}

impl Envelope {
    #[inline(always)]
    fn of(p: &MotorParams) -> Self {
        let w_max_rad_s = p.max_speed_rpm * std::f64::consts::PI / 30.0;
        Envelope {
            w_max_rad_s,
            taper_band_rad_s: 0.05 * w_max_rad_s,
            voltage_span_v: p.full_power_voltage_min_v - p.cutoff_voltage_min_v,
            derate_span_c: p.derate_full_temp_c - p.derate_start_temp_c,
            derate_power_w: p.peak_power_w - p.continuous_power_w,
        }
    }
}

/// [`torque_limit_nm`] with the parameter-only terms `e` of `p` (Table 1 envelope).
#[inline(always)]
fn torque_limit_with_nm(
    p: &MotorParams,
    e: &Envelope,
    speed_rad_s: f64,
    dc_voltage_v: f64,
    winding_c: f64,
) -> f64 {
    if dc_voltage_v <= p.cutoff_voltage_min_v || dc_voltage_v >= p.cutoff_voltage_max_v {
        return 0.0;
    }
    let w = speed_rad_s.abs();
    let w_max = e.w_max_rad_s;
    if w >= w_max {
        return 0.0;
    }
    // Below the full-power window the available power falls with the DC voltage (the back-EMF
    // limit moves down); to zero at the cut-off.
    let voltage_factor = if dc_voltage_v < p.full_power_voltage_min_v {
        (dc_voltage_v - p.cutoff_voltage_min_v) / e.voltage_span_v
    } else {
        1.0
    };
    // At or below the derating start the fraction is zero (the quotient is zero or negative;
    // a signed zero there leaves the power unchanged too): no division needed.
    let thermal = if winding_c <= p.derate_start_temp_c {
        0.0
    } else {
        ((winding_c - p.derate_start_temp_c) / e.derate_span_c).clamp(0.0, 1.0)
    };
    let power_w = (p.peak_power_w - thermal * e.derate_power_w) * voltage_factor;
    let torque = p.peak_torque_nm * voltage_factor.max(0.0);
    // Near the speed limit the torque tapers to zero over the last 5 %. Below that band the
    // quotient is at least 1 (division rounds monotonically) and the taper 1: no division.
    let margin = w_max - w;
    let band = e.taper_band_rad_s;
    let taper = if margin >= band {
        1.0
    } else {
        (margin / band).clamp(0.0, 1.0)
    };
    torque.min(power_w / w.max(1.0)) * taper
}

/// Motor state: actual torque (first-order response), winding and inverter temperatures.
#[derive(Clone, Debug)]
pub struct Motor {
    params: MotorParams,
    torque_nm: f64,
    winding_c: f64,
    inverter_c: f64,
    alpha: f64,
    /// The envelope's parameter-only terms (the parameters do not change).
    envelope: Envelope,
    /// DC-link voltage as the controller measures it (20 ms low-pass).
    voltage_filtered_v: f64,
    voltage_alpha: f64,
}

/// What the motor did in one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorOutput {
    /// Shaft torque (positive drives forward).
    pub torque_nm: f64,
    /// Torque limit at this step's speed, voltage and temperature.
    pub torque_limit_nm: f64,
    /// The command was cut by the envelope.
    pub limited: bool,
}

impl Motor {
    /// A cold motor (coolant temperature) with zero torque.
    pub fn new(params: MotorParams, dt_s: f64) -> Self {
        let alpha = 1.0 - (-dt_s / params.torque_time_constant_s).exp();
        Motor {
            envelope: Envelope::of(&params),
            winding_c: params.coolant_temp_c,
            inverter_c: params.coolant_temp_c,
            params,
            torque_nm: 0.0,
            alpha,
            voltage_filtered_v: f64::NAN,
            voltage_alpha: 1.0 - (-dt_s / 0.02).exp(),
        }
    }

    /// Parameters.
    pub fn params(&self) -> &MotorParams {
        &self.params
    }

    /// Actual shaft torque.
    pub fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Winding temperature.
    pub fn winding_temp_c(&self) -> f64 {
        self.winding_c
    }

    /// Inverter temperature.
    pub fn inverter_temp_c(&self) -> f64 {
        self.inverter_c
    }

    /// Sets the winding temperature (plant-side over-temperature fault).
    pub fn set_winding_temp_c(&mut self, temp_c: f64) {
        self.winding_c = temp_c;
    }

    /// Torque response: T += (clamp(T_cmd) - T)(1 - exp(-dt/tau)), a first-order lag.
    /// The envelope uses the DC-link voltage through a 20 ms low-pass, as a controller's
    /// measurement would be.
    pub fn step_torque(
        &mut self,
        command_nm: f64,
        speed_rad_s: f64,
        dc_voltage_v: f64,
    ) -> MotorOutput {
        if self.voltage_filtered_v.is_nan() {
            self.voltage_filtered_v = dc_voltage_v;
        }
        self.voltage_filtered_v =
            crate::lag::lag_step(self.voltage_filtered_v, dc_voltage_v, self.voltage_alpha);
        let limit = torque_limit_with_nm(
            &self.params,
            &self.envelope,
            speed_rad_s,
            self.voltage_filtered_v,
            self.winding_c,
        );
        let target = command_nm.clamp(-limit, limit);
        self.torque_nm = crate::lag::lag_step(self.torque_nm, target, self.alpha);
        self.torque_nm = self.torque_nm.clamp(-limit, limit);
        MotorOutput {
            torque_nm: self.torque_nm,
            torque_limit_nm: limit,
            limited: (command_nm - target).abs() > 1e-9,
        }
    }

    /// Cuts the torque at once to at most `motoring_nm` when it drives (`T w >= 0`) or
    /// `generating_nm` when it brakes, keeping `out`'s limit: the inverter's current limit on a DC
    /// power it cannot exceed ([`torque_within_dc_power_nm`]), faster than the torque response.
    pub fn cut_torque(
        &mut self,
        out: MotorOutput,
        speed_rad_s: f64,
        motoring_nm: f64,
        generating_nm: f64,
    ) -> MotorOutput {
        let bound = if self.torque_nm * speed_rad_s >= 0.0 {
            motoring_nm
        } else {
            generating_nm
        };
        if self.torque_nm.abs() <= bound {
            return out;
        }
        self.torque_nm = bound.copysign(self.torque_nm);
        MotorOutput {
            torque_nm: self.torque_nm,
            limited: true,
            ..out
        }
    }

    /// Thermal step: C dT/dt = P_loss_share - (T - T_coolant)/R_th; 70 % of the losses heat the
    /// winding, 30 % the inverter (which has half the heat capacity, same resistance).
    pub fn step_thermal(&mut self, loss_w: f64, dt_s: f64) {
        let p = &self.params;
        let to_coolant = |t: f64| (t - p.coolant_temp_c) / p.thermal_resistance_k_w;
        self.winding_c += (0.7 * loss_w - to_coolant(self.winding_c)) * dt_s / p.heat_capacity_j_k;
        self.inverter_c +=
            (0.3 * loss_w - to_coolant(self.inverter_c)) * dt_s / (0.5 * p.heat_capacity_j_k);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::HybridParams;
    use crate::test_rng::Xorshift64;

    #[test]
    fn the_torque_within_a_dc_power_window_draws_exactly_that_power() {
        let p = HybridParams::minibus().motor;
        for rpm in [0.0, 50.0, 800.0, 1535.0, 3000.0, 6000.0] {
            let w = rpm * std::f64::consts::PI / 30.0;
            let (motoring_w, generating_w) = (33_000.0, 30_000.0);
            let (drive, regen) = torque_within_dc_power_nm(&p, w, motoring_w, generating_w);
            let at = |t: f64| electrical_power_w(&p, t, w, true);
            assert!(
                (at(drive) - motoring_w).abs() < 1e-6,
                "{rpm} rpm: {}",
                at(drive)
            );
            assert!(at(drive + 0.01) > motoring_w, "{rpm} rpm");
            if regen.is_finite() {
                assert!(
                    (at(-regen) + generating_w).abs() < 1e-6,
                    "{rpm} rpm: {}",
                    at(-regen)
                );
                assert!(at(-regen - 0.01) < -generating_w, "{rpm} rpm");
            } else {
                // No torque generates that much at this speed.
                let most = at(-w / (2.0 * p.copper_loss_w_per_nm2));
                assert!(most > -generating_w, "{rpm} rpm: {most}");
            }
        }
        // Negative speed: the same magnitudes (the loss model is symmetric).
        let w = 1535.0 * std::f64::consts::PI / 30.0;
        assert_eq!(
            torque_within_dc_power_nm(&p, -w, 33_000.0, 30_000.0),
            torque_within_dc_power_nm(&p, w, 33_000.0, 30_000.0)
        );
        // Losses alone above the window: no motoring torque; a zero window: no torque.
        assert_eq!(torque_within_dc_power_nm(&p, w, 100.0, 0.0).0, 0.0);
        assert_eq!(torque_within_dc_power_nm(&p, w, 0.0, 0.0), (0.0, 0.0));
    }

    /// `torque_limit_nm` as it was before stop 18 (6a519e8), every term from the parameters.
    fn reference_torque_limit_nm(
        p: &MotorParams,
        speed_rad_s: f64,
        dc_voltage_v: f64,
        winding_c: f64,
    ) -> f64 {
        if dc_voltage_v <= p.cutoff_voltage_min_v || dc_voltage_v >= p.cutoff_voltage_max_v {
            return 0.0;
        }
        let w = speed_rad_s.abs();
        let w_max = p.max_speed_rpm * std::f64::consts::PI / 30.0;
        if w >= w_max {
            return 0.0;
        }
        let voltage_factor = if dc_voltage_v < p.full_power_voltage_min_v {
            (dc_voltage_v - p.cutoff_voltage_min_v)
                / (p.full_power_voltage_min_v - p.cutoff_voltage_min_v)
        } else {
            1.0
        };
        let thermal = if winding_c <= p.derate_start_temp_c {
            0.0
        } else {
            ((winding_c - p.derate_start_temp_c) / (p.derate_full_temp_c - p.derate_start_temp_c))
                .clamp(0.0, 1.0)
        };
        let power_w =
            (p.peak_power_w - thermal * (p.peak_power_w - p.continuous_power_w)) * voltage_factor;
        let torque = p.peak_torque_nm * voltage_factor.max(0.0);
        let margin = w_max - w;
        let band = 0.05 * w_max;
        let taper = if margin >= band {
            1.0
        } else {
            (margin / band).clamp(0.0, 1.0)
        };
        torque.min(power_w / w.max(1.0)) * taper
    }

    #[test]
    fn the_envelope_with_its_terms_formed_once_is_bit_for_bit_the_reference() {
        let mut rng = Xorshift64::new(0xA076_1D64_78BD_642F);
        let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let minibus = HybridParams::minibus().motor;
        let mut odd = minibus.clone();
        odd.max_speed_rpm = 7777.7;
        odd.cutoff_voltage_min_v = 123.4;
        odd.derate_start_temp_c = 101.3;
        odd.derate_full_temp_c = 161.7;
        odd.continuous_power_w = 31_234.5;
        for p in [minibus, odd] {
            let envelope = Envelope::of(&p);
            let w_max = p.max_speed_rpm * std::f64::consts::PI / 30.0;
            for k in 0..200_000 {
                // Speeds across the taper band and beyond the limit, either sign, edges exact.
                let w = match k % 9 {
                    0 => w_max,
                    1 => -w_max,
                    2 => 0.95 * w_max,
                    3 => 0.0,
                    4 => -0.0,
                    _ => (unit() * 2.2 - 1.1) * w_max,
                };
                let v = match k % 7 {
                    0 => p.cutoff_voltage_min_v,
                    1 => p.full_power_voltage_min_v,
                    2 => p.cutoff_voltage_max_v,
                    _ => unit() * 1.2 * p.cutoff_voltage_max_v,
                };
                let t = match k % 5 {
                    0 => p.derate_start_temp_c,
                    1 => p.derate_full_temp_c,
                    _ => unit() * 250.0 - 40.0,
                };
                let reference = reference_torque_limit_nm(&p, w, v, t).to_bits();
                assert_eq!(
                    torque_limit_nm(&p, w, v, t).to_bits(),
                    reference,
                    "{w} {v} {t}"
                );
                assert_eq!(
                    torque_limit_with_nm(&p, &envelope, w, v, t).to_bits(),
                    reference,
                    "{w} {v} {t}"
                );
            }
        }
    }
}
