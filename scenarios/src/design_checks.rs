//! The paper's design checks (section 2.1, Table 1, section 6): top speed, 0-60 km/h,
//! gradeability, and NEDC fuel of the hybrid against the conventional minibus. `bench validate`
//! prints these; `bench sweep` runs them for every design.

use io_adapters::hcu::strategy::StrategyParams;
use plant_rt::driver::Pedals;
use plant_rt::energy::EnergyLedger;
use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::{Environment, HybridInit};
use plant_rt::params::{ConventionalParams, HybridParams};
use plant_rt::units::{kmh_to_m_s, m_s_to_kmh};
use serde::Serialize;

use crate::can_loop::CanLoop;
use crate::checks::at_its_limit;
use crate::cycles::DriveCycle;
use crate::direct::{ConventionalDirectLoop, DriverInput, HybridDirectLoop, TICK_S};

/// Which loop joins the hybrid's driver, controllers and plant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LoopKind {
    /// Function calls: driver, `reference_strategy` and the plant (issue 2).
    Direct,
    /// Everything through frames on the virtual bus: PLANT, HCU, MCU, ECU and BMS nodes.
    #[default]
    Can,
}

impl LoopKind {
    /// The other loop.
    pub fn other(self) -> LoopKind {
        match self {
            LoopKind::Direct => LoopKind::Can,
            LoopKind::Can => LoopKind::Direct,
        }
    }
}

/// Tolerance on the battery current against the limits the strategy was given (A): the MCU
/// holds the DC-link current, the pack also feeds the 1 kW auxiliaries and the starter, and the
/// limits reach the motor one HCU and one MCU step late.
pub const CURRENT_LIMIT_TOLERANCE_A: f64 = 10.0;

/// The hybrid on one loop or the other.
enum HybridSim {
    Direct(Box<HybridDirectLoop>),
    Can(Box<CanLoop>),
}

impl HybridSim {
    fn new(kind: LoopKind, params: &HybridParams, init: HybridInit, s: &StrategyParams) -> Self {
        match kind {
            LoopKind::Direct => {
                HybridSim::Direct(Box::new(HybridDirectLoop::new(params.clone(), init, *s)))
            }
            LoopKind::Can => HybridSim::Can(Box::new(
                CanLoop::new(params.clone(), init, *s)
                    .expect("the embedded minibus network sets up every node"),
            )),
        }
    }

    fn step(&mut self, input: DriverInput, env: &Environment) {
        match self {
            HybridSim::Direct(d) => d.step(input, env),
            HybridSim::Can(c) => c.step(input, env),
        }
    }

    fn plant(&self) -> &plant_rt::hybrid::HybridPlant {
        match self {
            HybridSim::Direct(d) => &d.plant,
            HybridSim::Can(c) => &c.plant,
        }
    }

    fn pedals(&self) -> Pedals {
        match self {
            HybridSim::Direct(d) => d.pedals(),
            HybridSim::Can(c) => c.pedals(),
        }
    }

    /// (DCL, CCL) in force: the direct loop's, or what the BMS publishes.
    fn limits_a(&self) -> (f64, f64) {
        match self {
            HybridSim::Direct(d) => (d.limits.discharge_a, d.limits.charge_a),
            HybridSim::Can(c) => (c.bms.dcl_a(), c.bms.ccl_a()),
        }
    }

    fn bus_load_max_pct(&self) -> Option<f64> {
        match self {
            HybridSim::Direct(_) => None,
            HybridSim::Can(c) => Some(c.bus.load_max_pct()),
        }
    }
}

/// Paper figures (Table 1, section 6).
pub mod paper {
    /// Top speed, km/h.
    pub const TOP_SPEED_KMH: f64 = 100.0;
    /// 0-60 km/h, s (target at most 25 s).
    pub const ACCEL_0_60_S: f64 = 21.0;
    /// Gradeability, percent.
    pub const GRADEABILITY_PCT: f64 = 30.0;
    /// Hybrid NEDC fuel, l/100 km (pure electric start).
    pub const NEDC_HYBRID_L_100KM: f64 = 10.54;
    /// Conventional NEDC fuel, l/100 km.
    pub const NEDC_CONVENTIONAL_L_100KM: f64 = 15.93;
    /// Improvement, percent.
    pub const FUEL_IMPROVEMENT_PCT: f64 = 33.8;
    /// Battery voltage range on NEDC, V.
    pub const BATTERY_VOLTAGE_V: (f64, f64) = (275.0, 400.0);
    /// Battery current range on NEDC, A.
    pub const BATTERY_CURRENT_A: (f64, f64) = (-165.0, 125.0);
}

/// Marginal efficiency from fuel to stored battery energy along the best path: Willans
/// efficiency 0.45 x motor as generator 0.90 x driveline 0.95 = 0.39. It is not the strategy's:
/// `bench validate` measures the strategy's own (about 0.21) by [`charge_balance_fit`] and
/// reports charge-balanced fuel from that. This constant corrects the single run reported beside
/// the balance (`DesignReport::nedc_hybrid`), kept so that figures before stop 19 compare.
pub const FUEL_TO_BATTERY_EFFICIENCY: f64 = 0.39;

