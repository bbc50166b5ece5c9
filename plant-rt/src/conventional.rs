//! The conventional baseline (paper section 5.5): the same chassis and engine with a clutch and a
//! five-speed manual gearbox, no motor or battery; and its transmission control, shifted "in the
//! optimal way in proper time": the gear with the least fuel rate for the demanded wheel force.

use nalgebra::SVector;

use crate::driveline::{Driveline, RowKind, RowState, ShaftVector, ROWS};
use crate::driver::{PedalMap, Pedals};
use crate::energy::{ChassisStep, EnergyLedger};
use crate::engine::{Engine, EngineCommand, EngineState, FUEL_CUT_NM};
use crate::friction_brake::FrictionBrake;
use crate::gearbox::{Gearbox, ShiftPhase};
use crate::hybrid::Environment;
use crate::params::ConventionalParams;
use crate::road_load;
use crate::units::rpm_to_rad_s;

const ENGINE: usize = 0;
const INPUT: usize = 1;
const WHEEL: usize = 2;
const CLUTCH: usize = 0;
const GEAR: usize = 1;
const WHEEL_HOLD: usize = 2;
const ENGINE_HOLD: usize = 3;

/// Commands to the conventional plant (from its driver and transmission control).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ConventionalCommand {
    /// Engine start/stop and torque request.
    pub engine: EngineCommand,
    /// Gear request, 0 = neutral.
    pub gear: u8,
    /// Clutch engaged.
    pub clutch_engage: bool,
    /// Torque the clutch may transmit while it slips (launch control); 0 = its full capacity.
    pub clutch_torque_limit_nm: f64,
    /// Friction-brake torque asked for at the wheels; the brake follows it through its lag
    /// ([`crate::friction_brake`]).
    pub friction_brake_nm: f64,
}

/// Launch control for a slipping clutch: transmit the engine's torque, more when the engine runs
/// above the launch speed and less below it (2 Nm per rad/s), so it neither stalls nor races.
pub fn launch_clutch_torque_nm(
    engine_torque_nm: f64,
    engine_speed_rad_s: f64,
    launch_speed_rad_s: f64,
) -> f64 {
    (engine_torque_nm + 2.0 * (engine_speed_rad_s - launch_speed_rad_s)).max(1.0)
}

/// Below this speed the hill hold keeps the brake on.
pub const HILL_HOLD_SPEED_M_S: f64 = 0.5;

/// Hill hold (a driver's handbrake start), the conventional's driver and the hybrid's HCU alike:
/// below walking pace the brake holds the grade's torque that the driveline does not carry yet,
/// `T_hold = 1.2 max(0, T_grade - T_drive)` with `T_grade = m g sin(alpha) r` (section 4.1's grade
/// force); zero at or above [`HILL_HOLD_SPEED_M_S`].
pub fn hill_hold_brake_nm(speed_m_s: f64, grade_torque_nm: f64, drive_torque_nm: f64) -> f64 {
    if speed_m_s < HILL_HOLD_SPEED_M_S {
        (grade_torque_nm - drive_torque_nm).max(0.0) * 1.2
    } else {
        0.0
    }
}

/// Measurements of the conventional plant after a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ConventionalSensors {
    /// Simulated time.
    pub t_s: f64,
    /// Vehicle speed.
    pub vehicle_speed_m_s: f64,
    /// Distance travelled.
    pub distance_m: f64,
    /// Engine speed.
    pub engine_speed_rad_s: f64,
    /// Gearbox input speed.
    pub input_speed_rad_s: f64,
    /// Engine brake torque.
    pub engine_torque_nm: f64,
    /// Engine state.
    pub engine_state: EngineState,
    /// Fuel rate.
    pub fuel_rate_kg_s: f64,
    /// Gear engaged or being engaged.
    pub gear: u8,
    /// A gear is engaged and locked.
    pub in_gear: bool,
    /// Clutch state.
    pub clutch: RowState,
    /// Driveline torque at the wheels.
    pub wheel_drive_torque_nm: f64,
    /// Road grade under the vehicle (an inclinometer's reading, as the hybrid's HCU gets it).
    pub grade_pct: f64,
    /// Friction-brake torque applied at the wheels (after the brake's lag).
    pub friction_brake_nm: f64,
}

