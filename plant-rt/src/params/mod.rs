//! Parameter sets for the hybrid and the conventional minibus, read from TOML files
//! (`plant-rt/params/*.toml`). Every key is required and range-checked; errors name the file,
//! the line and column, the key and the allowed range, and a key no model reads is reported
//! before any other error (with the closest known key).

mod reader;

pub use reader::{closest, edit_distance, part_of_few, ParamError, ParamReader, Pos};

use crate::battery::BatteryParams;
use crate::engine::EngineParams;
use crate::gearbox::GearboxParams;
use crate::hv_bus::HvBusParams;
use crate::motor::MotorParams;
use crate::planetary::PlanetaryParams;
use crate::road_load::VehicleParams;

/// The embedded default hybrid parameter file (`plant-rt/params/minibus_hybrid.toml`).
pub const MINIBUS_HYBRID_TOML: &str = include_str!("../../params/minibus_hybrid.toml");
/// The embedded default conventional parameter file (`plant-rt/params/minibus_conventional.toml`).
pub const MINIBUS_CONVENTIONAL_TOML: &str = include_str!("../../params/minibus_conventional.toml");

/// Clutches and brakes of the hybrid drive (Fig. 8 of the paper: clutch on the sun side, brakes
/// on sun and ring).
#[derive(Clone, Debug, PartialEq)]
pub struct ShiftElementParams {
    /// Engine clutch capacity.
    pub clutch_capacity_nm: f64,
    /// Sun brake capacity.
    pub sun_brake_capacity_nm: f64,
    /// Ring brake capacity.
    pub ring_brake_capacity_nm: f64,
    /// Time for a clutch or brake to go from open to full capacity (and back).
    pub engage_time_s: f64,
    /// Maximum friction-brake torque at the wheels.
    pub friction_brake_max_nm: f64,
    /// Friction-brake lag ([`crate::friction_brake`]).
    pub friction_brake_time_constant_s: f64,
}

impl ShiftElementParams {
    /// Reads the `[shift_elements]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(ShiftElementParams {
            clutch_capacity_nm: r.f64("shift_elements", "clutch_capacity_nm", 10.0..=5000.0)?,
            sun_brake_capacity_nm: r.f64(
                "shift_elements",
                "sun_brake_capacity_nm",
                10.0..=5000.0,
            )?,
            ring_brake_capacity_nm: r.f64(
                "shift_elements",
                "ring_brake_capacity_nm",
                10.0..=10_000.0,
            )?,
            engage_time_s: r.f64("shift_elements", "engage_time_s", 0.001..=5.0)?,
            friction_brake_max_nm: r.f64(
                "shift_elements",
                "friction_brake_max_nm",
                100.0..=100_000.0,
            )?,
            friction_brake_time_constant_s: r.f64(
                "shift_elements",
                "friction_brake_time_constant_s",
                1e-3..=2.0,
            )?,
        })
    }

    /// Reads the `[shift_elements]` section of a conventional vehicle (no planetary brakes).
    pub fn read_clutch_only(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(ShiftElementParams {
            clutch_capacity_nm: r.f64("shift_elements", "clutch_capacity_nm", 10.0..=5000.0)?,
            sun_brake_capacity_nm: 0.0,
            ring_brake_capacity_nm: 0.0,
            engage_time_s: r.f64("shift_elements", "engage_time_s", 0.001..=5.0)?,
            friction_brake_max_nm: r.f64(
                "shift_elements",
                "friction_brake_max_nm",
                100.0..=100_000.0,
            )?,
            friction_brake_time_constant_s: r.f64(
                "shift_elements",
                "friction_brake_time_constant_s",
                1e-3..=2.0,
            )?,
        })
    }
}

/// Electrical loads on the traction battery besides the motor.
#[derive(Clone, Debug, PartialEq)]
pub struct AuxiliaryParams {
    /// Constant auxiliary load (DC/DC for the 12 V net, pumps), on the battery in the hybrid, on
    /// the engine shaft in the conventional minibus.
    pub power_w: f64,
}

impl AuxiliaryParams {
    /// Reads the `[auxiliary]` section.
    pub fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(AuxiliaryParams {
            power_w: r.f64("auxiliary", "power_w", 0.0..=20_000.0)?,
        })
    }
}

