//! The scenario file: schema (TOML, `docs/scenarios.md`), validation and the validated model.
//!
//! [`load`] reads a file, parses it with serde (unknown keys and wrong types are errors with
//! their position), then validates every value (DBC names against [`Network::minibus`], windows,
//! ranges, which keys a fault or check kind takes) and collects every error it finds, each with
//! file, line, column and a hint. A [`Scenario`] that loads is complete: the vehicle parameters
//! are read and a CSV cycle is parsed.
//!
//! [`Network::minibus`]: io_adapters::dbc::Network::minibus

mod csv;
mod raw;
mod validate;

use std::fmt;
use std::path::{Path, PathBuf};

use plant_rt::params::{ConventionalParams, HybridParams};

pub use csv::parse_csv_cycle;

use crate::drive::Drive;

/// A position in a file, 1-based: the one definition, shared with the parameter files.
pub use plant_rt::params::Pos;

/// One error in a scenario (or a file it names), with where it is and what to do.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error, serde::Serialize)]
pub struct ScenarioError {
    /// The file, as given.
    pub file: String,
    /// Where.
    pub pos: Pos,
    /// What is wrong.
    pub message: String,
    /// What to do about it.
    pub hint: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}: {}",
            self.file, self.pos.line, self.pos.column, self.message
        )?;
        if !self.hint.is_empty() {
            write!(f, "\n  hint: {}", self.hint)?;
        }
        Ok(())
    }
}

/// Errors of one file, all of them.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub struct ScenarioErrors(pub Vec<ScenarioError>);

impl fmt::Display for ScenarioErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

/// How time advances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Clock {
    /// Virtual time, as fast as the CPU allows, bit-for-bit reproducible (the default).
    Lockstep,
    /// Wall-clock 1 kHz.
    Realtime,
}

/// Whether the bench emulates a device or a real one is on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceMode {
    /// The bench's emulation (the default).
    Emulated,
    /// A real device on a bench port.
    External,
}

/// `[devices]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Devices {
    /// Hybrid control unit.
    pub hcu: DeviceMode,
    /// Motor controller.
    pub mcu: DeviceMode,
    /// Battery management system.
    pub bms: DeviceMode,
    /// Engine control unit.
    pub ecu: DeviceMode,
}

/// `[initial]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Initial {
    /// State of charge, 0..1 (default 0.65).
    pub soc: f64,
    /// Battery temperature (default 25 degC).
    pub battery_temp_c: f64,
    /// Ambient temperature (default 25 degC).
    pub ambient_c: f64,
}

/// An end condition on a plant signal.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct EndCondition {
    /// Index into [`crate::checks::PLANT_SIGNALS`].
    pub signal: usize,
    /// End when the signal is at or above this.
    pub above: Option<f64>,
    /// End when the signal is at or below this.
    pub below: Option<f64>,
    /// Where its `signal` is in the file.
    #[serde(skip)]
    pub pos: Pos,
}

impl EndCondition {
    /// The run ends at `sample`: its signal at or above `above`, or at or below `below`.
    pub fn reached(&self, sample: &crate::checks::Sample) -> bool {
        let v = (crate::checks::PLANT_SIGNALS[self.signal].get)(sample);
        self.above.is_some_and(|a| v >= a) || self.below.is_some_and(|b| v <= b)
    }
}

/// `[end]`: the run stops at the first of `time_s`, the condition, and the end of the drive.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct End {
    /// End time.
    pub time_s: Option<f64>,
    /// End condition.
    pub condition: Option<EndCondition>,
}

/// A time window `[from_s, to_s)`; `to_s` None = to the end of the run.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Window {
    /// Start.
    pub from_s: f64,
    /// End (exclusive).
    pub to_s: Option<f64>,
}

impl Window {
    /// The whole run.
    pub const ALL: Window = Window {
        from_s: 0.0,
        to_s: None,
    };

    /// `t_s` lies inside.
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.from_s && self.to_s.is_none_or(|to| t_s < to)
    }
}

/// Fault kinds: CAN-level (need the CAN loop) and plant-side.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Frames are lost (all, `every` n-th, or with `probability`).
    Drop,
    /// Frames arrive `delay_ms` (+ up to `jitter_ms`) late.
    Delay,
    /// Payload bits flipped (with `probability`; `valid_checksum` re-seals the frame).
    Corrupt,
    /// Frames sent with a wrong DLC.
    Dlc,
    /// The payload stays at its last value.
    Freeze,
    /// Frames sent `count` extra times.
    Duplicate,
    /// Groups of `depth` frames delivered in reverse order.
    Reorder,
    /// A node or port sends nothing.
    Silence,
    /// A node or port goes bus-off (with or without automatic `recovery`).
    BusOff,
    /// A node floods the bus with identifier `id` every `period_ms` or at `load_pct`.
    Babble,
    /// The rolling counter misbehaves (`mode`).
    Counter,
    /// The checksum is wrong.
    Checksum,
    /// A signal is forced to `value`.
    SignalOverride,
    /// A plant sensor reads `value` too high.
    SensorOffset,
    /// A plant sensor is stuck at `value` (or at its value when the fault starts).
    SensorStuck,
    /// The motor winding or the battery pack is held at `temp_c`.
    OverTemperature,
    /// The main and precharge contactors stay open whatever the BMS tells them.
    ContactorOpen,
    /// The main contactor's contacts weld: once closed, they stay closed.
    ContactorWelded,
}

