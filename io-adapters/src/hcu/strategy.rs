//! The reference control strategy of the hybrid control unit (paper section 5.1), as a pure
//! function: `(state, inputs) -> (state, outputs)`. The HCU node on the CAN bus wraps this same
//! function; in the direct loop the bench calls it with the plant's values.
//!
//! The paper's strategy: pure electric below 17 km/h; hybrid from 17 to 80 km/h in gearbox ratio
//! 0.352 and from 80 to 100 km/h in 0.26, the engine kept in its efficient area through the ring
//! speed (the motor); cruising at 100 km/h the ring is braked and the engine drives alone; on a big
//! grade ratio 1.26 and the engine alone; regenerative braking within the battery's charge limit
//! and friction brakes for the rest; SOC kept in 0.5-0.8. The paper keeps its control parameters
//! secret; ours are in [`StrategyParams`] and docs/model.md.

use plant_rt::driver::{PedalMap, Pedals};
use plant_rt::engine::{EngineCommand, EngineParams, FuelRateAtSpeed};
use plant_rt::hybrid::HybridCommand;
use plant_rt::motor::{self, MotorParams};
use plant_rt::params::HybridParams;
use plant_rt::units::{kmh_to_m_s, rpm_to_rad_s};

/// Gear numbers of the three-speed gearbox (Table 1 order).
pub mod gear {
    /// 1.26, for climbing a big grade.
    pub const CLIMB: u8 = 1;
    /// 0.352, for 0-80 km/h.
    pub const URBAN: u8 = 2;
    /// 0.26, for 80-100 km/h.
    pub const CRUISE: u8 = 3;
}

/// Operating mode of the hybrid drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Mode {
    /// Pure electric: sun braked, clutch open, engine off.
    #[default]
    Electric,
    /// Electric drive while the engine is cranked and comes to idle.
    EngineStart,
    /// Sun brake releasing, clutch engaging (the engine takes up the sun).
    Couple,
    /// Hybrid: clutch locked, both brakes open; the motor sets the engine speed.
    Hybrid,
    /// Hybrid, bringing the ring to rest before the ring brake engages.
    RingSync,
    /// Pure engine: ring braked, clutch locked, motor idle.
    EngineOnly,
    /// Clutch opening, sun brake engaging, engine stopping (to electric).
    Decouple,
    /// On a big grade: ratio 1.26, ring braked, engine launching through the slipping clutch.
    ClimbLaunch,
}

/// Tuning of the reference strategy (the paper's secret control parameters, ours documented).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StrategyParams {
    /// Pure electric below this speed (paper: 17 km/h).
    pub electric_max_speed_kmh: f64,
    /// Back to electric below this speed (hysteresis).
    pub electric_return_speed_kmh: f64,
    /// Ratio 0.26 above this speed (paper: 80 km/h).
    pub cruise_gear_speed_kmh: f64,
    /// Back to 0.352 below this speed.
    pub urban_gear_return_kmh: f64,
    /// Ring braked (engine alone) above this speed (paper: at the 100 km/h cruise).
    pub engine_only_speed_kmh: f64,
    /// Leave engine-only below this speed.
    pub engine_only_return_kmh: f64,
    /// Climbing mode above this grade (percent) at low speed.
    pub climb_grade_pct: f64,
    /// SOC window (paper: 0.5-0.8).
    pub soc_min: f64,
    /// SOC window upper bound.
    pub soc_max: f64,
    /// SOC the battery-power controller aims for.
    pub soc_target: f64,
    /// ECMS equivalence factor at the SOC target: kg of fuel per kg-equivalent of battery
    /// energy (1 / marginal fuel-to-battery efficiency, about 1 / 0.39).
    pub equivalence_factor: f64,
    /// Change of the equivalence factor per unit SOC below the target (charge-sustaining).
    pub equivalence_soc_gain: f64,
    /// Lowest engine speed in hybrid operation.
    pub engine_speed_min_rpm: f64,
    /// Highest engine speed in hybrid operation.
    pub engine_speed_max_rpm: f64,
    /// Engine speed while the clutch slips on a climbing launch (maximum torque speed).
    pub climb_launch_speed_rpm: f64,
    /// Engine speed controller (through the motor) proportional gain, Nm per rad/s at the sun.
    pub speed_kp_nm_s: f64,
    /// Engine speed controller integral gain, Nm per rad at the sun.
    pub speed_ki_nm: f64,
    /// Regeneration fades out below this speed.
    pub regen_fade_speed_kmh: f64,
    /// The inverter is disabled (`motor_enable` low: no switching, no controller loss) after the
    /// minibus has stood this long in electric mode with no traction demand; enabled again with
    /// the first demand. 0.5 s; `f64::INFINITY` keeps it enabled.
    pub inverter_off_at_rest_s: f64,
    /// The meaning of the pedals.
    pub pedal_map: PedalMap,
}

impl Default for StrategyParams {
    fn default() -> Self {
        StrategyParams {
            electric_max_speed_kmh: 17.0,
            electric_return_speed_kmh: 14.0,
            cruise_gear_speed_kmh: 80.0,
            urban_gear_return_kmh: 76.0,
            engine_only_speed_kmh: 97.0,
            engine_only_return_kmh: 92.0,
            climb_grade_pct: 8.0,
            soc_min: 0.5,
            soc_max: 0.8,
            soc_target: 0.65,
            equivalence_factor: 2.56,
            equivalence_soc_gain: 60.0,
            engine_speed_min_rpm: 1100.0,
            engine_speed_max_rpm: 3600.0,
            climb_launch_speed_rpm: 1900.0,
            speed_kp_nm_s: 2.0,
            speed_ki_nm: 3.0,
            regen_fade_speed_kmh: 4.0,
            inverter_off_at_rest_s: 0.5,
            pedal_map: PedalMap::default(),
        }
    }
}

/// The drivetrain facts the strategy needs (ratios, efficiencies, limits), from the vehicle
/// parameter file: the HCU is calibrated for its vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// Planetary ratio kp.
    pub kp: f64,
    /// Motor reducer ratio.
    pub motor_reducer_ratio: f64,
    /// Gearbox ratios times main reducer, per gear (index gear - 1).
    pub overall_ratio: [f64; 3],
    /// Gear and main reducer efficiency, per gear.
    pub overall_efficiency: [f64; 3],
    /// Wheel radius.
    pub wheel_radius_m: f64,
    /// Vehicle mass (for hill-hold).
    pub mass_kg: f64,
    /// Gravity.
    pub gravity_m_s2: f64,
    /// Engine full-load curve and limits.
    pub engine: EngineParams,
    /// Motor speed limit.
    pub motor_max_speed_rad_s: f64,
    /// The motor and controller's loss model, for pricing battery power (an HCU calibration
    /// carries its motor's efficiency map).
    pub motor: MotorParams,
    /// Clutch capacity (for hill-hold).
    pub clutch_capacity_nm: f64,
    /// The auxiliaries' constant load on the pack (DC/DC, pumps), W: part of the DCL.
    pub auxiliary_power_w: f64,
    /// The starter's electrical power while it cranks, W.
    pub starter_power_w: f64,
    /// Time a clutch or brake takes to engage fully, s.
    pub shift_element_engage_time_s: f64,
    /// The usable full-load torque on the default capability grid, tabled once.
    capability_grid: Option<FullLoadGrid>,
}

/// Most points a [`FullLoadGrid`] holds.
const GRID_POINTS: usize = 128;

/// `0.97 x` the engine's full-load torque at the points of the 50 rpm grid from `lo` to `hi`
/// that [`hybrid_torque_capability_nm`] walks at every HCU step, tabled once per calibration: the
/// same `w += step` sequence, so the same speeds and the same torques bit for bit. It keeps the
/// engine curve it was built from and is used only while `Calibration::engine` still has it (the
/// field is public).
#[derive(Clone, Debug, PartialEq)]
struct FullLoadGrid {
    lo: f64,
    hi: f64,
    len: usize,
    torque_nm: [f64; GRID_POINTS],
    /// The fuel rate's speed terms at the same points, for the ECMS on the same grid.
    fuel: [FuelRateAtSpeed; GRID_POINTS],
    max_speed_rpm: f64,
    /// The bits of the fuel model's parameters the table was built with ([`fuel_model_bits`]).
    fuel_model: [u64; 7],
    speed_rpm: Vec<f64>,
    curve_nm: Vec<f64>,
}