/// The default efficiency at which a scenario's `fuel_max` check with `soc_corrected` converts
/// a single run's net battery energy into fuel: the marginal fuel-to-battery efficiency that
/// `bench validate`'s charge balance measures for the embedded minibus and its reference
/// strategy (0.207 at stop 20, CAN loop). One run cannot measure it; a scenario for another
/// design or strategy sets its own (`fuel_to_battery_efficiency`). The end-to-end test of
/// `bench validate` fails when the measurement moves more than 0.03 from this value.
pub const SCENARIO_FUEL_TO_BATTERY_EFFICIENCY: f64 = 0.21;

/// Start SOCs of the charge-balance runs, as offsets from the SOC the strategy settles at (the
/// end SOC of the run from the design's start SOC), each kept inside the strategy's SOC window.
pub const CHARGE_BALANCE_SOC_OFFSETS: [f64; 3] = [-0.04, 0.0, 0.04];

/// One run of a charge balance.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChargeBalanceRun {
    /// SOC at start.
    pub soc_start: f64,
    /// SOC at end.
    pub soc_end: f64,
    /// Net chemical energy drawn from the battery, `integral(e i dt)`, MJ (positive drawn).
    pub battery_net_energy_mj: f64,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Fuel, l/100 km, without any correction.
    pub fuel_raw_l_per_100km: f64,
}

impl ChargeBalanceRun {
    /// The figures of one cycle run.
    pub fn of(run: &HybridCycleResult) -> Self {
        ChargeBalanceRun {
            soc_start: run.soc_start,
            soc_end: run.soc_end,
            battery_net_energy_mj: run.ledger.battery_chemical_j / 1e6,
            distance_m: run.distance_m,
            fuel_raw_l_per_100km: run.fuel_raw_l_per_100km,
        }
    }
}

/// Fuel at zero net battery energy, from runs that end with different battery energy.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ChargeBalance {
    /// The runs: from the design's start SOC, then from the settled SOC plus each of
    /// [`CHARGE_BALANCE_SOC_OFFSETS`].
    pub runs: Vec<ChargeBalanceRun>,
    /// The regression's slope (the standards' K_fuel): fuel per net battery energy drawn,
    /// l/100 km per MJ (negative: energy drawn from the battery saves fuel).
    pub fuel_per_battery_energy_l_100km_mj: f64,
    /// The marginal fuel-to-battery efficiency that slope implies (compare
    /// [`FUEL_TO_BATTERY_EFFICIENCY`], the best path's).
    pub fuel_to_battery_efficiency: f64,
    /// The regression's intercept: fuel at zero net battery energy, l/100 km (NaN when the runs
    /// do not differ in battery energy and no line can be fitted).
    pub fuel_l_per_100km: f64,
    /// Largest distance of a run from the fitted line, l/100 km.
    pub fit_residual_max_l_100km: f64,
    /// Zero net energy lies outside the runs' range: the intercept is extrapolated.
    pub extrapolated: bool,
}

/// Charge-balanced fuel by linear regression of each run's fuel against its net battery energy,
/// `F_i = F_0 + K E_i`, and the intercept `F_0` (the fuel consumption correction coefficient
/// `K_fuel` of UN GTR 15 (WLTP) Annex 8 Appendix 2 and UN R101 Annex 8, where the tests of a
/// charge-sustaining hybrid end with different battery energy; here the runs start at different
/// SOC). `density_kg_l` and `lhv_j_kg` are the fuel's; they turn the slope into an efficiency.
pub fn charge_balance_fit(
    runs: Vec<ChargeBalanceRun>,
    density_kg_l: f64,
    lhv_j_kg: f64,
) -> ChargeBalance {
    let n = runs.len() as f64;
    let x_mean = runs.iter().map(|r| r.battery_net_energy_mj).sum::<f64>() / n;
    let y_mean = runs.iter().map(|r| r.fuel_raw_l_per_100km).sum::<f64>() / n;
    let sxx: f64 = runs
        .iter()
        .map(|r| (r.battery_net_energy_mj - x_mean).powi(2))
        .sum();
    let sxy: f64 = runs
        .iter()
        .map(|r| (r.battery_net_energy_mj - x_mean) * (r.fuel_raw_l_per_100km - y_mean))
        .sum();
    let slope = if sxx > 0.0 { sxy / sxx } else { f64::NAN };
    let intercept = y_mean - slope * x_mean;
    let residual = runs
        .iter()
        .map(|r| (r.fuel_raw_l_per_100km - intercept - slope * r.battery_net_energy_mj).abs())
        .fold(0.0, f64::max);
    // l/100 km per MJ -> kg of fuel per MJ of battery energy over the runs' mean distance.
    let distance_100km = runs.iter().map(|r| r.distance_m).sum::<f64>() / n / 1e5;
    let fuel_kg_per_mj = -slope * density_kg_l * distance_100km;
    let (lo, hi) = runs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
            (
                lo.min(r.battery_net_energy_mj),
                hi.max(r.battery_net_energy_mj),
            )
        });
    ChargeBalance {
        fuel_per_battery_energy_l_100km_mj: slope,
        fuel_to_battery_efficiency: 1e6 / (fuel_kg_per_mj * lhv_j_kg),
        fuel_l_per_100km: intercept,
        fit_residual_max_l_100km: residual,
        extrapolated: !(lo..=hi).contains(&0.0),
        runs,
    }
}

