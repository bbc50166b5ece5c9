//! The emulated battery management system (BMS) of the 300 V 15 Ah NiMH pack (25 x 12 V modules)
//! as a CAN node.
//!
//! The BMS senses the pack **only** through `PLANT_PackSense` (0x202: voltage, current, one
//! temperature, and the DC-link voltage beyond the contactor) and sends `BMS_Limits` (0x100,
//! 20 ms), `BMS_State` (0x1A0, 100 ms), both with a rolling counter and checksum, and
//! `BMS_Cells` (0x310, 100 ms).
//!
//! Behaviour (numbers are the [`BmsParams`] defaults):
//!
//! - **SOC estimate**: its own, by coulomb counting of the sensed current,
//!   `soc -= i dt / (3600 Q)` (paper section 4.3, Q = 15 Ah), integrated over each step while the
//!   sensing is fresh. A sensor offset therefore drifts the estimate away from the plant's truth.
//!   The start value is [`BmsParams::initial_soc`] or, when `None`, an open-circuit-voltage look-up
//!   of the first sensed voltage: the smallest SOC on a 0.001 grid where
//!   `n x plant_rt::battery::module_emf_v(soc)` reaches it (the pack is assumed at rest; the
//!   curve is flat between SOC 0.6 and 0.8, where the look-up is coarse).
//! - **Precharge** (stop 23): Open until the first step, then Precharge. The BMS closes the
//!   contactor when the DC-link voltage it senses (`PLANT_PackSense.LinkVoltageSensed`, the
//!   plant's `hv_link_voltage_v`) is at least [`BmsParams::precharge_link_fraction`] (95 %) of the
//!   sensed pack voltage, after at least [`BmsParams::precharge_min_ms`] (100 ms), with fresh
//!   sensing and a pack above its critical under-voltage. With the bench's 50 ohm x 1 mF that is
//!   about 150 ms. Not reached within [`BmsParams::precharge_timeout_ms`] (1 s): precharge
//!   failure, the contactor state is Fault and `BmsFaultPrecharge` is set. While not Closed both
//!   limits are 0.
//! - **Contactor protection** (stop 23): a critical fault trips the BMS: over-current still there
//!   [`BmsParams::over_current_open_ms`] (500 ms, counted as the flag) after
//!   `BmsFaultOverCurrent` was set (1 s over DCL/CCL + 20 A in all), the pack above 65 degC for 1 s, above 425 V or below 225 V for
//!   200 ms, or the sensing lost beyond its timeout and grace time (300 ms: the BMS cannot watch
//!   its cells). On the trip both limits go to 0 (the HCU is asked to take the current away);
//!   the contactor opens once the sensed current is at most [`BmsParams::break_current_a`]
//!   (20 A: a contactor broken under load arcs, wears and may weld) and at the latest
//!   [`BmsParams::open_emergency_ms`] (300 ms) after the trip, whatever the current (also when it
//!   cannot be sensed). A trip in the precharge opens at once (the resistor limits the current).
//!   The state is then Fault and stays latched until the next key-on (below), when a real BMS
//!   clears such a fault. [`Bms::trip`] says what tripped it,
//!   when, and whether it opened under load.
//! - **Contactor diagnosis** (stop 24): the BMS has no auxiliary contact on the contactor; it
//!   judges the contacts by what it senses. **Dropout**: while Closed, the sensed link voltage
//!   more than [`BmsParams::contactor_mismatch_v`] (15 V) from the sensed pack voltage for
//!   [`BmsParams::contactor_mismatch_ms`] (50 ms): closed, both are one node, so the contacts
//!   have opened (coil supply lost, a broken contact). It trips
//!   ([`TripCause::ContactorDropout`]) and sets `BmsFaultContactor`. A dropout with no load on
//!   the link is found only once the bleeder has taken the link 15 V down (about 0.5 s with
//!   the bench's 10 kohm x 1 mF, or at once when the inverter discharges the link). The check
//!   counts from the step after the one that declares Closed (stop 26; before, that step's
//!   precharge time counted too, and the trip came 40 ms after Closed), with the link at 95 %
//!   of the pack (16.5 V apart at 330 V): the plant closes within a frame, but a contactor that
//!   has not closed 50 ms after it was told to is taken for dropped out (it failed to close).
//!   **Weld**: after the BMS opened the contactor (from the step after), more than
//!   [`BmsParams::weld_current_a`] (2 A) still flowing with the link within
//!   [`BmsParams::weld_track_v`] (3 V) of the pack for [`BmsParams::weld_detect_ms`] (200 ms):
//!   state Welded (3) and `BmsFaultContactor`, latched. An open contactor parts the two
//!   voltages (the pack's `i r` step when the load goes, then the bleeder), so a current
//!   sensor's offset alone is not taken for a weld; a weld with no load at all (the 12 V net's
//!   DC/DC off, no active discharge) cannot be seen. With a current it has found implausible
//!   (below) the BMS judges the weld on the voltages alone, and a trip's opening waits for the
//!   emergency time, as with no sensing: an untrusted current is not "at most 20 A".
//! - **Current-sensor plausibility** (stop 24): while Closed and with a SOC estimate, the sensed
//!   pack voltage more than [`BmsParams::current_plausibility_v`] (25 V) from what the BMS's
//!   pack model gives at the sensed current, `E(soc) - I R` (paper section 4.3), for
//!   [`BmsParams::current_plausibility_ms`] (1 s, counted from the step after the one that
//!   declares Closed): the current sensor does not explain the
//!   voltage (stuck, lost offset, a broken shunt wire). `BmsFaultCurrentPlausibility` is set,
//!   latched, and both limits ramp linearly to 0 over
//!   [`BmsParams::current_plausibility_ramp_ms`] (1 s). No trip: nothing the BMS can see puts
//!   the pack in danger, but it can no longer count its SOC or judge an over-current, so from
//!   then on the SOC estimate holds and the sensed current counts no over-current (a sensor
//!   stuck at 120 A would otherwise trip it against the ramped-down limits). A sensor that is
//!   wrong by less than about 54 A (25 V through the pack's 0.46 ohm) is not found. The model's
//!   resistance grows as the pack cools (`exp(0.02 (25 - T))`), so a *temperature* sensor that
//!   reads 40 K low doubles it and can make a true 100 A look implausible: the check trusts
//!   the temperature it senses.
//! - **Ignition** (terminal 15, [`Bms::set_ignition`]; stop 27): keyed off, both limits go to 0
//!   and the BMS opens its contactor as after a trip, but to Open and with no fault: at the
//!   first step with the sensed current at most the 20 A break current, at the latest
//!   [`BmsParams::open_emergency_ms`] (300 ms) after the key-off ([`Bms::shutdown`] records it).
//!   A precharge stops at once. The weld check runs after this opening too (the inverter's
//!   active discharge and the DC/DC load the link). It reports for
//!   [`BmsParams::after_run_ms`] (1 s) after the opening and then sleeps (sends nothing). What
//!   it keeps over the key cycle is its non-volatile memory ([`BmsMemory`]): its SOC estimate
//!   and a weld. Powered up with a weld ([`Bms::power_up_with`]) it reports Welded with
//!   `BmsFaultContactor` from its first frame and neither precharges nor gives current; every
//!   other fault and trip is cleared by the key-on.
//! - **BMS_State** is sent every 100 ms and also at once when the contactor state changes: the
//!   plant's contactor follows this message, since the bench has no coil wire.
//! - **Limits** (see [`BmsParams`] for the tables): `L_dis = dcl_soc(soc) x dcl_temp(T)`,
//!   `L_chg = ccl_soc(soc) x ccl_temp(T)` (CCL: 100 A up to SOC 0.7, 20 A at 0.85, 0 at 0.95;
//!   x 1 at 10-40 degC, 0.3 at -10 degC, 0.2 at 55 degC), then a voltage taper: the CCL falls
//!   linearly from full at 385 V to 0 at 400 V (16 V per module), the DCL from full at 265 V to 0
//!   at 250 V, evaluated on the voltage the BMS's pack model (EMF from its SOC estimate, r(k)
//!   resistance) predicts at the limit current ([`BmsParams::limits_a`]). A taper on the
//!   *sensed* voltage would chase its own I R drop (loop gain L R / band of about 6 with the
//!   0.46 ohm pack: a limit cycle through 400 V); the predicted one is steady. So regeneration
//!   at high SOC, low temperature or high voltage is held: the paper's -165 A, which drove the
//!   pack to 400 V, is cut to what keeps it below 400 V.
//! - **Faults** (set after the condition holds for its persistence, cleared after it is absent as
//!   long): over-voltage above 410 V for 100 ms (CCL = 0 while set), under-voltage below 240 V for
//!   100 ms (DCL = 0), over-current when the discharge current exceeds DCL + 20 A or the charge
//!   current exceeds CCL + 20 A for 500 ms (the limits unchanged; the contactor opens if it
//!   persists, above), over-temperature above 60 degC for 1 s (both limits 0). The over-current
//!   is counted, not timed (stop 24): its count goes up while over and down at half the rate
//!   while not, sets the flag at 500 ms and clears it at 0 (1 s after a full count), so an
//!   over-current that flickers with more than a third of the time over is flagged and, counted
//!   the same way after the flag, trips.
//! - **Sensor fault**: no `PLANT_PackSense` for more than 100 ms (or none yet, after the
//!   precharge) sets `BmsFaultSensor`; the limits keep their last values for a grace time of
//!   200 ms more and are 0 after it, when the BMS trips (above); SOC is not integrated without
//!   sensing. A new frame clears the flag (not the trip).
//! - **Cells** are derived from the one pack measurement: module voltage min/max =
//!   V / n -/+ half of [`BmsParams::module_voltage_spread_v`] (50 mV), temperature min/max =
//!   T -/+ half of [`BmsParams::module_temp_spread_c`] (2 K): an assumed, fixed imbalance.

use plant_rt::battery::{module_emf_v, module_resistance_ohm};
use plant_rt::engine::interpolate;

use crate::dbc::{decode, encode, encode_integer, MessageHandle, Network, SignalHandle};
use crate::device::{dt_s, CanDevice, DeviceError, Ignition, TxMessage};
use crate::frame::CanFrame;

/// A piecewise-linear table, clamped at both ends.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    /// Breakpoints, strictly increasing.
    pub x: Vec<f64>,
    /// Values at the breakpoints.
    pub y: Vec<f64>,
}

impl Table {
    /// A table from `(x, y)` points.
    pub fn new(points: &[(f64, f64)]) -> Self {
        Table {
            x: points.iter().map(|p| p.0).collect(),
            y: points.iter().map(|p| p.1).collect(),
        }
    }

    /// The value at `x` (linear between breakpoints, clamped outside). No allocation.
    pub fn at(&self, x: f64) -> f64 {
        interpolate(&self.x, &self.y, x)
    }

    fn validate(&self, name: &str) -> Result<(), DeviceError> {
        let ok = !self.x.is_empty()
            && self.x.len() == self.y.len()
            && self.x.windows(2).all(|w| w[1] > w[0])
            && self.y.iter().all(|v| v.is_finite() && *v >= 0.0);
        if ok {
            Ok(())
        } else {
            Err(DeviceError::InvalidParams(format!(
                "bms.{name}: needs equal-length x/y, x strictly increasing, y finite and >= 0"
            )))
        }
    }
}

