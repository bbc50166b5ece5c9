//! Diesel engine, IVECO 2.8 l class (paper section 4.5 and Table 1): full-load torque curve
//! through the paper's points, a Willans-line fuel model, idle governor, motoring drag, start/stop
//! and torque lag.

use crate::params::{ParamError, ParamReader};
use crate::units::{rad_s_to_rpm, rpm_to_rad_s};

/// Engine parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct EngineParams {
    /// Idle speed, section 2.3: 850 rpm (bottom of the range).
    pub idle_speed_rpm: f64,
    /// Speed limit, section 2.3: 4000 rpm.
    pub max_speed_rpm: f64,
    /// Below this speed a running engine stalls.
    pub stall_speed_rpm: f64,
    /// Full-load curve speeds (rpm), increasing.
    pub full_load_speed_rpm: Vec<f64>,
    /// Full-load curve torques (Nm): through 269 Nm at 1900 rpm and 87 kW at 3600 rpm.
    pub full_load_torque_nm: Vec<f64>,
    /// Willans line: marginal efficiency at its best speed.
    pub willans_efficiency: f64,
    /// Speed of the best marginal efficiency.
    pub willans_best_speed_rpm: f64,
    /// Fall of the marginal efficiency per (delta speed / 1500 rpm)^2.
    pub willans_efficiency_drop: f64,
    /// Loss torque (friction, pumping, auxiliaries) T_loss = a + b n + c n^2, n in krpm.
    pub loss_torque_a_nm: f64,
    /// See `loss_torque_a_nm`.
    pub loss_torque_b_nm_per_krpm: f64,
    /// See `loss_torque_a_nm`.
    pub loss_torque_c_nm_per_krpm2: f64,
    /// Torque build-up time constant (turbo lag: the boost pressure limits the fuel).
    pub torque_time_constant_s: f64,
    /// Torque fall time constant: cutting the injected fuel takes effect within a firing interval
    /// (15 ms at 2000 rpm for four cylinders), with no turbo lag.
    pub torque_fall_time_constant_s: f64,
    /// Crankshaft and flywheel inertia.
    pub inertia_kg_m2: f64,
    /// Starter torque while cranking.
    pub starter_torque_nm: f64,
    /// Electrical power the starter draws while cranking.
    pub starter_power_w: f64,
    /// The engine fires above this speed when cranked.
    pub firing_speed_rpm: f64,
    /// Fuel lower heating value, 43 MJ/kg.
    pub fuel_lhv_j_kg: f64,
    /// Fuel density, 0.835 kg/l.
    pub fuel_density_kg_l: f64,
}

