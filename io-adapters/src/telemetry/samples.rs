//! The CAN and event samples of `minibus/can` and `minibus/events`.

use iceoryx2::prelude::ZeroCopySend;

use crate::frame::CanFrame;

/// Direction of a frame at a bench port.
pub mod direction {
    /// Received by the bench (from a device or an external port).
    pub const RX: u8 = 0;
    /// Transmitted by the bench.
    pub const TX: u8 = 1;
}

/// Flag bits of [`CanSample::flags`].
pub mod can_flags {
    /// 29-bit identifier.
    pub const EXTENDED: u8 = 1;
    /// Remote transmission request.
    pub const RTR: u8 = 2;
    /// Error frame.
    pub const ERROR: u8 = 4;
}

/// One CAN frame seen at a bench port, on `minibus/can`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
pub struct CanSample {
    /// Sequence number on this service (per publisher, from 0); loss is counted from gaps.
    pub seq: u64,
    /// Simulated time of the frame, ns.
    pub t_ns: u64,
    /// Wall time, ns since the Unix epoch (0 when unknown).
    pub wall_ns: u64,
    /// Identifier (11 or 29 bits, see `flags`).
    pub id: u32,
    /// Port number of the bench (0 = the internal bus).
    pub port: u8,
    /// [`direction::RX`] or [`direction::TX`].
    pub direction: u8,
    /// [`can_flags`] bits.
    pub flags: u8,
    /// Data length, 0..=8.
    pub len: u8,
    /// Payload; bytes past `len` are zero.
    pub data: [u8; 8],
    /// 1 when fault injection changed, delayed or made up this frame.
    pub fault_injected: u8,
    /// Padding, zero.
    pub reserved: [u8; 7],
}

impl CanSample {
    /// A sample of `frame` (sequence number 0: the publisher numbers it).
    pub fn from_frame(t_ns: u64, port: u8, direction: u8, frame: &CanFrame) -> Self {
        let mut flags = 0;
        if frame.extended {
            flags |= can_flags::EXTENDED;
        }
        if frame.rtr {
            flags |= can_flags::RTR;
        }
        if frame.error {
            flags |= can_flags::ERROR;
        }
        CanSample {
            t_ns,
            id: frame.id,
            port,
            direction,
            flags,
            len: frame.len.min(8),
            data: frame.data,
            ..CanSample::default()
        }
    }

    /// The frame back.
    pub fn frame(&self) -> CanFrame {
        CanFrame {
            id: self.id,
            extended: self.flags & can_flags::EXTENDED != 0,
            rtr: self.flags & can_flags::RTR != 0,
            error: self.flags & can_flags::ERROR != 0,
            len: self.len.min(8),
            data: self.data,
        }
    }
}

/// Kinds of [`EventSample`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum EventKind {
    /// A run started.
    RunStart = 1,
    /// A run stopped (loggers that follow the run close their files on it).
    RunStop = 2,
    /// A fault-injection window opened.
    FaultOpen = 3,
    /// A fault-injection window closed.
    FaultClose = 4,
    /// A check was violated.
    CheckViolation = 5,
    /// Free text.
    Note = 6,
}

impl EventKind {
    /// The kind for a raw code, if it is one.
    pub fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            1 => EventKind::RunStart,
            2 => EventKind::RunStop,
            3 => EventKind::FaultOpen,
            4 => EventKind::FaultClose,
            5 => EventKind::CheckViolation,
            6 => EventKind::Note,
            _ => return None,
        })
    }

    /// Its name in logs.
    pub fn name(self) -> &'static str {
        match self {
            EventKind::RunStart => "run-start",
            EventKind::RunStop => "run-stop",
            EventKind::FaultOpen => "fault-open",
            EventKind::FaultClose => "fault-close",
            EventKind::CheckViolation => "check-violation",
            EventKind::Note => "note",
        }
    }
}

/// A subscriber's announcement on `PREFIX/attach` that it is attached to the publisher of its
/// stream. iceoryx2 waits for room in a subscriber's buffer only once the subscriber has attached
/// to the publisher's connection (in its first `receive` after the publisher appeared); before
/// that, a sample that finds the buffer full is dropped, and what the buffer holds is lost if the
/// publisher leaves first. A lossless (lockstep) publisher therefore waits for these before its
/// first sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
pub struct AttachSample {
    /// The subscriber's iceoryx2 port id.
    pub subscriber_id: u128,
}

/// Bytes of text in an [`EventSample`].
pub const EVENT_TEXT_LEN: usize = 96;

/// One event on `minibus/events`: a code and fixed-size UTF-8 text.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct EventSample {
    /// Sequence number on this service (per publisher, from 0).
    pub seq: u64,
    /// Simulated time, ns.
    pub t_ns: u64,
    /// Wall time, ns since the Unix epoch (0 when unknown).
    pub wall_ns: u64,
    /// [`EventKind`] as `u32`.
    pub kind: u32,
    /// A number that goes with the event (fault or check index, ...), 0 when none.
    pub code: u32,
    /// Bytes used in `text`.
    pub text_len: u32,
    /// UTF-8 text, cut at a character boundary to fit; zero past `text_len`.
    pub text: [u8; EVENT_TEXT_LEN],
    /// Padding, zero.
    pub reserved: u32,
}

impl EventSample {
    /// An event (sequence number 0: the publisher numbers it). Text longer than
    /// [`EVENT_TEXT_LEN`] bytes is cut at a character boundary. No allocation.
    pub fn new(t_ns: u64, kind: EventKind, code: u32, text: &str) -> Self {
        let mut n = text.len().min(EVENT_TEXT_LEN);
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        let mut buf = [0u8; EVENT_TEXT_LEN];
        buf[..n].copy_from_slice(&text.as_bytes()[..n]);
        EventSample {
            seq: 0,
            t_ns,
            wall_ns: 0,
            kind: kind as u32,
            code,
            text_len: n as u32,
            text: buf,
            reserved: 0,
        }
    }

    /// The kind, if the code is known.
    pub fn kind(&self) -> Option<EventKind> {
        EventKind::from_code(self.kind)
    }

    /// The text (empty if it is not UTF-8).
    pub fn text(&self) -> &str {
        let n = (self.text_len as usize).min(EVENT_TEXT_LEN);
        std::str::from_utf8(&self.text[..n]).unwrap_or("")
    }
}