/// BMS parameters. [`Default`] documents the numbers for the paper's pack.
#[derive(Clone, Debug, PartialEq)]
pub struct BmsParams {
    /// Modules in series: 25.
    pub modules_in_series: u32,
    /// Capacity for coulomb counting: 15 Ah.
    pub capacity_ah: f64,
    /// Start SOC estimate; `None`: open-circuit-voltage look-up of the first sensed voltage.
    pub initial_soc: Option<f64>,
    /// Precharge lasts at least this before the contactor may close: 100 ms (assumed: a few
    /// sensing frames of the link voltage rising, so one reading does not close it).
    pub precharge_min_ms: u32,
    /// The contactor closes once the sensed link voltage is at least this fraction of the sensed
    /// pack voltage: 0.95 (typical BMS practice is 90-95 %; the inrush of the last 5 %, about
    /// 16 V through the pack's 0.46 ohm into 1 mF, is a few amperes over a 1 ms step).
    pub precharge_link_fraction: f64,
    /// Precharge failure (contactor Fault, `BmsFaultPrecharge`, limits 0) when the link has not
    /// reached [`BmsParams::precharge_link_fraction`] after this: 1000 ms (assumed; the 50 ohm x
    /// 1 mF precharge reaches 95 % in about 150 ms, so this is about 6 times the expected time:
    /// a shorted link or an open precharge resistor ends here).
    pub precharge_timeout_ms: u32,
    /// DCL over SOC (A): 0 up to SOC 0.1, 75 A at 0.2, 150 A (10C) from 0.3.
    pub dcl_soc_a: Table,
    /// CCL over SOC (A): 100 A up to SOC 0.7, 20 A at 0.85, 0 from 0.95.
    pub ccl_soc_a: Table,
    /// DCL factor over temperature (degC): 0.2 at -30, 0.5 at -10, 0.8 at 0, 1 at 10..45, 0.5 at
    /// 55, 0 at 60.
    pub dcl_temp_factor: Table,
    /// CCL factor over temperature (degC): 0 at -20, 0.3 at -10, 1 at 10..40, 0.2 at 55, 0 at 60.
    pub ccl_temp_factor: Table,
    /// DCL is full while the predicted pack voltage is above this: 265 V.
    pub dcl_taper_start_v: f64,
    /// DCL is 0 at this predicted pack voltage: 250 V (10 V per module).
    pub discharge_voltage_min_v: f64,
    /// CCL is full while the predicted pack voltage is below this: 385 V.
    pub ccl_taper_start_v: f64,
    /// CCL is 0 at this predicted pack voltage: 400 V (16 V per module).
    pub charge_voltage_max_v: f64,
    /// Pack model: resistance scale from the 27 Ah polynomial module to the 15 Ah one: 1.8.
    pub resistance_scale: f64,
    /// Pack model: resistance grows as exp(coefficient x (reference - T)) when cold: 0.02 /K.
    pub resistance_temp_coeff_per_k: f64,
    /// Pack model: temperature at which r(k) holds: 25 degC.
    pub reference_temp_c: f64,
    /// Over-voltage fault above: 410 V.
    pub over_voltage_v: f64,
    /// Under-voltage fault below: 240 V.
    pub under_voltage_v: f64,
    /// Voltage faults persist: 100 ms.
    pub voltage_fault_ms: u32,
    /// Over-current when the current exceeds the published limit by this: 20 A.
    pub over_current_margin_a: f64,
    /// Over-current persists: 500 ms, counted up while over and down at half that rate while
    /// not (a counter-based debounce, [`OverCurrentCounter`]), so an over-current that flickers
    /// is flagged once it has been over for more than a third of the time.
    pub over_current_fault_ms: u32,
    /// Over-temperature fault above: 60 degC.
    pub over_temp_c: f64,
    /// Over-temperature persists: 1000 ms.
    pub over_temp_fault_ms: u32,
    /// The contactor opens when the over-current condition still holds this long after
    /// `BmsFaultOverCurrent` was set: 500 ms (assumed: 1 s over DCL/CCL + 20 A in all; the
    /// HCU has had the 20 ms limits frames all along and ignored them).
    pub over_current_open_ms: u32,
    /// The contactor opens when the pack is above this (critical over-temperature): 65 degC
    /// (assumed: 5 K above [`BmsParams::over_temp_c`], where the limits are already 0; NiMH
    /// packs are specified to about 60 degC in discharge).
    pub over_temp_open_c: f64,
    /// Critical over-temperature persists: 1000 ms.
    pub over_temp_open_ms: u32,
    /// The contactor opens above this pack voltage (critical over-voltage): 425 V (17 V per
    /// module, 1.7 V per NiMH cell; assumed).
    pub over_voltage_open_v: f64,
    /// The contactor opens below this pack voltage (critical under-voltage): 225 V (9 V per
    /// module, 0.9 V per NiMH cell; assumed).
    pub under_voltage_open_v: f64,
    /// Critical voltages persist: 200 ms.
    pub voltage_open_ms: u32,
    /// After a trip (a critical fault) the limits are 0 at once and the contactor opens as soon
    /// as the sensed current is at most this (magnitude): 20 A (assumed: a main contactor breaks
    /// a small current without arcing; breaking a few hundred amperes wears or welds it).
    pub break_current_a: f64,
    /// ... and at the latest this long after the trip, whatever the current (or when the BMS
    /// cannot sense it): 300 ms (assumed: the HCU sees the 0 limits within one 20 ms frame and
    /// a 10 ms step, the MCU ramps peak torque to zero in 100 ms; twice that).
    pub open_emergency_ms: u32,
    /// Sensor fault when no `PLANT_PackSense` for longer than: 100 ms.
    pub sensor_timeout_ms: u32,
    /// After the sensor fault the limits go to 0 and the contactor trips after: 200 ms.
    pub sensor_grace_ms: u32,
    /// Contactor dropout: while Closed, the sensed link voltage differs from the sensed pack
    /// voltage by more than this: 15 V (assumed, about 5 % of the pack; closed, both are
    /// measured on one node, so they differ only by the sensing's resolution).
    pub contactor_mismatch_v: f64,
    /// ... for this long: 50 ms (five sensing frames).
    pub contactor_mismatch_ms: u32,
    /// Welded contactor: after the BMS opened it, the sensed current is above this (magnitude)
    /// while the link stays at the pack voltage: 2 A (assumed: the 12 V net's DC/DC alone
    /// draws about 3 A; an open contactor carries none).
    pub weld_current_a: f64,
    /// ... the link within this of the pack voltage: 3 V (an open contactor separates them: the
    /// pack's `i r` step when its load goes, then the bleeder's decay of the link).
    pub weld_track_v: f64,
    /// ... for this long: 200 ms.
    pub weld_detect_ms: u32,
    /// Current-sensor plausibility: while Closed, the sensed pack voltage differs from what the
    /// BMS's pack model gives for the sensed current, `E(soc) - I R`, by more than this: 25 V
    /// (assumed: 54 A of sensor error through the pack's 0.46 ohm). The bench's pack is the
    /// BMS's model, so on a healthy NEDC the two differ by the sensing's resolution (at most
    /// 0.05 V); a real pack's polarization and ageing would take more of the margin.
    pub current_plausibility_v: f64,
    /// ... for this long: 1000 ms.
    pub current_plausibility_ms: u32,
    /// Once the current is implausible, both limits ramp down to 0 over this: 1000 ms (a
    /// derating, not a trip: the pack is in no danger the BMS can see, and a limit that steps
    /// to 0 under load is one no HCU can follow within a frame).
    pub current_plausibility_ramp_ms: u32,
    /// Assumed module voltage spread (max - min): 0.05 V.
    pub module_voltage_spread_v: f64,
    /// Assumed module temperature spread (max - min): 2 K.
    pub module_temp_spread_c: f64,
    /// Keyed off, the BMS reports this long after its contactor is open (the weld check's
    /// 200 ms with margin, and the inverter's discharge seen) before it sleeps: 1000 ms
    /// (assumed).
    pub after_run_ms: u32,
}

impl Default for BmsParams {
    fn default() -> Self {
        BmsParams {
            modules_in_series: 25,
            capacity_ah: 15.0,
            initial_soc: None,
            precharge_min_ms: 100,
            precharge_link_fraction: 0.95,
            precharge_timeout_ms: 1000,
            dcl_soc_a: Table::new(&[(0.0, 0.0), (0.1, 0.0), (0.2, 75.0), (0.3, 150.0)]),
            ccl_soc_a: Table::new(&[(0.7, 100.0), (0.85, 20.0), (0.95, 0.0)]),
            dcl_temp_factor: Table::new(&[
                (-30.0, 0.2),
                (-10.0, 0.5),
                (0.0, 0.8),
                (10.0, 1.0),
                (45.0, 1.0),
                (55.0, 0.5),
                (60.0, 0.0),
            ]),
            ccl_temp_factor: Table::new(&[
                (-20.0, 0.0),
                (-10.0, 0.3),
                (10.0, 1.0),
                (40.0, 1.0),
                (55.0, 0.2),
                (60.0, 0.0),
            ]),
            dcl_taper_start_v: 265.0,
            discharge_voltage_min_v: 250.0,
            ccl_taper_start_v: 385.0,
            charge_voltage_max_v: 400.0,
            resistance_scale: 27.0 / 15.0,
            resistance_temp_coeff_per_k: 0.02,
            reference_temp_c: 25.0,
            over_voltage_v: 410.0,
            under_voltage_v: 240.0,
            voltage_fault_ms: 100,
            over_current_margin_a: 20.0,
            over_current_fault_ms: 500,
            over_temp_c: 60.0,
            over_temp_fault_ms: 1000,
            over_current_open_ms: 500,
            over_temp_open_c: 65.0,
            over_temp_open_ms: 1000,
            over_voltage_open_v: 425.0,
            under_voltage_open_v: 225.0,
            voltage_open_ms: 200,
            break_current_a: 20.0,
            open_emergency_ms: 300,
            sensor_timeout_ms: 100,
            sensor_grace_ms: 200,
            contactor_mismatch_v: 15.0,
            contactor_mismatch_ms: 50,
            weld_current_a: 2.0,
            weld_track_v: 3.0,
            weld_detect_ms: 200,
            current_plausibility_v: 25.0,
            current_plausibility_ms: 1000,
            current_plausibility_ramp_ms: 1000,
            module_voltage_spread_v: 0.05,
            module_temp_spread_c: 2.0,
            after_run_ms: 1000,
        }
    }
}

impl BmsParams {
    /// Starts from a given SOC estimate instead of the voltage look-up.
    pub fn with_initial_soc(mut self, soc: f64) -> Self {
        self.initial_soc = Some(soc);
        self
    }

    /// The BMS's pack model: EMF `n e(soc)` and resistance
    /// `n r(soc) x resistance_scale x exp(resistance_temp_coeff_per_k x (reference_temp_c - T))`
    /// (paper section 4.3 polynomials, scaled from the 27 Ah to the 15 Ah module, more resistance
    /// when cold), from the BMS's own SOC estimate.
    pub fn pack_model(&self, soc: f64, temp_c: f64) -> (f64, f64) {
        self.pack_model_cold(soc, self.cold_factor(temp_c))
    }

    /// The cold factor of [`BmsParams::pack_model`]'s resistance,
    /// `exp(resistance_temp_coeff_per_k x max(reference_temp_c - T, 0))`.
    fn cold_factor(&self, temp_c: f64) -> f64 {
        (self.resistance_temp_coeff_per_k * (self.reference_temp_c - temp_c).max(0.0)).exp()
    }

    /// [`BmsParams::pack_model`] with its cold factor given.
    fn pack_model_cold(&self, soc: f64, cold: f64) -> (f64, f64) {
        let n = f64::from(self.modules_in_series);
        (
            n * module_emf_v(soc),
            n * module_resistance_ohm(soc) * self.resistance_scale * cold,
        )
    }

    /// The limits without contactor, fault or sensor logic: `(DCL, CCL)` in amperes at an SOC
    /// estimate and temperature.
    ///
    /// `L = table(soc) x factor(T)`, then the voltage taper is applied to the voltage the pack
    /// model predicts *at the limit current* (so the limit does not chase its own voltage drop):
    /// CCL is the largest `I <= L` with `I <= L (V_max - (E + R I)) / band`, i.e.
    /// `I = L (V_max - E) / (band + L R)`, clamped to `0..=L`; the same for DCL with
    /// `E - R I` against `V_min`. The predicted pack voltage at the CCL therefore stays below
    /// 400 V and at the DCL above 250 V.
    pub fn limits_a(&self, soc: f64, temp_c: f64) -> (f64, f64) {
        self.limits_at(soc, &self.temperature_terms(temp_c))
    }

