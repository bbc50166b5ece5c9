//! The HCU as a CAN node: the reference controller fed only by frames and writing only frames.
//!
//! Receives `PLANT_Vehicle`, `PLANT_Shafts`, `ECU_Status`, `MCU_Status`, `MCU_Electrical`,
//! `MCU_Thermal`, `BMS_Limits` and `BMS_State`; every [`crate::device::STEP_PERIOD_MS`] it decodes
//! the latest values into [`StrategyInputs`], runs the pure [`reference_strategy`] and sends
//! `HCU_MotorCmd`, `HCU_EngineCmd` and `HCU_DrivelineCmd` (10 ms, rolling counter and checksum
//! filled).
//!
//! Behaviour (numbers are the [`HcuParams`] defaults):
//!
//! - **Protected inputs** (`MCU_Status`, `BMS_Limits`, `BMS_State`) pass the counter/checksum rule
//!   of [`RxGuard`]; rejected frames are ignored.
//! - **BMS data validity**: BMS data is *invalid* when the last accepted `BMS_Limits` is older
//!   than [`HcuParams::bms_limits_timeout_ms`] (100 ms = 5 missed 20 ms frames), the last accepted
//!   `BMS_State` is older than [`HcuParams::bms_state_timeout_ms`] (300 ms = 3 missed 100 ms
//!   frames), or either guard reports a counter or checksum fault (3 consecutive bad frames: a
//!   frozen counter). Before the first frames the data is invalid too. A stopped counter is
//!   rejected frame by frame, so it ends in the same timeout at the latest.
//! - **Safe state** while invalid: the limits given to the strategy are 0 A (so its motor torque
//!   bounds are 0), `StrategyInputs::limp_home` forces engine-only operation, and the motor
//!   command goes out with torque 0, enable 0 and both MCU current limits 0. It ends on the
//!   first step with valid data again. Motor torque is therefore zero at most
//!   100 ms + one 10 ms step after the last valid `BMS_Limits`, plus the MCU's next step.
//! - **Motor limits**: DCL/CCL become motor torque bounds in the strategy (`T <= DCL u / w`,
//!   `T >= -CCL u / w`, with `u` = `McuDcVoltage` and `w` from the ring speed); the motor
//!   envelope is [`torque_limit_nm`] at that speed, voltage and the `MCU_Thermal` winding
//!   temperature. The MCU
//!   current limits sent are the BMS's DCL and CCL.
//! - **MCU fault clear**: the MCU latches `McuFaultWatchdog` when its commands stop and
//!   produces no torque until it accepts a command with `MotorEnableCmd = 0` (which clears the
//!   latch) and then one with 1 (as a PowerPhase-type inverter wants the enable toggled to clear
//!   a fault). While the last accepted `MCU_Status` reports `McuFaultWatchdog`, the HCU
//!   therefore sends enable 0 and torque 0; once the MCU reports the latch clear, enable follows
//!   the strategy again. Torque is back about two 10 ms steps after valid commands reach the MCU.
//! - **High voltage ready**: the motor enable waits for the main contactor. While the last
//!   accepted `BMS_State` does not report `ContactorState` Closed, the motor command
//!   goes out with enable 0 and torque 0: an inverter switching during the precharge would draw
//!   its controller loss through the precharge resistor (300 W holds a 50 ohm precharge at about
//!   262 V instead of the pack's 320 V, `plant_rt::hv_bus`). Until then the strategy is given
//!   zero current limits. **High voltage lost**: with the contactor reported Fault or Welded (the
//!   BMS could not open it: the pack cannot be disconnected, so the HCU does not drive on it), or reported
//!   not closed after it had closed (the BMS opened it under way), the HCU latches the loss:
//!   `StrategyInputs::limp_home` forces engine-only operation as in the safe state (without the
//!   motor's reaction torque on the ring, hybrid operation cannot carry the engine's torque to
//!   the wheels, and the engine would run away), the limits given to the strategy are zero (so
//!   its friction brake takes the whole braking demand at once: the brake blending's fallback
//!   when regeneration is lost), and the motor stays disabled. Only a new precharge sequence,
//!   `ContactorState` Precharge and then Closed, clears it: a contactor reported closed again
//!   without one (closed onto a discharged link) does not re-enable the motor.
//! - **Battery unusable** (stop 24): with the contactor Closed but both BMS limits at most
//!   [`HcuParams::battery_unusable_a`] (1 A) for [`HcuParams::battery_unusable_ms`] (200 ms),
//!   the pack can give and take nothing (the BMS has derated it to 0: an implausible current
//!   sensor, or both temperature factors at 0), so `StrategyInputs::limp_home` forces
//!   engine-only operation as above; without it the strategy's electric launch would wait for
//!   motor torque that never comes. Not latched: it ends once either limit is back to
//!   [`HcuParams::battery_usable_again_a`] (10 A), or the contactor opens. BMS data gone
//!   invalid meanwhile does not end it (it says nothing of the limits; the invalid data's own
//!   safe state holds), and restarts the 200 ms of the entry.
//! - **Ignition** (terminal 15, [`HcuNode::set_ignition`]; stop 27): keyed off, the HCU shuts
//!   the drive down: the motor command goes out with torque 0 and enable 0, the engine command
//!   with Stop and 0 Nm, the driveline command as the strategy decides (the friction brake
//!   follows the brake pedal). It sends them for its after-run ([`HcuParams::after_run_ms`],
//!   500 ms) and then sleeps (sends nothing; the PLANT node's actuators hold the last
//!   command). The BMS opens its contactor on the same wire.

