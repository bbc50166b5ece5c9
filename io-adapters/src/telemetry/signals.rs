//! The telemetry signal list, defined once.
//!
//! Each row of the `signals!` table below is one signal: its field name in [`TelemetrySample`],
//! its unit, a description and the expression that computes it from [`TelemetryInputs`]. The
//! macro generates the `#[repr(C)]` sample, the [`SIGNALS`] table (name, unit, accessor) that the
//! CSV and MDF4 loggers iterate, and the pure [`fill_sample`] function. A new signal is one new row.

use iceoryx2::prelude::ZeroCopySend;
use plant_rt::driveline::RowState;
use plant_rt::driver::Pedals;
use plant_rt::engine::EngineState;
use plant_rt::hv_bus::MainContactor;
use plant_rt::hybrid::HybridSensors;
// The same conversions as the scenario runner's telemetry.csv, so that both print the same values.
use plant_rt::units::{m_s_to_kmh, rad_s_to_rpm};

use crate::hcu::strategy::{Mode, StrategyOutputs};

/// Timing of the tick that publishes the sample, as the publishing task measured it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickTiming {
    /// Wake-up latency of the tick, us (NaN in lockstep, where nothing sleeps).
    pub wake_latency_us: f64,
    /// Execution time, us (of the previous tick: this tick is not over when it publishes).
    pub exec_time_us: f64,
    /// Overruns counted so far in the run.
    pub overruns: u64,
}

impl Default for TickTiming {
    fn default() -> Self {
        TickTiming {
            wake_latency_us: f64::NAN,
            exec_time_us: f64::NAN,
            overruns: 0,
        }
    }
}

/// The BMS's view of the battery, when a BMS (emulated or real) takes part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BmsView {
    /// The BMS's SOC estimate, 0..1.
    pub soc_estimate: f64,
    /// Discharge current limit the BMS publishes, A.
    pub dcl_a: f64,
    /// Charge current limit the BMS publishes, A.
    pub ccl_a: f64,
}

/// Everything one telemetry sample is computed from (borrowed, nothing copied but scalars).
#[derive(Clone, Copy, Debug)]
pub struct TelemetryInputs<'a> {
    /// Sequence number of the sample (the tick number).
    pub seq: u64,
    /// Wall time of the sample, ns since the Unix epoch (0 when unknown).
    pub wall_ns: u64,
    /// The plant's signals.
    pub sensors: &'a HybridSensors,
    /// The strategy's last decision.
    pub strategy: &'a StrategyOutputs,
    /// The strategy's mode.
    pub mode: Mode,
    /// The driver's pedals.
    pub pedals: Pedals,
    /// The drive cycle's target speed now, m/s (NaN without a cycle).
    pub cycle_target_m_s: f64,
    /// The BMS, if one takes part (else its signals are NaN).
    pub bms: Option<BmsView>,
    /// Battery current limits the strategy obeys when there is no BMS node (the direct loop's: the
    /// BMS tables at the plant's true SOC and temperature).
    pub direct_loop_limits_a: (f64, f64),
    /// Wheel radius of the vehicle, m (wheel force = wheel torque / radius).
    pub wheel_radius_m: f64,
    /// Tick timing.
    pub timing: TickTiming,
}

/// Numeric code of a [`Mode`] (the `mode` signal): the declaration order, from 0.
pub fn mode_code(mode: Mode) -> f64 {
    match mode {
        Mode::Electric => 0.0,
        Mode::EngineStart => 1.0,
        Mode::Couple => 2.0,
        Mode::Hybrid => 3.0,
        Mode::RingSync => 4.0,
        Mode::EngineOnly => 5.0,
        Mode::Decouple => 6.0,
        Mode::ClimbLaunch => 7.0,
    }
}

/// Numeric code of a clutch or brake state: 0 open, 1 slipping, 2 locked.
pub fn row_state_code(s: RowState) -> f64 {
    match s {
        RowState::Open => 0.0,
        RowState::Slipping => 1.0,
        RowState::Locked => 2.0,
    }
}

/// Numeric code of the main contactor: 0 open, 1 precharge, 2 closed; NaN for a plant without
/// a high-voltage bus (the conventional minibus, whose DC-link voltage is NaN).
pub fn main_contactor_code(s: &HybridSensors) -> f64 {
    if s.hv_link_voltage_v.is_nan() {
        return f64::NAN;
    }
    match s.main_contactor {
        MainContactor::Open => 0.0,
        MainContactor::Precharge => 1.0,
        MainContactor::Closed => 2.0,
    }
}