impl FaultKind {
    /// Every kind with its file name.
    pub const ALL: &'static [(&'static str, FaultKind)] = &[
        ("drop", FaultKind::Drop),
        ("delay", FaultKind::Delay),
        ("corrupt", FaultKind::Corrupt),
        ("dlc", FaultKind::Dlc),
        ("freeze", FaultKind::Freeze),
        ("duplicate", FaultKind::Duplicate),
        ("reorder", FaultKind::Reorder),
        ("silence", FaultKind::Silence),
        ("bus_off", FaultKind::BusOff),
        ("babble", FaultKind::Babble),
        ("counter", FaultKind::Counter),
        ("checksum", FaultKind::Checksum),
        ("signal_override", FaultKind::SignalOverride),
        ("sensor_offset", FaultKind::SensorOffset),
        ("sensor_stuck", FaultKind::SensorStuck),
        ("over_temperature", FaultKind::OverTemperature),
        ("contactor_open", FaultKind::ContactorOpen),
        ("contactor_welded", FaultKind::ContactorWelded),
    ];

    /// The name in the file.
    pub fn name(self) -> &'static str {
        FaultKind::ALL
            .iter()
            .find(|(_, k)| *k == self)
            .map_or("?", |(n, _)| n)
    }

    /// Acts on CAN frames (needs the CAN loop).
    pub fn is_can(self) -> bool {
        !matches!(
            self,
            FaultKind::SensorOffset
                | FaultKind::SensorStuck
                | FaultKind::OverTemperature
                | FaultKind::ContactorOpen
                | FaultKind::ContactorWelded
        )
    }

    /// Acts on the main contactor's contacts (needs the CAN loop, whose BMS drives it).
    pub fn is_contactor(self) -> bool {
        matches!(self, FaultKind::ContactorOpen | FaultKind::ContactorWelded)
    }

    /// Changes a sensed value (what the PLANT node sends to the BMS).
    pub fn is_sensor(self) -> bool {
        matches!(self, FaultKind::SensorOffset | FaultKind::SensorStuck)
    }
}

/// A plant sensor a fault can act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensor {
    /// Pack current sensing (what PLANT_PackSense.PackCurrentSensed carries).
    PackCurrent,
    /// Pack temperature sensing (PLANT_PackSense.PackTempSensed).
    PackTemp,
}

/// A component an over-temperature fault heats.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Component {
    /// Motor winding (the motor derates).
    Motor,
    /// Battery pack.
    Battery,
    /// The main contactor (with its precharge contactor).
    MainContactor,
}

/// What a fault acts on.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultTarget {
    /// A DBC message.
    Message(String),
    /// A DBC signal.
    Signal {
        /// Its message.
        message: String,
        /// The signal.
        signal: String,
    },
    /// A DBC node.
    Node(String),
    /// A bench port.
    Port(String),
    /// A plant sensor.
    Sensor(Sensor),
    /// A plant component.
    Component(Component),
}

/// One fault, validated. Parameters not used by its kind are None.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Fault {
    /// Kind.
    pub kind: FaultKind,
    /// When.
    pub window: Window,
    /// On what.
    pub target: FaultTarget,
    /// Probability per frame, 0..1 (drop, delay, corrupt, duplicate; default 1).
    pub probability: Option<f64>,
    /// Delay (delay).
    pub delay_ms: Option<f64>,
    /// DLC to send (dlc).
    pub dlc: Option<u8>,
    /// Extra copies (duplicate).
    pub count: Option<u32>,
    /// Reorder depth (reorder).
    pub depth: Option<u32>,
    /// Babble identifier (babble).
    pub id: Option<u32>,
    /// Babble period (babble).
    pub period_ms: Option<f64>,
    /// Counter mode: freeze, skip, reverse, random (counter).
    pub mode: Option<String>,
    /// Override value, sensor offset or stuck value.
    pub value: Option<f64>,
    /// Forced temperature (over_temperature).
    pub temp_c: Option<f64>,
    /// Drop every n-th frame of the target in the window (drop; 1 = all).
    pub every: Option<u32>,
    /// Extra delay, uniform in [0, jitter_ms] per frame (delay).
    pub jitter_ms: Option<f64>,
    /// Re-seal the checksum (and keep the counter) after flipping bits (corrupt).
    pub valid_checksum: Option<bool>,
    /// Bits flipped per frame, distinct (corrupt; default 1).
    pub bits: Option<u32>,
    /// The babbler's share of the bus, percent (babble, instead of `period_ms`).
    pub load_pct: Option<f64>,
    /// ISO 11898-1 automatic bus-off recovery (bus_off; default true). False: bus-off while
    /// the window is open, recovery when it closes.
    pub recovery: Option<bool>,
    /// Where it is in the file.
    #[serde(skip)]
    pub pos: Pos,
    /// Where its target is in the file (the value of `port = "..."` for a port): what an error
    /// about the target points at.
    #[serde(skip)]
    pub target_pos: Pos,
}