use plant_rt::driver::Pedals;
use plant_rt::motor::{torque_limit_nm, MotorParams};
use plant_rt::params::HybridParams;
use plant_rt::units::{kmh_to_m_s, rpm_to_rad_s};

use super::strategy::{
    reference_strategy, Calibration, StrategyInputs, StrategyOutputs, StrategyParams, StrategyState,
};
use crate::bms::ContactorState;
use crate::dbc::EncodeMemo;
use crate::dbc::{decode, MessageHandle, Network, SignalHandle};
use crate::device::{
    CanDevice, DeviceError, Ignition, RxGuard, RxVerdict, TxMessage, STEP_PERIOD_MS,
};
use crate::frame::CanFrame;

/// HCU node parameters with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HcuParams {
    /// BMS data is invalid when the last accepted `BMS_Limits` is older: 100 ms (5 frames).
    pub bms_limits_timeout_ms: u32,
    /// BMS data is invalid when the last accepted `BMS_State` is older: 300 ms (3 frames).
    pub bms_state_timeout_ms: u32,
    /// The battery is unusable while both BMS limits are at most this: 1 A (the BMS derates to 0
    /// when it can no longer judge its pack, e.g. an implausible current sensor). Engine-only
    /// limp home then, without a latch.
    pub battery_unusable_a: f64,
    /// ... and usable again once either limit reaches this: 10 A (hysteresis, so a limit that
    /// hovers near 0 does not flip the operating mode every frame).
    pub battery_usable_again_a: f64,
    /// ... for this long: 200 ms (10 BMS_Limits frames; the first `BMS_Limits` after the
    /// contactor closes may still carry the 0 A of the precharge).
    pub battery_unusable_ms: u32,
    /// Keyed off, the HCU sends its shutdown commands this long before it sleeps: 500 ms
    /// (assumed).
    pub after_run_ms: u32,
}

impl Default for HcuParams {
    fn default() -> Self {
        HcuParams {
            bms_limits_timeout_ms: 100,
            bms_state_timeout_ms: 300,
            battery_unusable_a: 1.0,
            battery_usable_again_a: 10.0,
            battery_unusable_ms: 200,
            after_run_ms: 500,
        }
    }
}

/// Deliberate defects for negative-control tests ("a check must be able to fail"). All off by
/// default; nothing in the bench sets them outside tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HcuTestSwitches {
    /// Treat BMS data as valid once it has been received, however old or badly protected
    /// (no timeout, no counter/checksum fault): no safe state.
    pub ignore_bms_timeout: bool,
    /// Give the strategy and the MCU the static calibration limits instead of the BMS's DCL/CCL.
    pub ignore_bms_limits: bool,
    /// Never clear the MCU's watchdog latch (enable stays as the strategy wants while the MCU
    /// reports `McuFaultWatchdog`): the MCU stays latched off after a watchdog trip.
    pub skip_mcu_fault_clear: bool,
    /// Never take the battery for unusable (both BMS limits at 0 leave the strategy as it is):
    /// no engine-only limp home on a battery the BMS has derated to nothing.
    pub drive_on_unusable_battery: bool,
}

/// The static limits [`HcuTestSwitches::ignore_bms_limits`] uses: the MCU's hardware current.
const STATIC_LIMIT_A: f64 = 300.0;

#[derive(Clone, Copy, Debug)]
struct InSignals {
    speed: SignalHandle,
    accel: SignalHandle,
    brake: SignalHandle,
    gear: SignalHandle,
    clutch: SignalHandle,
    sun_brake: SignalHandle,
    ring_brake: SignalHandle,
    grade: SignalHandle,
    ring: SignalHandle,
    carrier: SignalHandle,
    engine_speed: SignalHandle,
    engine_torque: SignalHandle,
    engine_state: SignalHandle,
    dc_voltage: SignalHandle,
    winding: SignalHandle,
    mcu_watchdog: SignalHandle,
    dcl: SignalHandle,
    ccl: SignalHandle,
    soc: SignalHandle,
    contactor: SignalHandle,
}