/// Numeric code of the engine state: 0 stopped, 1 cranking, 2 running.
pub fn engine_state_code(s: EngineState) -> f64 {
    match s {
        EngineState::Stopped => 0.0,
        EngineState::Cranking => 1.0,
        EngineState::Running => 2.0,
    }
}

/// One telemetry signal: what the loggers need to know about a field of [`TelemetrySample`].
#[derive(Clone, Copy, Debug)]
pub struct Signal {
    /// Field and channel name.
    pub name: &'static str,
    /// Unit ("" for codes and ratios).
    pub unit: &'static str,
    /// One-line description (codes explained).
    pub description: &'static str,
    /// Reads the signal from a sample.
    pub get: fn(&TelemetrySample) -> f64,
}

macro_rules! signals {
    ($( $(#[$doc:meta])* $name:ident [$unit:literal] $desc:literal = |$i:ident| $expr:expr; )*) => {
        /// One telemetry sample: one per tick on `minibus/telemetry`. Fixed layout
        /// (`#[repr(C)]`, all `f64` after the three header fields) so that any process can read
        /// it from shared memory.
        #[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend)]
        #[repr(C)]
        pub struct TelemetrySample {
            /// Sequence number (the tick number); a subscriber counts loss from gaps.
            pub seq: u64,
            /// Wall time, ns since the Unix epoch (0 when unknown).
            pub wall_ns: u64,
            /// Simulated time, s.
            pub t_s: f64,
            $( $(#[$doc])* pub $name: f64, )*
        }

        /// Every signal of [`TelemetrySample`] after the header (`seq`, `wall_ns`, `t_s`), in
        /// field order.
        pub const SIGNALS: &[Signal] = &[
            $( Signal { name: stringify!($name), unit: $unit, description: $desc,
                        get: |s: &TelemetrySample| s.$name }, )*
        ];

        /// Computes a sample from its inputs: a pure function, no allocation.
        pub fn fill_sample(inputs: &TelemetryInputs<'_>) -> TelemetrySample {
            TelemetrySample {
                seq: inputs.seq,
                wall_ns: inputs.wall_ns,
                t_s: inputs.sensors.t_s,
                $( $name: { let $i = inputs; $expr }, )*
            }
        }

        impl Default for TelemetrySample {
            fn default() -> Self {
                TelemetrySample { seq: 0, wall_ns: 0, t_s: 0.0, $( $name: f64::NAN, )* }
            }
        }
    };
}

signals! {
    /// Vehicle speed.
    vehicle_speed_kmh ["km/h"] "vehicle speed" = |i| m_s_to_kmh(i.sensors.vehicle_speed_m_s);
    /// Drive-cycle target speed.
    target_speed_kmh ["km/h"] "drive-cycle target speed (NaN without a cycle)" =
        |i| m_s_to_kmh(i.cycle_target_m_s);
    /// Longitudinal acceleration.
    acceleration_m_s2 ["m/s^2"] "longitudinal acceleration" = |i| i.sensors.acceleration_m_s2;
    /// Distance travelled.
    distance_m ["m"] "distance travelled" = |i| i.sensors.distance_m;
    /// Accelerator pedal.
    accelerator_pedal ["1"] "accelerator pedal 0..1" = |i| i.pedals.accelerator;
    /// Brake pedal.
    brake_pedal ["1"] "brake pedal 0..1" = |i| i.pedals.brake;
    /// Strategy mode code.
    mode [""] "mode: 0 electric, 1 engine start, 2 couple, 3 hybrid, 4 ring sync, 5 engine only, 6 decouple, 7 climb launch" =
        |i| mode_code(i.mode);
    /// Gear engaged or being engaged.
    gear [""] "gear: 0 neutral, 1 = 1.26, 2 = 0.352, 3 = 0.26" = |i| f64::from(i.sensors.gear);
    /// A gear is engaged and locked.
    in_gear [""] "1 when a gear is engaged and locked" = |i| f64::from(u8::from(i.sensors.in_gear));
    /// Clutch state code.
    clutch_state [""] "clutch: 0 open, 1 slipping, 2 locked" = |i| row_state_code(i.sensors.clutch);
    /// Sun brake state code.
    sun_brake_state [""] "sun brake: 0 open, 1 slipping, 2 locked" =
        |i| row_state_code(i.sensors.sun_brake);
    /// Ring brake state code.
    ring_brake_state [""] "ring brake: 0 open, 1 slipping, 2 locked" =
        |i| row_state_code(i.sensors.ring_brake);
    /// Engine state code.
    engine_state [""] "engine: 0 stopped, 1 cranking, 2 running" =
        |i| engine_state_code(i.sensors.engine_state);
    /// Engine speed.
    engine_speed_rpm ["rpm"] "engine speed" = |i| rad_s_to_rpm(i.sensors.engine_speed_rad_s);
    /// Engine brake torque.
    engine_torque_nm ["Nm"] "engine brake torque" = |i| i.sensors.engine_torque_nm;
    /// Fuel rate.
    fuel_rate_g_s ["g/s"] "engine fuel rate" = |i| i.sensors.fuel_rate_kg_s * 1e3;
    /// Motor shaft speed.
    motor_speed_rpm ["rpm"] "motor shaft speed" = |i| rad_s_to_rpm(i.sensors.motor_speed_rad_s);
    /// Motor shaft torque.
    motor_torque_nm ["Nm"] "motor shaft torque" = |i| i.sensors.motor_torque_nm;
    /// Motor torque command from the strategy.
    motor_torque_cmd_nm ["Nm"] "motor torque command" = |i| i.strategy.command.motor_torque_nm;
    /// Motor DC power.
    motor_dc_power_kw ["kW"] "motor DC power (positive motoring)" =
        |i| i.sensors.motor_dc_power_w * 1e-3;
    /// Motor DC current.
    motor_dc_current_a ["A"] "motor DC current (DC power over DC-link voltage)" =
        |i| i.sensors.motor_dc_power_w / i.sensors.hv_link_voltage_v.max(1.0);
    /// Motor winding temperature.
    motor_winding_temp_c ["degC"] "motor winding temperature" = |i| i.sensors.motor_winding_temp_c;
    /// Battery terminal voltage.
    battery_voltage_v ["V"] "battery terminal voltage" = |i| i.sensors.battery_voltage_v;
    /// DC-link voltage.
    hv_link_voltage_v ["V"] "DC-link voltage at the inverter (the battery's with the main contactor closed)" =
        |i| i.sensors.hv_link_voltage_v;
    /// Main contactor code.
    main_contactor [""] "main contactor: 0 open, 1 precharge, 2 closed" =
        |i| main_contactor_code(i.sensors);
    /// Battery current.
    battery_current_a ["A"] "battery current (positive discharging)" = |i| i.sensors.battery_current_a;
    /// Battery SOC (plant truth).
    battery_soc ["1"] "battery state of charge, plant truth, 0..1" = |i| i.sensors.battery_soc;
    /// Battery SOC (BMS estimate).
    bms_soc_estimate ["1"] "battery state of charge, BMS estimate, 0..1 (NaN without a BMS)" =
        |i| i.bms.map_or(f64::NAN, |b| b.soc_estimate);
    /// Battery temperature.
    battery_temp_c ["degC"] "battery temperature" = |i| i.sensors.battery_temp_c;
    /// Discharge current limit.
    discharge_limit_a ["A"] "discharge current limit obeyed (BMS node, else the BMS tables at the true SOC)" =
        |i| i.bms.map_or(i.direct_loop_limits_a.0, |b| b.dcl_a);
    /// Charge current limit.
    charge_limit_a ["A"] "charge current limit obeyed (BMS node, else the BMS tables at the true SOC)" =
        |i| i.bms.map_or(i.direct_loop_limits_a.1, |b| b.ccl_a);
    /// Wheel force.
    wheel_force_n ["N"] "driveline force at the wheels (after gear losses)" =
        |i| i.sensors.wheel_drive_torque_nm / i.wheel_radius_m;
    /// Wheel force the driver asked for.
    demanded_force_n ["N"] "wheel force the driver asked for" = |i| i.strategy.demanded_force_n;
    /// Friction brake torque.
    friction_brake_nm ["Nm"] "friction brake torque at the wheels" = |i| i.sensors.friction_brake_nm;
    /// Road grade.
    grade_pct ["%"] "road grade" = |i| i.sensors.grade_pct;
    /// Tick wake-up latency.
    wake_latency_us ["us"] "tick wake-up latency (NaN in lockstep)" = |i| i.timing.wake_latency_us;
    /// Tick execution time.
    exec_time_us ["us"] "execution time of the previous tick" = |i| i.timing.exec_time_us;
    /// Overruns so far.
    overruns [""] "overruns counted so far" = |i| i.timing.overruns as f64;
}
