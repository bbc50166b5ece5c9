//! Stepped gearbox with a timed, torque-interrupting shift, and the main reducer
//! (Table 1: three-speed 1.26 / 0.352 / 0.26, main reducer 4.88; ratios are input over output
//! speed).
//!
//! A shift opens the gear (torque interruption), waits for the selector travel, then engages the
//! new gear through a synchroniser: a friction element of limited capacity that brings input and
//! output to the new ratio's speeds before it locks. No torque passes while in neutral.

use crate::params::{ParamError, ParamReader};

/// Gearbox and main reducer parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct GearboxParams {
    /// Ratios (input speed / output speed), gear 1 first.
    pub ratios: Vec<f64>,
    /// Mesh efficiency of each gear.
    pub efficiencies: Vec<f64>,
    /// Main reducer ratio, Table 1: 4.88.
    pub main_reducer_ratio: f64,
    /// Main reducer and differential efficiency.
    pub main_reducer_efficiency: f64,
    /// Time in neutral during a shift (selector travel).
    pub shift_neutral_s: f64,
    /// Synchroniser capacity, at the gearbox input.
    pub synchronizer_capacity_nm: f64,
    /// Propeller shaft, gearbox output and differential, reflected to... the propeller shaft.
    pub output_inertia_kg_m2: f64,
}

impl GearboxParams {
    /// Reads the `[gearbox]` section.
    pub fn read(
        r: &mut ParamReader,
        gears: std::ops::RangeInclusive<usize>,
    ) -> Result<Self, ParamError> {
        let ratios = r.f64_array("gearbox", "ratios", gears.clone(), 0.05..=20.0)?;
        let efficiencies = r.f64_array("gearbox", "efficiencies", gears, 0.5..=1.0)?;
        if ratios.len() != efficiencies.len() {
            return Err(r.inconsistent(
                "gearbox.ratios and gearbox.efficiencies must have the same length",
            ));
        }
        Ok(GearboxParams {
            ratios,
            efficiencies,
            main_reducer_ratio: r.f64("gearbox", "main_reducer_ratio", 1.0..=15.0)?,
            main_reducer_efficiency: r.f64("gearbox", "main_reducer_efficiency", 0.5..=1.0)?,
            shift_neutral_s: r.f64("gearbox", "shift_neutral_s", 0.0..=5.0)?,
            synchronizer_capacity_nm: r.f64(
                "gearbox",
                "synchronizer_capacity_nm",
                1.0..=10_000.0,
            )?,
            output_inertia_kg_m2: r.f64("gearbox", "output_inertia_kg_m2", 0.0..=10.0)?,
        })
    }

    /// Number of gears.
    pub fn gears(&self) -> u8 {
        self.ratios.len() as u8
    }

    /// Overall ratio gearbox input speed / wheel speed in `gear` (1-based): ratio x main reducer.
    pub fn overall_ratio(&self, gear: u8) -> f64 {
        self.ratios[usize::from(gear) - 1] * self.main_reducer_ratio
    }

    /// Overall efficiency in `gear`: gear mesh times main reducer.
    pub fn overall_efficiency(&self, gear: u8) -> f64 {
        self.efficiencies[usize::from(gear) - 1] * self.main_reducer_efficiency
    }
}

/// Where the gearbox is in a shift.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ShiftPhase {
    /// A gear is engaged and locked (or neutral is selected and nothing is engaged).
    Steady,
    /// Out of gear, the selector travels.
    Neutral,
    /// The synchroniser slips the new gear up to speed.
    Synchronizing,
}

/// Gearbox state.
#[derive(Clone, Debug)]
pub struct Gearbox {
    params: GearboxParams,
    /// The gear that is (or is being) engaged; 0 = neutral.
    gear: u8,
    phase: ShiftPhase,
    neutral_left_s: f64,
}

/// What the gearbox asks of the driveline row this step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GearRow {
    /// Gear whose ratio the row must carry (0 = neutral: row open).
    pub gear: u8,
    /// The row transmits torque.
    pub engaged: bool,
    /// Capacity: the synchroniser's while synchronizing, effectively rigid once in gear.
    pub capacity_nm: f64,
}

/// Capacity used for an engaged, locked gear: far above anything the drivetrain can apply.
pub const LOCKED_GEAR_CAPACITY_NM: f64 = 1e7;

impl Gearbox {
    /// A gearbox in `gear` (0 = neutral), steady.
    pub fn new(params: GearboxParams, gear: u8) -> Self {
        let gear = gear.min(params.gears());
        Gearbox {
            params,
            gear,
            phase: ShiftPhase::Steady,
            neutral_left_s: 0.0,
        }
    }

    /// Parameters.
    pub fn params(&self) -> &GearboxParams {
        &self.params
    }

    /// The gear engaged or being engaged (0 = neutral).
    pub fn gear(&self) -> u8 {
        self.gear
    }

    /// Shift phase.
    pub fn phase(&self) -> ShiftPhase {
        self.phase
    }

    /// True when a gear is engaged and locked.
    pub fn in_gear(&self) -> bool {
        self.gear != 0 && self.phase == ShiftPhase::Steady
    }

    /// Called by the plant when the synchroniser locked.
    pub fn synchronized(&mut self) {
        if self.phase == ShiftPhase::Synchronizing {
            self.phase = ShiftPhase::Steady;
        }
    }

    /// Advances the shift sequence toward `requested` (0 = neutral; out-of-range requests are
    /// ignored) and says what the driveline row must do.
    pub fn step(&mut self, requested: u8, dt_s: f64) -> GearRow {
        if requested <= self.params.gears()
            && requested != self.gear
            && self.phase != ShiftPhase::Neutral
        {
            self.gear = requested;
            self.phase = ShiftPhase::Neutral;
            self.neutral_left_s = self.params.shift_neutral_s;
        }
        if self.phase == ShiftPhase::Neutral {
            self.neutral_left_s -= dt_s;
            if self.neutral_left_s <= 0.0 {
                self.phase = if self.gear == 0 {
                    ShiftPhase::Steady
                } else {
                    ShiftPhase::Synchronizing
                };
            }
        }
        match (self.gear, self.phase) {
            (0, _) | (_, ShiftPhase::Neutral) => GearRow {
                gear: self.gear,
                engaged: false,
                capacity_nm: 0.0,
            },
            (_, ShiftPhase::Synchronizing) => GearRow {
                gear: self.gear,
                engaged: true,
                capacity_nm: self.params.synchronizer_capacity_nm,
            },
            (_, ShiftPhase::Steady) => GearRow {
                gear: self.gear,
                engaged: true,
                capacity_nm: LOCKED_GEAR_CAPACITY_NM,
            },
        }
    }
}
