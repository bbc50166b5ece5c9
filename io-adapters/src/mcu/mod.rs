//! The emulated motor controller (MCU): a PowerPhase-75-like inverter as a CAN node.
//!
//! Receives `HCU_MotorCmd` (0x110) and sends `MCU_Status` (0x180, 10 ms, counter and checksum),
//! `MCU_Electrical` (0x181, 10 ms) and `MCU_Thermal` (0x300, 100 ms). The plant is not inside:
//! the plant wiring feeds the measured shaft speed, DC-link voltage and current and the
//! temperatures through [`Mcu::set_measurements`] and applies [`Mcu::torque_output_nm`] to the
//! motor model.
//!
//! Behaviour (numbers are the [`McuParams`] defaults):
//!
//! - **Command acceptance.** A command is used only when its checksum is right and its rolling
//!   counter is the previous one + 1 mod 16 ([`crate::device::RxGuard`]: a rejected frame is
//!   counted; 3 consecutive rejections of one kind set `McuFaultChecksum` / `McuFaultCounter`,
//!   which clear on the next accepted frame). Rejected frames do not feed the watchdog.
//! - **Enable and direction.** `MotorEnableCmd = 0` cuts torque at once (gate drive off).
//!   Enabling takes [`McuParams::enable_time_ms`] (20 ms, an assumption: gate-drive supply and
//!   the current sensors' offset check before the first switching): torque follows the command
//!   once an accepted command with the enable bit high is that old, and the state stays Ready
//!   until then. Direction Neutral gives zero torque; Forward applies the command as sent;
//!   Reverse applies its negative (a positive command accelerates backwards).
//! - **Watchdog** ([`McuParams::watchdog_ms`], 50 ms = 5 missed frames). Armed by the first
//!   accepted command. When the last accepted command is older than 50 ms, `McuFaultWatchdog`
//!   latches and the torque ramps to zero at peak torque per [`McuParams::ramp_to_zero_s`]
//!   (0.1 s from 240 Nm, i.e. 2400 Nm/s): zero at most 50 + 100 + 10 (one step) = 160 ms after
//!   the last valid command. **Re-enable**: the latch clears when an accepted command with the
//!   enable bit low arrives; torque comes back the enable time after the next accepted command
//!   with enable high.
//! - **Envelope**: [`plant_rt::motor::torque_limit_nm`] (240 Nm, 75 kW, speed limit,
//!   under-voltage derating 250 to 200 V, shut-off at 200 V and 450 V, thermal derating to the
//!   30 kW continuous rating between 140 and 160 degC winding): the one definition shared with the
//!   plant. On top, the MCU derates *regeneration* above the full-power window: the generating
//!   torque falls linearly from 100 % at 400 V to 0 at the 450 V shut-off, so regenerating cannot
//!   push the DC link further up.
//! - **DC current limit**: |T w| / V <= I_limit in both directions, with I_limit the smaller of
//!   the HCU's `McuDischargeCurrentLimit` / `McuChargeCurrentLimit` and the inverter's own
//!   [`McuParams::hardware_current_limit_a`] (300 A). Before any command the limits are zero.
//! - **Faults**: under-voltage at or below the 200 V shut-off, over-voltage at or above 450 V
//!   (both judged only while enabled: a disabled inverter on a discharged link at key-on waits
//!   for high voltage, it is not faulted),
//!   over-current when |I_dc| exceeds [`McuParams::overcurrent_a`] (330 A), over-temperature at
//!   [`McuParams::overtemp_winding_c`] (170 degC) winding or [`McuParams::overtemp_inverter_c`]
//!   (125 degC) inverter, which also cuts torque. These bits follow the measurement (no latch).
//! - **State**: Off before the first accepted command; Fault while the watchdog latch, a voltage
//!   shut-off or an over-temperature holds; Ready when disabled or in Neutral; Derating when
//!   running with `LimitedTorquePct` below 99.5 %; Running otherwise.
//! - **Active discharge** (stop 26): the MCU also reads `BMS_State` (counter and checksum
//!   checked). Once the BMS has reported the contactor Closed, a report of Open, Welded or Fault
//!   means the pack is (or should be) disconnected: the inverter switches its discharge resistor
//!   across the DC link ([`Mcu::active_discharge`]; the plant's [`plant_rt::hv_bus`], 100 ohm)
//!   until the link is at most [`McuParams::discharged_v`] (60 V, the limit below which a DC
//!   voltage counts as touch-safe), once, and for at most [`McuParams::active_discharge_max_ms`]
//!   (2 s: a resistor rated for pulses). A link still above 60 V then is held up by something
//!   (welded contacts): `McuFaultActiveDischarge` latches, the resistor is switched off. The
//!   inverter gives no torque from the disconnection on. A Precharge or Closed report ends all
//!   of it (the resistor must not fight a precharge); only Closed clears the fault. Before any
//!   Closed (key-on, the first precharge) nothing is discharged. `MCU_Status.McuActiveDischarge`
//!   says when it is on.
//! - **Ignition** (terminal 15, [`Mcu::set_ignition`]; stop 27): keyed off, the inverter gives no
//!   torque (as disabled) and judges no command watchdog (the HCU shuts down too); its active
//!   discharge runs as above when the BMS reports the contactor open, also when it has not
//!   reported Closed since the power-up (a key-off in the precharge). It sleeps (sends nothing)
//!   once it has been off for [`McuParams::after_run_ms`] (500 ms) and no discharge is running.
//! - **LimitedTorquePct**: the torque available now (envelope, voltage, temperature, current
//!   limit, in the direction of the present command, motoring when there is none) over the
//!   undegraded envelope at this speed (full-power voltage, cold winding), in percent.