/// Runs the hybrid over `cycle` from the design's start SOC, then (in parallel) from the SOC that
/// run ended at and from [`CHARGE_BALANCE_SOC_OFFSETS`] around it, and fits the charge balance
/// over all four. The first run is the preconditioning of a charge-sustaining test (UN GTR 15
/// Annex 8: the test starts at the SOC the vehicle's own control reaches), so the balance runs
/// bracket zero net energy and the intercept is interpolated. Returns the first run as well.
pub fn run_charge_balance(
    kind: LoopKind,
    case: &DesignCase,
    cycle: &DriveCycle,
) -> (HybridCycleResult, ChargeBalance) {
    let first = run_hybrid_cycle(kind, &case.hybrid, &case.strategy, case.init, cycle);
    let settled_soc = first.soc_end;
    let window = (case.strategy.soc_min, case.strategy.soc_max);
    let rest: Vec<HybridCycleResult> = std::thread::scope(|s| {
        let handles: Vec<_> = CHARGE_BALANCE_SOC_OFFSETS
            .iter()
            .map(|offset| {
                let init = HybridInit {
                    // max / min rather than clamp: never a panic, whatever the window.
                    soc: (settled_soc + offset).max(window.0).min(window.1),
                    ..case.init
                };
                s.spawn(move || run_hybrid_cycle(kind, &case.hybrid, &case.strategy, init, cycle))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("hybrid cycle run panicked"))
            .collect()
    });
    let runs = std::iter::once(&first)
        .chain(&rest)
        .map(ChargeBalanceRun::of)
        .collect();
    let balance = charge_balance_fit(
        runs,
        case.hybrid.engine.fuel_density_kg_l,
        case.hybrid.engine.fuel_lhv_j_kg,
    );
    (first, balance)
}

/// Result of one hybrid NEDC run.
#[derive(Clone, Debug, Serialize)]
pub struct HybridCycleResult {
    /// Cycle name.
    pub cycle: String,
    /// The loop it ran on.
    pub loop_kind: LoopKind,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Fuel burnt, kg.
    pub fuel_kg: f64,
    /// Fuel, l/100 km, without SOC correction.
    pub fuel_raw_l_per_100km: f64,
    /// Fuel equivalent of the net battery energy, kg (positive when the battery was drawn down).
    pub soc_correction_kg: f64,
    /// Fuel, l/100 km, SOC-corrected.
    pub fuel_l_per_100km: f64,
    /// SOC at start.
    pub soc_start: f64,
    /// SOC at end.
    pub soc_end: f64,
    /// Battery terminal voltage range, V.
    pub battery_voltage_min_v: f64,
    /// See `battery_voltage_min_v`.
    pub battery_voltage_max_v: f64,
    /// Battery current range, A (positive discharging).
    pub battery_current_min_a: f64,
    /// See `battery_current_min_a`.
    pub battery_current_max_a: f64,
    /// Largest distance of the speed from the trace within +-1 s (the regulation's tolerance
    /// band is +-2 km/h and +-1 s), km/h, excluding where the accelerator was floored.
    pub speed_trace_max_error_kmh: f64,
    /// Largest |v - v_target(t)|, km/h, everywhere.
    pub speed_trace_max_abs_error_kmh: f64,
    /// Time with the accelerator floored (the vehicle at its limit), s.
    pub accelerator_floored_s: f64,
    /// Largest planetary constraint residual seen, rad/s.
    pub planetary_residual_max_rad_s: f64,
    /// Largest battery current beyond the limit in force (discharge over DCL or charge over
    /// CCL), A; negative when always inside.
    pub current_limit_excess_max_a: f64,
    /// Time the battery current was more than [`CURRENT_LIMIT_TOLERANCE_A`] beyond its limit, s.
    pub current_over_limit_s: f64,
    /// Largest battery current while the main contactor was not closed (the BMS precharging the
    /// DC link; 0 on the direct loop, which has no contactor to close), A.
    pub precharge_current_max_a: f64,
    /// Highest bus load of the run (CAN loop only), percent.
    pub bus_load_max_pct: Option<f64>,
    /// Energy bookkeeping.
    pub ledger: EnergyLedger,
}

/// Result of one conventional NEDC run.
#[derive(Clone, Debug, Serialize)]
pub struct ConventionalCycleResult {
    /// Distance driven, m.
    pub distance_m: f64,
    /// Fuel burnt, kg.
    pub fuel_kg: f64,
    /// Fuel, l/100 km.
    pub fuel_l_per_100km: f64,
    /// Speed trace error as for the hybrid, km/h.
    pub speed_trace_max_error_kmh: f64,
    /// Energy bookkeeping.
    pub ledger: EnergyLedger,
}

/// Tracks the speed error with the regulation's +-1 s time tolerance.
struct TraceError {
    worst_kmh: f64,
    worst_abs_kmh: f64,
}

impl TraceError {
    fn observe(&mut self, cycle: &DriveCycle, t_s: f64, speed_m_s: f64, at_its_limit: bool) {
        let v = m_s_to_kmh(speed_m_s);
        let abs = (v - m_s_to_kmh(cycle.speed_m_s(t_s))).abs();
        self.worst_abs_kmh = self.worst_abs_kmh.max(abs);
        if at_its_limit {
            return;
        }
        // Closest the trace comes to v within t +- 1 s (sampled every 50 ms).
        let mut best = f64::INFINITY;
        for k in -20..=20 {
            let target = m_s_to_kmh(cycle.speed_m_s(t_s + f64::from(k) * 0.05));
            best = best.min((v - target).abs());
        }
        self.worst_kmh = self.worst_kmh.max(best);
    }
}

fn track(cycle: &DriveCycle, t_s: f64) -> DriverInput {
    let preview = plant_rt::driver::DriverParams::default().preview_s;
    DriverInput::Track {
        target_m_s: cycle.speed_m_s(t_s),
        target_ahead_m_s: cycle.speed_m_s(t_s + preview),
    }
}

fn ticks(duration_s: f64) -> u64 {
    (duration_s / TICK_S).round() as u64
}

/// Drives the hybrid over `cycle` from `init` (pure electric start) on the `kind` loop.
pub fn run_hybrid_cycle(
    kind: LoopKind,
    params: &HybridParams,
    strategy: &StrategyParams,
    init: HybridInit,
    cycle: &DriveCycle,
) -> HybridCycleResult {
    let mut sim = HybridSim::new(kind, params, init, strategy);
    let env = Environment::default();
    let mut trace = TraceError {
        worst_kmh: 0.0,
        worst_abs_kmh: 0.0,
    };
    let (mut v_min, mut v_max) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut i_min, mut i_max) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut floored_s = 0.0;
    let mut residual_max: f64 = 0.0;
    let mut excess_max = f64::NEG_INFINITY;
    let mut over_s = 0.0;
    let mut precharge_max: f64 = 0.0;
    let soc_start = sim.plant().battery().soc();
    for k in 0..ticks(cycle.duration_s()) {
        let t = k as f64 * TICK_S;
        let (dcl, ccl) = sim.limits_a();
        sim.step(track(cycle, t), &env);
        let s = sim.plant().sensors();
        // The limits bound the loads, which draw only with the main contactor closed; the
        // current before is the BMS's precharge (`precharge_current_max_a`).
        if s.main_contactor == MainContactor::Closed {
            let excess = (s.battery_current_a - dcl).max(-s.battery_current_a - ccl);
            excess_max = excess_max.max(excess);
            if excess > CURRENT_LIMIT_TOLERANCE_A {
                over_s += TICK_S;
            }
        } else {
            precharge_max = precharge_max.max(s.battery_current_a.abs());
        }
        let floored = sim.pedals().accelerator >= 0.999;
        if floored {
            floored_s += TICK_S;
        }
        let limit = at_its_limit(sim.pedals().accelerator, s.acceleration_m_s2);
        trace.observe(cycle, s.t_s, s.vehicle_speed_m_s, limit);
        v_min = v_min.min(s.battery_voltage_v);
        v_max = v_max.max(s.battery_voltage_v);
        i_min = i_min.min(s.battery_current_a);
        i_max = i_max.max(s.battery_current_a);
        residual_max = residual_max.max(s.planetary_residual_rad_s.abs());
    }
    let s = *sim.plant().sensors();
    let ledger = *sim.plant().ledger();
    let density = params.engine.fuel_density_kg_l;
    let correction_kg =
        ledger.battery_chemical_j / (FUEL_TO_BATTERY_EFFICIENCY * params.engine.fuel_lhv_j_kg);
    let per_100km = |kg: f64| kg / density / (s.distance_m / 1e5);
    HybridCycleResult {
        cycle: cycle.name.clone(),
        loop_kind: kind,
        distance_m: s.distance_m,
        fuel_kg: ledger.fuel_kg,
        fuel_raw_l_per_100km: per_100km(ledger.fuel_kg),
        soc_correction_kg: correction_kg,
        fuel_l_per_100km: per_100km(ledger.fuel_kg + correction_kg),
        soc_start,
        soc_end: s.battery_soc,
        battery_voltage_min_v: v_min,
        battery_voltage_max_v: v_max,
        battery_current_min_a: i_min,
        battery_current_max_a: i_max,
        speed_trace_max_error_kmh: trace.worst_kmh,
        speed_trace_max_abs_error_kmh: trace.worst_abs_kmh,
        accelerator_floored_s: floored_s,
        planetary_residual_max_rad_s: residual_max,
        current_limit_excess_max_a: excess_max,
        current_over_limit_s: over_s,
        precharge_current_max_a: precharge_max,
        bus_load_max_pct: sim.bus_load_max_pct(),
        ledger,
    }
}