/// The HCU node. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct HcuNode {
    params: HcuParams,
    strategy_params: StrategyParams,
    calibration: Calibration,
    motor: MotorParams,
    vehicle: MessageHandle,
    shafts: MessageHandle,
    ecu_status: MessageHandle,
    mcu_electrical: MessageHandle,
    mcu_thermal: MessageHandle,
    mcu_status: RxGuard,
    bms_limits: RxGuard,
    bms_state: RxGuard,
    sig: InSignals,
    motor_cmd: TxMessage,
    engine_cmd: TxMessage,
    driveline_cmd: TxMessage,
    /// `HCU_MotorCmd`'s signals: torque, enable, direction, DCL, CCL (the limits repeat while
    /// the BMS's do).
    motor_memo: EncodeMemo<5>,
    /// `HCU_EngineCmd`'s: torque, start/stop.
    engine_memo: EncodeMemo<2>,
    /// `HCU_DrivelineCmd`'s: gear, clutch, sun brake, ring brake, friction brake, clutch limit.
    driveline_memo: EncodeMemo<6>,
    inputs: StrategyInputs,
    /// The payloads (as [`CanFrame::payload_bytes`]) last decoded into `inputs` from
    /// `PLANT_Vehicle`, `PLANT_Shafts`, `ECU_Status` and `MCU_Electrical`: a frame with the same
    /// bytes would decode to the values `inputs` holds (only these frames write those fields),
    /// so it is not decoded again. They repeat at standstill and while the engine is off.
    last_vehicle: Option<[u8; 8]>,
    last_shafts: Option<[u8; 8]>,
    last_ecu_status: Option<[u8; 8]>,
    last_mcu_electrical: Option<[u8; 8]>,
    winding_c: f64,
    bms_dcl_a: f64,
    bms_ccl_a: f64,
    last_limits_ns: Option<u64>,
    last_state_ns: Option<u64>,
    bms_valid: bool,
    /// The last accepted `BMS_State` reported the main contactor Closed.
    contactor_closed: bool,
    /// Some accepted `BMS_State` reported the contactor Closed.
    contactor_was_closed: bool,
    /// `ContactorState` of the last accepted `BMS_State` (`None`: none yet, or a value outside
    /// the DBC's table).
    last_contactor: Option<ContactorState>,
    /// High voltage lost, latched: the contactor reported Fault or Welded, or not closed after it had
    /// closed; cleared only by a new precharge sequence (Precharge, then Closed).
    hv_lost: bool,
    /// Both BMS limits at (or near) 0 with the contactor closed: the battery can give and take
    /// nothing, so the strategy runs engine-only ([`HcuParams::battery_unusable_a`]).
    battery_unusable: bool,
    /// Since when both limits have been at most [`HcuParams::battery_unusable_a`].
    limits_near_zero_since_ns: Option<u64>,
    mcu_watchdog_fault: bool,
    state: StrategyState,
    outputs: StrategyOutputs,
    switches: HcuTestSwitches,
    ignition: Ignition,
}