/// A signal a check reads.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SignalRef {
    /// A plant/strategy signal: index into [`crate::checks::PLANT_SIGNALS`].
    Plant(usize),
    /// A DBC signal (needs the CAN loop).
    Dbc {
        /// Message.
        message: String,
        /// Signal.
        signal: String,
    },
}

/// Check kinds with their parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CheckSpec {
    /// Battery current inside the limits the strategy is given (+ margin).
    BmsCurrentLimit {
        /// Allowed excess.
        margin_a: f64,
        /// Time the controller has to follow a falling limit: the current is judged against the
        /// largest limit of the last `reaction_ms` (0: the limit of the same tick).
        reaction_ms: f64,
    },
    /// The controller reaches its safe state within `within_ms` of each fault's start.
    SafeStateWithin {
        /// Deadline.
        within_ms: f64,
    },
    /// Speed within the tolerance band of the cycle.
    SpeedTrace {
        /// Speed tolerance.
        tolerance_kmh: f64,
        /// Time tolerance.
        time_tolerance_s: f64,
    },
    /// A signal stays within [min, max].
    SignalRange {
        /// The signal.
        signal: SignalRef,
        /// Lower bound.
        min: Option<f64>,
        /// Upper bound.
        max: Option<f64>,
    },
    /// SOC stays within [min, max].
    SocRange {
        /// Lower bound.
        min: Option<f64>,
        /// Upper bound.
        max: Option<f64>,
    },
    /// Fuel at most this, l/100 km.
    FuelMax {
        /// Bound.
        max_l_per_100km: f64,
        /// Convert the net battery energy to fuel.
        soc_corrected: bool,
        /// At this marginal fuel-to-battery efficiency (default
        /// [`crate::design_checks::SCENARIO_FUEL_TO_BATTERY_EFFICIENCY`]).
        fuel_to_battery_efficiency: f64,
    },
    /// At most `max` overruns.
    NoOverruns {
        /// Allowed overruns.
        max: f64,
    },
    /// A message's rate within [min_hz, max_hz].
    FrameRate {
        /// The message.
        message: String,
        /// Lower bound.
        min_hz: Option<f64>,
        /// Upper bound.
        max_hz: Option<f64>,
    },
    /// |jerk| at most this (100 ms mean accelerations).
    JerkMax {
        /// Bound.
        max_m_s3: f64,
    },
}

impl CheckSpec {
    /// Every kind name.
    pub const KINDS: &'static [&'static str] = &[
        "bms_current_limit",
        "safe_state_within",
        "speed_trace",
        "signal_range",
        "soc_range",
        "fuel_max",
        "no_overruns",
        "frame_rate",
        "jerk_max",
    ];

    /// The kind name.
    pub fn kind(&self) -> &'static str {
        match self {
            CheckSpec::BmsCurrentLimit { .. } => "bms_current_limit",
            CheckSpec::SafeStateWithin { .. } => "safe_state_within",
            CheckSpec::SpeedTrace { .. } => "speed_trace",
            CheckSpec::SignalRange { .. } => "signal_range",
            CheckSpec::SocRange { .. } => "soc_range",
            CheckSpec::FuelMax { .. } => "fuel_max",
            CheckSpec::NoOverruns { .. } => "no_overruns",
            CheckSpec::FrameRate { .. } => "frame_rate",
            CheckSpec::JerkMax { .. } => "jerk_max",
        }
    }

    /// Reads CAN frames or the controller's CAN state (needs the CAN loop).
    pub fn needs_can(&self) -> bool {
        matches!(
            self,
            CheckSpec::SafeStateWithin { .. }
                | CheckSpec::FrameRate { .. }
                | CheckSpec::SignalRange {
                    signal: SignalRef::Dbc { .. },
                    ..
                }
        )
    }
}

/// One check, validated.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Check {
    /// Unique name within the scenario.
    pub name: String,
    /// Kind and parameters.
    pub spec: CheckSpec,
    /// When it is evaluated (default: the whole run).
    pub window: Window,
    /// Only the final value counts (signal_range, soc_range).
    pub at_end: bool,
    /// Where it is in the file.
    #[serde(skip)]
    pub pos: Pos,
}

