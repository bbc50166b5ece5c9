//! What the emulated devices ([`crate::mcu`], [`crate::bms`], [`crate::ecu`]) share: the set-up
//! error, the step period, the transmit schedule, the receive-side check of protected messages
//! (rolling counter and checksum) and a helper that runs a device on a [`Transport`].
//!
//! Every device has the same life cycle: `new(params, &Network)` resolves every message and signal
//! handle once (and may allocate); `step(now_ns, rx, tx)` runs every [`STEP_PERIOD_MS`], reads the
//! frames received since the last step, and sends each of its messages at the message's DBC
//! `GenMsgCycleTime` (a step counter inside the device). `step` does no string look-up and no
//! allocation.

use crate::dbc::{checksum, DbcError, MessageHandle, MessageInfo, Network, Protection};
use crate::frame::CanFrame;
use crate::transport::{Transport, TransportError};

/// Period at which every device's `step` must be called: 10 ms, the fastest `GenMsgCycleTime` of
/// the network. Slower messages go out every n-th step.
pub const STEP_PERIOD_MS: u32 = 10;

/// [`STEP_PERIOD_MS`] in nanoseconds.
pub const STEP_PERIOD_NS: u64 = STEP_PERIOD_MS as u64 * 1_000_000;

/// Consecutive rejected frames (wrong counter, or wrong checksum) that set the matching fault bit.
pub const BAD_FRAMES_FOR_FAULT: u32 = 3;

/// Why a device could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// A message or signal the device needs is not in the DBC.
    #[error(transparent)]
    Dbc(#[from] DbcError),
    /// A message the device checks or seals has no `RollingCounter`/`Checksum`.
    #[error("message `{0}` has no rolling counter and checksum, which this device needs")]
    Unprotected(String),
    /// A message the device sends has no `GenMsgCycleTime`, or one that is not a multiple of
    /// the step period.
    #[error("message `{message}`: cycle time {cycle_ms:?} ms is not a positive multiple of the {STEP_PERIOD_MS} ms step")]
    BadCycle {
        /// Message name.
        message: String,
        /// Its cycle time (None: not cyclic).
        cycle_ms: Option<u32>,
    },
    /// A parameter is out of range or inconsistent.
    #[error("invalid device parameter: {0}")]
    InvalidParams(String),
}

/// One message a device sends: handle, protection (if any), and its schedule in steps.
#[derive(Clone, Copy, Debug)]
pub struct TxMessage {
    /// The message.
    pub handle: MessageHandle,
    /// Counter and checksum, when the message carries them.
    pub protection: Option<Protection>,
    /// Sent on every `every_steps`-th step (cycle time / step period).
    pub every_steps: u64,
    counter: u8,
}

impl TxMessage {
    /// Resolves a message the device sends (set-up only).
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    pub fn new(net: &Network, name: &str) -> Result<Self, DeviceError> {
        let info = net.message(name)?;
        let cycle = info.cycle_time_ms;
        let every_steps = match cycle {
            Some(ms) if ms >= STEP_PERIOD_MS && ms % STEP_PERIOD_MS == 0 => {
                u64::from(ms / STEP_PERIOD_MS)
            }
            _ => {
                return Err(DeviceError::BadCycle {
                    message: name.to_string(),
                    cycle_ms: cycle,
                })
            }
        };
        Ok(TxMessage {
            handle: info.handle,
            protection: info.protection,
            every_steps,
            counter: 0,
        })
    }

    /// Whether the message is due on step number `step` (0, n, 2n, ...).
    #[allow(clippy::manual_is_multiple_of)] // `is_multiple_of` is newer than the workspace MSRV (1.85)
    pub fn due(&self, step: u64) -> bool {
        step % self.every_steps == 0
    }

    /// Seals `data` (next rolling counter, checksum) when the message is protected and returns the
    /// frame. The first frame carries counter 0.
    pub fn frame(&mut self, data: &mut [u8; 8]) -> CanFrame {
        if let Some(p) = self.protection {
            p.seal(self.handle.id, data, self.counter);
            self.counter = checksum::next_counter(self.counter);
        }
        self.handle.frame(data)
    }
}