impl FullLoadGrid {
    /// The table for `[lo, hi]`, or None when the grid has more than [`GRID_POINTS`] points.
    fn build(engine: &EngineParams, lo: f64, hi: f64) -> Option<Self> {
        let step = rpm_to_rad_s(50.0);
        let mut torque_nm = [0.0; GRID_POINTS];
        let mut fuel = [engine.fuel_rate_at_speed(0.0); GRID_POINTS];
        let mut len = 0;
        let mut w = lo;
        while w <= hi + 1e-9 {
            *torque_nm.get_mut(len)? = 0.97 * engine.full_load_torque_nm(w);
            fuel[len] = engine.fuel_rate_at_speed(w);
            len += 1;
            w += step;
        }
        Some(FullLoadGrid {
            lo,
            hi,
            len,
            torque_nm,
            fuel,
            max_speed_rpm: engine.max_speed_rpm,
            fuel_model: fuel_model_bits(engine),
            speed_rpm: engine.full_load_speed_rpm.clone(),
            curve_nm: engine.full_load_torque_nm.clone(),
        })
    }

    /// Whether the table holds this grid of this engine's curve (compared bit for bit).
    fn holds(&self, engine: &EngineParams, lo: f64, hi: f64) -> bool {
        let same = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
        };
        self.lo.to_bits() == lo.to_bits()
            && self.hi.to_bits() == hi.to_bits()
            && self.max_speed_rpm.to_bits() == engine.max_speed_rpm.to_bits()
            && self.fuel_model == fuel_model_bits(engine)
            && same(&self.speed_rpm, &engine.full_load_speed_rpm)
            && same(&self.curve_nm, &engine.full_load_torque_nm)
    }
}

/// The bits of the engine parameters the fuel rate depends on (Willans line, loss torque,
/// heating value), for [`FullLoadGrid::holds`].
fn fuel_model_bits(engine: &EngineParams) -> [u64; 7] {
    [
        engine.willans_efficiency,
        engine.willans_best_speed_rpm,
        engine.willans_efficiency_drop,
        engine.loss_torque_a_nm,
        engine.loss_torque_b_nm_per_krpm,
        engine.loss_torque_c_nm_per_krpm2,
        engine.fuel_lhv_j_kg,
    ]
    .map(f64::to_bits)
}

impl Calibration {
    /// From the hybrid parameter set (needs exactly three gears).
    pub fn from_params(p: &HybridParams) -> Self {
        let g = |i: u8| p.gearbox.overall_ratio(i.min(p.gearbox.gears()));
        let e = |i: u8| p.gearbox.overall_efficiency(i.min(p.gearbox.gears()));
        Calibration {
            kp: p.planetary.kp,
            motor_reducer_ratio: p.planetary.motor_reducer_ratio,
            overall_ratio: [g(1), g(2), g(3)],
            overall_efficiency: [e(1), e(2), e(3)],
            wheel_radius_m: p.vehicle.wheel_radius_m,
            mass_kg: p.vehicle.mass_kg,
            gravity_m_s2: p.vehicle.gravity_m_s2,
            engine: p.engine.clone(),
            motor_max_speed_rad_s: rpm_to_rad_s(p.motor.max_speed_rpm),
            motor: p.motor.clone(),
            clutch_capacity_nm: p.shift_elements.clutch_capacity_nm,
            auxiliary_power_w: p.auxiliary.power_w,
            starter_power_w: p.engine.starter_power_w,
            shift_element_engage_time_s: p.shift_elements.engage_time_s,
            capability_grid: {
                let d = StrategyParams::default();
                FullLoadGrid::build(
                    &p.engine,
                    rpm_to_rad_s(d.engine_speed_min_rpm),
                    rpm_to_rad_s(d.engine_speed_max_rpm),
                )
            },
        }
    }
}

/// What the HCU knows each step (from CAN, or from the plant in the direct loop).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StrategyInputs {
    /// Driver's pedals.
    pub pedals: Pedals,
    /// Vehicle speed.
    pub vehicle_speed_m_s: f64,
    /// Road grade (inclination sensor), percent.
    pub grade_pct: f64,
    /// Engine speed.
    pub engine_speed_rad_s: f64,
    /// Engine actual torque (from the ECU).
    pub engine_torque_nm: f64,
    /// Engine is running (fuelled).
    pub engine_running: bool,
    /// Ring speed.
    pub ring_speed_rad_s: f64,
    /// Carrier speed.
    pub carrier_speed_rad_s: f64,
    /// Motor torque limit reported by the motor controller.
    pub motor_torque_limit_nm: f64,
    /// Battery SOC (the BMS's estimate), 0..1.
    pub soc: f64,
    /// DC bus voltage.
    pub dc_voltage_v: f64,
    /// Discharge current limit from the BMS (A).
    pub discharge_limit_a: f64,
    /// Charge current limit from the BMS (A, positive number).
    pub charge_limit_a: f64,
    /// Gear engaged or being engaged.
    pub gear: u8,
    /// A gear is engaged and locked.
    pub in_gear: bool,
    /// Clutch is locked.
    pub clutch_locked: bool,
    /// Sun brake is locked.
    pub sun_brake_locked: bool,
    /// Ring brake is locked.
    pub ring_brake_locked: bool,
    /// Ring brake is fully open.
    pub ring_brake_open: bool,
    /// Sun brake is fully open.
    pub sun_brake_open: bool,
    /// Limp home (battery data invalid, motor torque must stay zero): engine-only operation,
    /// the ring braked and the engine launching through the slipping clutch.
    pub limp_home: bool,
}

/// The strategy's memory between steps.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StrategyState {
    /// Operating mode.
    pub mode: Mode,
    /// Gear chosen.
    pub gear: u8,
    /// Integral of the engine speed controller (Nm at the sun).
    pub speed_integral_nm: f64,
    /// Time spent in the present mode.
    pub mode_time_s: f64,
    /// Engine speed target of the last step (rate-limited), rad/s; 0 outside hybrid operation.
    pub engine_speed_target_rad_s: f64,
    /// Time at rest (below [`REST_SPEED_KMH`]) with no traction demand; 0 otherwise.
    pub rest_time_s: f64,
}

/// What the strategy decides, besides the actuator commands.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StrategyOutputs {
    /// Actuator commands.
    pub command: HybridCommand,
    /// Mode after this step.
    pub mode: Mode,
    /// Engine speed target (hybrid modes), rad/s.
    pub engine_speed_target_rad_s: f64,
    /// Wheel force the driver asked for.
    pub demanded_force_n: f64,
    /// Motor torque limits the strategy applied from the battery limits (Nm, signed bounds).
    pub motor_torque_min_nm: f64,
    /// See `motor_torque_min_nm`.
    pub motor_torque_max_nm: f64,
}