impl HcuNode {
    /// Resolves every handle (set-up; may allocate). The strategy is calibrated for `vehicle`.
    pub fn new(
        params: HcuParams,
        strategy_params: StrategyParams,
        vehicle: &HybridParams,
        net: &Network,
    ) -> Result<Self, DeviceError> {
        if params.bms_limits_timeout_ms == 0 || params.bms_state_timeout_ms == 0 {
            return Err(DeviceError::InvalidParams(
                "hcu: BMS timeouts must be positive".into(),
            ));
        }
        if !(params.battery_unusable_a >= 0.0
            && params.battery_usable_again_a > params.battery_unusable_a
            && params.battery_usable_again_a.is_finite())
        {
            return Err(DeviceError::InvalidParams(format!(
                "hcu: battery_usable_again_a ({} A) must be finite and above battery_unusable_a \
                 ({} A), which must be at least 0",
                params.battery_usable_again_a, params.battery_unusable_a
            )));
        }
        let v = net.message("PLANT_Vehicle")?;
        let sh = net.message("PLANT_Shafts")?;
        let ecu = net.message("ECU_Status")?;
        let st = net.message("MCU_Status")?;
        let el = net.message("MCU_Electrical")?;
        let th = net.message("MCU_Thermal")?;
        let lim = net.message("BMS_Limits")?;
        let bst = net.message("BMS_State")?;
        let mc = net.message("HCU_MotorCmd")?;
        let ec = net.message("HCU_EngineCmd")?;
        let dc = net.message("HCU_DrivelineCmd")?;
        let motor_cmd = TxMessage::new(net, "HCU_MotorCmd")?;
        let engine_cmd = TxMessage::new(net, "HCU_EngineCmd")?;
        let driveline_cmd = TxMessage::new(net, "HCU_DrivelineCmd")?;
        for (t, m) in [(&motor_cmd, mc), (&engine_cmd, ec), (&driveline_cmd, dc)] {
            if t.protection.is_none() {
                return Err(DeviceError::Unprotected(m.name.clone()));
            }
        }
        Ok(HcuNode {
            sig: InSignals {
                speed: v.signal("VehicleSpeed")?,
                accel: v.signal("AccelPedalPos")?,
                brake: v.signal("BrakePedalPos")?,
                gear: v.signal("GearActual")?,
                clutch: v.signal("ClutchState")?,
                sun_brake: v.signal("SunBrakeState")?,
                ring_brake: v.signal("RingBrakeState")?,
                grade: v.signal("RoadGrade")?,
                ring: sh.signal("RingSpeed")?,
                carrier: sh.signal("CarrierSpeed")?,
                engine_speed: ecu.signal("EngineSpeed")?,
                engine_torque: ecu.signal("EngineTorqueActual")?,
                engine_state: ecu.signal("EngineState")?,
                dc_voltage: el.signal("McuDcVoltage")?,
                winding: th.signal("MotorTemp")?,
                mcu_watchdog: st.signal("McuFaultWatchdog")?,
                dcl: lim.signal("DischargeCurrentLimit")?,
                ccl: lim.signal("ChargeCurrentLimit")?,
                soc: bst.signal("Soc")?,
                contactor: bst.signal("ContactorState")?,
            },
            motor_memo: EncodeMemo::new([
                mc.signal("MotorTorqueCmd")?,
                mc.signal("MotorEnableCmd")?,
                mc.signal("MotorDirectionCmd")?,
                mc.signal("McuDischargeCurrentLimit")?,
                mc.signal("McuChargeCurrentLimit")?,
            ]),
            engine_memo: EncodeMemo::new([
                ec.signal("EngineTorqueReq")?,
                ec.signal("EngineStartStopReq")?,
            ]),
            driveline_memo: EncodeMemo::new([
                dc.signal("GearCmd")?,
                dc.signal("ClutchEngageCmd")?,
                dc.signal("SunBrakeEngageCmd")?,
                dc.signal("RingBrakeEngageCmd")?,
                dc.signal("FrictionBrakeTorqueCmd")?,
                dc.signal("ClutchTorqueLimitCmd")?,
            ]),
            vehicle: v.handle,
            shafts: sh.handle,
            ecu_status: ecu.handle,
            mcu_electrical: el.handle,
            mcu_thermal: th.handle,
            mcu_status: RxGuard::new(st)?,
            bms_limits: RxGuard::new(lim)?,
            bms_state: RxGuard::new(bst)?,
            motor_cmd,
            engine_cmd,
            driveline_cmd,
            inputs: StrategyInputs {
                gear: vehicle_start_gear(),
                in_gear: true,
                sun_brake_locked: true,
                ring_brake_open: true,
                ..StrategyInputs::default()
            },
            last_vehicle: None,
            last_shafts: None,
            last_ecu_status: None,
            last_mcu_electrical: None,
            winding_c: vehicle.motor.coolant_temp_c,
            bms_dcl_a: 0.0,
            bms_ccl_a: 0.0,
            last_limits_ns: None,
            last_state_ns: None,
            bms_valid: false,
            contactor_closed: false,
            contactor_was_closed: false,
            last_contactor: None,
            hv_lost: false,
            battery_unusable: false,
            limits_near_zero_since_ns: None,
            mcu_watchdog_fault: false,
            state: StrategyState::default(),
            outputs: StrategyOutputs::default(),
            switches: HcuTestSwitches::default(),
            ignition: Ignition::default(),
            calibration: Calibration::from_params(vehicle),
            motor: vehicle.motor.clone(),
            strategy_params,
            params,
        })
    }

    /// Sets deliberate defects (negative-control tests only).
    pub fn set_test_switches(&mut self, switches: HcuTestSwitches) {
        self.switches = switches;
    }

    /// Parameters.
    pub fn params(&self) -> &HcuParams {
        &self.params
    }

    /// The strategy inputs decoded at the last step (with the safe-state overrides applied).
    pub fn inputs(&self) -> &StrategyInputs {
        &self.inputs
    }

    /// The strategy's last decision.
    pub fn outputs(&self) -> &StrategyOutputs {
        &self.outputs
    }

    /// The strategy's state (mode, gear).
    pub fn strategy_state(&self) -> &StrategyState {
        &self.state
    }

    /// BMS data was valid at the last step (false: safe state, engine-only limp home).
    pub fn bms_valid(&self) -> bool {
        self.bms_valid
    }

    /// The last accepted `BMS_State` reported the main contactor Closed: the motor may be
    /// enabled.
    pub fn contactor_closed(&self) -> bool {
        self.contactor_closed
    }

    /// High voltage is there for the motor: the contactor reported Closed, and not lost since.
    fn hv_ready(&self) -> bool {
        self.contactor_closed && !self.hv_lost
    }

    /// The last accepted `MCU_Status` reported `McuFaultWatchdog`: the HCU sends enable 0 to
    /// clear it.
    pub fn mcu_watchdog_fault(&self) -> bool {
        self.mcu_watchdog_fault
    }

    /// DCL and CCL last received from the BMS (A).
    pub fn bms_limits_a(&self) -> (f64, f64) {
        (self.bms_dcl_a, self.bms_ccl_a)
    }

    /// The messages it reads (to route frames to this node): the eight of the module
    /// documentation.
    pub fn received_messages(&self) -> [MessageHandle; 8] {
        [
            self.vehicle,
            self.shafts,
            self.ecu_status,
            self.mcu_electrical,
            self.mcu_thermal,
            self.mcu_status.handle,
            self.bms_limits.handle,
            self.bms_state.handle,
        ]
    }