/// The receiver's verdict on one protected frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RxVerdict {
    /// Checksum right and counter = previous + 1 (or the first frame seen): use it.
    Accepted,
    /// Wrong checksum: dropped; the counter reference is not updated.
    BadChecksum,
    /// Right checksum but the counter is not previous + 1 mod 16 (repeated or skipped): dropped;
    /// the counter reference moves to this frame's counter, so one lost frame costs one
    /// rejected frame and the next in-sequence frame is accepted again.
    BadCounter,
}

/// Receive-side check of a protected message (the rule is the same for every device):
///
/// - a frame with a wrong checksum is rejected and counted;
/// - a frame whose rolling counter is not previous + 1 mod 16 is rejected and counted (previous =
///   the counter of the last frame with a right checksum; the very first frame sets it);
/// - [`BAD_FRAMES_FOR_FAULT`] consecutive rejections of one kind set that kind's fault bit, which
///   clears on the next accepted frame.
#[derive(Clone, Copy, Debug)]
pub struct RxGuard {
    /// The checked message.
    pub handle: MessageHandle,
    protection: Protection,
    last_counter: Option<u8>,
    consecutive_bad_checksum: u32,
    consecutive_bad_counter: u32,
    checksum_fault: bool,
    counter_fault: bool,
    rejected_checksum: u64,
    rejected_counter: u64,
    accepted: u64,
}

impl RxGuard {
    /// Guard for a protected message (set-up only).
    pub fn new(info: &MessageInfo) -> Result<Self, DeviceError> {
        let protection = info
            .protection
            .ok_or_else(|| DeviceError::Unprotected(info.name.clone()))?;
        Ok(RxGuard {
            handle: info.handle,
            protection,
            last_counter: None,
            consecutive_bad_checksum: 0,
            consecutive_bad_counter: 0,
            checksum_fault: false,
            counter_fault: false,
            rejected_checksum: 0,
            rejected_counter: 0,
            accepted: 0,
        })
    }

    /// True when `frame` is this guard's message and passes [`RxGuard::check`]; frames of other
    /// messages are ignored without counting.
    pub fn accepts(&mut self, frame: &CanFrame) -> bool {
        self.handle.matches(frame) && self.check(frame) == RxVerdict::Accepted
    }

    /// Checks one frame of the guarded message (the caller has matched its identifier).
    pub fn check(&mut self, frame: &CanFrame) -> RxVerdict {
        let (counter, checksum_ok) = self.protection.check(frame.id, &frame.data);
        if !checksum_ok || frame.len < 8 {
            self.rejected_checksum += 1;
            self.consecutive_bad_checksum += 1;
            if self.consecutive_bad_checksum >= BAD_FRAMES_FOR_FAULT {
                self.checksum_fault = true;
            }
            return RxVerdict::BadChecksum;
        }
        self.consecutive_bad_checksum = 0;
        let in_sequence = self
            .last_counter
            .is_none_or(|prev| counter == checksum::next_counter(prev));
        self.last_counter = Some(counter);
        if !in_sequence {
            self.rejected_counter += 1;
            self.consecutive_bad_counter += 1;
            if self.consecutive_bad_counter >= BAD_FRAMES_FOR_FAULT {
                self.counter_fault = true;
            }
            return RxVerdict::BadCounter;
        }
        self.consecutive_bad_counter = 0;
        self.checksum_fault = false;
        self.counter_fault = false;
        self.accepted += 1;
        RxVerdict::Accepted
    }

    /// [`BAD_FRAMES_FOR_FAULT`] consecutive frames had a wrong checksum (clears on acceptance).
    pub fn checksum_fault(&self) -> bool {
        self.checksum_fault
    }

    /// [`BAD_FRAMES_FOR_FAULT`] consecutive frames had a wrong counter (clears on acceptance).
    pub fn counter_fault(&self) -> bool {
        self.counter_fault
    }