/// Motor torque bounds that keep the pack current inside the BMS limits. The pack gives the
/// motor's DC power and `other_loads_w` (auxiliaries, the starter while it cranks), so the motor
/// may draw `DCL u - other_loads_w` and charge with `CCL u` (the auxiliaries' share of a charge
/// is not counted on: conservative); the torques that keep its DC power inside that window come
/// from its loss model ([`motor::torque_within_dc_power_nm`]: `P_dc = k_cu T^2 + T w + P_0(w)`).
/// `u` is the present voltage: above the limit it is lower than at the limit, below it higher,
/// so the bound settles at the limit. Until stop 21 the bound was `0.9 DCL u / w`, whose 10 %
/// left for losses was too little at high torque (18 % at 187 Nm and 1535 rpm): 16 A over
/// the DCL in every ECE's third acceleration.
pub fn motor_torque_bounds_nm(
    cal: &Calibration,
    inputs: &StrategyInputs,
    motor_speed_rad_s: f64,
    motor_limit_nm: f64,
    other_loads_w: f64,
) -> (f64, f64) {
    let u = inputs.dc_voltage_v.max(1.0);
    let discharge_w = inputs.discharge_limit_a.max(0.0) * u - other_loads_w;
    let charge_w = inputs.charge_limit_a.max(0.0) * u;
    let (max_drive, max_regen) =
        motor::torque_within_dc_power_nm(&cal.motor, motor_speed_rad_s, discharge_w, charge_w);
    if motor_speed_rad_s >= 0.0 {
        (
            -motor_limit_nm.min(max_regen),
            motor_limit_nm.min(max_drive),
        )
    } else {
        (
            -motor_limit_nm.min(max_drive),
            motor_limit_nm.min(max_regen),
        )
    }
}

/// The battery's power window as the strategy sees it: the largest charging and discharging
/// power the BMS allows at the present DC voltage (10 % kept for losses on discharge), W.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PowerWindow {
    /// Largest charging power, W (positive).
    pub charge_w: f64,
    /// Largest discharging power, W.
    pub discharge_w: f64,
}

/// One ECMS candidate: an engine speed and the engine torque that can be used there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EcmsChoice {
    /// Engine speed, rad/s.
    pub speed_rad_s: f64,
    /// Engine torque usable at that speed (the demand, or less where the full-load curve or the
    /// battery's power window does not allow it), Nm.
    pub torque_nm: f64,
}

/// Engine torque usable at engine speed `w` in hybrid operation: the demand, cut to the engine's
/// usable full-load torque there (`engine_max_nm`, 97 % of the curve) and to what the battery
/// window lets the ring pass, `P = T (w_ring_held - w)`.
fn usable_torque_within(
    demand_nm: f64,
    engine_max_nm: f64,
    w: f64,
    w_ring_held: f64,
    window: PowerWindow,
) -> f64 {
    let slip = w_ring_held - w;
    let by_battery = if slip > 0.0 {
        window.discharge_w / slip
    } else if slip < 0.0 {
        window.charge_w / -slip
    } else {
        f64::INFINITY
    };
    demand_nm.min(engine_max_nm).min(by_battery).max(0.0)
}

/// The largest engine torque hybrid operation can use at any engine speed in [lo, hi] (50 rpm
/// grid): what the wheel force is capped at, whatever the driver asks.
pub fn hybrid_torque_capability_nm(
    cal: &Calibration,
    w_ring_held: f64,
    window: PowerWindow,
    lo: f64,
    hi: f64,
) -> f64 {
    let step = rpm_to_rad_s(50.0);
    // The full-load torque from the calibration's table when it holds this grid: the same values
    // as interpolating the curve at each point (8 % of the CAN loop's instructions went to that).
    let table = match &cal.capability_grid {
        Some(g) if g.holds(&cal.engine, lo, hi) => &g.torque_nm[..g.len],
        _ => &[],
    };
    let mut best: f64 = 0.0;
    let mut w = lo;
    let mut k = 0;
    while w <= hi + 1e-9 {
        let engine_max_nm = match table.get(k) {
            Some(&t) => t,
            None => 0.97 * cal.engine.full_load_torque_nm(w),
        };
        best = best.max(usable_torque_within(
            f64::INFINITY,
            engine_max_nm,
            w,
            w_ring_held,
            window,
        ));
        w += step;
        k += 1;
    }
    best
}

/// DC power the motor draws from the battery to react engine torque `engine_torque_nm` on the
/// ring with the engine at `w` in hybrid operation (negative: it charges). The ring carries
/// `kp T` (static torque ratio 1 : kp : (1 + kp), section 4.2) and turns at `(w_ring_held - w) /
/// kp` (`w1 + kp w2 = (1 + kp) w3`), so the motor gives `T_m = kp T / r_m` at `w_m = r_m w_ring`
/// and draws `P_dc = T_m w_m + P_loss(T_m, w_m)` (the motor's loss model, section 4.4): holding
/// the ring still costs copper and inverter losses although no shaft power flows.
pub fn ring_reaction_battery_power_w(
    cal: &Calibration,
    engine_torque_nm: f64,
    w: f64,
    w_ring_held: f64,
) -> f64 {
    let torque_nm = cal.kp * engine_torque_nm / cal.motor_reducer_ratio;
    let speed_rad_s = cal.motor_reducer_ratio * (w_ring_held - w) / cal.kp;
    motor::electrical_power_w(&cal.motor, torque_nm, speed_rad_s, true)
}

/// Cost of each Nm of engine torque the driver asked for but a candidate cannot give, kg/s per
/// Nm: large against any fuel difference, so drivability comes first.
const TORQUE_DEFICIT_COST_KG_S_NM: f64 = 1e-4;

/// The ECMS choice of engine speed in hybrid operation, over a 50 rpm grid in [lo, hi]
/// (Paganelli et al. 2002; Guzzella & Sciarretta, Vehicle Propulsion Systems, ch. 7):
/// cost(w) = m_fuel(T, w) + s(SOC) P_batt(w) / LHV + c (T_demand - T), with P_batt the motor's
/// DC power for the ring power `T (w_ring_held - w)` and its losses
/// ([`ring_reaction_battery_power_w`]), s(SOC) = s0 + gain (SOC_target - SOC), and T the demanded torque cut
/// to what the engine gives at w and to what the battery window lets the ring pass at w.
#[allow(clippy::too_many_arguments)]
pub fn ecms_engine_speed(
    params: &StrategyParams,
    cal: &Calibration,
    soc: f64,
    demand_nm: f64,
    w_ring_held: f64,
    window: PowerWindow,
    lo: f64,
    hi: f64,
) -> EcmsChoice {
    let s = (params.equivalence_factor + params.equivalence_soc_gain * (params.soc_target - soc))
        .max(0.0);
    let step = rpm_to_rad_s(50.0);
    let mut best = (
        f64::INFINITY,
        EcmsChoice {
            speed_rad_s: lo,
            torque_nm: 0.0,
        },
    );
    // The full-load torque and the fuel rate's speed terms from the calibration's table when it
    // holds this grid (the same values as computing them at each point).
    let table = match &cal.capability_grid {
        Some(g) if g.holds(&cal.engine, lo, hi) => Some(g),
        _ => None,
    };
    if let Some(g) = table {
        if !demand_nm.is_nan() {
            return ecms_on_table(g, cal, s, demand_nm, w_ring_held, window, lo);
        }
    }
    let mut w = lo;
    let mut k = 0;
    while w <= hi + 1e-9 {
        let (engine_max_nm, fuel) = match table {
            Some(g) if k < g.len => (g.torque_nm[k], g.fuel[k]),
            _ => (
                0.97 * cal.engine.full_load_torque_nm(w),
                cal.engine.fuel_rate_at_speed(w),
            ),
        };
        let torque = usable_torque_within(demand_nm, engine_max_nm, w, w_ring_held, window);
        let battery_w = ring_reaction_battery_power_w(cal, torque, w, w_ring_held);
        let cost = fuel.fuel_rate_kg_s(torque)
            + s * battery_w / cal.engine.fuel_lhv_j_kg
            + TORQUE_DEFICIT_COST_KG_S_NM * (demand_nm - torque);
        if cost < best.0 {
            best = (
                cost,
                EcmsChoice {
                    speed_rad_s: w,
                    torque_nm: torque,
                },
            );
        }
        w += step;
        k += 1;
    }
    best.1
}