impl EngineParams {
    /// Reads the `[engine]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        let p = EngineParams {
            idle_speed_rpm: r.f64("engine", "idle_speed_rpm", 400.0..=1500.0)?,
            max_speed_rpm: r.f64("engine", "max_speed_rpm", 2000.0..=8000.0)?,
            stall_speed_rpm: r.f64("engine", "stall_speed_rpm", 100.0..=1000.0)?,
            full_load_speed_rpm: r.f64_array(
                "engine",
                "full_load_speed_rpm",
                3..=32,
                0.0..=8000.0,
            )?,
            full_load_torque_nm: r.f64_array(
                "engine",
                "full_load_torque_nm",
                3..=32,
                0.0..=2000.0,
            )?,
            willans_efficiency: r.f64("engine", "willans_efficiency", 0.2..=0.6)?,
            willans_best_speed_rpm: r.f64("engine", "willans_best_speed_rpm", 500.0..=6000.0)?,
            willans_efficiency_drop: r.f64("engine", "willans_efficiency_drop", 0.0..=0.2)?,
            loss_torque_a_nm: r.f64("engine", "loss_torque_a_nm", 0.0..=200.0)?,
            loss_torque_b_nm_per_krpm: r.f64("engine", "loss_torque_b_nm_per_krpm", 0.0..=100.0)?,
            loss_torque_c_nm_per_krpm2: r.f64(
                "engine",
                "loss_torque_c_nm_per_krpm2",
                0.0..=50.0,
            )?,
            torque_time_constant_s: r.f64("engine", "torque_time_constant_s", 1e-3..=2.0)?,
            torque_fall_time_constant_s: r.f64(
                "engine",
                "torque_fall_time_constant_s",
                1e-3..=2.0,
            )?,
            inertia_kg_m2: r.f64("engine", "inertia_kg_m2", 0.01..=5.0)?,
            starter_torque_nm: r.f64("engine", "starter_torque_nm", 0.0..=500.0)?,
            starter_power_w: r.f64("engine", "starter_power_w", 0.0..=10e3)?,
            firing_speed_rpm: r.f64("engine", "firing_speed_rpm", 50.0..=1000.0)?,
            fuel_lhv_j_kg: r.f64("engine", "fuel_lhv_j_kg", 30e6..=50e6)?,
            fuel_density_kg_l: r.f64("engine", "fuel_density_kg_l", 0.6..=1.0)?,
        };
        let n = &p.full_load_speed_rpm;
        if n.len() != p.full_load_torque_nm.len() {
            return Err(r.inconsistent(
                "engine.full_load_speed_rpm and engine.full_load_torque_nm must have the same length",
            ));
        }
        if n.windows(2).any(|w| w[1] <= w[0]) {
            return Err(r.inconsistent("engine.full_load_speed_rpm must be strictly increasing"));
        }
        if n[0] > p.idle_speed_rpm || *n.last().unwrap_or(&0.0) < p.max_speed_rpm {
            return Err(r.inconsistent(
                "engine.full_load_speed_rpm must span idle_speed_rpm to max_speed_rpm",
            ));
        }
        if !(p.stall_speed_rpm < p.firing_speed_rpm && p.firing_speed_rpm < p.idle_speed_rpm) {
            return Err(r.inconsistent(
                "engine speeds must satisfy stall_speed_rpm < firing_speed_rpm < idle_speed_rpm",
            ));
        }
        Ok(p)
    }

    /// Full-load (maximum brake) torque at a speed, linear between the curve points; zero above
    /// the speed limit (the governor cuts fuel).
    pub fn full_load_torque_nm(&self, speed_rad_s: f64) -> f64 {
        self.full_load_torque_at_rpm_nm(rad_s_to_rpm(speed_rad_s))
    }

    /// The full-load curve's peak torque: (speed in rpm, torque in Nm).
    pub fn peak_torque(&self) -> (f64, f64) {
        self.full_load_speed_rpm
            .iter()
            .zip(&self.full_load_torque_nm)
            .fold(
                (0.0, 0.0),
                |best, (&n, &t)| if t > best.1 { (n, t) } else { best },
            )
    }

    /// The full-load curve's highest power (at one of its points), W.
    pub fn max_power_w(&self) -> f64 {
        self.full_load_speed_rpm
            .iter()
            .zip(&self.full_load_torque_nm)
            .map(|(&n, &t)| t * rpm_to_rad_s(n))
            .fold(0.0, f64::max)
    }

    /// [`full_load_torque_nm`](Self::full_load_torque_nm) at a speed already in rpm.
    fn full_load_torque_at_rpm_nm(&self, speed_rpm: f64) -> f64 {
        if speed_rpm >= self.max_speed_rpm {
            return 0.0;
        }
        interpolate(
            &self.full_load_speed_rpm,
            &self.full_load_torque_nm,
            speed_rpm,
        )
    }

    /// [`full_load_torque_at_rpm_nm`](Self::full_load_torque_at_rpm_nm) with the curve's
    /// bracket of the last call in `bracket` (see [`Bracket`]): the same value.
    fn full_load_torque_at_rpm_bracketed_nm(&self, speed_rpm: f64, bracket: &mut Bracket) -> f64 {
        if speed_rpm >= self.max_speed_rpm {
            return 0.0;
        }
        bracket.interpolate(
            &self.full_load_speed_rpm,
            &self.full_load_torque_nm,
            speed_rpm,
        )
    }

    /// Loss torque (friction, pumping, auxiliaries): the brake torque when motored without fuel is
    /// minus this (a Chen-Flynn-like quadratic in speed).
    pub fn loss_torque_nm(&self, speed_rad_s: f64) -> f64 {
        self.loss_torque_at_rpm_nm(rad_s_to_rpm(speed_rad_s))
    }

    /// [`loss_torque_nm`](Self::loss_torque_nm) at a speed in rpm (either sign: `|w| 30 / pi`
    /// and `|w 30 / pi|` are the same value, rounding being symmetric in sign).
    fn loss_torque_at_rpm_nm(&self, speed_rpm: f64) -> f64 {
        let k = speed_rpm.abs() / 1000.0;
        self.loss_torque_a_nm
            + self.loss_torque_b_nm_per_krpm * k
            + self.loss_torque_c_nm_per_krpm2 * k * k
    }

    /// Marginal (Willans) efficiency at a speed: eta_w(n) = eta_best - drop ((n - n_best)/1500)^2.
    pub fn willans_efficiency_at(&self, speed_rad_s: f64) -> f64 {
        self.willans_efficiency_at_rpm(rad_s_to_rpm(speed_rad_s))
    }

    /// [`willans_efficiency_at`](Self::willans_efficiency_at) at a speed in rpm.
    fn willans_efficiency_at_rpm(&self, speed_rpm: f64) -> f64 {
        let x = (speed_rpm - self.willans_best_speed_rpm) / 1500.0;
        (self.willans_efficiency - self.willans_efficiency_drop * x * x).max(0.1)
    }

    /// Fuel mass rate of a running engine, Willans line:
    /// m_dot = (T_brake + T_loss(n)) w / (eta_w(n) LHV), zero when the indicated torque is not
    /// positive (fuel cut on overrun).
    pub fn fuel_rate_kg_s(&self, torque_nm: f64, speed_rad_s: f64) -> f64 {
        self.fuel_rate_at_speed(speed_rad_s)
            .fuel_rate_kg_s(torque_nm)
    }

    /// [`fuel_rate_kg_s`](Self::fuel_rate_kg_s) with the speed also in rpm and the loss torque
    /// `T_loss(n)` at that speed, for a caller that has them already.
    fn fuel_rate_at_kg_s(
        &self,
        torque_nm: f64,
        speed_rad_s: f64,
        speed_rpm: f64,
        loss_torque_nm: f64,
    ) -> f64 {
        FuelRateAtSpeed {
            speed_rad_s,
            loss_torque_nm,
            willans_denominator: self.willans_efficiency_at_rpm(speed_rpm) * self.fuel_lhv_j_kg,
        }
        .fuel_rate_kg_s(torque_nm)
    }

    /// The speed-dependent terms of [`fuel_rate_kg_s`](Self::fuel_rate_kg_s) at one speed, for
    /// a caller that prices many torques at the same few speeds (the HCU's ECMS grid).
    pub fn fuel_rate_at_speed(&self, speed_rad_s: f64) -> FuelRateAtSpeed {
        let speed_rpm = rad_s_to_rpm(speed_rad_s);
        FuelRateAtSpeed {
            speed_rad_s,
            loss_torque_nm: self.loss_torque_at_rpm_nm(speed_rpm),
            willans_denominator: self.willans_efficiency_at_rpm(speed_rpm) * self.fuel_lhv_j_kg,
        }
    }

    /// Brake specific fuel consumption in g/kWh at a running point (infinite at zero power).
    pub fn bsfc_g_kwh(&self, torque_nm: f64, speed_rad_s: f64) -> f64 {
        let power_w = torque_nm * speed_rad_s;
        if power_w <= 0.0 {
            return f64::INFINITY;
        }
        self.fuel_rate_kg_s(torque_nm, speed_rad_s) * 3.6e9 / power_w
    }
}