/// Everything the hybrid minibus plant needs.
#[derive(Clone, Debug, PartialEq)]
pub struct HybridParams {
    /// Chassis.
    pub vehicle: VehicleParams,
    /// Planetary set and motor reducer.
    pub planetary: PlanetaryParams,
    /// Three-speed gearbox and main reducer.
    pub gearbox: GearboxParams,
    /// Clutch and brakes.
    pub shift_elements: ShiftElementParams,
    /// Battery pack.
    pub battery: BatteryParams,
    /// Main contactor, precharge and DC link.
    pub hv_bus: HvBusParams,
    /// PM motor and controller.
    pub motor: MotorParams,
    /// Diesel engine.
    pub engine: EngineParams,
    /// Auxiliary loads.
    pub auxiliary: AuxiliaryParams,
}

impl HybridParams {
    /// Parses a hybrid parameter file; `file` names it in errors.
    pub fn from_toml(file: &str, text: &str) -> Result<Self, ParamError> {
        let mut r = ParamReader::parse(file, text)?;
        let p = Self::read(&mut r);
        r.finish(
            p,
            || ParamReader::keys_read_by(MINIBUS_HYBRID_TOML, Self::read),
            || {
                let keys =
                    ParamReader::keys_read_by(MINIBUS_CONVENTIONAL_TOML, ConventionalParams::read);
                (keys, "only the conventional minibus reads it: is this a conventional parameter file?")
            },
        )
    }

    /// Reads every section, stopping at the first error.
    fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(HybridParams {
            vehicle: VehicleParams::read(r)?,
            planetary: PlanetaryParams::read(r)?,
            gearbox: GearboxParams::read(r, 1..=6)?,
            shift_elements: ShiftElementParams::read(r)?,
            battery: BatteryParams::read(r)?,
            hv_bus: HvBusParams::read(r)?,
            motor: MotorParams::read(r)?,
            engine: EngineParams::read(r)?,
            auxiliary: AuxiliaryParams::read(r)?,
        })
    }

    /// The embedded default: the paper's minibus.
    pub fn minibus() -> Self {
        Self::from_toml("plant-rt/params/minibus_hybrid.toml", MINIBUS_HYBRID_TOML)
            .expect("the embedded hybrid parameter file is valid")
    }
}

/// Everything the conventional minibus plant needs.
#[derive(Clone, Debug, PartialEq)]
pub struct ConventionalParams {
    /// Chassis (the same as the hybrid's).
    pub vehicle: VehicleParams,
    /// Five-speed manual gearbox and main reducer.
    pub gearbox: GearboxParams,
    /// Diesel engine (the same as the hybrid's).
    pub engine: EngineParams,
    /// Clutch and brakes (clutch and friction brake used).
    pub shift_elements: ShiftElementParams,
    /// Auxiliary loads, on the engine.
    pub auxiliary: AuxiliaryParams,
    /// Clutch disc and gearbox input inertia.
    pub clutch_disc_inertia_kg_m2: f64,
}

impl ConventionalParams {
    /// Parses a conventional parameter file; `file` names it in errors.
    pub fn from_toml(file: &str, text: &str) -> Result<Self, ParamError> {
        let mut r = ParamReader::parse(file, text)?;
        let p = Self::read(&mut r);
        r.finish(
            p,
            || ParamReader::keys_read_by(MINIBUS_CONVENTIONAL_TOML, Self::read),
            || {
                let keys = ParamReader::keys_read_by(MINIBUS_HYBRID_TOML, HybridParams::read);
                (
                    keys,
                    "only the hybrid minibus reads it: is this a hybrid parameter file?",
                )
            },
        )
    }

    /// Reads every section, stopping at the first error.
    fn read(r: &mut ParamReader) -> Result<Self, ParamError> {
        Ok(ConventionalParams {
            vehicle: VehicleParams::read(r)?,
            gearbox: GearboxParams::read(r, 1..=8)?,
            engine: EngineParams::read(r)?,
            shift_elements: ShiftElementParams::read_clutch_only(r)?,
            auxiliary: AuxiliaryParams::read(r)?,
            clutch_disc_inertia_kg_m2: r.f64("gearbox", "input_inertia_kg_m2", 1e-4..=5.0)?,
        })
    }

    /// The embedded default: the same chassis and engine with a five-speed manual gearbox.
    pub fn minibus() -> Self {
        Self::from_toml(
            "plant-rt/params/minibus_conventional.toml",
            MINIBUS_CONVENTIONAL_TOML,
        )
        .expect("the embedded conventional parameter file is valid")
    }
}

#[cfg(test)]
mod tests;
