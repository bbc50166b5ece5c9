//! The emulated engine control unit (ECU) as a CAN node.
//!
//! Receives `HCU_EngineCmd` (0x111) and sends `ECU_Status` (0x190, 10 ms). The engine physics
//! (torque lag, idle governor, cranking, fuel) stays in the plant ([`plant_rt::engine::Engine`]):
//! the plant wiring gives [`Ecu::engine_command`] to the engine and feeds its speed, torque, fuel
//! rate and state back through [`Ecu::set_measurements`].
//!
//! Behaviour (numbers are the [`EcuParams`] defaults):
//!
//! - **Command acceptance**: the rolling-counter and checksum rule of
//!   [`crate::device::RxGuard`]; rejected frames are counted and ignored.
//! - **Start/stop**: `Start` sets the run request, `Stop` clears it, `NoRequest` keeps it. The
//!   ECU starts with the run request off.
//! - **Watchdog** ([`EcuParams::watchdog_ms`], 50 ms): when the last accepted command is older,
//!   the torque request becomes 0 and the run request is kept, so a running engine keeps idling
//!   on its governor (a stopped one stays stopped). Not latched: the next accepted command is
//!   used at once. [`Ecu::command_timed_out`] tells it (`ECU_Status` has no bit for it).
//! - **Torque request** is clamped to 0..[`EcuParams::max_torque_request_nm`] (300 Nm, the
//!   signal range); the plant's full-load curve limits it further.
//! - **Ignition** (terminal 15, [`Ecu::set_ignition`]; stop 27): keyed off, the ECU stops the
//!   engine at once (no injection: run request off, torque 0, whatever the HCU asks), reports
//!   for its after-run ([`EcuParams::after_run_ms`], 500 ms) and then sleeps (sends nothing).
//! - **ECU_Status** reports the measured engine speed (rpm), torque, fuel rate (g/s) and the
//!   plant's engine state (Stopped, Cranking, Running; Fault is not produced by this emulation).

use plant_rt::engine::{EngineCommand, EngineState};
use plant_rt::units::rad_s_to_rpm;

use crate::dbc::EncodeMemo;
use crate::dbc::{decode, MessageHandle, Network, SignalHandle};
use crate::device::{CanDevice, DeviceError, Ignition, RxGuard, TxMessage};
use crate::frame::CanFrame;

/// ECU parameters with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EcuParams {
    /// A command older than this is stale: 50 ms (5 missed 10 ms frames).
    pub watchdog_ms: u32,
    /// Largest torque request passed on: 300 Nm.
    pub max_torque_request_nm: f64,
    /// Keyed off, the ECU reports this long before it sleeps: 500 ms (assumed).
    pub after_run_ms: u32,
}

impl Default for EcuParams {
    fn default() -> Self {
        EcuParams {
            watchdog_ms: 50,
            max_torque_request_nm: 300.0,
            after_run_ms: 500,
        }
    }
}

/// The emulated ECU. See the [module documentation](self).
#[derive(Clone, Debug)]
pub struct Ecu {
    params: EcuParams,
    cmd_guard: RxGuard,
    torque_sig: SignalHandle,
    start_stop_sig: SignalHandle,
    status: TxMessage,
    /// `ECU_Status`'s signals (speed, torque, fuel rate, state), encoded only when changed: all
    /// four stand still while the engine is off.
    status_memo: EncodeMemo<4>,
    watchdog_ns: u64,
    steps: u64,
    last_accepted_ns: Option<u64>,
    requested_torque_nm: f64,
    run: bool,
    timed_out: bool,
    speed_rad_s: f64,
    torque_nm: f64,
    fuel_rate_kg_s: f64,
    state: EngineState,
    ignition: Ignition,
}