/// Piecewise-linear interpolation, clamped at both ends.
pub fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    if let Some(y) = end_value(xs, ys, x) {
        return y;
    }
    on_interval(xs, ys, xs.partition_point(|&v| v <= x).max(1) - 1, x)
}

/// The clamped value where `x` is at or beyond an end of the table (0 for an empty table);
/// `None` inside it (and for a NaN `x`).
#[inline]
fn end_value(xs: &[f64], ys: &[f64], x: f64) -> Option<f64> {
    let n = xs.len();
    if n == 0 {
        Some(0.0)
    } else if x <= xs[0] {
        Some(ys[0])
    } else if x >= xs[n - 1] {
        Some(ys[n - 1])
    } else {
        None
    }
}

/// The straight line through the table's points `i` and `i + 1`, at `x`.
#[inline]
fn on_interval(xs: &[f64], ys: &[f64], i: usize, x: f64) -> f64 {
    let f = (x - xs[i]) / (xs[i + 1] - xs[i]);
    ys[i] + f * (ys[i + 1] - ys[i])
}

/// [`interpolate`] over a table that does not change, remembering the interval it used last:
/// the engine speed moves little from one step to the next, so the interval is usually the
/// same and needs no search. For non-decreasing `xs` the interval `i` with
/// `xs[i] <= x < xs[i + 1]` is the one `partition_point` finds, so the value is the same bit
/// for bit; for a table that is not sorted (never accepted by the parameter reader) it always
/// searches.
#[derive(Clone, Copy, Debug)]
pub struct Bracket {
    last: usize,
    sorted: bool,
}