/// The conventional minibus plant.
#[derive(Clone)]
pub struct ConventionalPlant {
    params: ConventionalParams,
    dt_s: f64,
    driveline: Driveline,
    engine: Engine,
    gearbox: Gearbox,
    friction_brake: FrictionBrake,
    clutch_x: f64,
    /// Steps taken; the time is `steps x dt` (see `HybridPlant`).
    steps: u64,
    t_s: f64,
    distance_m: f64,
    ledger: EnergyLedger,
    sensors: ConventionalSensors,
}

impl ConventionalPlant {
    /// At rest, engine idling, neutral, clutch open.
    pub fn new(params: ConventionalParams, dt_s: f64) -> Self {
        let p = &params;
        let i0 = p.gearbox.main_reducer_ratio;
        let inertia = [
            p.engine.inertia_kg_m2,
            p.clutch_disc_inertia_kg_m2,
            p.vehicle.mass_inertia_kg_m2()
                + p.vehicle.wheel_inertia_kg_m2
                + p.gearbox.output_inertia_kg_m2 * i0 * i0,
            1.0,
            1.0,
        ];
        let e = |i: usize| {
            let mut v = ShaftVector::zeros();
            v[i] = 1.0;
            v
        };
        let unused = (ShaftVector::zeros(), RowKind::Friction);
        let rows: [(ShaftVector, RowKind); ROWS] = [
            (e(ENGINE) - e(INPUT), RowKind::Friction),
            (ShaftVector::zeros(), RowKind::Friction),
            (e(WHEEL), RowKind::Friction),
            (e(ENGINE), RowKind::Friction),
            unused,
            unused,
            unused,
        ];
        let mut driveline = Driveline::new(inertia, rows);
        let idle = rpm_to_rad_s(p.engine.idle_speed_rpm);
        driveline.set_speeds(SVector::from([idle, 0.0, 0.0, 0.0, 0.0]));
        ConventionalPlant {
            engine: Engine::running(p.engine.clone(), dt_s),
            gearbox: Gearbox::new(p.gearbox.clone(), 0),
            friction_brake: FrictionBrake::new(&p.shift_elements, dt_s, 0.0),
            clutch_x: 0.0,
            steps: 0,
            t_s: 0.0,
            distance_m: 0.0,
            ledger: EnergyLedger::default(),
            sensors: ConventionalSensors::default(),
            driveline,
            dt_s,
            params,
        }
    }

    /// The plant held on its friction brake at `brake_nm` to start with (see
    /// [`crate::hybrid::HybridInit::friction_brake_nm`]).
    pub fn held_on_brake(mut self, brake_nm: f64) -> Self {
        self.friction_brake = FrictionBrake::new(&self.params.shift_elements, self.dt_s, brake_nm);
        self
    }

    /// Parameters.
    pub fn params(&self) -> &ConventionalParams {
        &self.params
    }

    /// The measurements after the last step.
    pub fn sensors(&self) -> &ConventionalSensors {
        &self.sensors
    }

    /// The energy bookkeeping so far.
    pub fn ledger(&self) -> &EnergyLedger {
        &self.ledger
    }