use plant_rt::motor::{torque_limit_nm, MotorParams};
use plant_rt::units::rad_s_to_rpm;

use crate::bms::ContactorState;
use crate::dbc::EncodeMemo;
use crate::dbc::{decode, encode, MessageHandle, Network, SignalHandle};
use crate::device::{dt_s, ramp_toward, CanDevice, DeviceError, Ignition, RxGuard, TxMessage};
use crate::frame::CanFrame;

/// MCU parameters. [`Default`] is the paper's motor (from the embedded minibus parameter file)
/// with the documented controller numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct McuParams {
    /// The motor whose envelope the controller enforces.
    pub motor: MotorParams,
    /// A command older than this trips the watchdog: 50 ms (5 missed 10 ms frames).
    pub watchdog_ms: u32,
    /// After a watchdog trip the torque falls from peak to zero in this time: 0.1 s.
    pub ramp_to_zero_s: f64,
    /// From the first accepted command with the enable bit high (after a disable) to torque:
    /// 20 ms (assumed; 0 gives torque at once).
    pub enable_time_ms: u32,
    /// The inverter's own DC current limit, both directions: 300 A (75 kW at 250 V).
    pub hardware_current_limit_a: f64,
    /// `McuFaultOverCurrent` above this DC current magnitude: 330 A.
    pub overcurrent_a: f64,
    /// `McuFaultOverTemperature` (and torque off) at this winding temperature: 170 degC.
    pub overtemp_winding_c: f64,
    /// `McuFaultOverTemperature` (and torque off) at this inverter temperature: 125 degC.
    pub overtemp_inverter_c: f64,
    /// The active discharge ends when the DC link is at most this: 60 V (a touch-safe DC
    /// voltage).
    pub discharged_v: f64,
    /// The active discharge runs at most this long: 2 s; the link still above
    /// [`McuParams::discharged_v`] then sets `McuFaultActiveDischarge`.
    pub active_discharge_max_ms: u32,
    /// Keyed off, the MCU reports at least this long (and to the end of a running discharge)
    /// before it sleeps: 500 ms (assumed).
    pub after_run_ms: u32,
}

impl Default for McuParams {
    fn default() -> Self {
        McuParams {
            motor: plant_rt::params::HybridParams::minibus().motor,
            watchdog_ms: 50,
            ramp_to_zero_s: 0.1,
            enable_time_ms: 20,
            hardware_current_limit_a: 300.0,
            overcurrent_a: 330.0,
            overtemp_winding_c: 170.0,
            overtemp_inverter_c: 125.0,
            discharged_v: 60.0,
            active_discharge_max_ms: 2000,
            after_run_ms: 500,
        }
    }
}

/// Inverter state, as in `MCU_Status.McuState`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum McuState {
    /// No command accepted yet.
    #[default]
    Off = 0,
    /// Commands accepted, torque off (disabled or Neutral).
    Ready = 1,
    /// Producing the commanded torque.
    Running = 2,
    /// Watchdog latch, voltage shut-off or over-temperature.
    Fault = 3,
    /// Running with less torque available than the undegraded envelope.
    Derating = 4,
}