impl Ecu {
    /// Resolves every handle the ECU needs (set-up; may allocate).
    pub fn new(params: EcuParams, net: &Network) -> Result<Self, DeviceError> {
        if params.watchdog_ms == 0 {
            return Err(DeviceError::InvalidParams(
                "ecu: watchdog_ms must be positive".into(),
            ));
        }
        let cmd = net.message("HCU_EngineCmd")?;
        let st = net.message("ECU_Status")?;
        Ok(Ecu {
            cmd_guard: RxGuard::new(cmd)?,
            torque_sig: cmd.signal("EngineTorqueReq")?,
            start_stop_sig: cmd.signal("EngineStartStopReq")?,
            status: TxMessage::new(net, "ECU_Status")?,
            status_memo: EncodeMemo::new([
                st.signal("EngineSpeed")?,
                st.signal("EngineTorqueActual")?,
                st.signal("EngineFuelRate")?,
                st.signal("EngineState")?,
            ]),
            watchdog_ns: u64::from(params.watchdog_ms) * 1_000_000,
            steps: 0,
            last_accepted_ns: None,
            requested_torque_nm: 0.0,
            run: false,
            timed_out: false,
            speed_rad_s: 0.0,
            torque_nm: 0.0,
            fuel_rate_kg_s: 0.0,
            state: EngineState::Stopped,
            ignition: Ignition::default(),
            params,
        })
    }

    /// Parameters.
    pub fn params(&self) -> &EcuParams {
        &self.params
    }

    /// The received command message (to route frames to this device).
    pub fn command_message(&self) -> MessageHandle {
        self.cmd_guard.handle
    }

    /// What the plant's engine did: crankshaft speed, brake torque, fuel rate and state.
    pub fn set_measurements(
        &mut self,
        speed_rad_s: f64,
        torque_nm: f64,
        fuel_rate_kg_s: f64,
        state: EngineState,
    ) {
        self.speed_rad_s = speed_rad_s;
        self.torque_nm = torque_nm;
        self.fuel_rate_kg_s = fuel_rate_kg_s;
        self.state = state;
    }

    /// The command for the plant's engine: run request and torque request (0 while stale).
    pub fn engine_command(&self) -> EngineCommand {
        EngineCommand {
            run: self.run,
            torque_nm: if self.timed_out {
                0.0
            } else {
                self.requested_torque_nm
            },
        }
    }

    /// Terminal 15, read by wire before a step (module documentation).
    pub fn set_ignition(&mut self, on: bool) {
        self.ignition.set(on);
    }

    /// Keyed off and its after-run over: its step does nothing until it is powered up again.
    pub fn asleep(&self) -> bool {
        self.ignition.asleep()
    }

    /// No accepted command for longer than the watchdog time (or none yet).
    pub fn command_timed_out(&self) -> bool {
        self.timed_out
    }

    /// Counter/checksum statistics of the received commands.
    pub fn command_guard(&self) -> &RxGuard {
        &self.cmd_guard
    }

    /// One 10 ms step at `now_ns`: takes the `HCU_EngineCmd` frames in `rx`, runs the watchdog
    /// and sends `ECU_Status`.
    pub fn step(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut impl FnMut(CanFrame)) {
        if self.ignition.asleep() {
            // Keyed off and asleep: nothing runs until it is powered up again.
            return;
        }
        for frame in rx {
            if self.cmd_guard.accepts(frame) {
                let d = frame.payload();
                self.requested_torque_nm =
                    decode(d, self.torque_sig).clamp(0.0, self.params.max_torque_request_nm);
                match decode(d, self.start_stop_sig) as u8 {
                    1 => self.run = true,
                    2 => self.run = false,
                    _ => {}
                }
                self.last_accepted_ns = Some(now_ns);
            }
        }
        self.timed_out = self
            .last_accepted_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > self.watchdog_ns);
        if let Some(off_ns) = self.ignition.off_for_ns(now_ns) {
            // Keyed off: no injection, whatever the HCU asks.
            self.run = false;
            self.requested_torque_nm = 0.0;
            if off_ns >= u64::from(self.params.after_run_ms) * 1_000_000 {
                self.ignition.sleep();
                return;
            }
        }
        if self.status.due(self.steps) {
            let state: u8 = match self.state {
                EngineState::Stopped => 0,
                EngineState::Cranking => 1,
                EngineState::Running => 2,
            };
            // The state goes through `encode` when it changes: the same bytes as
            // `encode_integer` (its documentation).
            let mut d = self.status_memo.payload([
                rad_s_to_rpm(self.speed_rad_s),
                self.torque_nm,
                self.fuel_rate_kg_s * 1000.0,
                f64::from(state),
            ]);
            tx(self.status.frame(&mut d));
        }
        self.steps += 1;
    }
}

impl CanDevice for Ecu {
    fn step_frames(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut dyn FnMut(CanFrame)) {
        self.step(now_ns, rx, &mut |f| tx(f));
    }
}