impl Bracket {
    /// A bracket for the table `xs`.
    pub fn new(xs: &[f64]) -> Self {
        Bracket {
            last: 0,
            sorted: xs.windows(2).all(|w| w[0] <= w[1]),
        }
    }

    /// [`interpolate`]`(xs, ys, x)`, for the `xs` this bracket was made for.
    pub fn interpolate(&mut self, xs: &[f64], ys: &[f64], x: f64) -> f64 {
        if let Some(y) = end_value(xs, ys, x) {
            return y;
        }
        let h = self.last;
        let i = if self.sorted && h + 1 < xs.len() && xs[h] <= x && x < xs[h + 1] {
            h
        } else {
            let i = xs.partition_point(|&v| v <= x).max(1) - 1;
            self.last = i;
            i
        };
        on_interval(xs, ys, i, x)
    }
}

/// What the engine is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum EngineState {
    /// Not fuelled; held by its own friction at rest.
    #[default]
    Stopped,
    /// The starter turns it up to the firing speed.
    Cranking,
    /// Fuelled and governed.
    Running,
}

/// The engine's command: start or stop, and a brake torque request.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EngineCommand {
    /// Keep running (start when stopped); false stops it.
    pub run: bool,
    /// Brake torque request; the idle governor raises it near idle.
    pub torque_nm: f64,
}

/// A torque request below any loss torque: the engine meets it with no fuel (overrun fuel cut,
/// brake torque `-T_loss` at the speed of the step), and the idle governor fuels it again at idle.
pub const FUEL_CUT_NM: f64 = f64::MIN;

/// The Willans fuel rate's speed-dependent terms at one speed (section 4.5's fuel model):
/// `m_dot = (T + T_loss(n)) w / (eta_w(n) LHV)`, zero when the indicated torque is not positive.
/// [`EngineParams::fuel_rate_kg_s`] is this, evaluated at its speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FuelRateAtSpeed {
    /// The speed, rad/s.
    pub speed_rad_s: f64,
    /// `T_loss(n)` at that speed, Nm.
    pub loss_torque_nm: f64,
    /// `eta_w(n) LHV` at that speed, J/kg.
    pub willans_denominator: f64,
}

impl FuelRateAtSpeed {
    /// Fuel mass rate at brake torque `torque_nm`, kg/s.
    pub fn fuel_rate_kg_s(&self, torque_nm: f64) -> f64 {
        let indicated_nm = torque_nm + self.loss_torque_nm;
        if indicated_nm <= 0.0 || self.speed_rad_s <= 0.0 {
            return 0.0;
        }
        indicated_nm * self.speed_rad_s / self.willans_denominator
    }
}