impl McuState {
    /// The state of a raw `MCU_Status.McuState` value; `None` for a value the DBC does not
    /// define.
    pub fn from_raw(raw: u8) -> Option<McuState> {
        Some(match raw {
            0 => McuState::Off,
            1 => McuState::Ready,
            2 => McuState::Running,
            3 => McuState::Fault,
            4 => McuState::Derating,
            _ => return None,
        })
    }
}

/// Whether an MCU in `state` with `torque_actual_nm` on its shaft has its inverter switching,
/// which is when the motor's controller loss (docs/model.md, PM motor) is paid: while it
/// produces torque (Running, Derating) and while torque is still ramping down after a
/// disable, a fault or Neutral. Off, Ready and Fault with no torque do not switch.
pub fn inverter_switching(state: McuState, torque_actual_nm: f64) -> bool {
    matches!(state, McuState::Running | McuState::Derating) || torque_actual_nm != 0.0
}

/// The fault bits of `MCU_Status`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct McuFaults {
    /// Watchdog latch (cleared by enable low, then high).
    pub watchdog: bool,
    /// 3 consecutive commands with a wrong checksum.
    pub checksum: bool,
    /// 3 consecutive commands with a repeated or skipped counter.
    pub counter: bool,
    /// DC link at or above the over-voltage shut-off.
    pub over_voltage: bool,
    /// DC link at or below the under-voltage shut-off.
    pub under_voltage: bool,
    /// DC current above the over-current threshold.
    pub over_current: bool,
    /// Winding or inverter over its temperature limit.
    pub over_temperature: bool,
    /// The active discharge ran its maximum time and the link is still above
    /// [`McuParams::discharged_v`] (latched until `BMS_State` reports Closed).
    pub active_discharge: bool,
}

/// Where the active discharge is, since the pack was last reported connected (module
/// documentation, "Active discharge").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Discharge {
    /// Not begun.
    Idle,
    /// The resistor is across the link, since `since_ns`.
    Running { since_ns: u64 },
    /// The link reached [`McuParams::discharged_v`]: nothing more until the next Precharge or
    /// Closed.
    Done,
    /// The maximum time ran out above it: `McuFaultActiveDischarge`, until the next Closed.
    Failed,
}

/// Commanded direction (`MotorDirectionCmd`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Direction {
    /// No torque.
    #[default]
    Neutral,
    /// Torque as commanded.
    Forward,
    /// Torque negated.
    Reverse,
}

/// The last accepted `HCU_MotorCmd`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct MotorCommand {
    /// Torque command.
    pub torque_nm: f64,
    /// Enable bit.
    pub enable: bool,
    /// Direction.
    pub direction: Direction,
    /// DC discharge current limit.
    pub discharge_limit_a: f64,
    /// DC charge (regeneration) current limit.
    pub charge_limit_a: f64,
}

#[derive(Clone, Copy, Debug)]
struct CmdSignals {
    torque: SignalHandle,
    enable: SignalHandle,
    direction: SignalHandle,
    discharge_limit: SignalHandle,
    charge_limit: SignalHandle,
}

#[derive(Clone, Copy, Debug)]
struct ThermalSignals {
    motor: SignalHandle,
    inverter: SignalHandle,
}

/// Measurements the plant feeds in.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Measurements {
    speed_rad_s: f64,
    dc_voltage_v: f64,
    dc_current_a: f64,
    winding_c: f64,
    inverter_c: f64,
}

/// The emulated motor controller. See the [module documentation](self) for its behaviour.
#[derive(Clone, Debug)]
pub struct Mcu {
    params: McuParams,
    cmd_guard: RxGuard,
    cmd_sig: CmdSignals,
    bms_state_guard: RxGuard,
    contactor_sig: SignalHandle,
    /// `BMS_State` has reported Closed since the run's start.
    hv_was_closed: bool,
    /// `BMS_State` reported Open, Welded or Fault after Closed, and no Precharge or Closed
    /// since: the pack is disconnected, no torque.
    hv_disconnected: bool,
    discharge: Discharge,
    status: TxMessage,
    /// `MCU_Status`'s signals (torque, speed, state, the seven fault flags, the active discharge
    /// and its fault), encoded only when changed: the state and the flags rarely change, the
    /// torque and speed not at standstill.
    status_memo: EncodeMemo<12>,
    electrical: TxMessage,
    /// `MCU_Electrical`'s (DC voltage, DC current, limited torque): the last mostly 100 %.
    electrical_memo: EncodeMemo<3>,
    thermal: TxMessage,
    thermal_sig: ThermalSignals,
    watchdog_ns: u64,
    ramp_nm_per_s: f64,
    steps: u64,
    last_step_ns: Option<u64>,
    last_accepted_ns: Option<u64>,
    /// When the enable bit went high (the accepted command that raised it); `None` while low.
    enabled_since_ns: Option<u64>,
    cmd: MotorCommand,
    watchdog_latched: bool,
    meas: Measurements,
    torque_nm: f64,
    available_nm: f64,
    limited_pct: f64,
    state: McuState,
    faults: McuFaults,
    ignore_watchdog: bool,
    no_active_discharge: bool,
    ignition: Ignition,
}