    /// Advances the plant by one step.
    pub fn step(&mut self, cmd: &ConventionalCommand, env: &Environment) {
        let dt = self.dt_s;
        let p = &self.params;
        let w = *self.driveline.speeds();
        self.clutch_x = crate::hybrid::ramp(
            self.clutch_x,
            cmd.clutch_engage,
            1.0 / p.shift_elements.engage_time_s,
            dt,
        );
        let mut clutch_capacity = self.clutch_x * p.shift_elements.clutch_capacity_nm;
        if cmd.clutch_torque_limit_nm > 0.0 {
            clutch_capacity = clutch_capacity.min(cmd.clutch_torque_limit_nm);
        }
        self.driveline
            .set_friction(CLUTCH, self.clutch_x > 0.0, clutch_capacity);
        let gear_row = self.gearbox.step(cmd.gear, dt);
        if gear_row.gear != 0 {
            let mut a = ShaftVector::zeros();
            a[INPUT] = 1.0;
            a[WHEEL] = -p.gearbox.overall_ratio(gear_row.gear);
            self.driveline.set_row_geometry(GEAR, a);
        }
        self.driveline
            .set_friction(GEAR, gear_row.engaged, gear_row.capacity_nm);

        let engine_out = self.engine.step(cmd.engine, w[ENGINE]);
        let stopped = self.engine.state() == EngineState::Stopped;
        self.driveline
            .set_friction(ENGINE_HOLD, stopped, self.engine.static_friction_nm());

        let radius = p.vehicle.wheel_radius_m;
        let brake_nm = self.friction_brake.step(cmd.friction_brake_nm);
        let rolling_nm = road_load::rolling_force_n(&p.vehicle, env.grade_pct) * radius;
        self.driveline
            .set_friction(WHEEL_HOLD, true, rolling_nm + brake_nm);

        let v = w[WHEEL] * radius;
        let aero_nm = road_load::aero_force_n(&p.vehicle, v) * radius;
        let grade_nm = road_load::grade_force_n(&p.vehicle, env.grade_pct) * radius;
        let (ratio, eff) = if gear_row.gear == 0 {
            (0.0, 1.0)
        } else {
            (
                p.gearbox.overall_ratio(gear_row.gear),
                p.gearbox.overall_efficiency(gear_row.gear),
            )
        };
        let gear_wheel_nm = -ratio * self.driveline.row_force(GEAR);
        let t_gear_loss = -(1.0 - eff) * gear_wheel_nm.abs() * crate::hybrid::smooth_sign(w[WHEEL]);
        // Auxiliaries are driven by the engine here.
        let t_aux = if w[ENGINE] > 1.0 {
            -p.auxiliary.power_w / w[ENGINE]
        } else {
            0.0
        };
        let mut tau = ShaftVector::zeros();
        tau[ENGINE] = engine_out.torque_nm + t_aux;
        tau[WHEEL] = t_gear_loss - aero_nm - grade_nm;

        let ke_before = self.driveline.kinetic_energy_j();
        let work = self.driveline.step(&tau, dt);
        let mid = work.mid_rad_s;

        let drive_nm = -ratio * self.driveline.row_force(GEAR) + t_gear_loss;
        let kinetic_gain_j = self.driveline.kinetic_energy_j() - ke_before;
        let l = &mut self.ledger;
        // The starter's energy is not from a traction battery: booked as supplied (from the 12 V
        // battery) and spent in the engine.
        let starter_j = engine_out.starter_power_w * dt;
        l.book_engine(
            engine_out.fuel_rate_kg_s * dt,
            p.engine.fuel_lhv_j_kg,
            starter_j,
            engine_out.torque_nm * mid[ENGINE] * dt,
        );
        l.battery_chemical_j += starter_j;
        l.auxiliary_j -= t_aux * mid[ENGINE] * dt;
        l.driveline_loss_j -= t_gear_loss * mid[WHEEL] * dt;
        l.book_chassis(ChassisStep {
            work: &work,
            wheel_hold_row: WHEEL_HOLD,
            rolling_nm,
            brake_nm,
            aero_j: aero_nm * mid[WHEEL] * dt,
            grade_j: grade_nm * mid[WHEEL] * dt,
            kinetic_gain_j,
            wheel_drive_j: drive_nm * mid[WHEEL] * dt,
        });

        if self.gearbox.phase() == ShiftPhase::Synchronizing
            && self.driveline.row_state(GEAR) == RowState::Locked
        {
            self.gearbox.synchronized();
        }
        self.steps += 1;
        self.t_s = self.steps as f64 * dt;
        self.distance_m += mid[WHEEL] * radius * dt;
        let s = *self.driveline.speeds();
        self.sensors = ConventionalSensors {
            t_s: self.t_s,
            vehicle_speed_m_s: s[WHEEL] * radius,
            distance_m: self.distance_m,
            engine_speed_rad_s: s[ENGINE],
            input_speed_rad_s: s[INPUT],
            engine_torque_nm: engine_out.torque_nm,
            engine_state: self.engine.state(),
            fuel_rate_kg_s: engine_out.fuel_rate_kg_s,
            gear: self.gearbox.gear(),
            in_gear: self.gearbox.in_gear(),
            clutch: self.driveline.row_state(CLUTCH),
            wheel_drive_torque_nm: drive_nm,
            grade_pct: env.grade_pct,
            friction_brake_nm: brake_nm,
        };
    }
}

