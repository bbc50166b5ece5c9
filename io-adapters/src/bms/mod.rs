//! The emulated battery management system (BMS) of the 300 V 15 Ah NiMH pack (25 x 12 V modules)
//! as a CAN node.
//!
//! The BMS senses the pack **only** through `PLANT_PackSense` (0x202: voltage, current, one
//! temperature) and sends `BMS_Limits` (0x100, 20 ms), `BMS_State` (0x1A0, 100 ms), both with a
//! rolling counter and checksum, and `BMS_Cells` (0x310, 100 ms).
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
//! - **Contactor**: Open until the first step, then Precharge for [`BmsParams::precharge_ms`]
//!   (300 ms), then Closed. While not Closed both limits are 0.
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
//!   current exceeds CCL + 20 A for 500 ms (reported only), over-temperature above 60 degC for
//!   1 s (both limits 0).
//! - **Sensor fault**: no `PLANT_PackSense` for more than 100 ms (or none yet, after the
//!   precharge) sets `BmsFaultSensor`; the limits keep their last values for a grace time of
//!   200 ms more and are 0 after it; SOC is not integrated without sensing. A new frame clears it.
//! - **Cells** are derived from the one pack measurement: module voltage min/max =
//!   V / n -/+ half of [`BmsParams::module_voltage_spread_v`] (50 mV), temperature min/max =
//!   T -/+ half of [`BmsParams::module_temp_spread_c`] (2 K): an assumed, fixed imbalance.

use plant_rt::battery::{module_emf_v, module_resistance_ohm};
use plant_rt::engine::interpolate;

use crate::dbc::{decode, encode, encode_integer, MessageHandle, Network, SignalHandle};
use crate::device::{dt_s, CanDevice, DeviceError, TxMessage};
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
    /// Precharge time before the contactor closes: 300 ms.
    pub precharge_ms: u32,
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
    /// Over-current persists: 500 ms.
    pub over_current_fault_ms: u32,
    /// Over-temperature fault above: 60 degC.
    pub over_temp_c: f64,
    /// Over-temperature persists: 1000 ms.
    pub over_temp_fault_ms: u32,
    /// Sensor fault when no `PLANT_PackSense` for longer than: 100 ms.
    pub sensor_timeout_ms: u32,
    /// After the sensor fault the limits go to 0 after: 200 ms.
    pub sensor_grace_ms: u32,
    /// Assumed module voltage spread (max - min): 0.05 V.
    pub module_voltage_spread_v: f64,
    /// Assumed module temperature spread (max - min): 2 K.
    pub module_temp_spread_c: f64,
}

impl Default for BmsParams {
    fn default() -> Self {
        BmsParams {
            modules_in_series: 25,
            capacity_ah: 15.0,
            initial_soc: None,
            precharge_ms: 300,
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
            sensor_timeout_ms: 100,
            sensor_grace_ms: 200,
            module_voltage_spread_v: 0.05,
            module_temp_spread_c: 2.0,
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
    soc: Option<f64>,
    contactor: ContactorState,
    ov: Debounced,
    uv: Debounced,
    oc: Debounced,
    ot: Debounced,
    faults: BmsFaults,
    dcl_a: f64,
    ccl_a: f64,
    /// The limits' temperature terms at the last temperature they were formed at.
    temperature_terms: Option<TemperatureTerms>,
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
            soc: params.initial_soc,
            contactor: ContactorState::Open,
            ov: Debounced::default(),
            uv: Debounced::default(),
            oc: Debounced::default(),
            ot: Debounced::default(),
            faults: BmsFaults::default(),
            dcl_a: 0.0,
            ccl_a: 0.0,
            temperature_terms: None,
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

    /// One 10 ms step at `now_ns`: takes the `PLANT_PackSense` frames in `rx` (the last one
    /// wins), integrates the SOC, updates faults and limits, sends the messages due.
    pub fn step(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut impl FnMut(CanFrame)) {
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
        if fresh(self.last_sense_ns) {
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
                self.last_sense_ns = Some(now_ns);
                if self.soc.is_none() {
                    self.soc = Some(p.soc_from_ocv(self.voltage_v));
                }
            }
        }

        self.contactor = if now_ns.saturating_sub(start) >= ms(p.precharge_ms) {
            ContactorState::Closed
        } else {
            ContactorState::Precharge
        };

        let sensing = fresh(self.last_sense_ns);
        let sensor_fault = !sensing && self.contactor == ContactorState::Closed;
        let since_sense = self
            .last_sense_ns
            .map_or(now_ns.saturating_sub(start), |t| now_ns.saturating_sub(t));
        let grace_over = since_sense > ms(p.sensor_timeout_ms) + ms(p.sensor_grace_ms);
        let (v, i, t) = (self.voltage_v, self.current_a, self.temp_c);
        let faults = if sensing {
            BmsFaults {
                over_voltage: self
                    .ov
                    .update(v > p.over_voltage_v, dt_ns, ms(p.voltage_fault_ms)),
                under_voltage: self
                    .uv
                    .update(v < p.under_voltage_v, dt_ns, ms(p.voltage_fault_ms)),
                over_current: self.oc.update(
                    i > self.dcl_a + p.over_current_margin_a
                        || -i > self.ccl_a + p.over_current_margin_a,
                    dt_ns,
                    ms(p.over_current_fault_ms),
                ),
                over_temperature: self.ot.update(
                    t > p.over_temp_c,
                    dt_ns,
                    ms(p.over_temp_fault_ms),
                ),
                sensor: false,
            }
        } else {
            BmsFaults {
                sensor: sensor_fault,
                ..self.faults
            }
        };
        self.faults = faults;

        if self.contactor != ContactorState::Closed || (faults.sensor && grace_over) {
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
            self.dcl_a = dcl;
            self.ccl_a = ccl;
        } // else: sensor fault within the grace time, the last limits hold.

        self.transmit(tx);
        self.steps += 1;
    }

    fn transmit(&mut self, tx: &mut impl FnMut(CanFrame)) {
        let step = self.steps;
        if self.limits.due(step) {
            let mut d = [0u8; 8];
            encode(&mut d, self.dcl_sig, self.dcl_a);
            encode(&mut d, self.ccl_sig, self.ccl_a);
            tx(self.limits.frame(&mut d));
        }
        if self.state_msg.due(step) {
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
    use plant_rt::test_rng::Xorshift64;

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
}