    fn take(&mut self, now_ns: u64, frame: &CanFrame) {
        let d = &frame.payload_bytes();
        let s = &self.sig;
        let row = |x: f64| x.round() as u8;
        // `Some(*d)` again: the inputs hold this payload's values already.
        let same = |last: &mut Option<[u8; 8]>| last.replace(*d) == Some(*d);
        if self.vehicle.matches(frame) && frame.len >= self.vehicle.dlc {
            if same(&mut self.last_vehicle) {
                return;
            }
            let i = &mut self.inputs;
            i.vehicle_speed_m_s = kmh_to_m_s(decode(d, s.speed));
            i.pedals = Pedals {
                accelerator: decode(d, s.accel) / 100.0,
                brake: decode(d, s.brake) / 100.0,
            };
            let gear = decode(d, s.gear) as u8;
            i.gear = gear;
            i.in_gear = gear != 0;
            let (c, sb, rb) = (
                row(decode(d, s.clutch)),
                row(decode(d, s.sun_brake)),
                row(decode(d, s.ring_brake)),
            );
            i.clutch_locked = c == 2;
            i.sun_brake_locked = sb == 2;
            i.sun_brake_open = sb == 0;
            i.ring_brake_locked = rb == 2;
            i.ring_brake_open = rb == 0;
            i.grade_pct = decode(d, s.grade);
        } else if self.shafts.matches(frame) && frame.len >= self.shafts.dlc {
            if same(&mut self.last_shafts) {
                return;
            }
            self.inputs.ring_speed_rad_s = rpm_to_rad_s(decode(d, s.ring));
            self.inputs.carrier_speed_rad_s = rpm_to_rad_s(decode(d, s.carrier));
        } else if self.ecu_status.matches(frame) && frame.len >= self.ecu_status.dlc {
            if same(&mut self.last_ecu_status) {
                return;
            }
            self.inputs.engine_speed_rad_s = rpm_to_rad_s(decode(d, s.engine_speed));
            self.inputs.engine_torque_nm = decode(d, s.engine_torque);
            self.inputs.engine_running = row(decode(d, s.engine_state)) == 2;
        } else if self.mcu_electrical.matches(frame) && frame.len >= self.mcu_electrical.dlc {
            if same(&mut self.last_mcu_electrical) {
                return;
            }
            self.inputs.dc_voltage_v = decode(d, s.dc_voltage);
        } else if self.mcu_thermal.matches(frame) && frame.len >= self.mcu_thermal.dlc {
            self.winding_c = decode(d, s.winding);
        } else if self.mcu_status.handle.matches(frame) {
            // Checked for its counter and checksum; the HCU uses the MCU's electrical data and,
            // from here, only the watchdog latch (to clear it).
            if self.mcu_status.check(frame) == RxVerdict::Accepted {
                self.mcu_watchdog_fault = decode(d, s.mcu_watchdog) >= 0.5;
            }
        } else if self.bms_limits.accepts(frame) {
            self.bms_dcl_a = decode(d, s.dcl);
            self.bms_ccl_a = decode(d, s.ccl);
            self.last_limits_ns = Some(now_ns);
        } else if self.bms_state.accepts(frame) {
            self.inputs.soc = decode(d, s.soc) / 100.0;
            let contactor = ContactorState::from_dbc(decode(d, s.contactor) as u8);
            self.contactor_closed = contactor == Some(ContactorState::Closed);
            let fault = matches!(
                contactor,
                Some(ContactorState::Fault | ContactorState::Welded)
            );
            if fault || (self.contactor_was_closed && !self.contactor_closed) {
                self.hv_lost = true;
            } else if self.contactor_closed
                && self.last_contactor == Some(ContactorState::Precharge)
            {
                self.hv_lost = false;
            }
            self.contactor_was_closed |= self.contactor_closed;
            self.last_contactor = contactor;
            self.last_state_ns = Some(now_ns);
        }
    }