impl Mcu {
    /// Deliberate defect for negative-control tests only: the watchdog never trips (the last
    /// accepted command is held for ever). Off by default.
    pub fn set_ignore_watchdog_for_test(&mut self, ignore: bool) {
        self.ignore_watchdog = ignore;
    }

    /// Deliberate defect for negative-control tests only: the active discharge never starts
    /// (the link keeps its charge). Off by default.
    pub fn set_no_active_discharge_for_test(&mut self, off: bool) {
        self.no_active_discharge = off;
    }

    /// Resolves every handle the MCU needs and checks the parameters (set-up; may allocate).
    pub fn new(params: McuParams, net: &Network) -> Result<Self, DeviceError> {
        if params.watchdog_ms == 0 || params.ramp_to_zero_s <= 0.0 {
            return Err(DeviceError::InvalidParams(
                "mcu: watchdog_ms and ramp_to_zero_s must be positive".into(),
            ));
        }
        if !(params.discharged_v.is_finite() && params.discharged_v >= 0.0)
            || params.active_discharge_max_ms == 0
        {
            return Err(DeviceError::InvalidParams(format!(
                "mcu: discharged_v must be finite and >= 0 (got {}) and active_discharge_max_ms \
                 at least 1 ms (got {})",
                params.discharged_v, params.active_discharge_max_ms
            )));
        }
        let cmd = net.message("HCU_MotorCmd")?;
        let bms = net.message("BMS_State")?;
        let st = net.message("MCU_Status")?;
        let el = net.message("MCU_Electrical")?;
        let th = net.message("MCU_Thermal")?;
        let status = TxMessage::new(net, "MCU_Status")?;
        if status.protection.is_none() {
            return Err(DeviceError::Unprotected(st.name.clone()));
        }
        Ok(Mcu {
            cmd_guard: RxGuard::new(cmd)?,
            cmd_sig: CmdSignals {
                torque: cmd.signal("MotorTorqueCmd")?,
                enable: cmd.signal("MotorEnableCmd")?,
                direction: cmd.signal("MotorDirectionCmd")?,
                discharge_limit: cmd.signal("McuDischargeCurrentLimit")?,
                charge_limit: cmd.signal("McuChargeCurrentLimit")?,
            },
            bms_state_guard: RxGuard::new(bms)?,
            contactor_sig: bms.signal("ContactorState")?,
            hv_was_closed: false,
            hv_disconnected: false,
            discharge: Discharge::Idle,
            status,
            status_memo: EncodeMemo::new([
                st.signal("MotorTorqueActual")?,
                st.signal("MotorSpeed")?,
                st.signal("McuState")?,
                st.signal("McuFaultWatchdog")?,
                st.signal("McuFaultChecksum")?,
                st.signal("McuFaultCounter")?,
                st.signal("McuFaultOverVoltage")?,
                st.signal("McuFaultUnderVoltage")?,
                st.signal("McuFaultOverCurrent")?,
                st.signal("McuFaultOverTemperature")?,
                st.signal("McuActiveDischarge")?,
                st.signal("McuFaultActiveDischarge")?,
            ]),
            electrical: TxMessage::new(net, "MCU_Electrical")?,
            electrical_memo: EncodeMemo::new([
                el.signal("McuDcVoltage")?,
                el.signal("McuDcCurrent")?,
                el.signal("LimitedTorquePct")?,
            ]),
            thermal: TxMessage::new(net, "MCU_Thermal")?,
            thermal_sig: ThermalSignals {
                motor: th.signal("MotorTemp")?,
                inverter: th.signal("InverterTemp")?,
            },
            watchdog_ns: u64::from(params.watchdog_ms) * 1_000_000,
            ramp_nm_per_s: params.motor.peak_torque_nm / params.ramp_to_zero_s,
            steps: 0,
            last_step_ns: None,
            last_accepted_ns: None,
            enabled_since_ns: None,
            cmd: MotorCommand::default(),
            watchdog_latched: false,
            meas: Measurements {
                winding_c: params.motor.coolant_temp_c,
                inverter_c: params.motor.coolant_temp_c,
                ..Measurements::default()
            },
            torque_nm: 0.0,
            available_nm: 0.0,
            limited_pct: 100.0,
            state: McuState::Off,
            faults: McuFaults::default(),
            ignore_watchdog: false,
            no_active_discharge: false,
            ignition: Ignition::default(),
            params,
        })
    }