/// Engine state: start/stop, actual torque with lag, fuel used.
#[derive(Clone, Debug)]
pub struct Engine {
    params: EngineParams,
    state: EngineState,
    /// Combustion torque that lags the request (brake torque plus loss torque, i.e. indicated).
    indicated_nm: f64,
    governor_integral_nm: f64,
    alpha: f64,
    fall_alpha: f64,
    dt_s: f64,
    /// Idle speed in rad/s (the parameters do not change).
    idle_rad_s: f64,
    /// The full-load curve's interval at the last step's speed.
    full_load_bracket: Bracket,
}

/// What the engine did in one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EngineOutput {
    /// Brake torque on the crankshaft (negative when motored without fuel).
    pub torque_nm: f64,
    /// Fuel mass rate.
    pub fuel_rate_kg_s: f64,
    /// Electrical power drawn by the starter.
    pub starter_power_w: f64,
}

impl Engine {
    /// A stopped engine.
    pub fn new(params: EngineParams, dt_s: f64) -> Self {
        let alpha = 1.0 - (-dt_s / params.torque_time_constant_s).exp();
        let fall_alpha = 1.0 - (-dt_s / params.torque_fall_time_constant_s).exp();
        let idle_rad_s = rpm_to_rad_s(params.idle_speed_rpm);
        let full_load_bracket = Bracket::new(&params.full_load_speed_rpm);
        Engine {
            full_load_bracket,
            params,
            state: EngineState::Stopped,
            indicated_nm: 0.0,
            governor_integral_nm: 0.0,
            alpha,
            fall_alpha,
            dt_s,
            idle_rad_s,
        }
    }

    /// A running engine (for starts in hybrid or conventional operation).
    pub fn running(params: EngineParams, dt_s: f64) -> Self {
        let mut e = Engine::new(params, dt_s);
        e.state = EngineState::Running;
        e
    }

    /// Parameters.
    pub fn params(&self) -> &EngineParams {
        &self.params
    }

    /// State.
    pub fn state(&self) -> EngineState {
        self.state
    }

    /// Friction torque that holds a stopped engine, or drags a cranking one.
    pub fn static_friction_nm(&self) -> f64 {
        self.params.loss_torque_nm(0.0)
    }