/// The conventional minibus's transmission control and pedal interpretation: what a good driver
/// of a manual gearbox does. Best-fuel gear choice with hysteresis, clutch-slip launch, clutch
/// open during shifts and at standstill, friction brakes for braking.
#[derive(Clone, Debug)]
pub struct ManualShiftControl {
    pedal_map: PedalMap,
    gear: u8,
    since_shift_s: f64,
}

/// Engine speed the launch holds while the clutch slips, up to [`LAUNCH_FULL_ACCELERATOR`];
/// above it the launch speed rises to the engine's peak-torque speed at full accelerator, as a
/// driver revs higher to start on a steep grade.
const LAUNCH_SPEED_RPM: f64 = 1300.0;
/// Accelerator position above which the launch speed rises.
const LAUNCH_FULL_ACCELERATOR: f64 = 0.6;
/// Lowest engine speed in gear above first (no lugging).
const MIN_GEAR_SPEED_RPM: f64 = 1050.0;
/// Highest engine speed the shift logic uses.
const MAX_GEAR_SPEED_RPM: f64 = 3800.0;
/// Minimum time between shifts.
const MIN_TIME_IN_GEAR_S: f64 = 2.0;
/// Below this speed the clutch opens when not accelerating.
const DECLUTCH_SPEED_M_S: f64 = 3.0;
/// Time constant of the rev matching during a shift.
const REV_MATCH_TIME_S: f64 = 0.1;

impl ManualShiftControl {
    /// A controller for a vehicle whose pedals mean `pedal_map`.
    pub fn new(pedal_map: PedalMap) -> Self {
        ManualShiftControl {
            pedal_map,
            gear: 0,
            since_shift_s: MIN_TIME_IN_GEAR_S,
        }
    }

    /// What the conventional minibus's accelerator means: full accelerator is the most the
    /// engine can put on the wheels, as on a diesel whose pedal is a fraction of full-load fuel.
    /// Full force: the peak full-load torque through first gear, `F = T_max i_1 i_0 eta_1 / r`
    /// (section 4.1's tractive force); full power: the full-load curve's highest power through
    /// the most efficient gear; full brake as [`PedalMap::default`]. About 17.6 kN and 82 kW for
    /// the paper's engine (269 Nm, 87 kW) and the five-speed of `minibus_conventional.toml`. The
    /// hybrid's pedal map (6.5 kN, 90 kW) would cap the conventional's first gear at 37 % of its
    /// force.
    pub fn pedal_map(p: &ConventionalParams) -> PedalMap {
        let (_, peak_torque_nm) = p.engine.peak_torque();
        let full_force_n =
            peak_torque_nm * p.gearbox.overall_ratio(1) * p.gearbox.overall_efficiency(1)
                / p.vehicle.wheel_radius_m;
        let best_efficiency = (1..=p.gearbox.gears())
            .map(|g| p.gearbox.overall_efficiency(g))
            .fold(0.0, f64::max);
        PedalMap {
            full_force_n,
            full_power_w: p.engine.max_power_w() * best_efficiency,
            ..PedalMap::default()
        }
    }

    /// The engine speed a launch holds at an accelerator position: [`LAUNCH_SPEED_RPM`] up to
    /// [`LAUNCH_FULL_ACCELERATOR`], then linear to the peak-torque speed at full accelerator
    /// (1900 rpm for the paper's engine: 17.6 kN in first gear against 14.7 kN for a 30 % grade
    /// and rolling; 1300 rpm gives 15.1 kN, 3 % above the grade, and the minibus could not crawl
    /// on it).
    fn launch_speed_rad_s(p: &ConventionalParams, accelerator: f64) -> f64 {
        let (peak_rpm, _) = p.engine.peak_torque();
        let above = ((accelerator - LAUNCH_FULL_ACCELERATOR) / (1.0 - LAUNCH_FULL_ACCELERATOR))
            .clamp(0.0, 1.0);
        rpm_to_rad_s(LAUNCH_SPEED_RPM + above * (peak_rpm - LAUNCH_SPEED_RPM).max(0.0))
    }