/// Drives the conventional minibus over `cycle`.
pub fn run_conventional_cycle(
    params: &ConventionalParams,
    cycle: &DriveCycle,
) -> ConventionalCycleResult {
    let mut sim = ConventionalDirectLoop::new(params.clone());
    let env = Environment::default();
    let mut trace = TraceError {
        worst_kmh: 0.0,
        worst_abs_kmh: 0.0,
    };
    let mut speed_before_m_s = sim.plant.sensors().vehicle_speed_m_s;
    for k in 0..ticks(cycle.duration_s()) {
        let t = k as f64 * TICK_S;
        sim.step(track(cycle, t), &env);
        let s = sim.plant.sensors();
        let acceleration_m_s2 = (s.vehicle_speed_m_s - speed_before_m_s) / TICK_S;
        speed_before_m_s = s.vehicle_speed_m_s;
        let limit = at_its_limit(sim.pedals().accelerator, acceleration_m_s2);
        trace.observe(cycle, s.t_s, s.vehicle_speed_m_s, limit);
    }
    let s = *sim.plant.sensors();
    let ledger = *sim.plant.ledger();
    ConventionalCycleResult {
        distance_m: s.distance_m,
        fuel_kg: ledger.fuel_kg,
        fuel_l_per_100km: ledger.fuel_kg / params.engine.fuel_density_kg_l / (s.distance_m / 1e5),
        speed_trace_max_error_kmh: trace.worst_kmh,
        ledger,
    }
}