    /// One 10 ms step at `now_ns`: takes the frames in `rx`, decides, sends the three commands.
    pub fn step(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut impl FnMut(CanFrame)) {
        if self.ignition.asleep() {
            // Keyed off and asleep: nothing runs until it is powered up again.
            return;
        }
        for frame in rx {
            self.take(now_ns, frame);
        }
        let ms = |v: u32| u64::from(v) * 1_000_000;
        let fresh = |last: Option<u64>, timeout_ms: u32| {
            last.is_some_and(|t| now_ns.saturating_sub(t) <= ms(timeout_ms))
        };
        let valid = fresh(self.last_limits_ns, self.params.bms_limits_timeout_ms)
            && fresh(self.last_state_ns, self.params.bms_state_timeout_ms)
            && !self.bms_limits.counter_fault()
            && !self.bms_limits.checksum_fault()
            && !self.bms_state.counter_fault()
            && !self.bms_state.checksum_fault();
        let valid = valid
            || (self.switches.ignore_bms_timeout
                && self.last_limits_ns.is_some()
                && self.last_state_ns.is_some());
        if valid != self.bms_valid {
            tracing::debug!(now_ns, valid, "HCU: BMS data validity changed");
        }
        self.bms_valid = valid;
        let hv_ready = self.hv_ready();
        let i = &mut self.inputs;
        let motor_speed = self.calibration.motor_reducer_ratio * i.ring_speed_rad_s;
        // The envelope at the measured speed, DC voltage and winding temperature (the MCU's own
        // definition). Not `LimitedTorquePct`: that includes the current limit in the direction
        // of the present command, and a symmetric limit from it starves the engine-speed
        // controller while generating at the CCL (the engine then runs away to 4000 rpm).
        i.motor_torque_limit_nm =
            torque_limit_nm(&self.motor, motor_speed, i.dc_voltage_v, self.winding_c);
        // Without high voltage (not yet closed, or lost) the motor can give or take nothing: the
        // strategy plans with zero limits, so its friction brake carries the whole braking
        // demand instead of counting on regeneration the MCU will not deliver.
        (i.discharge_limit_a, i.charge_limit_a) = if !valid || !hv_ready {
            (0.0, 0.0)
        } else if self.switches.ignore_bms_limits {
            (STATIC_LIMIT_A, STATIC_LIMIT_A)
        } else {
            (self.bms_dcl_a, self.bms_ccl_a)
        };
        let p = &self.params;
        let near_zero = valid
            && hv_ready
            && !self.switches.ignore_bms_limits
            && !self.switches.drive_on_unusable_battery
            && self.bms_dcl_a <= p.battery_unusable_a
            && self.bms_ccl_a <= p.battery_unusable_a;
        if !valid {
            // Invalid data says nothing about the limits: the flag stays as it is (only a limit
            // seen back at 10 A, or the contactor opening, ends it), and the 200 ms start again
            // with the next valid data.
            self.limits_near_zero_since_ns = None;
        } else if near_zero {
            let since = *self.limits_near_zero_since_ns.get_or_insert(now_ns);
            if now_ns.saturating_sub(since) >= ms(p.battery_unusable_ms) {
                self.battery_unusable = true;
            }
        } else {
            self.limits_near_zero_since_ns = None;
            if !hv_ready
                || self.bms_dcl_a >= p.battery_usable_again_a
                || self.bms_ccl_a >= p.battery_usable_again_a
            {
                self.battery_unusable = false;
            }
        }
        i.limp_home = !valid || self.hv_lost || self.battery_unusable;
        let dt = f64::from(STEP_PERIOD_MS) * 1e-3;
        let (state, outputs) = reference_strategy(
            &self.strategy_params,
            &self.calibration,
            &self.state,
            &self.inputs,
            dt,
        );
        self.state = state;
        self.outputs = outputs;
        if let Some(off_ns) = self.ignition.off_for_ns(now_ns) {
            if off_ns >= u64::from(self.params.after_run_ms) * 1_000_000 {
                self.ignition.sleep();
                return;
            }
            // Keyed off: the drive shut down (module documentation).
            let c = &mut self.outputs.command;
            c.motor_enable = false;
            c.motor_torque_nm = 0.0;
            c.engine.run = false;
            c.engine.torque_nm = 0.0;
        }
        self.transmit(valid, tx);
    }

    /// Terminal 15, read by wire before a step (module documentation).
    pub fn set_ignition(&mut self, on: bool) {
        self.ignition.set(on);
    }

    /// Keyed off and its after-run over: its step does nothing until it is powered up again.
    pub fn asleep(&self) -> bool {
        self.ignition.asleep()
    }

    fn transmit(&mut self, valid: bool, tx: &mut impl FnMut(CanFrame)) {
        let c = self.outputs.command;
        // Enable low while the MCU reports its watchdog latch: that clears it (module docs).
        let clearing = self.mcu_watchdog_fault && !self.switches.skip_mcu_fault_clear;
        let enable = valid && self.hv_ready() && c.motor_enable && !clearing;
        // The flags, states and the gear go through `encode` when they change: the same bytes as
        // `encode_integer` (its documentation).
        let mut d = self.motor_memo.payload([
            if enable { c.motor_torque_nm } else { 0.0 },
            f64::from(u8::from(enable)),
            1.0,
            self.inputs.discharge_limit_a,
            self.inputs.charge_limit_a,
        ]);
        tx(self.motor_cmd.frame(&mut d));

        let mut d = self
            .engine_memo
            .payload([c.engine.torque_nm, if c.engine.run { 1.0 } else { 2.0 }]);
        tx(self.engine_cmd.frame(&mut d));

        let mut d = self.driveline_memo.payload([
            f64::from(c.gear),
            f64::from(u8::from(c.clutch_engage)),
            f64::from(u8::from(c.sun_brake_engage)),
            f64::from(u8::from(c.ring_brake_engage)),
            c.friction_brake_nm,
            c.clutch_torque_limit_nm,
        ]);
        tx(self.driveline_cmd.frame(&mut d));
    }
}