    /// The terms of [`BmsParams::limits_a`] that depend on the temperature alone.
    fn temperature_terms(&self, temp_c: f64) -> TemperatureTerms {
        TemperatureTerms {
            temp_bits: temp_c.to_bits(),
            cold: self.cold_factor(temp_c),
            dcl_factor: self.dcl_temp_factor.at(temp_c),
            ccl_factor: self.ccl_temp_factor.at(temp_c),
        }
    }

    /// [`BmsParams::limits_a`] with its temperature terms given: the same operations on the
    /// same values.
    fn limits_at(&self, soc: f64, t: &TemperatureTerms) -> (f64, f64) {
        let (e, r) = self.pack_model_cold(soc, t.cold);
        let taper = |l: f64, headroom_v: f64, band_v: f64| {
            (l * headroom_v / (band_v + l * r)).clamp(0.0, l)
        };
        let dcl = self.dcl_soc_a.at(soc) * t.dcl_factor;
        let ccl = self.ccl_soc_a.at(soc) * t.ccl_factor;
        (
            taper(
                dcl,
                e - self.discharge_voltage_min_v,
                self.dcl_taper_start_v - self.discharge_voltage_min_v,
            ),
            taper(
                ccl,
                self.charge_voltage_max_v - e,
                self.charge_voltage_max_v - self.ccl_taper_start_v,
            ),
        )
    }

    /// Open-circuit-voltage SOC look-up: the smallest SOC on a 0.001 grid whose pack EMF reaches
    /// `pack_voltage_v` (0 below the curve, 1 above it).
    pub fn soc_from_ocv(&self, pack_voltage_v: f64) -> f64 {
        let module_v = pack_voltage_v / f64::from(self.modules_in_series);
        (0..=1000)
            .map(|i| f64::from(i) * 1e-3)
            .find(|&k| module_emf_v(k) >= module_v)
            .unwrap_or(1.0)
    }

    fn validate(&self) -> Result<(), DeviceError> {
        let bad = |what: &str| Err(DeviceError::InvalidParams(format!("bms: {what}")));
        if self.modules_in_series == 0 || self.capacity_ah <= 0.0 || self.resistance_scale <= 0.0 {
            return bad("modules_in_series, capacity_ah and resistance_scale must be positive");
        }
        if self.dcl_taper_start_v <= self.discharge_voltage_min_v
            || self.charge_voltage_max_v <= self.ccl_taper_start_v
        {
            return bad("each voltage taper needs its start beyond its end voltage");
        }
        if self.initial_soc.is_some_and(|s| !(0.0..=1.0).contains(&s)) {
            return bad("initial_soc must be in 0..1");
        }
        let f = self.precharge_link_fraction;
        if f.is_nan() || f <= 0.0 || f > 1.0 {
            return bad(&format!(
                "precharge_link_fraction must be in (0, 1], got {f}"
            ));
        }
        if self.precharge_timeout_ms <= self.precharge_min_ms {
            return bad(&format!(
                "precharge_timeout_ms ({}) must be longer than precharge_min_ms ({})",
                self.precharge_timeout_ms, self.precharge_min_ms
            ));
        }
        if self.over_temp_open_c.is_nan() || self.over_temp_open_c < self.over_temp_c {
            return bad(&format!(
                "over_temp_open_c ({}) must be at or above over_temp_c ({})",
                self.over_temp_open_c, self.over_temp_c
            ));
        }
        if self.over_voltage_open_v.is_nan() || self.over_voltage_open_v < self.over_voltage_v {
            return bad(&format!(
                "over_voltage_open_v ({}) must be at or above over_voltage_v ({})",
                self.over_voltage_open_v, self.over_voltage_v
            ));
        }
        if !(0.0..=self.under_voltage_v).contains(&self.under_voltage_open_v) {
            return bad(&format!(
                "under_voltage_open_v ({}) must be in 0..=under_voltage_v ({})",
                self.under_voltage_open_v, self.under_voltage_v
            ));
        }
        for (name, v) in [
            ("contactor_mismatch_v", self.contactor_mismatch_v),
            ("weld_current_a", self.weld_current_a),
            ("weld_track_v", self.weld_track_v),
            ("current_plausibility_v", self.current_plausibility_v),
        ] {
            if !v.is_finite() || v <= 0.0 {
                return bad(&format!("{name} must be finite and > 0, got {v}"));
            }
        }
        for (name, v) in [
            ("over_current_fault_ms", self.over_current_fault_ms),
            ("over_current_open_ms", self.over_current_open_ms),
        ] {
            // A count of 0 would be "reached" with no over-current at all.
            if v == 0 {
                return bad(&format!("{name} must be at least 1 ms, got 0"));
            }
        }
        if !self.break_current_a.is_finite() || self.break_current_a < 0.0 {
            return bad(&format!(
                "break_current_a must be finite and >= 0, got {}",
                self.break_current_a
            ));
        }
        self.dcl_soc_a.validate("dcl_soc_a")?;
        self.ccl_soc_a.validate("ccl_soc_a")?;
        self.dcl_temp_factor.validate("dcl_temp_factor")?;
        self.ccl_temp_factor.validate("ccl_temp_factor")
    }
}

/// Main contactor state, as in `BMS_State.ContactorState`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ContactorState {
    /// Open.
    #[default]
    Open = 0,
    /// Precharging the DC link.
    Precharge = 1,
    /// Closed.
    Closed = 2,
    /// Opened by the BMS, but current still flows with the link at the pack's voltage: the
    /// contacts are welded ([`BmsParams::weld_current_a`]). Latched, and kept over the key cycle
    /// ([`BmsMemory`]).
    Welded = 3,
    /// Opened by the BMS on a fault (precharge failure or a critical fault), latched until the
    /// next key-on.
    Fault = 4,
}

impl ContactorState {
    /// The state a `BMS_State.ContactorState` value stands for (the DBC's value table); `None`
    /// for a value outside it.
    pub fn from_dbc(value: u8) -> Option<Self> {
        use ContactorState::*;
        [Open, Precharge, Closed, Welded, Fault]
            .into_iter()
            .find(|s| *s as u8 == value)
    }
}

/// What made the BMS open its contactor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TripCause {
    /// The link did not reach [`BmsParams::precharge_link_fraction`] of the pack voltage within
    /// [`BmsParams::precharge_timeout_ms`].
    PrechargeTimeout,
    /// Over-current still there [`BmsParams::over_current_open_ms`] after its fault was set.
    OverCurrent,
    /// Above [`BmsParams::over_temp_open_c`].
    OverTemperature,
    /// Above [`BmsParams::over_voltage_open_v`].
    OverVoltage,
    /// Below [`BmsParams::under_voltage_open_v`].
    UnderVoltage,
    /// No pack sensing beyond the sensor timeout and its grace time.
    SensingLost,
    /// The link left the pack's voltage while the contactor was Closed: it has dropped out
    /// ([`BmsParams::contactor_mismatch_v`]).
    ContactorDropout,
}

/// A trip: the BMS decided to open its contactor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trip {
    /// Why.
    pub cause: TripCause,
    /// When it was decided (the limits went to 0), ns.
    pub tripped_ns: u64,
    /// When the contactor was opened (state Fault); `None` while waiting for the current to fall
    /// below [`BmsParams::break_current_a`].
    pub opened_ns: Option<u64>,
    /// The current was above the break current (or unknown) when it opened: it opened at
    /// [`BmsParams::open_emergency_ms`].
    pub opened_under_load: bool,
}

/// A shutdown at key-off ([`Bms::set_ignition`]): the BMS opens its contactor as after a
/// trip, but to Open and with no fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shutdown {
    /// The first step that saw the ignition off, ns.
    pub keyed_off_ns: u64,
    /// When the contactor was opened; `None` while waiting for the current to fall below
    /// [`BmsParams::break_current_a`] (or while it was not closed: nothing to open).
    pub opened_ns: Option<u64>,
    /// The current was above the break current (or unknown) when it opened: it opened at
    /// [`BmsParams::open_emergency_ms`] after the key-off.
    pub opened_under_load: bool,
}

/// What the BMS keeps over key-off in its non-volatile memory ([`Bms::memory`],
/// [`Bms::power_up_with`]).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct BmsMemory {
    /// Its SOC estimate (`None`: it had none, and takes one from the open-circuit voltage).
    pub soc_estimate: Option<f64>,
    /// It found its contactor welded: it reports Welded from its power-up on and does not
    /// precharge (it cannot open the contacts, and a pack it cannot disconnect is not to be
    /// used).
    pub contactor_welded: bool,
    /// It opened its contactor less than [`BmsParams::weld_detect_ms`] before (a key-on within
    /// the after-run): its weld check had not had its time, so it checks again at its power-up,
    /// before it precharges.
    pub weld_check_pending: bool,
}

/// The fault flags of `BMS_State`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct BmsFaults {
    /// Pack over-voltage.
    pub over_voltage: bool,
    /// Pack under-voltage.
    pub under_voltage: bool,
    /// Current outside the published limits.
    pub over_current: bool,
    /// Pack over-temperature.
    pub over_temperature: bool,
    /// No pack sensing.
    pub sensor: bool,
    /// Precharge failure (latched).
    pub precharge: bool,
    /// The contacts disagree with the contactor's command (latched): it dropped out while
    /// Closed, or it is welded.
    pub contactor: bool,
    /// The sensed current does not explain the sensed voltage (latched; the limits ramp to 0, the
    /// SOC holds and no over-current is judged from then on).
    pub current_implausible: bool,
}

/// The over-current's counter-based debounce (the scheme of AUTOSAR's counter-based
/// diagnostic debouncing, with time as the count): up by the step while the condition holds,
/// down by half the step while it does not, within `0 ..= set`; the flag sets when the count
/// reaches `set` and clears when it is back at 0. A plain persistence timer restarts at every
/// gap: an HCU over the limit for 490 ms out of every 500 ms was never flagged.
#[derive(Clone, Copy, Debug, Default)]
struct OverCurrentCounter {
    active: bool,
    count_ns: u64,
}

impl OverCurrentCounter {
    fn update(&mut self, condition: bool, dt_ns: u64, set_ns: u64) -> bool {
        self.count_ns = if condition {
            (self.count_ns + dt_ns).min(set_ns)
        } else {
            self.count_ns.saturating_sub(dt_ns / 2)
        };
        if self.count_ns >= set_ns {
            self.active = true;
        } else if self.count_ns == 0 {
            self.active = false;
        }
        self.active
    }
}

/// A fault flag with set and clear persistence.
#[derive(Clone, Copy, Debug, Default)]
struct Debounced {
    active: bool,
    /// Time the raw condition has differed from `active`, in ns.
    pending_ns: u64,
}

impl Debounced {
    fn update(&mut self, condition: bool, dt_ns: u64, persistence_ns: u64) -> bool {
        if condition == self.active {
            self.pending_ns = 0;
        } else {
            self.pending_ns += dt_ns;
            if self.pending_ns >= persistence_ns {
                self.active = condition;
                self.pending_ns = 0;
            }
        }
        self.active
    }
}

#[derive(Clone, Copy, Debug)]
struct SenseSignals {
    voltage: SignalHandle,
    current: SignalHandle,
    temp: SignalHandle,
    link_voltage: SignalHandle,
}

#[derive(Clone, Copy, Debug)]
struct StateSignals {
    soc: SignalHandle,
    contactor: SignalHandle,
    f_ov: SignalHandle,
    f_uv: SignalHandle,
    f_oc: SignalHandle,
    f_ot: SignalHandle,
    f_sensor: SignalHandle,
    f_precharge: SignalHandle,
    f_contactor: SignalHandle,
    f_current_implausible: SignalHandle,
    voltage: SignalHandle,
    current: SignalHandle,
}

#[derive(Clone, Copy, Debug)]
struct CellSignals {
    v_min: SignalHandle,
    v_max: SignalHandle,
    t_min: SignalHandle,
    t_max: SignalHandle,
}