const FULL_ACCELERATOR: DriverInput = DriverInput::Pedals(Pedals {
    accelerator: 1.0,
    brake: 0.0,
});

/// Top speed on a flat road: full accelerator for 200 s from rest; the mean speed of the last
/// 10 s (the speed the minibus settles at), km/h.
pub fn top_speed_kmh(
    kind: LoopKind,
    params: &HybridParams,
    strategy: &StrategyParams,
    init: HybridInit,
) -> f64 {
    let mut sim = HybridSim::new(kind, params, init, strategy);
    let env = Environment::default();
    let n = ticks(200.0);
    let last = ticks(10.0);
    let mut sum = 0.0;
    for k in 0..n {
        sim.step(FULL_ACCELERATOR, &env);
        if k >= n - last {
            sum += sim.plant().sensors().vehicle_speed_m_s;
        }
    }
    m_s_to_kmh(sum / last as f64)
}

/// How long [`accel_0_60_s`] runs before it gives up, s.
pub const ACCEL_0_60_RUN_S: f64 = 60.0;

/// 0-60 km/h with full accelerator from rest on a flat road (pure electric start), s; None when
/// 60 km/h is not reached within [`ACCEL_0_60_RUN_S`].
pub fn accel_0_60_s(
    kind: LoopKind,
    params: &HybridParams,
    strategy: &StrategyParams,
    init: HybridInit,
) -> Option<f64> {
    let mut sim = HybridSim::new(kind, params, init, strategy);
    let env = Environment::default();
    for _ in 0..ticks(ACCEL_0_60_RUN_S) {
        sim.step(FULL_ACCELERATOR, &env);
        let s = sim.plant().sensors();
        if s.vehicle_speed_m_s >= kmh_to_m_s(60.0) {
            return Some(s.t_s);
        }
    }
    None
}

/// Result of a climb on a constant grade.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ClimbResult {
    /// Grade, percent.
    pub grade_pct: f64,
    /// Mean speed over the last 20 s of the 60 s climb, km/h.
    pub crawl_speed_kmh: f64,
    /// Lowest speed seen (negative = rolled back), km/h.
    pub min_speed_kmh: f64,
    /// Started from rest and held at least 3 km/h without rolling back more than 0.5 km/h.
    pub holds: bool,
}

/// Starts from rest on a constant grade (held by the brake), the driver asking for 10 km/h, and
/// climbs for 60 s.
pub fn climb(
    kind: LoopKind,
    params: &HybridParams,
    strategy: &StrategyParams,
    init: HybridInit,
    grade_pct: f64,
) -> ClimbResult {
    let mut sim = HybridSim::new(kind, params, init, strategy);
    climb_with(grade_pct, |input, env| {
        sim.step(input, env);
        sim.plant().sensors().vehicle_speed_m_s
    })
}

/// [`climb`] for the conventional minibus.
pub fn climb_conventional(params: &ConventionalParams, grade_pct: f64) -> ClimbResult {
    let mut sim = ConventionalDirectLoop::new(params.clone());
    climb_with(grade_pct, |input, env| {
        sim.step(input, env);
        sim.plant.sensors().vehicle_speed_m_s
    })
}

/// The climb's drive: `step` advances a vehicle by one tick and returns its speed, m/s.
fn climb_with(
    grade_pct: f64,
    mut step: impl FnMut(DriverInput, &Environment) -> f64,
) -> ClimbResult {
    let env = Environment {
        grade_pct,
        ..Environment::default()
    };
    let target = |t: f64| kmh_to_m_s((t - 2.0).clamp(0.0, 5.0) * 2.0);
    let n = ticks(60.0);
    let mut min: f64 = 0.0;
    let mut sum = 0.0;
    let mut count = 0u64;
    for k in 0..n {
        let t = k as f64 * TICK_S;
        let v = step(
            DriverInput::Track {
                target_m_s: target(t),
                target_ahead_m_s: target(t + 0.5),
            },
            &env,
        );
        min = min.min(v);
        if t >= 40.0 {
            sum += v;
            count += 1;
        }
    }
    let crawl = m_s_to_kmh(sum / count as f64);
    ClimbResult {
        grade_pct,
        crawl_speed_kmh: crawl,
        min_speed_kmh: m_s_to_kmh(min),
        holds: crawl >= 3.0 && m_s_to_kmh(min) > -0.5,
    }
}