    /// Parameters.
    pub fn params(&self) -> &McuParams {
        &self.params
    }

    /// The messages the MCU reads (to route frames to this device): `HCU_MotorCmd` and
    /// `BMS_State`.
    pub fn received_messages(&self) -> [MessageHandle; 2] {
        [self.cmd_guard.handle, self.bms_state_guard.handle]
    }

    /// Terminal 15, read by wire before a step (module documentation).
    pub fn set_ignition(&mut self, on: bool) {
        self.ignition.set(on);
    }

    /// Keyed off and its after-run over: its step does nothing until it is powered up again.
    pub fn asleep(&self) -> bool {
        self.ignition.asleep()
    }

    /// Whether the discharge resistor is across the DC link now (module documentation; what
    /// the plant must be given).
    pub fn active_discharge(&self) -> bool {
        matches!(self.discharge, Discharge::Running { .. })
    }

    /// What the plant measures for the controller: motor shaft speed, DC-link voltage and current
    /// (positive drawn from the pack), winding and inverter temperatures. Call before `step`.
    pub fn set_measurements(
        &mut self,
        speed_rad_s: f64,
        dc_voltage_v: f64,
        dc_current_a: f64,
        winding_c: f64,
        inverter_c: f64,
    ) {
        self.meas = Measurements {
            speed_rad_s,
            dc_voltage_v,
            dc_current_a,
            winding_c,
            inverter_c,
        };
    }

    /// The shaft torque the inverter applies now (what the plant's motor must be given).
    pub fn torque_output_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Torque magnitude available now in the direction of the command (all limits).
    pub fn torque_available_nm(&self) -> f64 {
        self.available_nm
    }

    /// `LimitedTorquePct` as sent.
    pub fn limited_torque_pct(&self) -> f64 {
        self.limited_pct
    }

    /// Inverter state as sent.
    pub fn state(&self) -> McuState {
        self.state
    }

    /// Fault bits as sent.
    pub fn faults(&self) -> McuFaults {
        self.faults
    }

    /// The last accepted command.
    pub fn command(&self) -> MotorCommand {
        self.cmd
    }

    /// Counter/checksum statistics of the received commands.
    pub fn command_guard(&self) -> &RxGuard {
        &self.cmd_guard
    }

    /// One 10 ms step at `now_ns`: takes the `HCU_MotorCmd` frames in `rx` (others are ignored),
    /// runs the watchdog and the limits, updates the output torque and sends the messages due.
    pub fn step(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut impl FnMut(CanFrame)) {
        if self.ignition.asleep() {
            // Keyed off and asleep: nothing runs until it is powered up again.
            return;
        }
        for frame in rx {
            if self.cmd_guard.accepts(frame) {
                self.accept(now_ns, frame);
            } else if self.bms_state_guard.accepts(frame) {
                self.accept_bms_state(frame);
            }
        }
        self.update_discharge(now_ns);
        let off_ns = self.ignition.off_for_ns(now_ns);
        if let Some(t) = self.last_accepted_ns {
            if now_ns.saturating_sub(t) > self.watchdog_ns
                && !self.watchdog_latched
                && !self.ignore_watchdog
                && off_ns.is_none()
            {
                tracing::debug!(now_ns, "MCU command watchdog tripped");
                self.watchdog_latched = true;
            }
        }
        let dt = dt_s(self.last_step_ns, now_ns);
        self.last_step_ns = Some(now_ns);
        let enable_ns = u64::from(self.params.enable_time_ms) * 1_000_000;
        let enabled = self
            .enabled_since_ns
            .is_some_and(|t| now_ns.saturating_sub(t) >= enable_ns);
        self.update_torque(dt, enabled && off_ns.is_none());
        self.transmit(tx);
        self.steps += 1;
        let after_run_ns = u64::from(self.params.after_run_ms) * 1_000_000;
        if off_ns.is_some_and(|t| t >= after_run_ns) && !self.active_discharge() {
            self.ignition.sleep();
        }
    }