/// `a.min(b)` for an `a` that is not NaN, as one comparison: `f64::min` returns `a` when `b` is
/// NaN (so does this) and the smaller otherwise. On a tie (`0.0` and `-0.0`) `f64::min` may
/// return either; in the ECMS loop it was compiled to return `a` (x86-64 `minsd` with `a`
/// second), and this returns `a` (`ecms_on_the_table_is_bit_for_bit_the_reference_loop` tries
/// both zeros). What `f64::min` spends on a NaN `a` (5 instructions a call) is left out;
/// `ecms_on_table` calls it twice per candidate.
#[inline(always)]
fn min_of_not_nan(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// [`usable_torque_within`] for a demand that is not NaN, its two `min`s as
/// [`min_of_not_nan`] (neither the demand nor the demand cut to the full-load torque is NaN).
#[inline(always)]
fn usable_torque_not_nan(
    demand_nm: f64,
    engine_max_nm: f64,
    w: f64,
    w_ring_held: f64,
    window: PowerWindow,
) -> f64 {
    let slip = w_ring_held - w;
    let by_battery = if slip > 0.0 {
        window.discharge_w / slip
    } else if slip < 0.0 {
        window.charge_w / -slip
    } else {
        f64::INFINITY
    };
    min_of_not_nan(min_of_not_nan(demand_nm, engine_max_nm), by_battery).max(0.0)
}

/// [`ecms_engine_speed`] on the calibration's table `g` (it holds the grid from `lo`) for a
/// demand that is not NaN: the same candidates in the same order, each priced by the same
/// operations on the same values, so the same choice bit for bit (ties included: a later
/// candidate wins only when strictly cheaper). It walks the table's `len` points instead of
/// testing `w <= hi + 1e-9` and the table's length at each (the table was built by that walk
/// from the same `lo` and `hi`), takes each point's speed from the table (`fuel[k].speed_rad_s`
/// is the walk's `w`, stored when the table was built), keeps only the best point's index and
/// cost in the loop and forms its torque again afterwards (the same operations on the same
/// values give the same bits).
fn ecms_on_table(
    g: &FullLoadGrid,
    cal: &Calibration,
    s: f64,
    demand_nm: f64,
    w_ring_held: f64,
    window: PowerWindow,
    lo: f64,
) -> EcmsChoice {
    let mut best_cost = f64::INFINITY;
    let mut best_k = None;
    for (k, (&engine_max_nm, fuel)) in g.torque_nm[..g.len]
        .iter()
        .zip(&g.fuel[..g.len])
        .enumerate()
    {
        let w = fuel.speed_rad_s;
        let torque = usable_torque_not_nan(demand_nm, engine_max_nm, w, w_ring_held, window);
        let battery_w = ring_reaction_battery_power_w(cal, torque, w, w_ring_held);
        let cost = fuel.fuel_rate_kg_s(torque)
            + s * battery_w / cal.engine.fuel_lhv_j_kg
            + TORQUE_DEFICIT_COST_KG_S_NM * (demand_nm - torque);
        if cost < best_cost {
            best_cost = cost;
            best_k = Some(k);
        }
    }
    match best_k {
        Some(k) => {
            let w = g.fuel[k].speed_rad_s;
            EcmsChoice {
                speed_rad_s: w,
                torque_nm: usable_torque_not_nan(demand_nm, g.torque_nm[k], w, w_ring_held, window),
            }
        }
        None => EcmsChoice {
            speed_rad_s: lo,
            torque_nm: 0.0,
        },
    }
}

/// Below this speed the minibus is at rest (for the inverter's disable at rest).
pub const REST_SPEED_KMH: f64 = 0.5;

/// Fastest change of the hybrid engine-speed target.
const TARGET_RATE_RPM_S: f64 = 1500.0;
/// Fastest change of the target while the engine torque falls short of the demand.
const TARGET_RATE_LIMITED_RPM_S: f64 = 600.0;

/// Ring-speed gain of the motor's synchronisation during a gear shift, Nm at the ring per rad/s.
const SYNC_GAIN_NM_S: f64 = 5.0;
/// Largest motor torque used to synchronise during a shift.
const SYNC_TORQUE_MAX_NM: f64 = 60.0;
/// Share of the clutch torque the motor's ring reaction may take while the clutch couples the
/// engine to the free sun; the rest accelerates the sun to the engine's speed.
const COUPLE_REACTION_SHARE: f64 = 0.8;
/// Time from the decision to start the engine to the starter's first current, s: the motor's
/// torque (time constant 5 ms) first comes down to its bound less the starter's power, so the
/// pack current stays inside the DCL when the starter draws (cranking at once put the starter's
/// 9.5 A on top of a pack at its DCL for about 10 ms: 10.4 A over it, stop 21).
const STARTER_DELAY_S: f64 = 0.02;

/// One step of the reference strategy: pure, `(state, inputs) -> (state, outputs)`.
pub fn reference_strategy(
    params: &StrategyParams,
    cal: &Calibration,
    state: &StrategyState,
    inputs: &StrategyInputs,
    dt_s: f64,
) -> (StrategyState, StrategyOutputs) {
    let mut s = *state;
    s.mode_time_s += dt_s;
    let v = inputs.vehicle_speed_m_s;
    let force = params.pedal_map.demanded_force_n(inputs.pedals, v);
    let braking = force < -100.0 || inputs.pedals.brake > 0.0;
    s.rest_time_s = if v.abs() < kmh_to_m_s(REST_SPEED_KMH) && force <= 0.0 {
        s.rest_time_s + dt_s
    } else {
        0.0
    };
    let climbing = inputs.grade_pct >= params.climb_grade_pct && v < kmh_to_m_s(30.0);

    // Gear choice.
    let wanted_gear =
        if climbing || (s.gear == gear::CLIMB && inputs.grade_pct > params.climb_grade_pct - 3.0) {
            gear::CLIMB
        } else if v >= kmh_to_m_s(params.cruise_gear_speed_kmh)
            || (s.gear == gear::CRUISE && v > kmh_to_m_s(params.urban_gear_return_kmh))
        {
            gear::CRUISE
        } else {
            gear::URBAN
        };
    if s.gear == 0 {
        s.gear = inputs.gear.max(gear::URBAN);
    }

    // Mode transitions.
    let old_mode = s.mode;
    // Above the electric speed the engine starts, except while the driver asks for more than
    // hybrid operation can give and the electric drive gives more (a hard acceleration through
    // 17 km/h): in this topology the hybrid wheel force is set by the engine torque alone.
    let urban = usize::from(gear::URBAN) - 1;
    let wheel_per_carrier =
        cal.overall_ratio[urban] * cal.overall_efficiency[urban] / cal.wheel_radius_m;
    let window = PowerWindow {
        charge_w: inputs.charge_limit_a.max(0.0) * inputs.dc_voltage_v.max(1.0),
        discharge_w: 0.9 * inputs.discharge_limit_a.max(0.0) * inputs.dc_voltage_v.max(1.0),
    };
    // Whether the electric drive is the stronger: only a step in electric drive above the
    // electric speed asks (the capability walks the whole engine-speed grid).
    let electric_stronger = || {
        let w_carrier_urban = v / cal.wheel_radius_m * cal.overall_ratio[urban];
        let hybrid_force_max = (1.0 + cal.kp)
            * hybrid_torque_capability_nm(
                cal,
                (1.0 + cal.kp) * w_carrier_urban,
                window,
                rpm_to_rad_s(params.engine_speed_min_rpm),
                rpm_to_rad_s(params.engine_speed_max_rpm),
            )
            * wheel_per_carrier;
        let electric_power_w = window.discharge_w;
        let electric_force_max =
            (inputs.motor_torque_limit_nm * cal.motor_reducer_ratio * (1.0 + cal.kp) / cal.kp
                * wheel_per_carrier)
                .min(electric_power_w / v.max(0.1));
        force > hybrid_force_max
            && electric_force_max > hybrid_force_max
            && inputs.soc > params.soc_min
    };
    let ready_for_engine = || {
        (v > kmh_to_m_s(params.electric_max_speed_kmh) && !electric_stronger())
            || (inputs.soc < params.soc_min && v > kmh_to_m_s(5.0))
    };
    s.mode = match s.mode {
        Mode::Electric if climbing => Mode::ClimbLaunch,
        Mode::Electric if inputs.limp_home && !braking && force > 0.0 => Mode::ClimbLaunch,
        Mode::EngineStart | Mode::Couple if inputs.limp_home => Mode::ClimbLaunch,
        Mode::Electric if !braking && force > 0.0 && ready_for_engine() => Mode::EngineStart,
        Mode::EngineStart if braking => Mode::Decouple,
        Mode::EngineStart
            if inputs.engine_running
                && inputs.engine_speed_rad_s >= 0.95 * rpm_to_rad_s(cal.engine.idle_speed_rpm) =>
        {
            Mode::Couple
        }
        Mode::Couple if braking => Mode::Decouple,
        Mode::Couple if inputs.clutch_locked && inputs.sun_brake_open => Mode::Hybrid,
        Mode::Hybrid | Mode::RingSync | Mode::EngineOnly
            if braking || v < kmh_to_m_s(params.electric_return_speed_kmh) && !climbing =>
        {
            Mode::Decouple
        }
        Mode::Hybrid if s.gear == gear::CRUISE && v >= kmh_to_m_s(params.engine_only_speed_kmh) => {
            Mode::RingSync
        }
        Mode::Hybrid if climbing || inputs.limp_home => Mode::RingSync,
        Mode::RingSync if inputs.ring_brake_locked => Mode::EngineOnly,
        Mode::EngineOnly
            if s.gear == gear::CLIMB
                && !climbing
                && !inputs.limp_home
                && inputs.grade_pct < params.climb_grade_pct - 3.0 =>
        {
            Mode::Hybrid
        }
        Mode::EngineOnly
            if s.gear != gear::CLIMB
                && !inputs.limp_home
                && v < kmh_to_m_s(params.engine_only_return_kmh) =>
        {
            Mode::Hybrid
        }
        Mode::Decouple
            if inputs.sun_brake_locked && !inputs.clutch_locked && s.mode_time_s > 0.1 =>
        {
            if climbing {
                Mode::ClimbLaunch
            } else {
                Mode::Electric
            }
        }
        Mode::ClimbLaunch if inputs.clutch_locked && inputs.ring_brake_locked && inputs.in_gear => {
            Mode::EngineOnly
        }
        Mode::ClimbLaunch
            if !climbing
                && !inputs.limp_home
                && inputs.grade_pct < params.climb_grade_pct - 3.0 =>
        {
            Mode::Decouple
        }
        m => m,
    };
    if s.mode != old_mode {
        s.mode_time_s = 0.0;
        if !matches!(s.mode, Mode::Couple | Mode::Hybrid | Mode::RingSync) {
            s.engine_speed_target_rad_s = 0.0;
        }
        if matches!(s.mode, Mode::Couple | Mode::Hybrid) && old_mode != Mode::Couple {
            s.speed_integral_nm = 0.0;
        }
    }
    // Gear changes happen in modes where the torque path allows it.
    let can_shift = match s.mode {
        Mode::EngineOnly | Mode::RingSync => wanted_gear == gear::CLIMB || s.gear == gear::CLIMB,
        _ => true,
    };
    if can_shift {
        s.gear = wanted_gear;
    }
    let gi = usize::from(s.gear.clamp(1, 3)) - 1;
    let ratio = cal.overall_ratio[gi];
    let eta = cal.overall_efficiency[gi];
    let shifting = inputs.gear != s.gear || !inputs.in_gear;

    let kp = cal.kp;
    let r_m = cal.motor_reducer_ratio;
    let motor_speed = r_m * inputs.ring_speed_rad_s;
    // The pack also feeds the auxiliaries, and the starter while it cranks the engine.
    // The bound is lowered for the starter from the decision on; the starter draws after
    // STARTER_DELAY_S.
    let cranking = s.mode == Mode::EngineStart && !inputs.engine_running;
    let other_loads_w = cal.auxiliary_power_w + if cranking { cal.starter_power_w } else { 0.0 };
    let (t_min, t_max) = motor_torque_bounds_nm(
        cal,
        inputs,
        motor_speed,
        inputs.motor_torque_limit_nm,
        other_loads_w,
    );
    let wheel_torque = force * cal.wheel_radius_m;
    // Carrier torque for the wheel torque (efficiency against the power flow).
    let carrier_torque = if shifting {
        0.0
    } else if wheel_torque >= 0.0 {
        wheel_torque / (ratio * eta)
    } else {
        wheel_torque * eta / ratio
    };

    let mut cmd = HybridCommand {
        gear: s.gear,
        motor_enable: true,
        ..HybridCommand::default()
    };
    let mut speed_target = 0.0;
    let w_e = inputs.engine_speed_rad_s;
    let engine_max = |w: f64| cal.engine.full_load_torque_nm(w);

    // Electric drive through the held sun: wheel torque = T_m r_m (1 + kp)/kp x ratio x eta.
    let electric_motor_torque = |carrier_nm: f64| {
        let mut t = carrier_nm * kp / (1.0 + kp) / r_m;
        if t < 0.0 {
            // Regeneration fades out at low speed; friction brakes take over.
            let fade = (v / kmh_to_m_s(params.regen_fade_speed_kmh)).clamp(0.0, 1.0);
            t *= fade;
        }
        t.clamp(t_min, t_max)
    };
    let friction_for = |motor_nm: f64| {
        // Wheel torque the motor delivers; the rest of a braking demand goes to the friction brakes.
        let motor_wheel = if motor_nm < 0.0 {
            motor_nm * r_m * (1.0 + kp) / kp * ratio / eta
        } else {
            0.0
        };
        (-(wheel_torque - motor_wheel))
            .max(0.0)
            .min(-wheel_torque.min(0.0))
    };

    match s.mode {
        Mode::Electric | Mode::EngineStart | Mode::Decouple => {
            cmd.sun_brake_engage = true;
            cmd.clutch_engage = false;
            cmd.ring_brake_engage = false;
            cmd.engine = EngineCommand {
                run: s.mode == Mode::EngineStart
                    && (s.mode_time_s >= STARTER_DELAY_S || inputs.engine_running),
                torque_nm: 0.0,
            };
            cmd.motor_torque_nm = electric_motor_torque(carrier_torque);
            cmd.friction_brake_nm = friction_for(cmd.motor_torque_nm);
            // At rest with no demand the inverter stops switching (its controller loss is the
            // stops' largest electrical load); the first demand enables it again.
            if s.mode == Mode::Electric && s.rest_time_s >= params.inverter_off_at_rest_s {
                cmd.motor_enable = false;
                cmd.motor_torque_nm = 0.0;
            }
        }
        Mode::Couple | Mode::Hybrid | Mode::RingSync => {
            cmd.sun_brake_engage = false;
            cmd.clutch_engage = true;
            // In limp home the motor cannot bring the ring to rest: the ring brake does, slipping.
            cmd.ring_brake_engage = s.mode == Mode::RingSync
                && (inputs.ring_speed_rad_s.abs() < 3.0 || inputs.limp_home);
            // Engine torque from the demand: the carrier takes (1 + kp) times the sun torque.
            let demanded_engine_torque = (carrier_torque / (1.0 + kp)).max(0.0);
            let mut engine_torque = demanded_engine_torque.min(0.97 * engine_max(w_e));
            // Engine speed target by ECMS (Paganelli et al. 2002; Guzzella & Sciarretta, Vehicle
            // Propulsion Systems, ch. 7): the battery supplies P_b = T_e (w_ring_held - w_e), so
            // pick the engine speed minimising fuel rate + s(SOC) x battery power / LHV.
            let w_ring_held = (1.0 + kp) * inputs.carrier_speed_rad_s;
            let mut target = w_ring_held;
            // Keep the motor under its speed limit and the engine where it can give the torque.
            let w_ring_max = 0.95 * cal.motor_max_speed_rad_s / r_m;
            let lo_motor = w_ring_held - kp * w_ring_max;
            let hi_motor = w_ring_held + kp * w_ring_max;
            let lo = rpm_to_rad_s(params.engine_speed_min_rpm).max(lo_motor);
            let hi = rpm_to_rad_s(params.engine_speed_max_rpm)
                .min(hi_motor)
                .max(lo);
            if s.mode != Mode::RingSync {
                let choice = ecms_engine_speed(
                    params,
                    cal,
                    inputs.soc,
                    engine_torque,
                    w_ring_held,
                    window,
                    lo,
                    hi,
                );
                target = choice.speed_rad_s;
                engine_torque = choice.torque_nm;
            }
            // At the present speeds the motor must be able to react the engine torque on the ring
            // (M2 = kp T_e), with 10 % left for the speed control, or the engine would run away
            // from the motor while it moves to the target.
            engine_torque = engine_torque.min(0.9 * t_max.max(0.0) * r_m / kp);
            if s.mode == Mode::Couple {
                target = target.max(rpm_to_rad_s(cal.engine.idle_speed_rpm));
            }
            // The target moves at most TARGET_RATE per second (from the measured speed when the
            // hybrid operation begins), so the motor does not jerk the engine from point to point.
            let previous = if s.engine_speed_target_rad_s > 0.0 {
                s.engine_speed_target_rad_s
            } else {
                w_e
            };
            // Accelerating the engine takes torque from the wheels (J dw/dt at the sun, kp times
            // that at the ring): when the driver already gets less than asked, move slower.
            let rate = if engine_torque < 0.98 * demanded_engine_torque {
                TARGET_RATE_LIMITED_RPM_S
            } else {
                TARGET_RATE_RPM_S
            };
            let max_step = rpm_to_rad_s(rate) * dt_s;
            target = previous + (target - previous).clamp(-max_step, max_step);
            s.engine_speed_target_rad_s = target;
            speed_target = target;
            let error = target - w_e;
            let locked = inputs.clutch_locked;
            if locked {
                s.speed_integral_nm =
                    (s.speed_integral_nm + params.speed_ki_nm * error * dt_s).clamp(-150.0, 150.0);
            }
            let u = params.speed_kp_nm_s * error + s.speed_integral_nm;
            let sun_torque = if locked {
                inputs.engine_torque_nm - u
            } else {
                engine_torque
            };
            // Coupling (the clutch slips): launch control holds the engine at its idle speed, so
            // the clutch never drags it towards the sun's speed (it dragged it to 100-200 rpm into
            // the still-braked sun until stop 21: a real diesel stalls there). The sun brake holds
            // for the clutch's engage time, then opens; from then the sun's only reaction is the
            // clutch torque, so the motor gives at most COUPLE_REACTION_SHARE of what the clutch
            // lets the ring carry (kp T_clutch / r_m) and the rest of the clutch torque speeds the
            // sun up to the engine, where the clutch locks.
            let coupling = s.mode == Mode::Couple && !locked;
            let clutch_limit_nm = plant_rt::conventional::launch_clutch_torque_nm(
                inputs.engine_torque_nm,
                w_e,
                rpm_to_rad_s(cal.engine.idle_speed_rpm),
            );
            let sun_held = coupling && s.mode_time_s < cal.shift_element_engage_time_s;
            if coupling {
                cmd.clutch_torque_limit_nm = clutch_limit_nm;
                cmd.sun_brake_engage = sun_held;
            }
            cmd.motor_torque_nm = if locked && shifting {
                // Gear shift with the carrier out of gear: the motor brings the ring to the speed
                // at which the carrier matches the new gear (w3 = (w1 + kp w2) / (1 + kp)), gently,
                // so the synchroniser has little to do and nothing runs away unloaded.
                let w3_target = v / cal.wheel_radius_m * ratio;
                let w2_target = ((1.0 + kp) * w3_target - w_e) / kp;
                (SYNC_GAIN_NM_S * (w2_target - inputs.ring_speed_rad_s) / r_m)
                    .clamp(-SYNC_TORQUE_MAX_NM, SYNC_TORQUE_MAX_NM)
                    .clamp(t_min, t_max)
            } else if locked {
                (kp * sun_torque / r_m).clamp(t_min, t_max)
            } else if sun_held {
                // Coupling, the sun still braked: the motor drives as in electric mode.
                electric_motor_torque(carrier_torque)
            } else {
                // Coupling, the sun free: the slipping clutch gives it its reaction.
                electric_motor_torque(carrier_torque)
                    .min(COUPLE_REACTION_SHARE * kp * clutch_limit_nm / r_m)
            };
            cmd.engine = EngineCommand {
                run: true,
                torque_nm: if locked {
                    engine_torque
                } else {
                    engine_torque.max(20.0)
                },
            };
            cmd.friction_brake_nm = (-wheel_torque).max(0.0);
        }
        Mode::EngineOnly => {
            cmd.sun_brake_engage = false;
            cmd.clutch_engage = true;
            cmd.ring_brake_engage = true;
            cmd.motor_torque_nm = 0.0;
            cmd.motor_enable = false;
            // Climbing: the accelerator is a fraction of full-load torque, as on a diesel.
            let engine_torque = if s.gear == gear::CLIMB {
                inputs.pedals.accelerator * engine_max(w_e)
            } else {
                (carrier_torque / (1.0 + kp)).clamp(0.0, engine_max(w_e))
            };
            cmd.engine = EngineCommand {
                run: true,
                torque_nm: engine_torque,
            };
            cmd.friction_brake_nm = (-wheel_torque).max(0.0);
        }
        Mode::ClimbLaunch => {
            cmd.sun_brake_engage = false;
            cmd.ring_brake_engage = true;
            cmd.motor_torque_nm = 0.0;
            cmd.motor_enable = false;
            let running =
                inputs.engine_running && w_e >= 0.95 * rpm_to_rad_s(cal.engine.idle_speed_rpm);
            cmd.clutch_engage = running && inputs.in_gear && inputs.ring_brake_locked && !shifting;
            // Launch control, as a driver's foot on a clutch pedal would do it.
            let sun = (1.0 + kp) * inputs.carrier_speed_rad_s - kp * inputs.ring_speed_rad_s;
            let slipping = (w_e - sun).abs() > rpm_to_rad_s(30.0);
            let launch_speed = rpm_to_rad_s(params.climb_launch_speed_rpm);
            cmd.clutch_torque_limit_nm = if slipping {
                plant_rt::conventional::launch_clutch_torque_nm(
                    inputs.engine_torque_nm,
                    w_e,
                    launch_speed,
                )
            } else {
                0.0
            };
            speed_target = rpm_to_rad_s(params.climb_launch_speed_rpm);
            let error = speed_target - w_e;
            s.speed_integral_nm = (s.speed_integral_nm + 40.0 * error * dt_s).clamp(0.0, 300.0);
            // The engine gives at least what the accelerator asks (a fraction of full-load
            // torque, as in engine-only climbing; the launch clutch keeps the engine at the
            // launch speed). The speed controller alone left the torque wherever a transient put
            // it: while the clutch slips at the launch speed it transmits what the engine gives,
            // so every torque is an equilibrium, and after an overshoot the minibus stayed on
            // the hill-hold brake on 10-15 % grades with the accelerator floored.
            let pedal_nm = inputs.pedals.accelerator * engine_max(w_e);
            let mut torque_nm = (2.0 * error + s.speed_integral_nm)
                .max(pedal_nm)
                .clamp(0.0, engine_max(w_e));
            // A limp-home launch on the level follows the accelerator alone: the launch speed
            // controller's equilibrium would otherwise keep the engine at full torque with the
            // accelerator released, the friction brake fighting it (stop 24: 3 km/h over the
            // cycle on NEDC's decelerations). The clutch controller still holds the launch speed.
            if inputs.limp_home && !climbing {
                torque_nm = torque_nm.min(pedal_nm);
                s.speed_integral_nm = s.speed_integral_nm.min(pedal_nm);
            }
            cmd.engine = EngineCommand {
                run: true,
                torque_nm,
            };
            // Hill hold: the friction brake holds the grade until the clutch takes it.
            let grade_nm = cal.mass_kg
                * cal.gravity_m_s2
                * (inputs.grade_pct / 100.0).atan().sin()
                * cal.wheel_radius_m;
            let drive_nm = if cmd.clutch_engage {
                inputs.engine_torque_nm.max(0.0) * (1.0 + kp) * ratio * eta
            } else {
                0.0
            };
            let hold = plant_rt::conventional::hill_hold_brake_nm(v, grade_nm, drive_nm);
            cmd.friction_brake_nm = hold.max((-wheel_torque).max(0.0));
        }
    }
    (
        s,
        StrategyOutputs {
            command: cmd,
            mode: s.mode,
            engine_speed_target_rad_s: speed_target,
            demanded_force_n: force,
            motor_torque_min_nm: t_min,
            motor_torque_max_nm: t_max,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The minibus calibration with its table, the same without, and the default grid's bounds.
    fn tabled_and_untabled() -> (Calibration, Calibration, f64, f64) {
        let cal = Calibration::from_params(&HybridParams::minibus());
        let untabled = Calibration {
            capability_grid: None,
            ..cal.clone()
        };
        let d = StrategyParams::default();
        let (lo, hi) = (
            rpm_to_rad_s(d.engine_speed_min_rpm),
            rpm_to_rad_s(d.engine_speed_max_rpm),
        );
        (cal, untabled, lo, hi)
    }

    #[test]
    fn coupling_holds_the_engine_at_idle_and_the_sun_until_the_clutch_has_engaged() {
        let p = StrategyParams::default();
        let cal = Calibration::from_params(&HybridParams::minibus());
        let dt = 0.01;
        let v = kmh_to_m_s(24.0);
        let carrier = v / cal.wheel_radius_m * cal.overall_ratio[1];
        let w_e = rpm_to_rad_s(930.0);
        let idle = rpm_to_rad_s(cal.engine.idle_speed_rpm);
        let mut inputs = StrategyInputs {
            pedals: Pedals {
                accelerator: 1.0,
                brake: 0.0,
            },
            vehicle_speed_m_s: v,
            engine_speed_rad_s: w_e,
            engine_torque_nm: 120.0,
            engine_running: true,
            // The sun still braked: the ring carries the carrier's speed alone.
            ring_speed_rad_s: (1.0 + cal.kp) * carrier / cal.kp,
            carrier_speed_rad_s: carrier,
            soc: 0.62,
            dc_voltage_v: 320.0,
            discharge_limit_a: 150.0,
            charge_limit_a: 100.0,
            motor_torque_limit_nm: 240.0,
            gear: gear::URBAN,
            in_gear: true,
            sun_brake_locked: true,
            ring_brake_open: true,
            ..StrategyInputs::default()
        };
        let mut s = StrategyState {
            mode: Mode::Couple,
            gear: gear::URBAN,
            ..StrategyState::default()
        };
        let launch = plant_rt::conventional::launch_clutch_torque_nm(120.0, w_e, idle);
        let mut held_steps = 0;
        for _ in 0..40 {
            let (next, out) = reference_strategy(&p, &cal, &s, &inputs, dt);
            assert_eq!(out.mode, Mode::Couple);
            let c = out.command;
            // Launch control at idle: the engine's torque plus 2 Nm per rad/s above idle.
            assert!((c.clutch_torque_limit_nm - launch).abs() < 1e-9, "{c:?}");
            assert!(c.clutch_engage);
            assert!(c.motor_torque_nm >= 0.0, "{c:?}");
            if c.sun_brake_engage {
                held_steps += 1;
                // The sun braked: the motor drives as in electric mode.
                assert!(c.motor_torque_nm > 150.0, "{c:?}");
            } else {
                // The sun free: the motor's ring reaction stays under the clutch's.
                let most = COUPLE_REACTION_SHARE * cal.kp * launch / cal.motor_reducer_ratio;
                assert!(c.motor_torque_nm <= most + 1e-9, "{c:?}");
                inputs.sun_brake_locked = false;
            }
            s = next;
        }
        // Held for the clutch's engage time (0.25 s), then released for good: the state is in
        // Couple already, so its mode time is 0.01 s at the first step, 0.24 s at the 24th.
        assert_eq!(held_steps, 24);
    }

    #[test]
    fn the_inverter_is_disabled_at_rest_and_enabled_by_the_first_demand() {
        let p = StrategyParams::default();
        let cal = Calibration::from_params(&HybridParams::minibus());
        let dt = 0.01;
        let at_rest = StrategyInputs {
            pedals: Pedals {
                accelerator: 0.0,
                brake: 0.3,
            },
            soc: 0.65,
            dc_voltage_v: 320.0,
            discharge_limit_a: 150.0,
            charge_limit_a: 100.0,
            motor_torque_limit_nm: 240.0,
            gear: gear::URBAN,
            in_gear: true,
            sun_brake_locked: true,
            ring_brake_open: true,
            ..StrategyInputs::default()
        };
        let mut s = StrategyState::default();
        let mut enabled = Vec::new();
        for _ in 0..60 {
            let (next, out) = reference_strategy(&p, &cal, &s, &at_rest, dt);
            assert_eq!(out.mode, Mode::Electric);
            enabled.push(out.command.motor_enable);
            s = next;
        }
        // Enabled for the first 0.5 s at rest, disabled from then on.
        let first_off = enabled.iter().position(|e| !e).expect("never disabled");
        assert_eq!(first_off, 49, "{enabled:?}");
        assert!(enabled[first_off..].iter().all(|e| !e));
        // The accelerator enables it in the same step, with torque.
        let go = StrategyInputs {
            pedals: Pedals {
                accelerator: 0.3,
                brake: 0.0,
            },
            ..at_rest
        };
        let (next, out) = reference_strategy(&p, &cal, &s, &go, dt);
        assert!(out.command.motor_enable);
        assert!(out.command.motor_torque_nm > 0.0);
        assert_eq!(next.rest_time_s, 0.0);
        // Rolling (above the rest speed) with the brake on keeps it enabled for regeneration.
        let rolling = StrategyInputs {
            vehicle_speed_m_s: kmh_to_m_s(2.0 * REST_SPEED_KMH),
            ..at_rest
        };
        for _ in 0..100 {
            let (next, out) = reference_strategy(&p, &cal, &s, &rolling, dt);
            assert!(out.command.motor_enable);
            s = next;
        }
        // Never disabled when the time is infinite.
        let keep = StrategyParams {
            inverter_off_at_rest_s: f64::INFINITY,
            ..p
        };
        let mut s = StrategyState::default();
        for _ in 0..100 {
            let (next, out) = reference_strategy(&keep, &cal, &s, &at_rest, dt);
            assert!(out.command.motor_enable);
            s = next;
        }
    }

    #[test]
    fn capability_from_the_table_is_bit_for_bit_the_interpolated_one() {
        let (cal, untabled, lo, hi) = tabled_and_untabled();
        assert!(cal
            .capability_grid
            .as_ref()
            .is_some_and(|g| g.holds(&cal.engine, lo, hi)));
        for k in 0..4000 {
            let w_ring_held = f64::from(k) * 0.11;
            let window = PowerWindow {
                charge_w: f64::from(k % 37) * 1500.0,
                discharge_w: f64::from(k % 53) * 1200.0,
            };
            let a = hybrid_torque_capability_nm(&cal, w_ring_held, window, lo, hi);
            let b = hybrid_torque_capability_nm(&untabled, w_ring_held, window, lo, hi);
            assert_eq!(a.to_bits(), b.to_bits(), "{w_ring_held} {window:?}");
        }
        // A changed engine curve is not taken from the stale table.
        let mut changed = cal.clone();
        changed.engine.full_load_torque_nm[2] += 10.0;
        let g = changed.capability_grid.as_ref().expect("tabled");
        assert!(!g.holds(&changed.engine, lo, hi));
    }

    #[test]
    fn ecms_from_the_table_is_bit_for_bit_the_computed_one() {
        let (cal, untabled, lo, hi) = tabled_and_untabled();
        let p = StrategyParams::default();
        for k in 0..3000 {
            let w_ring_held = f64::from(k) * 0.17;
            let demand_nm = f64::from(k % 61) * 5.0 - 20.0;
            let soc = 0.45 + f64::from(k % 41) * 0.01;
            let window = PowerWindow {
                charge_w: f64::from(k % 37) * 1500.0,
                discharge_w: f64::from(k % 53) * 1200.0,
            };
            let a = ecms_engine_speed(&p, &cal, soc, demand_nm, w_ring_held, window, lo, hi);
            let b = ecms_engine_speed(&p, &untabled, soc, demand_nm, w_ring_held, window, lo, hi);
            assert_eq!(a.speed_rad_s.to_bits(), b.speed_rad_s.to_bits(), "{k}");
            assert_eq!(a.torque_nm.to_bits(), b.torque_nm.to_bits(), "{k}");
        }
        // A changed fuel model is not taken from the stale table.
        let mut changed = cal.clone();
        changed.engine.willans_efficiency += 0.01;
        let g = changed.capability_grid.as_ref().expect("tabled");
        assert!(!g.holds(&changed.engine, lo, hi));
    }

    /// `ecms_engine_speed` as it was before `ecms_on_table` (one loop for the table and the
    /// computed grid, `usable_torque_within` with `f64::min`): the reference it must match.
    #[allow(clippy::too_many_arguments)]
    fn ecms_engine_speed_reference(
        params: &StrategyParams,
        cal: &Calibration,
        soc: f64,
        demand_nm: f64,
        w_ring_held: f64,
        window: PowerWindow,
        lo: f64,
        hi: f64,
    ) -> EcmsChoice {
        let s = (params.equivalence_factor
            + params.equivalence_soc_gain * (params.soc_target - soc))
            .max(0.0);
        let step = rpm_to_rad_s(50.0);
        let mut best = (
            f64::INFINITY,
            EcmsChoice {
                speed_rad_s: lo,
                torque_nm: 0.0,
            },
        );
        let table = match &cal.capability_grid {
            Some(g) if g.holds(&cal.engine, lo, hi) => Some(g),
            _ => None,
        };
        let mut w = lo;
        let mut k = 0;
        while w <= hi + 1e-9 {
            let (engine_max_nm, fuel) = match table {
                Some(g) if k < g.len => (g.torque_nm[k], g.fuel[k]),
                _ => (
                    0.97 * cal.engine.full_load_torque_nm(w),
                    cal.engine.fuel_rate_at_speed(w),
                ),
            };
            let torque = usable_torque_within(demand_nm, engine_max_nm, w, w_ring_held, window);
            let battery_w = ring_reaction_battery_power_w(cal, torque, w, w_ring_held);
            let cost = fuel.fuel_rate_kg_s(torque)
                + s * battery_w / cal.engine.fuel_lhv_j_kg
                + TORQUE_DEFICIT_COST_KG_S_NM * (demand_nm - torque);
            if cost < best.0 {
                best = (
                    cost,
                    EcmsChoice {
                        speed_rad_s: w,
                        torque_nm: torque,
                    },
                );
            }
            w += step;
            k += 1;
        }
        best.1
    }

    #[test]
    fn ecms_on_the_table_is_bit_for_bit_the_reference_loop() {
        use plant_rt::test_rng::Xorshift64;
        let (cal, _, lo, hi) = tabled_and_untabled();
        let p = StrategyParams::default();
        let mut rng = Xorshift64::new(0x5DEE_CE66_D1CE_4E5B);
        // Uniform in [a, b), from the top 53 bits.
        let mut uniform = |a: f64, b: f64| {
            let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            a + (b - a) * u
        };
        let step = rpm_to_rad_s(50.0);
        let mut tabled = 0;
        for k in 0..20_000 {
            // Now and then a ring-held speed on a grid point (slip exactly 0), a demand of
            // +-0 or NaN, an empty power window, another grid (computed, not tabled).
            let w_ring_held = match k % 7 {
                0 => lo + f64::from(k % 51) * step,
                _ => uniform(0.0, 700.0),
            };
            let demand_nm = match k % 11 {
                0 => 0.0,
                1 => -0.0,
                2 => f64::NAN,
                3 => uniform(-50.0, 0.0),
                _ => uniform(0.0, 400.0),
            };
            let window = match k % 13 {
                0 => PowerWindow {
                    charge_w: 0.0,
                    discharge_w: 0.0,
                },
                _ => PowerWindow {
                    charge_w: uniform(0.0, 120e3),
                    discharge_w: uniform(0.0, 120e3),
                },
            };
            let soc = uniform(0.3, 0.95);
            let (lo_k, hi_k) = match k % 17 {
                0 => (lo + uniform(0.0, 60.0), hi),
                _ => (lo, hi),
            };
            if cal
                .capability_grid
                .as_ref()
                .is_some_and(|g| g.holds(&cal.engine, lo_k, hi_k))
            {
                tabled += 1;
            }
            let a = ecms_engine_speed(&p, &cal, soc, demand_nm, w_ring_held, window, lo_k, hi_k);
            let b = ecms_engine_speed_reference(
                &p,
                &cal,
                soc,
                demand_nm,
                w_ring_held,
                window,
                lo_k,
                hi_k,
            );
            assert_eq!(a.speed_rad_s.to_bits(), b.speed_rad_s.to_bits(), "{k}");
            assert_eq!(a.torque_nm.to_bits(), b.torque_nm.to_bits(), "{k}");
        }
        // Most cases took the table path.
        assert!(tabled > 18_000, "{tabled}");
    }

    #[test]
    fn min_of_not_nan_is_f64_min_bit_for_bit() {
        let values = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            2.5,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            f64::NAN,
        ];
        for a in values.into_iter().filter(|a| !a.is_nan()) {
            for b in values {
                let got = min_of_not_nan(std::hint::black_box(a), b);
                if a == b {
                    // A tie (0 and -0): `f64::min` may give either (this test's build gives `b`,
                    // the strategy's old loop gave `a`, see `min_of_not_nan`); this gives `a`.
                    assert_eq!(got.to_bits(), a.to_bits(), "{a} {b}");
                } else {
                    assert_eq!(got.to_bits(), a.min(b).to_bits(), "{a} {b}");
                }
            }
        }
    }

    #[test]
    fn holding_the_ring_still_is_priced_at_the_motors_losses() {
        let cal = Calibration::from_params(&HybridParams::minibus());
        let m = &cal.motor;
        let engine_nm = 120.0;
        let w_ring_held = rpm_to_rad_s(2000.0);
        // The motor reacts kp x 120 Nm on the ring, through the reducer.
        let motor_nm = cal.kp * engine_nm / cal.motor_reducer_ratio;
        let holding_w = m.copper_loss_w_per_nm2 * motor_nm * motor_nm + m.inverter_loss_w;
        let at_rest = ring_reaction_battery_power_w(&cal, engine_nm, w_ring_held, w_ring_held);
        assert!(
            (at_rest - holding_w).abs() < 1e-9,
            "{at_rest} W, {holding_w} W"
        );
        assert!(at_rest > 500.0, "{at_rest} W: no shaft power, but not free");
        // Engine slower than ring-held: the ring turns forward and the motor draws more than the
        // ring's shaft power; engine faster: it generates, and returns less than the shaft power.
        for dw in [5.0, 20.0, 60.0] {
            let motoring =
                ring_reaction_battery_power_w(&cal, engine_nm, w_ring_held - dw, w_ring_held);
            let generating =
                ring_reaction_battery_power_w(&cal, engine_nm, w_ring_held + dw, w_ring_held);
            let shaft_w = engine_nm * dw;
            assert!(motoring > shaft_w, "{dw}: {motoring} W for {shaft_w} W");
            assert!(
                generating > -shaft_w,
                "{dw}: {generating} W for -{shaft_w} W"
            );
        }
    }
}