/// The gear the plant starts in before the first `PLANT_Vehicle` (the strategy's default gear).
fn vehicle_start_gear() -> u8 {
    super::strategy::gear::URBAN
}

impl CanDevice for HcuNode {
    fn step_frames(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut dyn FnMut(CanFrame)) {
        self.step(now_ns, rx, &mut |f| tx(f));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dbc::encode;
    use crate::device::TxMessage;
    use plant_rt::test_rng::Xorshift64;

    /// The HCU fed only the BMS's two protected messages, every 10 ms step.
    struct BmsFeed {
        net: Network,
        node: HcuNode,
        limits: TxMessage,
        state: TxMessage,
        t_ms: u64,
    }

    impl BmsFeed {
        fn new() -> Self {
            let net = Network::minibus().expect("minibus network");
            let node = HcuNode::new(
                HcuParams::default(),
                StrategyParams::default(),
                &HybridParams::minibus(),
                &net,
            )
            .expect("hcu");
            BmsFeed {
                limits: TxMessage::new(&net, "BMS_Limits").unwrap(),
                state: TxMessage::new(&net, "BMS_State").unwrap(),
                net,
                node,
                t_ms: 0,
            }
        }

        /// `ms` of 10 ms steps with the contactor state and the limits given.
        fn hold(&mut self, ms: u64, contactor: ContactorState, dcl_a: f64, ccl_a: f64) {
            let end = self.t_ms + ms;
            while self.t_ms < end {
                let mut rx = Vec::new();
                if self.t_ms.is_multiple_of(20) {
                    let m = self.net.message("BMS_Limits").unwrap();
                    let mut d = [0u8; 8];
                    encode(&mut d, m.signal("DischargeCurrentLimit").unwrap(), dcl_a);
                    encode(&mut d, m.signal("ChargeCurrentLimit").unwrap(), ccl_a);
                    rx.push(self.limits.frame(&mut d));
                }
                if self.t_ms.is_multiple_of(100) {
                    let m = self.net.message("BMS_State").unwrap();
                    let mut d = [0u8; 8];
                    encode(
                        &mut d,
                        m.signal("ContactorState").unwrap(),
                        f64::from(contactor as u8),
                    );
                    encode(&mut d, m.signal("Soc").unwrap(), 60.0);
                    rx.push(self.state.frame(&mut d));
                }
                self.node.step(self.t_ms * 1_000_000, &rx, &mut |_| {});
                self.t_ms += 10;
            }
        }

        fn limp_home(&self) -> bool {
            self.node.inputs.limp_home
        }
    }

    /// Stop 27. Keyed off, the HCU shuts the drive down: with no BMS data and the accelerator
    /// pressed it runs limp home and asks the engine to run; keyed off, it sends Stop with 0 Nm and the motor disabled, for
    /// its 500 ms after-run, and then nothing.
    #[test]
    fn keyed_off_the_hcu_stops_the_engine_and_sleeps_after_its_after_run() {
        let mut b = BmsFeed::new();
        let net = Network::minibus().unwrap();
        let engine = net.message("HCU_EngineCmd").unwrap();
        let motor = net.message("HCU_MotorCmd").unwrap();
        let (start_stop, enable) = (
            engine.signal("EngineStartStopReq").unwrap(),
            motor.signal("MotorEnableCmd").unwrap(),
        );
        // The driver on the accelerator, at rest.
        let vehicle = net.message("PLANT_Vehicle").unwrap();
        let mut d = [0u8; 8];
        encode(&mut d, vehicle.signal("AccelPedalPos").unwrap(), 50.0);
        encode(&mut d, vehicle.signal("GearActual").unwrap(), 2.0);
        let pedal = vehicle.handle.frame(&d);
        let step = |b: &mut BmsFeed| {
            let mut out = Vec::new();
            b.node
                .step(b.t_ms * 1_000_000, &[pedal], &mut |f| out.push(f));
            b.t_ms += 10;
            let find = |m: &crate::dbc::MessageInfo| {
                out.iter()
                    .find(|f| m.handle.matches(f))
                    .map(|f| f.payload_bytes())
            };
            (find(engine), find(motor))
        };
        for _ in 0..50 {
            step(&mut b);
        }
        let (e, _) = step(&mut b);
        assert!(b.limp_home(), "no BMS data: limp home");
        assert_eq!(
            decode(&e.unwrap(), start_stop),
            1.0,
            "the engine asked to run"
        );
        b.node.set_ignition(false);
        let off_ms = b.t_ms;
        loop {
            let (e, m) = step(&mut b);
            if b.node.asleep() {
                assert!(e.is_none() && m.is_none(), "asleep: nothing sent");
                break;
            }
            assert_eq!(decode(&e.unwrap(), start_stop), 2.0, "keyed off: Stop");
            assert_eq!(
                decode(&m.unwrap(), enable),
                0.0,
                "keyed off: motor disabled"
            );
            assert!(b.t_ms - off_ms <= 510, "it sleeps");
        }
        assert_eq!(b.t_ms - 10 - off_ms, 500, "after its 500 ms after-run");
        let (e, m) = step(&mut b);
        assert!(e.is_none() && m.is_none());
    }

    /// Both limits at 0 with the contactor closed: engine-only limp home after 200 ms, not
    /// before; it holds at 5 A (hysteresis) and ends at 10 A; it is not entered while the
    /// contactor is precharging (limits 0 then too), and a contactor that opens clears it (high
    /// voltage lost takes over).
    #[test]
    fn both_limits_at_zero_for_200_ms_mean_an_unusable_battery() {
        let mut b = BmsFeed::new();
        b.hold(500, ContactorState::Precharge, 0.0, 0.0);
        assert!(
            !b.node.battery_unusable,
            "precharging: limits 0, not unusable"
        );
        b.hold(300, ContactorState::Closed, 100.0, 50.0);
        assert!(!b.limp_home());
        b.hold(190, ContactorState::Closed, 0.0, 0.0);
        assert!(!b.limp_home(), "190 ms");
        b.hold(20, ContactorState::Closed, 0.0, 0.0);
        assert!(b.limp_home(), "210 ms");
        b.hold(500, ContactorState::Closed, 5.0, 5.0);
        assert!(b.limp_home(), "5 A: still unusable");
        b.hold(40, ContactorState::Closed, 10.0, 0.0);
        assert!(!b.limp_home(), "10 A: usable again");
        assert!(!b.node.hv_lost);
        b.hold(300, ContactorState::Closed, 0.0, 0.0);
        assert!(b.node.battery_unusable);
        b.hold(200, ContactorState::Open, 0.0, 0.0);
        assert!(!b.node.battery_unusable);
        assert!(
            b.node.hv_lost && b.limp_home(),
            "opened under way: high voltage lost"
        );
    }

    /// A gap in the BMS's frames (data invalid for 150 ms) with both limits at 0 before and
    /// after it: the battery stays unusable throughout, the HCU never leaves limp home (it left it
    /// for 200 ms while the entry's timer ran again, found by review in stop 26).
    #[test]
    fn an_unusable_battery_stays_unusable_across_a_short_frame_gap() {
        let mut b = BmsFeed::new();
        b.hold(500, ContactorState::Precharge, 0.0, 0.0);
        b.hold(300, ContactorState::Closed, 100.0, 50.0);
        b.hold(300, ContactorState::Closed, 0.0, 0.0);
        assert!(b.node.battery_unusable && b.limp_home());
        for _ in 0..15 {
            b.node.step(b.t_ms * 1_000_000, &[], &mut |_| {});
            b.t_ms += 10;
        }
        assert!(!b.node.bms_valid() && b.limp_home());
        let mut out_of_limp_ms = 0;
        for _ in 0..30 {
            b.hold(10, ContactorState::Closed, 0.0, 0.0);
            if b.node.bms_valid() && !b.limp_home() {
                out_of_limp_ms += 10;
            }
        }
        assert!(b.node.bms_valid());
        assert_eq!(
            out_of_limp_ms, 0,
            "valid data, both limits 0 A, yet out of limp home for {out_of_limp_ms} ms"
        );
        // And it still ends at 10 A.
        b.hold(40, ContactorState::Closed, 10.0, 0.0);
        assert!(!b.limp_home(), "10 A: usable again");
    }

    /// Frames of the four messages whose repeated payloads `take` skips, their signals from three
    /// values each (so that payloads repeat, right after each other and later): the inputs are
    /// those of decoding every frame.
    #[test]
    fn a_repeated_payload_leaves_the_inputs_as_decoding_it_again() {
        let net = Network::minibus().expect("minibus network");
        let vehicle = HybridParams::minibus();
        let names = [
            "PLANT_Vehicle",
            "PLANT_Shafts",
            "ECU_Status",
            "MCU_Electrical",
        ];
        let mut rng = Xorshift64::new(0x0123_4567_89AB_CDEF);
        let mut node = HcuNode::new(
            HcuParams::default(),
            StrategyParams::default(),
            &vehicle,
            &net,
        )
        .expect("hcu");
        for k in 0..4000 {
            let m = net.message(names[k % 4]).expect("message");
            let mut d = [0u8; 8];
            for s in &m.signals {
                encode(
                    &mut d,
                    s.handle,
                    f64::from((rng.next_u64() % 3) as u8) * 7.5,
                );
            }
            let frame = m.handle.frame(&d);
            node.take(0, &frame);
            // A node that decodes every frame: the same frame taken twice.
            let mut fresh = node.clone();
            fresh.last_vehicle = None;
            fresh.last_shafts = None;
            fresh.last_ecu_status = None;
            fresh.last_mcu_electrical = None;
            fresh.take(0, &frame);
            assert_eq!(node.inputs, fresh.inputs, "{k}");
        }
    }
}