/// The temperature's terms of the limits ([`BmsParams::limits_a`]): the cold factor of the
/// resistance and the two temperature factors, at the temperature whose bits are `temp_bits`.
/// The sensed temperature comes in 1 degC steps, so the BMS forms them again only when it changes
/// (an `exp` and two interpolations a step before).
#[derive(Clone, Copy, Debug)]
struct TemperatureTerms {
    temp_bits: u64,
    cold: f64,
    dcl_factor: f64,
    ccl_factor: f64,
}

/// The emulated BMS. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct Bms {
    params: BmsParams,
    sense: MessageHandle,
    sense_sig: SenseSignals,
    limits: TxMessage,
    dcl_sig: SignalHandle,
    ccl_sig: SignalHandle,
    state_msg: TxMessage,
    state_sig: StateSignals,
    cells: TxMessage,
    cell_sig: CellSignals,
    steps: u64,
    start_ns: Option<u64>,
    last_step_ns: Option<u64>,
    last_sense_ns: Option<u64>,
    voltage_v: f64,
    current_a: f64,
    temp_c: f64,
    link_voltage_v: f64,
    soc: Option<f64>,
    contactor: ContactorState,
    /// The contactor state of the last `BMS_State` sent.
    contactor_sent: Option<ContactorState>,
    ov: Debounced,
    uv: Debounced,
    oc: OverCurrentCounter,
    ot: Debounced,
    ov_open: Debounced,
    uv_open: Debounced,
    ot_open: Debounced,
    /// The over-current counted again from the step after its flag was set (the open stage);
    /// cleared while the flag is clear.
    oc_open: OverCurrentCounter,
    /// Link and pack voltages apart while Closed.
    dropout: Debounced,
    /// Current with the link at the pack's voltage after opening.
    weld: Debounced,
    /// The sensed voltage away from the pack model's at the sensed current.
    implausible: Debounced,
    /// When the current was found implausible.
    implausible_ns: Option<u64>,
    trip: Option<Trip>,
    faults: BmsFaults,
    dcl_a: f64,
    ccl_a: f64,
    /// The limits' temperature terms at the last temperature they were formed at.
    temperature_terms: Option<TemperatureTerms>,
    ignition: Ignition,
    shutdown: Option<Shutdown>,
    forget_weld: bool,
    /// Powered up with a weld check pending ([`BmsMemory::weld_check_pending`]): it runs before
    /// the precharge.
    weld_check_at_power_up: bool,
}

impl Bms {
    /// Checks the parameters and resolves every handle the BMS needs (set-up; may allocate).
    pub fn new(params: BmsParams, net: &Network) -> Result<Self, DeviceError> {
        params.validate()?;
        let sense = net.message("PLANT_PackSense")?;
        let limits = net.message("BMS_Limits")?;
        let state = net.message("BMS_State")?;
        let cells = net.message("BMS_Cells")?;
        for m in [limits, state] {
            if m.protection.is_none() {
                return Err(DeviceError::Unprotected(m.name.clone()));
            }
        }
        Ok(Bms {
            sense: sense.handle,
            sense_sig: SenseSignals {
                voltage: sense.signal("PackVoltageSensed")?,
                current: sense.signal("PackCurrentSensed")?,
                temp: sense.signal("PackTempSensed")?,
                link_voltage: sense.signal("LinkVoltageSensed")?,
            },
            limits: TxMessage::new(net, "BMS_Limits")?,
            dcl_sig: limits.signal("DischargeCurrentLimit")?,
            ccl_sig: limits.signal("ChargeCurrentLimit")?,
            state_msg: TxMessage::new(net, "BMS_State")?,
            state_sig: StateSignals {
                soc: state.signal("Soc")?,
                contactor: state.signal("ContactorState")?,
                f_ov: state.signal("BmsFaultOverVoltage")?,
                f_uv: state.signal("BmsFaultUnderVoltage")?,
                f_oc: state.signal("BmsFaultOverCurrent")?,
                f_ot: state.signal("BmsFaultOverTemperature")?,
                f_sensor: state.signal("BmsFaultSensor")?,
                f_precharge: state.signal("BmsFaultPrecharge")?,
                f_contactor: state.signal("BmsFaultContactor")?,
                f_current_implausible: state.signal("BmsFaultCurrentPlausibility")?,
                voltage: state.signal("PackVoltage")?,
                current: state.signal("PackCurrent")?,
            },
            cells: TxMessage::new(net, "BMS_Cells")?,
            cell_sig: CellSignals {
                v_min: cells.signal("ModuleVoltageMin")?,
                v_max: cells.signal("ModuleVoltageMax")?,
                t_min: cells.signal("ModuleTempMin")?,
                t_max: cells.signal("ModuleTempMax")?,
            },
            steps: 0,
            start_ns: None,
            last_step_ns: None,
            last_sense_ns: None,
            voltage_v: 0.0,
            current_a: 0.0,
            temp_c: 25.0,
            link_voltage_v: 0.0,
            soc: params.initial_soc,
            contactor: ContactorState::Open,
            contactor_sent: None,
            ov: Debounced::default(),
            uv: Debounced::default(),
            oc: OverCurrentCounter::default(),
            ot: Debounced::default(),
            ov_open: Debounced::default(),
            uv_open: Debounced::default(),
            ot_open: Debounced::default(),
            oc_open: OverCurrentCounter::default(),
            dropout: Debounced::default(),
            weld: Debounced::default(),
            implausible: Debounced::default(),
            implausible_ns: None,
            trip: None,
            faults: BmsFaults::default(),
            dcl_a: 0.0,
            ccl_a: 0.0,
            temperature_terms: None,
            ignition: Ignition::default(),
            shutdown: None,
            forget_weld: false,
            weld_check_at_power_up: false,
            params,
        })
    }

    /// Parameters.
    pub fn params(&self) -> &BmsParams {
        &self.params
    }

    /// The sensing message it reads (to route frames to this device).
    pub fn sense_message(&self) -> MessageHandle {
        self.sense
    }

    /// The BMS's SOC estimate (0..1); `None` before the first sensing frame when no initial SOC
    /// was given.
    pub fn soc_estimate(&self) -> Option<f64> {
        self.soc
    }

    /// Discharge current limit as published (A).
    pub fn dcl_a(&self) -> f64 {
        self.dcl_a
    }

    /// Charge current limit as published (A, magnitude of the negative pack current).
    pub fn ccl_a(&self) -> f64 {
        self.ccl_a
    }

    /// Contactor state.
    pub fn contactor(&self) -> ContactorState {
        self.contactor
    }

    /// Fault flags as published.
    pub fn faults(&self) -> BmsFaults {
        self.faults
    }

    /// Last sensed pack voltage, current (positive discharge) and temperature.
    pub fn sensed(&self) -> (f64, f64, f64) {
        (self.voltage_v, self.current_a, self.temp_c)
    }

    /// Last sensed DC-link voltage.
    pub fn sensed_link_voltage_v(&self) -> f64 {
        self.link_voltage_v
    }

    /// The trip that opened (or is opening) the contactor; `None` while it has not tripped.
    pub fn trip(&self) -> Option<Trip> {
        self.trip
    }

    /// Terminal 15, read by wire before a step (module documentation, "Ignition").
    pub fn set_ignition(&mut self, on: bool) {
        self.ignition.set(on);
    }

    /// Keyed off and its after-run over: its step does nothing until it is powered up again.
    pub fn asleep(&self) -> bool {
        self.ignition.asleep()
    }

    /// The key-off shutdown, once the ignition went off.
    pub fn shutdown(&self) -> Option<Shutdown> {
        self.shutdown
    }

    /// Deliberate defect for negative-control tests only: a weld is not kept over the key cycle
    /// ([`Bms::power_up_with`] ignores it). Off by default.
    pub fn set_forget_weld_for_test(&mut self, forget: bool) {
        self.forget_weld = forget;
    }

    /// What it would keep over key-off in its non-volatile memory now.
    pub fn memory(&self) -> BmsMemory {
        let welded = self.contactor == ContactorState::Welded;
        let check_ns = u64::from(self.params.weld_detect_ms) * 1_000_000;
        let recent = |t: u64| {
            self.last_step_ns
                .is_some_and(|now| now.saturating_sub(t) < check_ns)
        };
        BmsMemory {
            soc_estimate: self.soc,
            contactor_welded: welded,
            weld_check_pending: !welded && self.opened_ns().is_some_and(recent),
        }
    }

    /// When it opened its contactor, on a trip or at the key-off.
    fn opened_ns(&self) -> Option<u64> {
        self.trip
            .and_then(|t| t.opened_ns)
            .or(self.shutdown.and_then(|sd| sd.opened_ns))
    }

    /// At its power-up (before its first step): takes back what its non-volatile memory kept
    /// (module documentation, "Ignition").
    pub fn power_up_with(&mut self, memory: BmsMemory) {
        self.soc = memory.soc_estimate;
        if memory.contactor_welded && !self.forget_weld {
            self.contactor = ContactorState::Welded;
            self.faults.contactor = true;
        }
        self.weld_check_at_power_up = memory.weld_check_pending && !self.forget_weld;
    }