    /// One step of the torque path: start/stop logic, idle governor (PI below idle speed), first
    /// order lag on the indicated torque, limits from the full-load curve; returns the brake torque
    /// and fuel rate for the shaft speed at the start of the step.
    pub fn step(&mut self, cmd: EngineCommand, speed_rad_s: f64) -> EngineOutput {
        let p = &self.params;
        let n_rpm = rad_s_to_rpm(speed_rad_s);
        match self.state {
            EngineState::Stopped if cmd.run => self.state = EngineState::Cranking,
            EngineState::Cranking | EngineState::Running if !cmd.run => {
                self.state = EngineState::Stopped;
                self.indicated_nm = 0.0;
                self.governor_integral_nm = 0.0;
            }
            EngineState::Cranking if n_rpm >= p.firing_speed_rpm => {
                self.state = EngineState::Running
            }
            EngineState::Running if n_rpm < p.stall_speed_rpm => {
                tracing::debug!(speed_rpm = n_rpm, "engine stalled");
                self.state = EngineState::Stopped;
                self.indicated_nm = 0.0;
                self.governor_integral_nm = 0.0;
            }
            _ => {}
        }
        // Friction acts against the motion (linear within +-1 rad/s), so a crankshaft dragged
        // backwards is braked, never driven.
        // T_loss(n), with the speed in rpm converted once for the loss, the full-load curve and
        // the fuel rate below.
        let loss_nm = p.loss_torque_at_rpm_nm(n_rpm);
        let loss = loss_nm * speed_rad_s.clamp(-1.0, 1.0);
        match self.state {
            EngineState::Stopped => EngineOutput::default(),
            EngineState::Cranking => EngineOutput {
                torque_nm: p.starter_torque_nm - loss,
                fuel_rate_kg_s: 0.0,
                starter_power_w: p.starter_power_w,
            },
            EngineState::Running => {
                // Idle governor: PI on the speed error below idle, a floor under the request.
                // Above idle it is no floor at all, so a request below zero (the engine's loss
                // torque: overrun fuel cut) is met with no fuel. (It was a floor of 0 Nm there,
                // which fuelled every overrun to hold zero brake torque.)
                let idle = self.idle_rad_s;
                let error = idle - speed_rad_s;
                let governor = if error > 0.0 || self.governor_integral_nm > 0.0 {
                    self.governor_integral_nm =
                        (self.governor_integral_nm + 20.0 * error * self.dt_s).clamp(0.0, 150.0);
                    2.0 * error + self.governor_integral_nm
                } else {
                    f64::NEG_INFINITY
                };
                let max =
                    p.full_load_torque_at_rpm_bracketed_nm(n_rpm, &mut self.full_load_bracket);
                let request = cmd.torque_nm.max(governor).clamp(-loss, max);
                let target_indicated = request + loss;
                // Rising through the turbo lag, falling with the fuel cut.
                let alpha = if target_indicated >= self.indicated_nm {
                    self.alpha
                } else {
                    self.fall_alpha
                };
                self.indicated_nm =
                    crate::lag::lag_step(self.indicated_nm, target_indicated, alpha);
                self.indicated_nm = self.indicated_nm.clamp(0.0, max + loss);
                let torque_nm = self.indicated_nm - loss;
                EngineOutput {
                    torque_nm,
                    fuel_rate_kg_s: p.fuel_rate_at_kg_s(torque_nm, speed_rad_s, n_rpm, loss_nm),
                    starter_power_w: 0.0,
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn iveco() -> EngineParams {
        EngineParams {
            idle_speed_rpm: 850.0,
            max_speed_rpm: 4000.0,
            stall_speed_rpm: 250.0,
            full_load_speed_rpm: vec![800.0, 1200.0, 1900.0, 2600.0, 3600.0, 4000.0],
            full_load_torque_nm: vec![150.0, 225.0, 269.0, 262.0, 230.8, 190.0],
            willans_efficiency: 0.46,
            willans_best_speed_rpm: 2000.0,
            willans_efficiency_drop: 0.02,
            loss_torque_a_nm: 24.0,
            loss_torque_b_nm_per_krpm: 3.5,
            loss_torque_c_nm_per_krpm2: 1.3,
            torque_time_constant_s: 0.15,
            torque_fall_time_constant_s: 0.02,
            inertia_kg_m2: 0.25,
            starter_torque_nm: 80.0,
            starter_power_w: 2500.0,
            firing_speed_rpm: 300.0,
            fuel_lhv_j_kg: 43e6,
            fuel_density_kg_l: 0.835,
        }
    }

    #[test]
    fn a_bracketed_interpolation_is_bit_for_bit_interpolate() {
        // The full-load curve, a table with a repeated point and an unsorted one; speeds that
        // walk, jump, sit on the points and leave the table at both ends.
        let mut rng = crate::test_rng::Xorshift64::new(0xE703_7ED1_A0B4_28DB);
        let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let p = iveco();
        let tables: [(Vec<f64>, Vec<f64>); 3] = [
            (p.full_load_speed_rpm.clone(), p.full_load_torque_nm.clone()),
            (
                vec![0.0, 1.0, 1.0, 2.5, 4.0],
                vec![3.0, -1.0, 7.0, 2.0, 0.5],
            ),
            (vec![0.0, 3.0, 1.0, 2.0, 4.0], vec![1.0, 2.0, 3.0, 4.0, 5.0]),
        ];
        for (xs, ys) in &tables {
            let mut bracket = Bracket::new(xs);
            let (lo, hi) = (xs[0], xs[xs.len() - 1]);
            let mut x = lo;
            for k in 0..100_000 {
                x = match k % 23 {
                    0 => lo + (hi - lo) * (unit() * 1.4 - 0.2),
                    1 => xs[k % xs.len()],
                    2 => f64::NAN,
                    _ => x + (hi - lo) * (unit() - 0.5) * 0.02,
                };
                if x.is_nan() && k % 23 != 2 {
                    x = lo;
                }
                let fast = bracket.interpolate(xs, ys, x);
                assert_eq!(
                    fast.to_bits(),
                    interpolate(xs, ys, x).to_bits(),
                    "{xs:?} {x}"
                );
            }
        }
    }

    #[test]
    fn full_load_curve_meets_table_1() {
        let p = iveco();
        assert!((p.full_load_torque_nm(rpm_to_rad_s(1900.0)) - 269.0).abs() < 1e-9);
        let p3600 = p.full_load_torque_nm(rpm_to_rad_s(3600.0)) * rpm_to_rad_s(3600.0);
        assert!((p3600 - 87e3).abs() < 100.0, "{p3600}");
        for n in (850..4000).step_by(10) {
            let w = rpm_to_rad_s(f64::from(n));
            assert!(p.full_load_torque_nm(w) <= 269.0 + 1e-9);
            assert!(
                p.full_load_torque_nm(w) * w <= 87.05e3,
                "power above 87 kW at {n} rpm"
            );
        }
    }

    #[test]
    fn best_bsfc_is_about_205_g_kwh_near_2000_rpm() {
        let p = iveco();
        let w = rpm_to_rad_s(2000.0);
        let bsfc = p.bsfc_g_kwh(p.full_load_torque_nm(w), w);
        assert!((195.0..215.0).contains(&bsfc), "{bsfc}");
        // Far worse at low load.
        assert!(p.bsfc_g_kwh(30.0, w) > 350.0);
    }

    /// A running engine at `speed_rpm`, held there, after `request_nm` for `seconds`.
    fn after(engine: &mut Engine, request_nm: f64, speed_rpm: f64, seconds: f64) -> EngineOutput {
        let mut out = EngineOutput::default();
        for _ in 0..(seconds * 1000.0) as usize {
            out = engine.step(
                EngineCommand {
                    run: true,
                    torque_nm: request_nm,
                },
                rpm_to_rad_s(speed_rpm),
            );
        }
        out
    }

    #[test]
    fn overrun_is_a_fuel_cut_above_idle_and_the_governor_fuels_it_at_idle() {
        let p = iveco();
        let mut e = Engine::new(p.clone(), 1e-3);
        after(&mut e, 100.0, 2400.0, 1.0);
        assert_eq!(e.state(), EngineState::Running);
        // Asked for its loss torque (the pedal released in gear): no fuel, motored.
        let loss = p.loss_torque_nm(rpm_to_rad_s(2400.0));
        let out = after(&mut e, -loss, 2400.0, 0.5);
        // (The fall lag leaves e^-25 of the indicated torque: 2e-14 kg/s.)
        assert!(out.fuel_rate_kg_s < 1e-9, "{}", out.fuel_rate_kg_s);
        assert!((out.torque_nm + loss).abs() < 1e-6, "{}", out.torque_nm);
        // The same request at idle speed: the governor fuels it.
        let out = after(&mut e, -loss, 800.0, 0.5);
        assert!(out.fuel_rate_kg_s > 0.0 && out.torque_nm > 0.0, "{out:?}");
    }

    #[test]
    fn torque_rises_through_the_turbo_lag_and_falls_with_the_fuel_cut() {
        let p = iveco();
        let mut e = Engine::new(p.clone(), 1e-3);
        after(&mut e, 0.0, 2000.0, 1.0);
        // 0.1 s after a step to 200 Nm: 1 - exp(-0.1 / 0.15) = 49 % of the way.
        let up = after(&mut e, 200.0, 2000.0, 0.1).torque_nm;
        assert!((80.0..120.0).contains(&up), "{up}");
        after(&mut e, 200.0, 2000.0, 1.0);
        // 0.1 s after the step back to 0 Nm: 1 - exp(-0.1 / 0.02) = 99 % of the way down.
        let down = after(&mut e, 0.0, 2000.0, 0.1).torque_nm;
        assert!(down.abs() < 3.0, "{down}");
    }
}