    /// Frames rejected for their checksum since set-up.
    pub fn rejected_checksum(&self) -> u64 {
        self.rejected_checksum
    }

    /// Frames rejected for their counter since set-up.
    pub fn rejected_counter(&self) -> u64 {
        self.rejected_counter
    }

    /// Frames accepted since set-up.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Forgets the last counter: the sender was powered up again (a key-on) and counts from 0,
    /// so its next frame is taken as the first. The statistics and fault bits stay.
    pub fn resync(&mut self) {
        self.last_counter = None;
    }
}

/// Terminal 15, the ignition line, as a device's wire sees it: on, or off since the first step
/// that saw it off. A device keyed off runs its shutdown (its after-run) and then sleeps: it
/// sends nothing more until it is powered up again (a key-on restarts it from its power-on
/// state: the bench's `CanLoop`). On by default.
#[derive(Clone, Copy, Debug, Default)]
pub struct Ignition {
    off: bool,
    off_since_ns: Option<u64>,
    asleep: bool,
}

impl Ignition {
    /// Sets the line (between two steps, as the wire is read).
    pub fn set(&mut self, on: bool) {
        self.off = !on;
        if on {
            self.off_since_ns = None;
        }
    }

    /// The line is on.
    pub fn is_on(&self) -> bool {
        !self.off
    }

    /// At a step at `now_ns`: `None` with the line on, or how long it has been off (0 at the
    /// first step that sees it off), ns.
    pub fn off_for_ns(&mut self, now_ns: u64) -> Option<u64> {
        if !self.off {
            return None;
        }
        let since = *self.off_since_ns.get_or_insert(now_ns);
        Some(now_ns.saturating_sub(since))
    }

    /// The device's after-run is over: it sends nothing until it is powered up again.
    pub fn sleep(&mut self) {
        self.asleep = true;
    }

    /// The device has gone to sleep (keyed off, after-run over).
    pub fn asleep(&self) -> bool {
        self.asleep
    }
}

/// An emulated CAN device, object-safe: what a gateway or an executive task drives.
pub trait CanDevice {
    /// One step at `now_ns` (call every [`STEP_PERIOD_MS`]): reads `rx`, sends through `tx`.
    fn step_frames(&mut self, now_ns: u64, rx: &[CanFrame], tx: &mut dyn FnMut(CanFrame));
}

/// Most frames [`step_on_transport`] drains from a port in one step (on the stack).
pub const MAX_RX_PER_STEP: usize = 64;

/// Runs one device step on a port: drains up to [`MAX_RX_PER_STEP`] received frames into a stack
/// buffer, steps the device and sends what it transmits. No allocation. Returns the number of
/// frames the port refused (queue full, bus-off); a receive error is returned as is.
pub fn step_on_transport(
    device: &mut dyn CanDevice,
    now_ns: u64,
    port: &mut dyn Transport,
) -> Result<u32, TransportError> {
    let mut buf = [CanFrame::standard(0, &[]); MAX_RX_PER_STEP];
    let mut n = 0;
    while n < MAX_RX_PER_STEP {
        match port.try_recv()? {
            Some(f) => {
                buf[n] = f.frame;
                n += 1;
            }
            None => break,
        }
    }
    let mut refused = 0u32;
    device.step_frames(now_ns, &buf[..n], &mut |frame| {
        if port.send(&frame).is_err() {
            refused += 1;
        }
    });
    Ok(refused)
}

/// Moves `value` toward `target` by at most `max_delta`.
pub(crate) fn ramp_toward(value: f64, target: f64, max_delta: f64) -> f64 {
    if target > value {
        (value + max_delta).min(target)
    } else {
        (value - max_delta).max(target)
    }
}

/// Seconds between two step times (0 when time did not advance).
pub(crate) fn dt_s(prev_ns: Option<u64>, now_ns: u64) -> f64 {
    prev_ns.map_or(0.0, |p| now_ns.saturating_sub(p) as f64 * 1e-9)
}
