//! Energy bookkeeping: where the fuel and battery energy went. Every mechanical term is a torque
//! times the mid-step speed of its shaft, which makes the balance close to round-off with the
//! driveline's integration scheme (docs/model.md, "Energy bookkeeping").

use crate::driveline::{StepWork, ROWS};

/// Energy totals of a run, joules unless named otherwise.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct EnergyLedger {
    /// Fuel burnt.
    pub fuel_kg: f64,
    /// Fuel energy (mass x lower heating value).
    pub fuel_j: f64,
    /// Chemical energy drawn from the battery, integral of e(k) i dt (negative when charged).
    pub battery_chemical_j: f64,
    /// DC power asked of the battery but not delivered (demand above e^2 / 4r), or, with the main
    /// contactor not closed, asked of the DC link beyond what its capacitor held
    /// ([`crate::hv_bus`]).
    pub battery_shortfall_j: f64,
    /// Energy the 12 V battery gave the auxiliaries and the starter while the main contactor was
    /// not closed ([`crate::hv_bus`]).
    pub low_voltage_battery_j: f64,
    /// Engine: fuel (and starter) energy not delivered at the crankshaft.
    pub engine_loss_j: f64,
    /// Battery ohmic heat, i^2 r.
    pub battery_loss_j: f64,
    /// Motor and controller losses.
    pub motor_loss_j: f64,
    /// Auxiliary loads.
    pub auxiliary_j: f64,
    /// Energy the pack delivered to charge the DC link, through the precharge resistor or, closed
    /// onto a link not at its voltage, as inrush: the link capacitor's charge and the resistor's
    /// heat ([`crate::hv_bus`]); less what the link gave the inverter with the contactor not
    /// closed.
    pub link_charge_j: f64,
    /// Gear meshes, motor reducer and bearing drag.
    pub driveline_loss_j: f64,
    /// Slip in clutch, brakes, synchroniser and engine hold.
    pub shift_element_loss_j: f64,
    /// Kinetic energy lost when clutches, brakes or gears lock up (inelastic impact).
    pub lockup_loss_j: f64,
    /// Aerodynamic drag.
    pub aero_j: f64,
    /// Rolling resistance.
    pub rolling_j: f64,
    /// Grade (potential energy gained).
    pub grade_j: f64,
    /// Heat in the friction brakes.
    pub friction_brake_j: f64,
    /// Kinetic energy gained by the vehicle and every rotating part.
    pub kinetic_j: f64,
    /// Tractive energy delivered at the wheels by the driveline (positive part).
    pub wheel_positive_j: f64,
    /// Energy returned from the wheels into the driveline (braking, coasting).
    pub wheel_negative_j: f64,
}

/// What the road and the driveline did in one step, for [`EnergyLedger::book_chassis`].
#[derive(Clone, Copy, Debug)]
pub struct ChassisStep<'a> {
    /// The driveline solver's work report.
    pub work: &'a StepWork,
    /// The row that carries rolling resistance and the friction brake.
    pub wheel_hold_row: usize,
    /// Rolling-resistance share of that row's capacity, Nm at the wheel.
    pub rolling_nm: f64,
    /// Friction-brake share of that row's capacity, Nm at the wheel.
    pub brake_nm: f64,
    /// Aerodynamic drag work this step.
    pub aero_j: f64,
    /// Grade work this step.
    pub grade_j: f64,
    /// Kinetic energy gained this step.
    pub kinetic_gain_j: f64,
    /// Driveline work at the wheels this step (positive = traction).
    pub wheel_drive_j: f64,
}

impl EnergyLedger {
    /// Books the engine: fuel burnt, and the fuel and starter energy not delivered at the
    /// crankshaft (`shaft_j` is the brake torque times the mid-step speed).
    pub fn book_engine(&mut self, fuel_kg: f64, fuel_lhv_j_kg: f64, starter_j: f64, shaft_j: f64) {
        let fuel_j = fuel_kg * fuel_lhv_j_kg;
        self.fuel_kg += fuel_kg;
        self.fuel_j += fuel_j;
        self.engine_loss_j += fuel_j + starter_j - shaft_j;
    }

    /// Books the road loads and the driveline's friction rows: the wheel hold's slip work split
    /// between rolling resistance and friction brake by their shares of its capacity; every other
    /// friction row's slip work as shift-element loss; lock-up loss and kinetic energy.
    #[inline]
    pub fn book_chassis(&mut self, c: ChassisStep<'_>) {
        self.aero_j += c.aero_j;
        self.grade_j += c.grade_j;
        let hold_j = -c.work.friction_j[c.wheel_hold_row];
        let hold_cap = c.rolling_nm + c.brake_nm;
        if hold_cap > 0.0 {
            self.rolling_j += hold_j * c.rolling_nm / hold_cap;
            self.friction_brake_j += hold_j * c.brake_nm / hold_cap;
        }
        let others: f64 = (0..ROWS)
            .filter(|&r| r != c.wheel_hold_row)
            .map(|r| c.work.friction_j[r])
            .sum();
        self.shift_element_loss_j -= others;
        self.lockup_loss_j += c.work.lockup_loss_j;
        self.kinetic_j += c.kinetic_gain_j;
        if c.wheel_drive_j > 0.0 {
            self.wheel_positive_j += c.wheel_drive_j;
        } else {
            self.wheel_negative_j -= c.wheel_drive_j;
        }
    }

    /// Energy supplied: fuel plus battery chemical energy (plus any shortfall, booked so that the
    /// balance stays exact when the battery could not deliver), plus what the 12 V battery gave
    /// while the main contactor was not closed.
    pub fn supplied_j(&self) -> f64 {
        self.fuel_j
            + self.battery_chemical_j
            + self.battery_shortfall_j
            + self.low_voltage_battery_j
    }

    /// Energy accounted for: every loss, the road loads and the kinetic energy gained.
    pub fn accounted_j(&self) -> f64 {
        self.engine_loss_j
            + self.battery_loss_j
            + self.motor_loss_j
            + self.auxiliary_j
            + self.link_charge_j
            + self.driveline_loss_j
            + self.shift_element_loss_j
            + self.lockup_loss_j
            + self.aero_j
            + self.rolling_j
            + self.grade_j
            + self.friction_brake_j
            + self.kinetic_j
    }

    /// Supplied minus accounted energy, joules (zero when the bookkeeping closes).
    pub fn imbalance_j(&self) -> f64 {
        self.supplied_j() - self.accounted_j()
    }

    /// Every energy flow booked, in absolute value: the scale on which round-off in the
    /// balance should be judged when fuel and battery are not the large terms (a vehicle braking
    /// its own kinetic energy away, say).
    pub fn throughput_j(&self) -> f64 {
        [
            self.fuel_j,
            self.battery_chemical_j,
            self.battery_shortfall_j,
            self.low_voltage_battery_j,
            self.engine_loss_j,
            self.battery_loss_j,
            self.motor_loss_j,
            self.auxiliary_j,
            self.link_charge_j,
            self.driveline_loss_j,
            self.shift_element_loss_j,
            self.lockup_loss_j,
            self.aero_j,
            self.rolling_j,
            self.grade_j,
            self.friction_brake_j,
            self.kinetic_j,
        ]
        .iter()
        .map(|x| x.abs())
        .sum()
    }

    /// Relative closure error |supplied - accounted| / supplied-scale.
    pub fn closure_error(&self) -> f64 {
        let scale = self.fuel_j.abs() + self.battery_chemical_j.abs() + 1.0;
        (self.supplied_j() - self.accounted_j()).abs() / scale
    }
}