    fn accept(&mut self, now_ns: u64, frame: &CanFrame) {
        let d = frame.payload();
        let s = &self.cmd_sig;
        let enable = decode(d, s.enable) >= 0.5;
        if !enable {
            self.enabled_since_ns = None;
        } else if self.enabled_since_ns.is_none() {
            self.enabled_since_ns = Some(now_ns);
        }
        self.cmd = MotorCommand {
            torque_nm: decode(d, s.torque),
            enable,
            direction: match decode(d, s.direction) as u8 {
                1 => Direction::Forward,
                2 => Direction::Reverse,
                _ => Direction::Neutral,
            },
            discharge_limit_a: decode(d, s.discharge_limit),
            charge_limit_a: decode(d, s.charge_limit),
        };
        self.last_accepted_ns = Some(now_ns);
        if self.watchdog_latched && !enable {
            tracing::debug!(now_ns, "MCU watchdog latch cleared by enable low");
            self.watchdog_latched = false;
        }
    }

    /// `BMS_State.ContactorState`: whether the pack is connected (module documentation, "Active
    /// discharge"). A value outside the DBC's table changes nothing.
    fn accept_bms_state(&mut self, frame: &CanFrame) {
        use ContactorState::*;
        match ContactorState::from_dbc(decode(frame.payload(), self.contactor_sig) as u8) {
            Some(state @ (Closed | Precharge)) => {
                // A new connection, or an attempt at one: the resistor must not fight the
                // precharge (found by review, stop 26). Only Closed clears the fault.
                self.hv_was_closed |= state == Closed;
                self.hv_disconnected = false;
                if state == Closed || self.discharge != Discharge::Failed {
                    self.discharge = Discharge::Idle;
                }
            }
            // Keyed off, whatever it saw before: an inverter discharges at terminal 15 off (a
            // key-off in the precharge left the link charged, found by review in stop 27).
            Some(Open | Welded | Fault) if self.hv_was_closed || !self.ignition.is_on() => {
                self.hv_disconnected = true
            }
            _ => {}
        }
    }

    /// The active discharge from the link voltage measured and the time it has run.
    fn update_discharge(&mut self, now_ns: u64) {
        let p = &self.params;
        let since_ns = match self.discharge {
            _ if !self.hv_disconnected || self.no_active_discharge => return,
            Discharge::Idle => now_ns,
            Discharge::Running { since_ns } => since_ns,
            Discharge::Done | Discharge::Failed => return,
        };
        let v = self.meas.dc_voltage_v;
        self.discharge = if v <= p.discharged_v {
            Discharge::Done
        } else if now_ns.saturating_sub(since_ns)
            >= u64::from(p.active_discharge_max_ms) * 1_000_000
        {
            tracing::debug!(now_ns, link_v = v, "MCU active discharge failed");
            Discharge::Failed
        } else {
            Discharge::Running { since_ns }
        };
    }