    /// One 10 ms step at `now_ns`: takes the `PLANT_PackSense` frames in `rx` (the last one
    /// wins), integrates the SOC, updates faults and limits, sends the messages due.
    pub fn step(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut impl FnMut(CanFrame)) {
        if self.ignition.asleep() {
            // Keyed off and asleep: nothing runs until it is powered up again.
            return;
        }
        let p = &self.params;
        let ms = |v: u32| u64::from(v) * 1_000_000;
        let dt = dt_s(self.last_step_ns, now_ns);
        let dt_ns = self.last_step_ns.map_or(0, |t| now_ns.saturating_sub(t));
        self.last_step_ns = Some(now_ns);
        let start = *self.start_ns.get_or_insert(now_ns);

        // Coulomb counting with the current sensed up to now, before this step's frames.
        let fresh = |last: Option<u64>| {
            last.is_some_and(|t| now_ns.saturating_sub(t) <= ms(p.sensor_timeout_ms))
        };
        // A current the BMS has found implausible counts for nothing: the SOC holds.
        let current_trusted = !self.faults.current_implausible;
        if fresh(self.last_sense_ns) && current_trusted {
            if let Some(soc) = self.soc.as_mut() {
                *soc = (*soc - self.current_a * dt / (3600.0 * p.capacity_ah)).clamp(0.0, 1.0);
            }
        }
        for frame in rx {
            if self.sense.matches(frame) && frame.len >= self.sense.dlc {
                let d = &frame.payload_bytes();
                self.voltage_v = decode(d, self.sense_sig.voltage);
                self.current_a = decode(d, self.sense_sig.current);
                self.temp_c = decode(d, self.sense_sig.temp);
                self.link_voltage_v = decode(d, self.sense_sig.link_voltage);
                self.last_sense_ns = Some(now_ns);
                if self.soc.is_none() {
                    self.soc = Some(p.soc_from_ocv(self.voltage_v));
                }
            }
        }

        let sensing = fresh(self.last_sense_ns);
        let elapsed_ns = now_ns.saturating_sub(start);
        let (v, i, t) = (self.voltage_v, self.current_a, self.temp_c);
        // What opening the contactor and judging it afterwards take (a trip's, a key-off's, the
        // power-up's weld check). A current the BMS no longer trusts is one it cannot sense: an
        // opening waits for the emergency time, and the weld is judged on the voltages alone
        // (found by review, stop 26).
        let low_current = sensing && current_trusted && i.abs() <= p.break_current_a;
        let emergency_since =
            |since_ns: u64| now_ns.saturating_sub(since_ns) >= ms(p.open_emergency_ms);
        let weld_flow = (!current_trusted || i.abs() > p.weld_current_a)
            && (v - self.link_voltage_v).abs() <= p.weld_track_v;

        // The contactor checks (dropout, plausibility) count from the step after the one that
        // declares Closed: that step's time was precharge.
        let closed_before = self.contactor == ContactorState::Closed;
        let keyed_off = self.ignition.off_for_ns(now_ns).is_some();
        if keyed_off && self.shutdown.is_none() {
            self.shutdown = Some(Shutdown {
                keyed_off_ns: now_ns,
                opened_ns: None,
                opened_under_load: false,
            });
        }
        // The weld check a key-on cut short (`BmsMemory::weld_check_pending`), before the
        // precharge: current flowing with the link at the pack's voltage, as after an opening.
        // It ends at the first sensing without (the contacts are open), or in Welded.
        if self.weld_check_at_power_up && self.contactor == ContactorState::Open {
            let fresh_now = self.last_sense_ns == Some(now_ns);
            if fresh_now {
                if !weld_flow {
                    self.weld_check_at_power_up = false;
                } else if self.weld.update(true, dt_ns, ms(p.weld_detect_ms)) {
                    self.contactor = ContactorState::Welded;
                    self.faults.contactor = true;
                    self.weld_check_at_power_up = false;
                }
            }
        }
        // Precharge, judged on the link voltage; keyed off, a precharge stops at once (its
        // resistor limits the current).
        if self.contactor == ContactorState::Open
            && self.trip.is_none()
            && !keyed_off
            && !self.weld_check_at_power_up
        {
            self.contactor = ContactorState::Precharge;
        }
        if keyed_off && self.contactor == ContactorState::Precharge {
            self.contactor = ContactorState::Open;
        }
        if self.contactor == ContactorState::Precharge {
            let precharged = sensing
                && elapsed_ns >= ms(p.precharge_min_ms)
                && v > p.under_voltage_open_v
                && self.link_voltage_v >= p.precharge_link_fraction * v;
            if precharged {
                self.contactor = ContactorState::Closed;
            } else if elapsed_ns >= ms(p.precharge_timeout_ms) {
                self.trip = Some(Trip {
                    cause: TripCause::PrechargeTimeout,
                    tripped_ns: now_ns,
                    opened_ns: None,
                    opened_under_load: false,
                });
            }
        }

        let sensor_fault = !sensing && self.contactor != ContactorState::Precharge;
        let since_sense = self
            .last_sense_ns
            .map_or(now_ns.saturating_sub(start), |t| now_ns.saturating_sub(t));
        let grace_over = since_sense > ms(p.sensor_timeout_ms) + ms(p.sensor_grace_ms);
        // Nor does it judge an over-current: an implausible sensor reading 120 A would otherwise
        // count up against the ramped-down limits and trip the contactor open "under load".
        let over_current = current_trusted
            && (i > self.dcl_a + p.over_current_margin_a
                || -i > self.ccl_a + p.over_current_margin_a);
        let precharge_failed = self
            .trip
            .is_some_and(|t| t.cause == TripCause::PrechargeTimeout);
        let over_current_was_set = self.faults.over_current;
        let faults = if sensing {
            BmsFaults {
                over_voltage: self
                    .ov
                    .update(v > p.over_voltage_v, dt_ns, ms(p.voltage_fault_ms)),
                under_voltage: self
                    .uv
                    .update(v < p.under_voltage_v, dt_ns, ms(p.voltage_fault_ms)),
                over_current: self
                    .oc
                    .update(over_current, dt_ns, ms(p.over_current_fault_ms)),
                over_temperature: self.ot.update(
                    t > p.over_temp_c,
                    dt_ns,
                    ms(p.over_temp_fault_ms),
                ),
                sensor: false,
                precharge: precharge_failed,
                contactor: self.faults.contactor,
                current_implausible: self.faults.current_implausible
                    || self.implausible.update(
                        closed_before
                            && self.contactor == ContactorState::Closed
                            && self.soc.is_some_and(|soc| {
                                let (e, r) = p.pack_model(soc, t);
                                (v - (e - i * r)).abs() > p.current_plausibility_v
                            }),
                        dt_ns,
                        ms(p.current_plausibility_ms),
                    ),
            }
        } else {
            BmsFaults {
                sensor: sensor_fault,
                precharge: precharge_failed,
                ..self.faults
            }
        };
        self.faults = faults;
        if faults.current_implausible {
            self.implausible_ns.get_or_insert(now_ns);
        }

        // Critical faults: a trip opens the contactor.
        let cause = if sensing {
            let ov = self
                .ov_open
                .update(v > p.over_voltage_open_v, dt_ns, ms(p.voltage_open_ms));
            let uv = self
                .uv_open
                .update(v < p.under_voltage_open_v, dt_ns, ms(p.voltage_open_ms));
            let ot = self
                .ot_open
                .update(t > p.over_temp_open_c, dt_ns, ms(p.over_temp_open_ms));
            // The over-current's time after the step that set its flag, counted as the flag's.
            let oc = if over_current_was_set && faults.over_current {
                self.oc_open
                    .update(over_current, dt_ns, ms(p.over_current_open_ms))
            } else {
                self.oc_open = OverCurrentCounter::default();
                false
            };
            let apart = (v - self.link_voltage_v).abs() > p.contactor_mismatch_v;
            let dropout = self.dropout.update(
                closed_before && self.contactor == ContactorState::Closed && apart,
                dt_ns,
                ms(p.contactor_mismatch_ms),
            );
            [
                (ov, TripCause::OverVoltage),
                (uv, TripCause::UnderVoltage),
                (ot, TripCause::OverTemperature),
                (oc, TripCause::OverCurrent),
                (dropout, TripCause::ContactorDropout),
            ]
            .into_iter()
            .find_map(|(hit, cause)| hit.then_some(cause))
        } else {
            (faults.sensor && grace_over).then_some(TripCause::SensingLost)
        };
        if let Some(cause) = cause {
            if self.trip.is_none()
                && matches!(
                    self.contactor,
                    ContactorState::Precharge | ContactorState::Closed
                )
            {
                self.trip = Some(Trip {
                    cause,
                    tripped_ns: now_ns,
                    opened_ns: None,
                    opened_under_load: false,
                });
            }
        }
        // Opening: at once from the precharge (its resistor limits the current); from Closed
        // once the current is below the break current, at the latest after the emergency time.
        if let Some(trip) = self.trip.as_mut() {
            if trip.opened_ns.is_none() {
                let emergency = emergency_since(trip.tripped_ns);
                if self.contactor != ContactorState::Closed || low_current || emergency {
                    trip.opened_ns = Some(now_ns);
                    trip.opened_under_load =
                        self.contactor == ContactorState::Closed && !low_current;
                    self.contactor = ContactorState::Fault;
                }
            }
        }
        // Key-off: opened as after a trip (below the break current, or at the emergency time),
        // to Open with no fault.
        if let Some(sd) = self.shutdown.as_mut() {
            if sd.opened_ns.is_none()
                && self.contactor == ContactorState::Closed
                && (low_current || emergency_since(sd.keyed_off_ns))
            {
                sd.opened_ns = Some(now_ns);
                sd.opened_under_load = !low_current;
                self.contactor = ContactorState::Open;
            }
        }
        if self
            .trip
            .is_some_and(|t| t.cause == TripCause::ContactorDropout)
        {
            self.faults.contactor = true;
        }
        // Welded: opened (before this step: this step's sensing predates the opening), yet
        // current flows and the link stays at the pack's voltage.
        let opened_before = self.opened_ns().is_some_and(|t| t < now_ns);
        let opened_state = matches!(self.contactor, ContactorState::Fault | ContactorState::Open);
        if opened_state && opened_before && sensing {
            // With a current it no longer trusts, on the voltage alone: an open contactor parts
            // the link from the pack within the 200 ms (the bleeder, the active discharge).
            if self.weld.update(weld_flow, dt_ns, ms(p.weld_detect_ms)) {
                self.contactor = ContactorState::Welded;
                self.faults.contactor = true;
            }
        }

        if self.contactor != ContactorState::Closed
            || self.trip.is_some()
            || keyed_off
            || (faults.sensor && grace_over)
        {
            self.dcl_a = 0.0;
            self.ccl_a = 0.0;
        } else if sensing {
            // `p.limits_a(soc, t)`, its temperature terms formed again only for a new temperature.
            let terms = match self.temperature_terms {
                Some(terms) if terms.temp_bits == t.to_bits() => terms,
                _ => *self.temperature_terms.insert(p.temperature_terms(t)),
            };
            let (mut dcl, mut ccl) = p.limits_at(self.soc.unwrap_or(0.0), &terms);
            if faults.over_voltage {
                ccl = 0.0;
            }
            if faults.under_voltage {
                dcl = 0.0;
            }
            if faults.over_temperature {
                dcl = 0.0;
                ccl = 0.0;
            }
            if let Some(since) = self.implausible_ns {
                let ramp_ns = ms(p.current_plausibility_ramp_ms).max(1) as f64;
                let left = (1.0 - now_ns.saturating_sub(since) as f64 / ramp_ns).max(0.0);
                dcl *= left;
                ccl *= left;
            }
            self.dcl_a = dcl;
            self.ccl_a = ccl;
        } // else: sensor fault within the grace time, the last limits hold.

        self.transmit(tx);
        self.steps += 1;
        // Keyed off: asleep once the contactor has been out of Closed for the after-run.
        if let Some(sd) = self.shutdown {
            let quiet_since = sd.opened_ns.unwrap_or(sd.keyed_off_ns);
            if self.contactor != ContactorState::Closed
                && now_ns.saturating_sub(quiet_since) >= ms(self.params.after_run_ms)
            {
                self.ignition.sleep();
            }
        }
    }

    fn transmit(&mut self, tx: &mut impl FnMut(CanFrame)) {
        let step = self.steps;
        if self.limits.due(step) {
            let mut d = [0u8; 8];
            encode(&mut d, self.dcl_sig, self.dcl_a);
            encode(&mut d, self.ccl_sig, self.ccl_a);
            tx(self.limits.frame(&mut d));
        }
        // Cyclic, and at once when the contactor state changes: the plant's contactor follows
        // this message (the bench has no coil wire).
        if self.state_msg.due(step) || self.contactor_sent != Some(self.contactor) {
            self.contactor_sent = Some(self.contactor);
            let s = &self.state_sig;
            let f = self.faults;
            let mut d = [0u8; 8];
            encode(&mut d, s.soc, 100.0 * self.soc.unwrap_or(0.0));
            encode_integer(&mut d, s.contactor, self.contactor as u8);
            for (sig, bit) in [
                (s.f_ov, f.over_voltage),
                (s.f_uv, f.under_voltage),
                (s.f_oc, f.over_current),
                (s.f_ot, f.over_temperature),
                (s.f_sensor, f.sensor),
                (s.f_precharge, f.precharge),
                (s.f_contactor, f.contactor),
                (s.f_current_implausible, f.current_implausible),
            ] {
                encode_integer(&mut d, sig, u8::from(bit));
            }
            encode(&mut d, s.voltage, self.voltage_v);
            encode(&mut d, s.current, self.current_a);
            tx(self.state_msg.frame(&mut d));
        }
        if self.cells.due(step) {
            let s = &self.cell_sig;
            let p = &self.params;
            let module_v = self.voltage_v / f64::from(p.modules_in_series);
            let mut d = [0u8; 8];
            encode(&mut d, s.v_min, module_v - 0.5 * p.module_voltage_spread_v);
            encode(&mut d, s.v_max, module_v + 0.5 * p.module_voltage_spread_v);
            encode(&mut d, s.t_min, self.temp_c - 0.5 * p.module_temp_spread_c);
            encode(&mut d, s.t_max, self.temp_c + 0.5 * p.module_temp_spread_c);
            tx(self.cells.frame(&mut d));
        }
    }
}