    /// The gear with the least fuel rate that can deliver `force_n` at `speed_m_s` (engine speed
    /// within limits, torque below 95 % of full load), or None.
    pub fn best_gear(p: &ConventionalParams, force_n: f64, speed_m_s: f64) -> Option<u8> {
        let mut best: Option<(u8, f64)> = None;
        for (gear, w_engine) in Self::gears_fitting(p, speed_m_s) {
            let torque = force_n.max(0.0) * p.vehicle.wheel_radius_m
                / (p.gearbox.overall_ratio(gear) * p.gearbox.overall_efficiency(gear))
                + p.auxiliary.power_w / w_engine;
            if torque > 0.95 * p.engine.full_load_torque_nm(w_engine) {
                continue;
            }
            let fuel = p.engine.fuel_rate_kg_s(torque, w_engine);
            if best.is_none_or(|(_, f)| fuel < f) {
                best = Some((gear, fuel));
            }
        }
        best.map(|(g, _)| g)
    }

    /// The gears, lowest first, whose engine speed at `speed_m_s` is within the shift limits
    /// (idle speed in first, [`MIN_GEAR_SPEED_RPM`] above it, at most [`MAX_GEAR_SPEED_RPM`]),
    /// each with that engine speed, rad/s.
    fn gears_fitting(
        p: &ConventionalParams,
        speed_m_s: f64,
    ) -> impl Iterator<Item = (u8, f64)> + '_ {
        let wheel = speed_m_s / p.vehicle.wheel_radius_m;
        (1..=p.gearbox.gears()).filter_map(move |gear| {
            let w_engine = wheel * p.gearbox.overall_ratio(gear);
            let min = if gear == 1 {
                p.engine.idle_speed_rpm
            } else {
                MIN_GEAR_SPEED_RPM
            };
            (w_engine >= rpm_to_rad_s(min) && w_engine <= rpm_to_rad_s(MAX_GEAR_SPEED_RPM))
                .then_some((gear, w_engine))
        })
    }

    /// The gear that can put the most force on the wheels at `speed_m_s` (engine speed within
    /// the same limits as [`best_gear`](Self::best_gear)): the kick-down when no gear can deliver
    /// the demand within 95 % of full load. None when no gear fits the speed.
    pub fn strongest_gear(p: &ConventionalParams, speed_m_s: f64) -> Option<u8> {
        let mut best: Option<(u8, f64)> = None;
        for (gear, w_engine) in Self::gears_fitting(p, speed_m_s) {
            let force_n = p.engine.full_load_torque_nm(w_engine)
                * p.gearbox.overall_ratio(gear)
                * p.gearbox.overall_efficiency(gear)
                / p.vehicle.wheel_radius_m;
            if best.is_none_or(|(_, f)| force_n > f) {
                best = Some((gear, force_n));
            }
        }
        best.map(|(g, _)| g)
    }

    /// Commands for the pedals and the plant's state.
    pub fn step(
        &mut self,
        p: &ConventionalParams,
        pedals: Pedals,
        sensors: &ConventionalSensors,
        dt_s: f64,
    ) -> ConventionalCommand {
        self.since_shift_s += dt_s;
        let v = sensors.vehicle_speed_m_s;
        let force = self.pedal_map.demanded_force_n(pedals, v);
        let brake_nm = (-force).max(0.0) * p.vehicle.wheel_radius_m;
        let accelerating = pedals.accelerator > 0.0;
        // Gear choice.
        let wanted = if v < DECLUTCH_SPEED_M_S && !accelerating {
            0
        } else if v < DECLUTCH_SPEED_M_S {
            1
        } else {
            Self::best_gear(p, force, v)
                .or_else(|| Self::strongest_gear(p, v))
                .unwrap_or(1)
        };
        let must = |g: u8| {
            if g == 0 {
                return false;
            }
            let w_e = v / p.vehicle.wheel_radius_m * p.gearbox.overall_ratio(g);
            w_e > rpm_to_rad_s(p.engine.max_speed_rpm * 0.98)
                || (g > 1 && w_e < rpm_to_rad_s(MIN_GEAR_SPEED_RPM * 0.85))
        };
        if wanted != self.gear
            && (self.since_shift_s >= MIN_TIME_IN_GEAR_S
                || must(self.gear)
                || wanted == 0
                || self.gear == 0)
        {
            self.gear = wanted;
            self.since_shift_s = 0.0;
        }
        let shifting = sensors.gear != self.gear || !sensors.in_gear;
        let w_e = sensors.engine_speed_rad_s;
        let mut clutch_limit = 0.0;
        let ratio = p.gearbox.overall_ratio(self.gear.max(1));
        let eff = p.gearbox.overall_efficiency(self.gear.max(1));
        // The engine torque the driver's demand asks for in this gear (wheel torque over the
        // overall ratio and efficiency, plus the auxiliaries).
        let demand_nm = force.max(0.0) * p.vehicle.wheel_radius_m / (ratio * eff)
            + p.auxiliary.power_w / w_e.max(1.0);
        let (clutch, torque) = if shifting && self.gear != 0 {
            // Rev matching, as a good driver shifts: with the clutch open the engine is brought to
            // the new gear's speed, `w_sync = v / r i_g i_0`, in about [`REV_MATCH_TIME_S`]
            // (`T = J (w_sync - w_e) / tau`), from the fuel cut (lifting off for an upshift) to
            // full load (the blip of a downshift). Holding zero torque instead fuelled the engine
            // at its old speed through every upshift, and the slipping clutch then dumped that
            // energy into the vehicle.
            let w_sync =
                (v / p.vehicle.wheel_radius_m * ratio).max(rpm_to_rad_s(p.engine.idle_speed_rpm));
            let t = p.engine.inertia_kg_m2 * (w_sync - w_e) / REV_MATCH_TIME_S;
            let t = t.clamp(
                -p.engine.loss_torque_nm(w_e),
                p.engine.full_load_torque_nm(w_e),
            );
            (false, t)
        } else if self.gear == 0 {
            (false, 0.0)
        } else if sensors.clutch != RowState::Locked && self.gear == 1 && accelerating {
            // Launch: slip the clutch, which holds the engine at the launch speed
            // ([`launch_clutch_torque_nm`]), and give what the driver asks for. A proportional
            // term raises the engine from idle to the launch speed. (An integral term here wound
            // up to 227 Nm while the engine rose from idle and stayed there: with the clutch
            // slipping at the launch speed every engine torque is an equilibrium, so the launch
            // ignored the accelerator and overshot the cycle's start by 2 km/h.)
            let launch = Self::launch_speed_rad_s(p, pedals.accelerator);
            clutch_limit = launch_clutch_torque_nm(sensors.engine_torque_nm, w_e, launch);
            (true, demand_nm.max(1.5 * (launch - w_e)))
        } else if accelerating {
            (true, demand_nm)
        } else {
            // Accelerator released in gear: overrun fuel cut (the wheels drive the engine and
            // the auxiliaries); the idle governor fuels it again at idle speed.
            (true, FUEL_CUT_NM)
        };
        // Hill hold until the clutch locks.
        let hold_nm = if sensors.clutch != RowState::Locked {
            let grade_nm =
                road_load::grade_force_n(&p.vehicle, sensors.grade_pct) * p.vehicle.wheel_radius_m;
            hill_hold_brake_nm(v, grade_nm, sensors.wheel_drive_torque_nm)
        } else {
            0.0
        };
        ConventionalCommand {
            engine: EngineCommand {
                run: true,
                torque_nm: torque,
            },
            gear: self.gear,
            clutch_engage: clutch,
            clutch_torque_limit_nm: clutch_limit,
            friction_brake_nm: brake_nm.max(hold_nm),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gears_are_picked_within_engine_limits() {
        let p = ConventionalParams::minibus();
        // 50 km/h cruise: about 780 N.
        let g = ManualShiftControl::best_gear(&p, 780.0, 50.0 / 3.6).unwrap();
        let n = 50.0 / 3.6 / p.vehicle.wheel_radius_m * p.gearbox.overall_ratio(g) * 30.0
            / std::f64::consts::PI;
        assert!(
            (MIN_GEAR_SPEED_RPM..MAX_GEAR_SPEED_RPM).contains(&n),
            "{g} {n}"
        );
    }
}