/// Grade step of the climbs that [`gradeability_pct`] makes below its bisection's result, percent.
pub const GRADEABILITY_CHECK_STEP_PCT: f64 = 5.0;

/// The steepest grade up to which the minibus starts on and climbs every grade, percent:
/// bisection between 5 % and 60 % (to 0.5 %), then a climb every
/// [`GRADEABILITY_CHECK_STEP_PCT`] below the result, because a bisection assumes that every
/// gentler grade holds. (It did not: until the climbing launch followed the accelerator, the
/// minibus climbed 18-35 % but stayed on the hill-hold brake on 10-15 %.) When one of them
/// fails, the result is the last grade below it that held.
pub fn gradeability_pct(
    kind: LoopKind,
    params: &HybridParams,
    strategy: &StrategyParams,
    init: HybridInit,
) -> f64 {
    let (mut lo, mut hi) = (5.0, 60.0);
    if !climb(kind, params, strategy, init, lo).holds {
        return 0.0;
    }
    while hi - lo > 0.5 {
        let mid = 0.5 * (lo + hi);
        if climb(kind, params, strategy, init, mid).holds {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let mut held = 5.0;
    let mut grade = 5.0 + GRADEABILITY_CHECK_STEP_PCT;
    while grade < lo {
        if !climb(kind, params, strategy, init, grade).holds {
            return held;
        }
        held = grade;
        grade += GRADEABILITY_CHECK_STEP_PCT;
    }
    lo
}

/// One design check: the target, the paper's figure, ours, and the verdict.
#[derive(Clone, Debug, Serialize)]
pub struct Check {
    /// What is checked.
    pub name: String,
    /// The requirement, in words.
    pub target: String,
    /// The paper's figure.
    pub paper: f64,
    /// Ours.
    pub ours: f64,
    /// Passed.
    pub pass: bool,
}

/// Everything `bench validate` reports.
#[derive(Clone, Debug, Serialize)]
pub struct DesignReport {
    /// The loop the checks ran on.
    pub loop_kind: LoopKind,
    /// Top speed, km/h.
    pub top_speed_kmh: f64,
    /// 0-60 km/h, s (NaN when not reached).
    pub accel_0_60_s: f64,
    /// Gradeability, percent.
    pub gradeability_pct: f64,
    /// Climb on the paper's 30 % grade.
    pub climb_30_pct: ClimbResult,
    /// Hybrid NEDC (100 km/h limited), charge-balanced (`nedc_charge_balance`), l/100 km.
    pub nedc_hybrid_l_per_100km: f64,
    /// Conventional NEDC, l/100 km.
    pub nedc_conventional_l_per_100km: f64,
    /// Hybrid NEDC on the direct loop, charge-balanced, l/100 km.
    pub nedc_hybrid_direct_l_per_100km: f64,
    /// Hybrid NEDC on the CAN loop, charge-balanced, l/100 km.
    pub nedc_hybrid_can_l_per_100km: f64,
    /// (CAN - direct) / direct, percent.
    pub loop_fuel_difference_pct: f64,
    /// Highest bus load of the CAN loop's NEDC, percent.
    pub bus_load_pct_max: f64,
    /// (conventional - hybrid) / conventional, percent.
    pub fuel_improvement_pct: f64,
    /// SOC at the start of the hybrid NEDC.
    pub nedc_soc_start: f64,
    /// SOC at the end.
    pub nedc_soc_end: f64,
    /// Battery voltage range on the hybrid NEDC, V.
    pub battery_voltage_min_v: f64,
    /// See `battery_voltage_min_v`.
    pub battery_voltage_max_v: f64,
    /// Battery current range on the hybrid NEDC, A.
    pub battery_current_min_a: f64,
    /// See `battery_current_min_a`.
    pub battery_current_max_a: f64,
    /// Distance of the hybrid NEDC, km.
    pub nedc_distance_km: f64,
    /// Tractive energy at the wheels over the hybrid NEDC, MJ.
    pub wheel_energy_positive_mj: f64,
    /// Speed trace error of the hybrid NEDC (regulation tolerance band), km/h.
    pub speed_trace_max_error_kmh: f64,
    /// The hybrid NEDC run from the design's start SOC in full (its `fuel_l_per_100km` is the
    /// single run's, corrected at [`FUEL_TO_BATTERY_EFFICIENCY`]).
    pub nedc_hybrid: HybridCycleResult,
    /// The runs of the charge balance and the fuel fitted to them.
    pub nedc_charge_balance: ChargeBalance,
    /// The conventional NEDC run in full.
    pub nedc_conventional: ConventionalCycleResult,
    /// Every check with its verdict.
    pub checks: Vec<Check>,
    /// All checks passed.
    pub all_pass: bool,
}

/// The configuration the design checks run on.
#[derive(Clone, Debug)]
pub struct DesignCase {
    /// The hybrid minibus.
    pub hybrid: HybridParams,
    /// The conventional baseline.
    pub conventional: ConventionalParams,
    /// Strategy tuning.
    pub strategy: StrategyParams,
    /// Start state of the hybrid (SOC, temperature).
    pub init: HybridInit,
    /// The loop the checks run on.
    pub loop_kind: LoopKind,
    /// Also charge-balance the hybrid NEDC on the other loop and check that the loops agree
    /// (default true; sweeps turn it off: it doubles the hybrid NEDC runs and is not a design
    /// requirement).
    pub loop_agreement: bool,
}

impl Default for DesignCase {
    /// The paper's minibus with the embedded parameter files, SOC 0.65, 25 degC.
    fn default() -> Self {
        DesignCase {
            hybrid: HybridParams::minibus(),
            conventional: ConventionalParams::minibus(),
            strategy: StrategyParams::default(),
            init: HybridInit::default(),
            loop_kind: LoopKind::default(),
            loop_agreement: true,
        }
    }
}

/// Largest SOC change over the NEDC accepted as "balanced" (the paper's SOC is kept in balance;
/// the remaining difference is converted to fuel).
pub const SOC_BALANCE_TOLERANCE: f64 = 0.05;

/// Largest difference of the hybrid NEDC fuel between the two loops, percent.
pub const LOOP_AGREEMENT_PCT: f64 = 2.0;

/// Runs every design check on `case.loop_kind`, and the hybrid NEDC on the other loop too for
/// the loop agreement. The hybrid's fuel is charge-balanced on each loop ([`run_charge_balance`],
/// four runs). The runs are independent; they run on threads.
pub fn validate(case: &DesignCase) -> DesignReport {
    let nedc = DriveCycle::named("nedc_100").expect("nedc_100 is a named cycle");
    let kind = case.loop_kind;
    let ((hybrid, balance), (other_loop, (conventional, (top, (accel, (grade, climb30)))))) =
        std::thread::scope(|s| {
            let h = s.spawn(|| run_charge_balance(kind, case, &nedc));
            let o = s.spawn(|| {
                case.loop_agreement
                    .then(|| run_charge_balance(kind.other(), case, &nedc))
            });
            let rest = (
                run_conventional_cycle(&case.conventional, &nedc),
                (
                    top_speed_kmh(kind, &case.hybrid, &case.strategy, case.init),
                    (
                        accel_0_60_s(kind, &case.hybrid, &case.strategy, case.init),
                        (
                            gradeability_pct(kind, &case.hybrid, &case.strategy, case.init),
                            climb(kind, &case.hybrid, &case.strategy, case.init, 30.0),
                        ),
                    ),
                ),
            );
            (
                h.join().expect("hybrid NEDC runs panicked"),
                (o.join().expect("hybrid NEDC runs panicked"), rest),
            )
        });
    // The loop not run reports NaN.
    let other_fuel = other_loop
        .as_ref()
        .map_or(f64::NAN, |(_, b)| b.fuel_l_per_100km);
    let (direct_fuel, can_fuel) = match kind {
        LoopKind::Direct => (balance.fuel_l_per_100km, other_fuel),
        LoopKind::Can => (other_fuel, balance.fuel_l_per_100km),
    };
    let loop_diff = (can_fuel - direct_fuel) / direct_fuel * 100.0;
    let bus_load_pct_max = match kind {
        LoopKind::Can => hybrid.bus_load_max_pct,
        LoopKind::Direct => other_loop.as_ref().and_then(|(r, _)| r.bus_load_max_pct),
    }
    .unwrap_or(f64::NAN);
    let hybrid_fuel = balance.fuel_l_per_100km;
    let improvement =
        (conventional.fuel_l_per_100km - hybrid_fuel) / conventional.fuel_l_per_100km * 100.0;
    let accel_s = accel.unwrap_or(f64::NAN);
    let within = |ours: f64, paper: f64, pct: f64| (ours - paper).abs() <= paper * pct / 100.0;
    let mut checks = vec![
        Check {
            name: "top_speed".into(),
            target: ">= 100 km/h on a flat road".into(),
            paper: paper::TOP_SPEED_KMH,
            ours: top,
            pass: top >= 100.0,
        },
        Check {
            name: "accel_0_60".into(),
            target: "<= 25 s (paper 21 s; ours within 18-24 s)".into(),
            paper: paper::ACCEL_0_60_S,
            ours: accel_s,
            pass: (18.0..=24.0).contains(&accel_s),
        },
        Check {
            name: "gradeability".into(),
            target: ">= 30 % (start and hold a crawl)".into(),
            paper: paper::GRADEABILITY_PCT,
            ours: grade,
            pass: grade >= 30.0 && climb30.holds,
        },
        Check {
            name: "nedc_hybrid_fuel".into(),
            target: "within +-10 % of 10.54 l/100 km".into(),
            paper: paper::NEDC_HYBRID_L_100KM,
            ours: hybrid_fuel,
            pass: within(hybrid_fuel, paper::NEDC_HYBRID_L_100KM, 10.0),
        },
        Check {
            name: "nedc_conventional_fuel".into(),
            target: "within +-10 % of 15.93 l/100 km".into(),
            paper: paper::NEDC_CONVENTIONAL_L_100KM,
            ours: conventional.fuel_l_per_100km,
            pass: within(
                conventional.fuel_l_per_100km,
                paper::NEDC_CONVENTIONAL_L_100KM,
                10.0,
            ),
        },
        Check {
            name: "fuel_improvement".into(),
            target: ">= 20 % (paper 33.8 %)".into(),
            paper: paper::FUEL_IMPROVEMENT_PCT,
            ours: improvement,
            pass: improvement >= 20.0,
        },
        Check {
            name: "soc_balance".into(),
            target: format!(
                "|SOC end - start| <= {SOC_BALANCE_TOLERANCE}; fuel charge-balanced by runs that \
                 bracket zero net battery energy"
            ),
            paper: 0.0,
            ours: hybrid.soc_end - hybrid.soc_start,
            pass: (hybrid.soc_end - hybrid.soc_start).abs() <= SOC_BALANCE_TOLERANCE
                && !balance.extrapolated,
        },
        Check {
            name: "speed_trace".into(),
            target: "within +-2 km/h, +-1 s of the NEDC".into(),
            paper: 2.0,
            ours: hybrid.speed_trace_max_error_kmh,
            pass: hybrid.speed_trace_max_error_kmh <= 2.0,
        },
    ];
    if case.loop_agreement {
        checks.push(Check {
            name: "loop_agreement".into(),
            target: format!("hybrid NEDC fuel, CAN vs direct loop, within {LOOP_AGREEMENT_PCT} %"),
            paper: 0.0,
            ours: loop_diff,
            pass: loop_diff.abs() <= LOOP_AGREEMENT_PCT,
        });
    }
    let all_pass = checks.iter().all(|c| c.pass);
    DesignReport {
        loop_kind: kind,
        top_speed_kmh: top,
        accel_0_60_s: accel_s,
        gradeability_pct: grade,
        climb_30_pct: climb30,
        nedc_hybrid_l_per_100km: hybrid_fuel,
        nedc_conventional_l_per_100km: conventional.fuel_l_per_100km,
        nedc_hybrid_direct_l_per_100km: direct_fuel,
        nedc_hybrid_can_l_per_100km: can_fuel,
        loop_fuel_difference_pct: loop_diff,
        bus_load_pct_max,
        fuel_improvement_pct: improvement,
        nedc_soc_start: hybrid.soc_start,
        nedc_soc_end: hybrid.soc_end,
        battery_voltage_min_v: hybrid.battery_voltage_min_v,
        battery_voltage_max_v: hybrid.battery_voltage_max_v,
        battery_current_min_a: hybrid.battery_current_min_a,
        battery_current_max_a: hybrid.battery_current_max_a,
        nedc_distance_km: hybrid.distance_m / 1000.0,
        wheel_energy_positive_mj: hybrid.ledger.wheel_positive_j / 1e6,
        speed_trace_max_error_kmh: hybrid.speed_trace_max_error_kmh,
        nedc_hybrid: hybrid,
        nedc_charge_balance: balance,
        nedc_conventional: conventional,
        checks,
        all_pass,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(energy_mj: f64, fuel: f64) -> ChargeBalanceRun {
        ChargeBalanceRun {
            soc_start: 0.65,
            soc_end: 0.62,
            battery_net_energy_mj: energy_mj,
            distance_m: 10_000.0,
            fuel_raw_l_per_100km: fuel,
        }
    }

    #[test]
    fn the_charge_balance_is_the_lines_intercept() {
        // Runs on the line F = 13 - 1 E: zero net energy gives 13 l/100 km.
        let b = charge_balance_fit(
            vec![run(-0.5, 13.5), run(0.5, 12.5), run(1.5, 11.5)],
            0.835,
            42.8e6,
        );
        assert!((b.fuel_l_per_100km - 13.0).abs() < 1e-12, "{b:?}");
        assert!((b.fuel_per_battery_energy_l_100km_mj + 1.0).abs() < 1e-12);
        assert!(b.fit_residual_max_l_100km < 1e-12);
        assert!(!b.extrapolated);
        // 1 l/100 km per MJ over 10 km is 0.1 l (0.0835 kg) of fuel per MJ of battery energy,
        // 3.57 MJ of fuel per MJ: efficiency 0.28.
        let expected = 1e6 / (0.0835 * 42.8e6);
        assert!((b.fuel_to_battery_efficiency - expected).abs() < 1e-12);
    }

    #[test]
    fn a_run_off_the_line_shows_in_the_residual_and_one_sided_runs_are_flagged() {
        let b = charge_balance_fit(
            vec![run(0.5, 12.5), run(1.0, 12.1), run(1.5, 11.5)],
            0.835,
            42.8e6,
        );
        assert!(b.extrapolated, "every run drew the battery: {b:?}");
        assert!(b.fit_residual_max_l_100km > 0.05, "{b:?}");
        // Runs that do not differ in energy fit no line.
        let flat = charge_balance_fit(vec![run(0.5, 12.5), run(0.5, 12.6)], 0.835, 42.8e6);
        assert!(flat.fuel_l_per_100km.is_nan(), "{flat:?}");
    }
}