    /// `enabled`: the enable bit has been high for the enable time.
    fn update_torque(&mut self, dt: f64, enabled: bool) {
        let p = &self.params;
        let m = &p.motor;
        let me = self.meas;
        let w = me.speed_rad_s;
        let v = me.dc_voltage_v;
        let over_temp =
            me.winding_c >= p.overtemp_winding_c || me.inverter_c >= p.overtemp_inverter_c;
        let faults = McuFaults {
            watchdog: self.watchdog_latched,
            checksum: self.cmd_guard.checksum_fault(),
            counter: self.cmd_guard.counter_fault(),
            over_voltage: enabled && v >= m.cutoff_voltage_max_v,
            under_voltage: enabled && v <= m.cutoff_voltage_min_v,
            over_current: me.dc_current_a.abs() > p.overcurrent_a,
            over_temperature: over_temp,
            active_discharge: self.discharge == Discharge::Failed,
        };
        let commanded = self.last_accepted_ns.is_some();
        let running = commanded
            && enabled
            && self.cmd.direction != Direction::Neutral
            && !self.watchdog_latched
            && !over_temp
            && !self.hv_disconnected;
        let request = if running {
            match self.cmd.direction {
                Direction::Reverse => -self.cmd.torque_nm,
                _ => self.cmd.torque_nm,
            }
        } else {
            0.0
        };
        // The direction the limits are evaluated in: the request's, or the torque still applied
        // while ramping down, motoring when neither.
        let sense = if request != 0.0 {
            request
        } else {
            self.torque_nm
        };
        let generating = sense * w < 0.0;
        let envelope = torque_limit_nm(m, w, v, me.winding_c);
        let undegraded = torque_limit_nm(m, w, m.full_power_voltage_max_v, m.derate_start_temp_c);
        let regen_factor = if generating && v > m.full_power_voltage_max_v {
            ((m.cutoff_voltage_max_v - v) / (m.cutoff_voltage_max_v - m.full_power_voltage_max_v))
                .clamp(0.0, 1.0)
        } else {
            1.0
        };
        let cmd_limit_a = if generating {
            self.cmd.charge_limit_a
        } else {
            self.cmd.discharge_limit_a
        };
        let current_limit_a = cmd_limit_a.min(p.hardware_current_limit_a).max(0.0);
        // The DC-link current I = P_dc / V with P_dc from the motor's loss model (its own
        // losses, which the controller knows): motoring P_dc <= I_limit V, generating
        // -P_dc <= I_limit V (`motor::torque_within_dc_power_nm`). Until stop 21 this was
        // |T w| / V <= I_limit, which let the losses (up to 18 % at high torque) through.
        let window_w = current_limit_a * v.max(0.0);
        let (motoring_nm, generating_nm) =
            plant_rt::motor::torque_within_dc_power_nm(m, w, window_w, window_w);
        let current_torque = if generating {
            generating_nm
        } else {
            motoring_nm
        };
        let available = if over_temp {
            0.0
        } else {
            (envelope * regen_factor).min(current_torque).max(0.0)
        };
        self.available_nm = available;
        self.limited_pct = if undegraded > 0.0 {
            (100.0 * available / undegraded).clamp(0.0, 100.0)
        } else {
            100.0
        };
        self.torque_nm = if self.watchdog_latched {
            ramp_toward(self.torque_nm, 0.0, self.ramp_nm_per_s * dt).clamp(-available, available)
        } else {
            request.clamp(-available, available)
        };
        let voltage_cut = faults.over_voltage || faults.under_voltage;
        self.state = if !commanded {
            McuState::Off
        } else if self.watchdog_latched || voltage_cut || over_temp {
            McuState::Fault
        } else if !running {
            McuState::Ready
        } else if self.limited_pct < 99.5 {
            McuState::Derating
        } else {
            McuState::Running
        };
        self.faults = faults;
    }

    fn transmit(&mut self, tx: &mut impl FnMut(CanFrame)) {
        let step = self.steps;
        if self.status.due(step) {
            let f = self.faults;
            let flag = |bit: bool| f64::from(u8::from(bit));
            // The state and the flags go through `encode` when they change: the same bytes as
            // `encode_integer` (its documentation).
            let mut d = self.status_memo.payload([
                self.torque_nm,
                rad_s_to_rpm(self.meas.speed_rad_s),
                f64::from(self.state as u8),
                flag(f.watchdog),
                flag(f.checksum),
                flag(f.counter),
                flag(f.over_voltage),
                flag(f.under_voltage),
                flag(f.over_current),
                flag(f.over_temperature),
                flag(self.active_discharge()),
                flag(f.active_discharge),
            ]);
            tx(self.status.frame(&mut d));
        }
        if self.electrical.due(step) {
            let mut d = self.electrical_memo.payload([
                self.meas.dc_voltage_v,
                self.meas.dc_current_a,
                self.limited_pct,
            ]);
            tx(self.electrical.frame(&mut d));
        }
        if self.thermal.due(step) {
            let s = &self.thermal_sig;
            let mut d = [0u8; 8];
            encode(&mut d, s.motor, self.meas.winding_c);
            encode(&mut d, s.inverter, self.meas.inverter_c);
            tx(self.thermal.frame(&mut d));
        }
    }
}

impl CanDevice for Mcu {
    fn step_frames(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut dyn FnMut(CanFrame)) {
        self.step(now_ns, rx, &mut |f| tx(f));
    }
}