/// Where the vehicle parameters come from.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleSource {
    /// The embedded hybrid minibus (`plant-rt/params/minibus_hybrid.toml`).
    Minibus,
    /// The embedded conventional minibus (`plant-rt/params/minibus_conventional.toml`).
    MinibusConventional,
    /// A parameter file.
    File(PathBuf),
}

/// Which powertrain the scenario drives (`powertrain`, implied by the embedded vehicle names).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Powertrain {
    /// The hybrid minibus: plant, reference strategy and (on the CAN loop) the five CAN nodes.
    Hybrid,
    /// The conventional baseline (paper section 5.5): engine, clutch, five-speed manual gearbox
    /// and its shift control; no motor, no battery, no CAN nodes.
    Conventional,
}

/// A validated scenario, ready to run.
#[derive(Clone, Debug)]
pub struct Scenario {
    /// The file, as given.
    pub file: String,
    /// `name`.
    pub name: String,
    /// `description`.
    pub description: String,
    /// `vehicle`.
    pub vehicle: VehicleSource,
    /// The powertrain.
    pub powertrain: Powertrain,
    /// The hybrid vehicle parameters read from `vehicle` (a conventional scenario: the embedded
    /// hybrid minibus, not used; its parameters are [`Scenario::conventional`]).
    pub params: HybridParams,
    /// The conventional vehicle parameters (Some exactly when `powertrain` is conventional).
    pub conventional: Option<ConventionalParams>,
    /// `clock`.
    pub clock: Clock,
    /// `seed` (default 0) for probabilistic faults.
    pub seed: u64,
    /// `[devices]`.
    pub devices: Devices,
    /// Where `[devices]` is (for refusals).
    pub devices_pos: Pos,
    /// Where `clock` is.
    pub clock_pos: Pos,
    /// `[initial]`.
    pub initial: Initial,
    /// `[end]`.
    pub end: End,
    /// `[drive]`.
    pub drive: Drive,
    /// `[output] telemetry_period_ms` (default 100).
    pub telemetry_period_ms: u64,
    /// `[[fault]]`.
    pub faults: Vec<Fault>,
    /// `[[check]]`.
    pub checks: Vec<Check>,
}

/// The longest run a scenario may describe, s (24 h): a run keeps its can.log (about 40 bytes
/// a tick on the CAN loop: 3.5 GB for 24 h) and its telemetry rows in memory until it ends.
pub const MAX_RUN_S: f64 = 86_400.0;

/// The most telemetry rows a run keeps (about 0.4 kB each: 0.8 GB, reserved before the first
/// tick so that recording never reallocates): 55 h at the default 100 ms, 33 min at 1 ms.
pub const MAX_TELEMETRY_ROWS: u64 = 2_000_000;

impl Scenario {
    /// The run's length bound from `[end] time_s` and the drive (None = unbounded).
    pub fn max_duration_s(&self) -> Option<f64> {
        match (self.end.time_s, self.drive.duration_bound_s()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

/// Reads and validates a scenario file.
pub fn load(path: &Path) -> Result<Scenario, ScenarioErrors> {
    let file = path.display().to_string();
    let error = |pos, message, hint: &str| {
        ScenarioErrors(vec![ScenarioError {
            file: file.clone(),
            pos,
            message,
            hint: hint.into(),
        }])
    };
    let bytes = std::fs::read(path).map_err(|e| {
        error(
            Pos::START,
            format!("cannot read the scenario: {e}"),
            "check the path",
        )
    })?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let bad = e.as_bytes()[valid.len()];
        // The prefix is valid UTF-8: its lines and characters give the bad byte's position.
        let prefix = std::str::from_utf8(valid).unwrap_or_default();
        let line_start = prefix.rfind('\n').map_or(0, |i| i + 1);
        let pos = Pos {
            line: prefix.matches('\n').count() + 1,
            column: prefix[line_start..].chars().count() + 1,
        };
        error(
            pos,
            format!("the scenario is not UTF-8 text: byte 0x{bad:02X}"),
            "a scenario is a TOML file, which is UTF-8 text",
        )
    })?;
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    parse(&file, &text, &dir)
}

/// Parses and validates scenario text; `file` names it in errors, `dir` resolves relative paths
/// (the vehicle file and a CSV cycle).
pub fn parse(file: &str, text: &str, dir: &Path) -> Result<Scenario, ScenarioErrors> {
    validate::parse(file, text, dir)
}

/// The scenario files in `path`: the file itself, or every `*.toml` in a directory (sorted).
pub fn collect_files(path: &Path) -> std::io::Result<Vec<PathBuf>> {
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        Ok(files)
    } else {
        Ok(vec![path.to_path_buf()])
    }
}

#[cfg(test)]
mod tests;