impl CanDevice for Bms {
    fn step_frames(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut dyn FnMut(CanFrame)) {
        self.step(now_ns, rx, &mut |f| tx(f));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::STEP_PERIOD_NS;
    use plant_rt::test_rng::Xorshift64;

    const MS: u64 = 1_000_000;

    /// What the PLANT node would send: pack voltage, current, temperature and link voltage.
    #[derive(Clone, Copy)]
    struct Sense {
        pack_v: f64,
        current_a: f64,
        temp_c: f64,
        link_v: f64,
    }

    const HEALTHY: Sense = Sense {
        pack_v: 330.0,
        current_a: 10.0,
        temp_c: 25.0,
        link_v: 330.0,
    };

    /// What an open contactor gives the sensors: no current, the link still charged (it bleeds
    /// over seconds). Current with the link at the pack's voltage would be a weld.
    const OPENED: Sense = Sense {
        current_a: 0.0,
        ..HEALTHY
    };

    struct Bench {
        net: Network,
        bms: Bms,
        t_ns: u64,
        frames: Vec<CanFrame>,
    }

    impl Bench {
        fn new(params: BmsParams) -> Self {
            let net = Network::minibus().unwrap();
            let bms = Bms::new(params.with_initial_soc(0.5), &net).unwrap();
            Bench {
                net,
                bms,
                t_ns: 0,
                frames: Vec::new(),
            }
        }

        fn frame(&self, s: Sense) -> CanFrame {
            let m = self.net.message("PLANT_PackSense").unwrap();
            let mut d = [0u8; 8];
            encode(&mut d, m.signal("PackVoltageSensed").unwrap(), s.pack_v);
            encode(&mut d, m.signal("PackCurrentSensed").unwrap(), s.current_a);
            encode(&mut d, m.signal("PackTempSensed").unwrap(), s.temp_c);
            encode(&mut d, m.signal("LinkVoltageSensed").unwrap(), s.link_v);
            m.handle.frame(&d)
        }

        /// One 10 ms step with `sense` (`None`: no frame).
        fn step(&mut self, sense: Option<Sense>) {
            let rx: Vec<CanFrame> = sense.map(|s| self.frame(s)).into_iter().collect();
            let frames = &mut self.frames;
            self.bms.step(self.t_ns, &rx, &mut |f| frames.push(f));
            self.t_ns += STEP_PERIOD_NS;
        }

        /// Steps for `ms` with `sense`.
        fn hold(&mut self, ms: u64, sense: Option<Sense>) {
            let end = self.t_ns + ms * MS;
            while self.t_ns < end {
                self.step(sense);
            }
        }

        /// The signal `name` of the last BMS_State sent.
        fn last_state_signal(&self, name: &str) -> f64 {
            let m = self.net.message("BMS_State").unwrap();
            let f = self
                .frames
                .iter()
                .rev()
                .find(|f| m.handle.matches(f))
                .unwrap();
            decode(f.payload(), m.signal(name).unwrap())
        }

        /// `(ContactorState, BmsFaultPrecharge, BmsFaultOverCurrent)` of the last BMS_State sent.
        fn last_state(&self) -> (f64, f64, f64) {
            (
                self.last_state_signal("ContactorState"),
                self.last_state_signal("BmsFaultPrecharge"),
                self.last_state_signal("BmsFaultOverCurrent"),
            )
        }

        /// Closed on a precharged link (100 ms minimum), then `ms` of healthy sensing.
        fn closed(params: BmsParams, ms: u64) -> Self {
            let mut b = Bench::new(params);
            b.hold(100 + ms, Some(HEALTHY));
            assert_eq!(b.bms.contactor(), ContactorState::Closed);
            b
        }
    }

    /// The link of the bench's precharge circuit, 50 ohm + 0.46 ohm into 1 mF, at `t_ns`.
    fn rc_link_v(pack_v: f64, t_ns: u64) -> f64 {
        pack_v * (1.0 - (-(t_ns as f64 * 1e-9) / (50.46 * 1e-3)).exp())
    }

    #[test]
    fn the_contactor_closes_when_the_link_reaches_95_percent_of_the_pack() {
        let mut b = Bench::new(BmsParams::default());
        let mut closed_at = None;
        let mut link_at_close = 0.0;
        for _ in 0..100 {
            let link_v = rc_link_v(330.0, b.t_ns);
            let t = b.t_ns;
            b.step(Some(Sense {
                link_v,
                current_a: 0.0,
                ..HEALTHY
            }));
            match b.bms.contactor() {
                ContactorState::Precharge => {
                    assert!(closed_at.is_none());
                    assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
                }
                ContactorState::Closed => {
                    if closed_at.is_none() {
                        closed_at = Some(t);
                        link_at_close = link_v;
                    }
                }
                other => panic!("{other:?} at {} ms", t / MS),
            }
        }
        let at = closed_at.expect("closed");
        // 95 % of the RC curve is 3 time constants, 151 ms: the first 10 ms step after it.
        assert_eq!(at, 160 * MS, "closed at {} ms", at / MS);
        assert!(link_at_close >= 0.95 * 330.0 - 0.01, "{link_at_close}");
        assert!(b.bms.dcl_a() > 100.0);
        // Sent at once when it closed, off the 100 ms cycle.
        assert_eq!(b.last_state().0, 2.0);
        let st = b.net.message("BMS_State").unwrap();
        assert_eq!(
            b.frames.iter().filter(|f| st.handle.matches(f)).count(),
            10 + 1,
            "one BMS_State per 100 ms and one at the close"
        );
        assert!(b.bms.trip().is_none());
    }

    #[test]
    fn a_link_already_at_the_pack_voltage_waits_for_the_minimum_precharge_time() {
        let mut b = Bench::new(BmsParams::default());
        b.hold(100, Some(HEALTHY));
        assert_eq!(b.bms.contactor(), ContactorState::Precharge);
        b.step(Some(HEALTHY));
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
    }

    #[test]
    fn a_precharge_that_cannot_complete_ends_in_fault_with_zero_limits() {
        // The link stays at 80 % (a precharge resistor too large, a load on the link).
        let low = Sense {
            link_v: 0.8 * 330.0,
            current_a: 1.0,
            ..HEALTHY
        };
        let mut b = Bench::new(BmsParams::default());
        b.hold(1000, Some(low));
        assert_eq!(b.bms.contactor(), ContactorState::Precharge, "until 1 s");
        b.step(Some(low));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        let trip = b.bms.trip().unwrap();
        assert_eq!(trip.cause, TripCause::PrechargeTimeout);
        assert!(!trip.opened_under_load);
        assert!(b.bms.faults().precharge);
        assert_eq!(b.last_state().0, 4.0);
        assert_eq!(b.last_state().1, 1.0);
        // Latched: a link that comes up later does not close it.
        b.hold(2000, Some(OPENED));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
        assert!(b.bms.faults().precharge);
        // No link voltage at all (a PLANT that does not send it): the same end.
        let mut b = Bench::new(BmsParams::default());
        b.hold(
            1100,
            Some(Sense {
                link_v: 0.0,
                ..HEALTHY
            }),
        );
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        // A pack reading 0 V is not a precharged link, though the link is "within 95 %" of it.
        let mut b = Bench::new(BmsParams::default());
        b.hold(
            1100,
            Some(Sense {
                pack_v: 0.0,
                link_v: 0.0,
                ..OPENED
            }),
        );
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
    }

    #[test]
    fn persistent_over_current_opens_once_the_current_falls_below_the_break_current() {
        let p = BmsParams::default();
        let mut b = Bench::closed(p.clone(), 100);
        let dcl = b.bms.dcl_a();
        // The pack's voltage at that current, so that the current is plausible (a 330 V pack at
        // 170 A is not: the BMS would stop trusting the sensor, and wait for the emergency time
        // to open).
        let (e, r) = p.pack_model(b.bms.soc_estimate().unwrap(), HEALTHY.temp_c);
        let over = Sense {
            current_a: dcl + 40.0,
            pack_v: e - (dcl + 40.0) * r,
            link_v: e - (dcl + 40.0) * r,
            ..HEALTHY
        };
        // 500 ms sets the flag, 500 ms more trips (each 10 ms step counts its 10 ms).
        b.hold(490, Some(over));
        assert!(!b.bms.faults().over_current);
        b.step(Some(over));
        assert!(b.bms.faults().over_current);
        b.hold(490, Some(over));
        assert!(b.bms.trip().is_none(), "persists 500 ms after the flag");
        assert!(
            b.bms.dcl_a() > 100.0,
            "over-current alone leaves the limits"
        );
        b.step(Some(over));
        let trip = b.bms.trip().expect("tripped");
        assert_eq!(trip.cause, TripCause::OverCurrent);
        // Limits 0 at once; still closed while the current is above the break current.
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
        b.hold(100, Some(over));
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
        // The HCU takes the current away: it opens at the first step below 20 A.
        b.step(Some(Sense {
            current_a: 15.0,
            ..HEALTHY
        }));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        let trip = b.bms.trip().unwrap();
        assert!(!trip.opened_under_load);
        assert_eq!(trip.opened_ns.unwrap() - trip.tripped_ns, 110 * MS);
        assert_eq!(b.last_state(), (4.0, 0.0, 1.0));
        // Latched for the run.
        b.hold(3000, Some(OPENED));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
    }

    /// Over the limit for 400 ms of every 500 ms: a persistence timer restarted at each 100 ms
    /// gap and never flagged it. Counted, the flag sets at 650 ms (400 up, 50 down, 150 up) and
    /// the trip follows when 500 ms more are counted after it. Over for a third of the time
    /// (100 of every 300 ms) the count never rises: no flag.
    #[test]
    fn a_flickering_over_current_is_counted_and_trips() {
        let mut b = Bench::closed(BmsParams::default(), 100);
        let over = Sense {
            current_a: b.bms.dcl_a() + 40.0,
            ..HEALTHY
        };
        let flag_at = |b: &mut Bench, on_ms: u64, off_ms: u64, until_ms: u64| {
            let start = b.t_ns;
            while b.t_ns - start < until_ms * MS {
                let phase_ms = (b.t_ns - start) / MS % (on_ms + off_ms);
                b.step(Some(if phase_ms < on_ms { over } else { HEALTHY }));
                if b.bms.faults().over_current {
                    return Some((b.t_ns - start) / MS);
                }
            }
            None
        };
        assert_eq!(flag_at(&mut b, 400, 100, 2000), Some(650));
        let flagged = b.t_ns;
        let mut tripped = None;
        while b.t_ns - flagged < 2000 * MS && tripped.is_none() {
            let phase_ms = (b.t_ns - flagged) / MS % 500;
            b.step(Some(if phase_ms < 400 { over } else { HEALTHY }));
            tripped = b.bms.trip().map(|t| (t.tripped_ns - flagged) / MS);
        }
        let t = tripped.expect("the flickering over-current trips");
        assert!((500..=700).contains(&t), "tripped {t} ms after the flag");
        assert_eq!(b.bms.trip().unwrap().cause, TripCause::OverCurrent);

        let mut b = Bench::closed(BmsParams::default(), 100);
        assert_eq!(flag_at(&mut b, 100, 200, 10_000), None);
        assert!(b.bms.trip().is_none());
    }

    #[test]
    fn a_current_that_never_falls_is_broken_at_the_emergency_time() {
        let mut b = Bench::closed(BmsParams::default(), 100);
        let over = Sense {
            current_a: -200.0,
            ..HEALTHY
        };
        b.hold(1000, Some(over));
        let tripped = b.bms.trip().expect("tripped").tripped_ns;
        b.hold(290, Some(over));
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
        b.step(Some(over));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        let trip = b.bms.trip().unwrap();
        assert!(trip.opened_under_load);
        assert_eq!(trip.opened_ns.unwrap() - tripped, 300 * MS);
    }

    #[test]
    fn transients_shorter_than_their_persistence_do_not_open() {
        let p = BmsParams::default();
        let mut b = Bench::closed(p.clone(), 100);
        let dcl = b.bms.dcl_a();
        for _ in 0..3 {
            // 900 ms over the limit: the flag sets (at 500 ms) but 400 ms later the current is
            // back inside, short of the 500 ms more that open; the count falls at half the rate
            // while inside, so the flag clears 1 s later.
            b.hold(
                900,
                Some(Sense {
                    current_a: dcl + 40.0,
                    ..HEALTHY
                }),
            );
            assert!(b.bms.faults().over_current);
            b.hold(990, Some(HEALTHY));
            assert!(b.bms.faults().over_current, "still counting down");
            b.hold(10, Some(HEALTHY));
            assert!(!b.bms.faults().over_current, "cleared after 1 s inside");
        }
        // 900 ms at 70 degC (critical above 65 for 1 s), 190 ms at 430 V and at 220 V (200 ms).
        b.hold(
            900,
            Some(Sense {
                temp_c: 70.0,
                ..HEALTHY
            }),
        );
        b.hold(100, Some(HEALTHY));
        for pack_v in [430.0, 220.0] {
            b.hold(
                190,
                Some(Sense {
                    pack_v,
                    link_v: pack_v,
                    current_a: 0.0,
                    ..HEALTHY
                }),
            );
            b.hold(100, Some(HEALTHY));
        }
        // A sensing gap inside the timeout and grace: 250 ms without frames.
        b.hold(250, None);
        b.hold(100, Some(HEALTHY));
        assert!(b.bms.trip().is_none(), "{:?}", b.bms.trip());
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
        assert!(b.bms.dcl_a() > 100.0);
    }

    #[test]
    fn critical_temperature_and_voltages_open_after_their_persistence() {
        let cases = [
            (
                Sense {
                    temp_c: 70.0,
                    current_a: 0.0,
                    ..HEALTHY
                },
                1000,
                TripCause::OverTemperature,
            ),
            (
                Sense {
                    pack_v: 430.0,
                    link_v: 430.0,
                    current_a: 0.0,
                    ..HEALTHY
                },
                200,
                TripCause::OverVoltage,
            ),
            (
                Sense {
                    pack_v: 220.0,
                    link_v: 220.0,
                    current_a: 0.0,
                    ..HEALTHY
                },
                200,
                TripCause::UnderVoltage,
            ),
        ];
        for (sense, persistence_ms, cause) in cases {
            let mut b = Bench::closed(BmsParams::default(), 100);
            // Each 10 ms step at the condition counts its 10 ms.
            b.hold(persistence_ms - 10, Some(sense));
            assert!(b.bms.trip().is_none(), "{cause:?}");
            b.step(Some(sense));
            assert_eq!(b.bms.trip().map(|t| t.cause), Some(cause));
            // No current: it opens on the trip's own step.
            assert_eq!(b.bms.contactor(), ContactorState::Fault, "{cause:?}");
        }
    }

    #[test]
    fn lost_sensing_opens_after_the_grace_time_and_the_emergency_time() {
        let mut b = Bench::closed(BmsParams::default(), 500);
        let last_sense = b.t_ns - STEP_PERIOD_NS;
        let mut tripped = None;
        let mut opened = None;
        while b.t_ns <= last_sense + 1000 * MS {
            let t = b.t_ns;
            b.step(None);
            let age_ms = (t - last_sense) / MS;
            if let Some(trip) = b.bms.trip() {
                assert_eq!(trip.cause, TripCause::SensingLost);
                tripped.get_or_insert(age_ms);
                if b.bms.contactor() == ContactorState::Fault {
                    opened.get_or_insert(age_ms);
                    // It cannot see the current: opened as under load.
                    assert!(trip.opened_under_load);
                }
            }
            if age_ms <= 300 {
                assert_eq!(b.bms.contactor(), ContactorState::Closed, "{age_ms} ms");
            }
        }
        // Timeout 100 ms + grace 200 ms: the first step beyond, then the 300 ms emergency time.
        assert_eq!(tripped, Some(310));
        assert_eq!(opened, Some(610));
        // Sensing back: the sensor flag clears, the contactor stays open.
        b.hold(500, Some(OPENED));
        assert!(!b.bms.faults().sensor);
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
    }

    #[test]
    fn bad_protection_parameters_are_refused_naming_the_field() {
        let net = Network::minibus().unwrap();
        let cases: [(&str, BmsParams); 6] = [
            (
                "precharge_link_fraction",
                BmsParams {
                    precharge_link_fraction: 1.5,
                    ..BmsParams::default()
                },
            ),
            (
                "precharge_link_fraction",
                BmsParams {
                    precharge_link_fraction: f64::NAN,
                    ..BmsParams::default()
                },
            ),
            (
                "precharge_timeout_ms",
                BmsParams {
                    precharge_timeout_ms: 50,
                    ..BmsParams::default()
                },
            ),
            (
                "over_temp_open_c",
                BmsParams {
                    over_temp_open_c: 50.0,
                    ..BmsParams::default()
                },
            ),
            (
                "under_voltage_open_v",
                BmsParams {
                    under_voltage_open_v: 250.0,
                    ..BmsParams::default()
                },
            ),
            (
                "break_current_a",
                BmsParams {
                    break_current_a: -1.0,
                    ..BmsParams::default()
                },
            ),
        ];
        for (field, params) in cases {
            let e = Bms::new(params, &net).unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
        assert!(Bms::new(BmsParams::default(), &net).is_ok());
    }

    /// `BmsParams::limits_a` as it was before its temperature terms were split out: the
    /// reference they must match.
    fn limits_reference(p: &BmsParams, soc: f64, temp_c: f64) -> (f64, f64) {
        let n = f64::from(p.modules_in_series);
        let cold = (p.resistance_temp_coeff_per_k * (p.reference_temp_c - temp_c).max(0.0)).exp();
        let (e, r) = (
            n * module_emf_v(soc),
            n * module_resistance_ohm(soc) * p.resistance_scale * cold,
        );
        let taper = |l: f64, headroom_v: f64, band_v: f64| {
            (l * headroom_v / (band_v + l * r)).clamp(0.0, l)
        };
        let dcl = p.dcl_soc_a.at(soc) * p.dcl_temp_factor.at(temp_c);
        let ccl = p.ccl_soc_a.at(soc) * p.ccl_temp_factor.at(temp_c);
        (
            taper(
                dcl,
                e - p.discharge_voltage_min_v,
                p.dcl_taper_start_v - p.discharge_voltage_min_v,
            ),
            taper(
                ccl,
                p.charge_voltage_max_v - e,
                p.charge_voltage_max_v - p.ccl_taper_start_v,
            ),
        )
    }

    #[test]
    fn limits_from_kept_temperature_terms_are_bit_for_bit_the_reference() {
        let p = BmsParams::default();
        let mut rng = Xorshift64::new(0x9E37_79B9_7F4A_7C15);
        let mut unit = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let mut kept: Option<TemperatureTerms> = None;
        let mut temp_c = 25.0;
        for k in 0..20_000 {
            let soc = unit() * 1.1 - 0.05;
            // Whole degrees as sensed, held for a while, now and then any temperature.
            if k % 9 == 0 {
                temp_c = (unit() * 100.0 - 40.0).round();
            } else if k % 31 == 0 {
                temp_c = unit() * 100.0 - 40.0;
            }
            let terms = match kept {
                Some(terms) if terms.temp_bits == temp_c.to_bits() => terms,
                _ => *kept.insert(p.temperature_terms(temp_c)),
            };
            let (a_dcl, a_ccl) = p.limits_at(soc, &terms);
            let (b_dcl, b_ccl) = limits_reference(&p, soc, temp_c);
            assert_eq!(a_dcl.to_bits(), b_dcl.to_bits(), "{soc} {temp_c}");
            assert_eq!(a_ccl.to_bits(), b_ccl.to_bits(), "{soc} {temp_c}");
            let (c_dcl, c_ccl) = p.limits_a(soc, temp_c);
            assert_eq!(c_dcl.to_bits(), b_dcl.to_bits(), "{soc} {temp_c}");
            assert_eq!(c_ccl.to_bits(), b_ccl.to_bits(), "{soc} {temp_c}");
        }
    }

    #[test]
    fn a_link_apart_from_the_pack_while_closed_is_a_dropout_after_50_ms() {
        let p = BmsParams::default();
        // 14 V apart for a second: inside the 15 V margin, nothing.
        let mut b = Bench::closed(p.clone(), 100);
        let near = Sense {
            link_v: HEALTHY.pack_v - 14.0,
            ..HEALTHY
        };
        b.hold(1000, Some(near));
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
        assert!(!b.bms.faults().contactor);
        // 20 V apart: 40 ms is not yet a dropout; 50 ms is.
        let apart = Sense {
            link_v: HEALTHY.pack_v - 20.0,
            current_a: 0.0,
            ..HEALTHY
        };
        b.hold(40, Some(apart));
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
        b.hold(10, Some(apart));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert!(b.bms.faults().contactor);
        let trip = b.bms.trip().unwrap();
        assert_eq!(trip.cause, TripCause::ContactorDropout);
        assert!(!trip.opened_under_load);
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
        assert_eq!(b.last_state_signal("BmsFaultContactor"), 1.0);
        // Latched: the link back at the pack's voltage changes nothing.
        b.hold(500, Some(OPENED));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert!(b.bms.faults().contactor);
    }

    /// A contactor that never closes (the link stuck at 95 % of the pack and a little more) is
    /// taken for dropped out 50 ms after the BMS declared Closed, not 40 (the closing step's
    /// precharge time counted; found by review, stop 26).
    #[test]
    fn a_contactor_that_never_closes_gets_its_50_ms() {
        let mut b = Bench::new(BmsParams::default());
        let stuck = Sense {
            link_v: 0.95 * HEALTHY.pack_v + 0.5,
            current_a: 0.0,
            ..HEALTHY
        };
        let mut closed_at = None;
        while b.bms.trip().is_none() && b.t_ns < 2000 * MS {
            let t = b.t_ns;
            b.step(Some(stuck));
            if b.bms.contactor() == ContactorState::Closed {
                closed_at.get_or_insert(t);
            }
        }
        let trip = b.bms.trip().expect("tripped");
        assert_eq!(trip.cause, TripCause::ContactorDropout);
        let after_ms = (trip.tripped_ns - closed_at.expect("closed")) / MS;
        assert_eq!(
            after_ms, 50,
            "tripped {after_ms} ms after the BMS declared Closed"
        );
    }

    /// A sensor stuck at 0 A while the pack's voltage says about 100 A flow: flagged
    /// implausible. A trip then (over-temperature) does not take the 0 A for "at most 20 A": the
    /// BMS waits for the emergency time and records the opening as under load (it opened at
    /// once, "not under load", found by review, stop 26).
    #[test]
    fn an_implausible_current_is_not_trusted_to_break_the_contactor() {
        let p = BmsParams::default();
        let (e, r) = p.pack_model(0.5, 25.0);
        let stuck = |temp_c: f64| Sense {
            pack_v: e - 100.0 * r,
            link_v: e - 100.0 * r,
            current_a: 0.0,
            temp_c,
        };
        let mut b = Bench::closed(p.clone(), 100);
        b.hold(1000, Some(stuck(25.0)));
        assert!(b.bms.faults().current_implausible);
        b.hold(1000, Some(stuck(70.0)));
        assert_eq!(
            b.bms.trip().expect("tripped").cause,
            TripCause::OverTemperature
        );
        b.hold(300, Some(stuck(70.0)));
        let trip = b.bms.trip().expect("tripped");
        let opened = trip.opened_ns.expect("opened");
        assert_eq!(
            (opened - trip.tripped_ns) / MS,
            u64::from(p.open_emergency_ms)
        );
        assert!(trip.opened_under_load);
        // After the opening, the link at the pack's voltage is a weld on the voltages alone (the
        // current reads 0 A).
        b.hold(300, Some(stuck(70.0)));
        assert_eq!(b.bms.contactor(), ContactorState::Welded);
    }

    /// An over-current persistence of 0 ms would flag (and trip) with no current at all: refused.
    #[test]
    fn a_zero_over_current_persistence_is_refused() {
        let net = Network::minibus().expect("minibus network");
        for p in [
            BmsParams {
                over_current_fault_ms: 0,
                ..BmsParams::default()
            },
            BmsParams {
                over_current_open_ms: 0,
                ..BmsParams::default()
            },
        ] {
            let err = Bms::new(p, &net).expect_err("0 ms refused").to_string();
            assert!(
                err.contains("over_current_") && err.contains("at least 1 ms"),
                "{err}"
            );
        }
    }

    /// Tripped on over-temperature at a small current, the BMS opens at once; what it senses
    /// next says whether the contacts opened.
    #[test]
    fn current_with_the_link_at_the_pack_voltage_after_opening_is_a_weld() {
        let hot = Sense {
            temp_c: 70.0,
            ..HEALTHY
        };
        let opened = || {
            let mut b = Bench::closed(BmsParams::default(), 100);
            b.hold(990, Some(hot));
            assert_eq!(b.bms.contactor(), ContactorState::Closed);
            b.step(Some(hot));
            assert_eq!(b.bms.contactor(), ContactorState::Fault);
            assert_eq!(b.bms.trip().unwrap().cause, TripCause::OverTemperature);
            b
        };
        let welded = Sense {
            current_a: 3.1,
            ..HEALTHY
        };
        let mut b = opened();
        b.hold(190, Some(welded));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        b.hold(10, Some(welded));
        assert_eq!(b.bms.contactor(), ContactorState::Welded);
        assert!(b.bms.faults().contactor);
        assert_eq!(b.last_state().0, 3.0, "sent at once");
        // Latched.
        b.hold(500, Some(OPENED));
        assert_eq!(b.bms.contactor(), ContactorState::Welded);

        // Opened for real: no current.
        let mut b = opened();
        b.hold(1000, Some(OPENED));
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert!(!b.bms.faults().contactor);
        // A current sensor reading 3.1 A of offset, while the link bleeds away from the pack
        // through the plant's 10 kohm x 1 mF (tau 10 s: about 0.32 V per 10 ms): the voltages
        // part by 3 V within about 100 ms, so no weld.
        let bleed_tau_s = 10e3 * 1e-3;
        let mut b = opened();
        for k in 0..100 {
            let t_s = 0.01 * f64::from(k);
            b.step(Some(Sense {
                link_v: HEALTHY.pack_v * (-t_s / bleed_tau_s).exp(),
                ..welded
            }));
        }
        assert_eq!(b.bms.contactor(), ContactorState::Fault);
        assert!(!b.bms.faults().contactor);
    }

    /// Stop 27. Keyed off, the BMS takes its limits to 0 at once and opens its contactor to Open
    /// (no fault) once the current is below the 20 A break current, at the latest 300 ms after
    /// the key-off; it reports for 1 s after the opening and then sleeps. A precharge stops at
    /// once.
    #[test]
    fn keyed_off_the_contactor_opens_to_open_and_the_bms_sleeps_after_its_after_run() {
        let loaded = Sense {
            current_a: 100.0,
            link_v: 300.0,
            pack_v: 300.0,
            ..HEALTHY
        };
        for falls in [true, false] {
            let mut b = Bench::closed(BmsParams::default(), 200);
            b.hold(100, Some(loaded));
            assert!(b.bms.dcl_a() > 100.0);
            b.bms.set_ignition(false);
            let off_at = b.t_ns;
            b.step(Some(loaded));
            assert_eq!(b.bms.dcl_a(), 0.0, "keyed off: no current");
            assert_eq!(b.bms.ccl_a(), 0.0);
            assert_eq!(
                b.bms.contactor(),
                ContactorState::Closed,
                "100 A: not broken"
            );
            let after = if falls { OPENED } else { loaded };
            while b.bms.contactor() == ContactorState::Closed {
                b.step(Some(after));
            }
            let sd = b.bms.shutdown().unwrap();
            let opened = sd.opened_ns.unwrap() - off_at;
            assert_eq!(b.bms.contactor(), ContactorState::Open);
            assert_eq!(
                b.bms.faults(),
                BmsFaults::default(),
                "a shutdown is no fault"
            );
            assert_eq!(b.bms.trip(), None);
            if falls {
                assert_eq!(opened, 10 * MS, "at the first step below 20 A");
                assert!(!sd.opened_under_load);
            } else {
                assert_eq!(opened, 300 * MS, "at the emergency time");
                assert!(sd.opened_under_load);
            }
            assert_eq!(b.last_state().0, 0.0, "Open, sent at once");
            // Awake and reporting for 1 s after the opening, then asleep.
            let opened_at = sd.opened_ns.unwrap();
            let mut last_sent = 0;
            while !b.bms.asleep() {
                b.frames.clear();
                b.step(Some(OPENED));
                if !b.frames.is_empty() {
                    last_sent = b.t_ns - STEP_PERIOD_NS - opened_at;
                }
                assert!(b.t_ns - opened_at <= 1010 * MS, "it sleeps");
            }
            assert_eq!(b.t_ns - STEP_PERIOD_NS - opened_at, 1000 * MS);
            assert!(
                last_sent >= 980 * MS,
                "BMS_Limits to the end of the after-run"
            );
            b.frames.clear();
            b.hold(500, Some(OPENED));
            assert!(b.frames.is_empty(), "asleep: nothing sent");
        }
        // Precharging when keyed off: Open at once.
        let mut b = Bench::new(BmsParams::default());
        b.step(Some(Sense {
            link_v: 50.0,
            ..OPENED
        }));
        assert_eq!(b.bms.contactor(), ContactorState::Precharge);
        b.bms.set_ignition(false);
        b.step(Some(Sense {
            link_v: 80.0,
            ..OPENED
        }));
        assert_eq!(b.bms.contactor(), ContactorState::Open);
    }

    /// Stop 27. A weld found after the key-off's opening (the DC/DC and the inverter's
    /// discharge resistor still fed, the link at the pack's voltage) is kept in the BMS's
    /// non-volatile memory: powered up again, it reports Welded with `BmsFaultContactor` from
    /// its first frame, does not precharge and gives no current; the SOC estimate is kept too.
    #[test]
    fn a_weld_found_at_key_off_is_kept_over_the_key_cycle() {
        let mut b = Bench::closed(BmsParams::default(), 200);
        b.bms.set_ignition(false);
        b.step(Some(OPENED));
        assert_eq!(b.bms.contactor(), ContactorState::Open);
        let fed = Sense {
            current_a: 6.3,
            ..HEALTHY
        };
        b.hold(200, Some(fed));
        assert_eq!(b.bms.contactor(), ContactorState::Welded);
        assert!(b.bms.faults().contactor);
        let memory = b.bms.memory();
        assert!(memory.contactor_welded);
        assert_eq!(memory.soc_estimate, b.bms.soc_estimate());

        let mut up = Bench::new(BmsParams::default());
        up.bms.power_up_with(memory);
        up.hold(1000, Some(fed));
        assert_eq!(up.bms.contactor(), ContactorState::Welded, "no precharge");
        assert_eq!((up.bms.dcl_a(), up.bms.ccl_a()), (0.0, 0.0));
        assert_eq!(up.last_state().0, 3.0);
        assert_eq!(up.last_state_signal("BmsFaultContactor"), 1.0);
        assert!(up.bms.soc_estimate().is_some());

        // Without a weld, the SOC estimate alone carries over and it precharges as at any key-on.
        let mut b = Bench::closed(BmsParams::default(), 200);
        b.bms.set_ignition(false);
        b.hold(1100, Some(OPENED));
        let memory = b.bms.memory();
        assert!(!memory.contactor_welded);
        let mut up = Bench::new(BmsParams::default().with_initial_soc(0.9));
        up.bms.power_up_with(memory);
        up.hold(200, Some(HEALTHY));
        assert_eq!(up.bms.contactor(), ContactorState::Closed);
        let kept = memory.soc_estimate.unwrap();
        assert!(
            (up.bms.soc_estimate().unwrap() - kept).abs() < 1e-4,
            "not 0.9"
        );
    }

    /// Stop 27, found by review: a key-on within 200 ms of the key-off's opening cut the weld
    /// check short, and the new BMS precharged onto welded contacts and closed. The check is now
    /// pending in its memory and runs again at the power-up, before the precharge: current with
    /// the link at the pack's voltage for 200 ms is Welded; contacts that are open (no current)
    /// end it at the first sensing, and the precharge goes on as at any key-on.
    #[test]
    fn a_weld_check_cut_short_by_a_key_on_runs_again_at_the_power_up() {
        let fed = Sense {
            current_a: 6.3,
            ..HEALTHY
        };
        for welded in [true, false] {
            let mut b = Bench::closed(BmsParams::default(), 200);
            b.bms.set_ignition(false);
            b.step(Some(OPENED));
            assert_eq!(b.bms.contactor(), ContactorState::Open);
            let after = if welded { fed } else { OPENED };
            b.hold(100, Some(after));
            let memory = b.bms.memory();
            assert!(memory.weld_check_pending && !memory.contactor_welded);

            let mut up = Bench::new(BmsParams::default());
            up.bms.power_up_with(memory);
            let mut precharged = false;
            for _ in 0..40 {
                up.step(Some(after));
                precharged |= up.bms.contactor() == ContactorState::Precharge;
            }
            if welded {
                assert_eq!(up.bms.contactor(), ContactorState::Welded);
                assert!(up.bms.faults().contactor && !precharged);
            } else {
                assert_eq!(
                    up.bms.contactor(),
                    ContactorState::Closed,
                    "precharged, closed"
                );
                assert!(!up.bms.faults().contactor);
            }
        }
        // Long enough after the opening, nothing is pending.
        let mut b = Bench::closed(BmsParams::default(), 200);
        b.bms.set_ignition(false);
        b.hold(300, Some(OPENED));
        assert!(!b.bms.memory().weld_check_pending);
    }

    /// A current sensor stuck at 0 A while the pack sags under 100 A: the voltage is 47 V below
    /// what the BMS's model gives at 0 A. Flagged after 1 s, latched; the limits then ramp to 0
    /// over 1 s. A current that explains the voltage is never flagged.
    #[test]
    fn a_current_that_does_not_explain_the_voltage_is_implausible() {
        let p = BmsParams::default();
        let (e, r) = p.pack_model(0.5, 25.0);
        let sense = |current_a: f64, true_a: f64| Sense {
            pack_v: e - true_a * r,
            link_v: e - true_a * r,
            current_a,
            temp_c: 25.0,
        };
        let mut b = Bench::closed(p.clone(), 100);
        b.hold(5000, Some(sense(100.0, 100.0)));
        assert!(!b.bms.faults().current_implausible);

        let mut b = Bench::closed(p, 100);
        b.hold(990, Some(sense(0.0, 100.0)));
        assert!(!b.bms.faults().current_implausible);
        let dcl_before = b.bms.dcl_a();
        b.step(Some(sense(0.0, 100.0)));
        assert!(b.bms.faults().current_implausible);
        b.hold(100, Some(sense(0.0, 100.0)));
        assert_eq!(b.last_state_signal("BmsFaultCurrentPlausibility"), 1.0);
        // Half way down the ramp 500 ms after the flag, 0 after 1 s; latched.
        b.hold(400, Some(sense(0.0, 0.0)));
        let half = b.bms.dcl_a() / dcl_before;
        assert!((0.45..=0.55).contains(&half), "{half}");
        b.hold(500, Some(sense(0.0, 0.0)));
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
        assert!(b.bms.faults().current_implausible);
        assert_eq!(
            b.bms.contactor(),
            ContactorState::Closed,
            "a derating, not a trip"
        );
    }

    /// A current sensor stuck at 120 A while only the DC/DC's 3 A flows: implausible after 1 s.
    /// From then on the reading counts neither into the SOC nor as an over-current, so the
    /// limits' ramp to 0 does not turn 120 A "over the limit" into an over-current trip.
    #[test]
    fn an_implausible_current_neither_counts_the_soc_nor_trips_the_contactor() {
        let p = BmsParams {
            initial_soc: Some(0.5),
            ..BmsParams::default()
        };
        let (e, r) = p.pack_model(0.5, 25.0);
        let stuck = Sense {
            pack_v: e - 3.0 * r,
            link_v: e - 3.0 * r,
            current_a: 120.0,
            temp_c: 25.0,
        };
        let mut b = Bench::closed(p, 100);
        b.hold(1100, Some(stuck));
        assert!(b.bms.faults().current_implausible);
        let soc = b.bms.soc_estimate().unwrap();
        b.hold(5000, Some(stuck));
        assert_eq!(b.bms.soc_estimate().unwrap(), soc, "the SOC holds");
        assert_eq!((b.bms.dcl_a(), b.bms.ccl_a()), (0.0, 0.0));
        assert!(!b.bms.faults().over_current);
        assert!(b.bms.trip().is_none(), "{:?}", b.bms.trip());
        assert_eq!(b.bms.contactor(), ContactorState::Closed);
    }
}
