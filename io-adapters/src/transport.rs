//! The one interface every CAN port implements: the virtual bus, SocketCAN, socketcand.
//!
//! The gateway sees every port the same way: a non-blocking `send` and a non-blocking
//! `try_recv`. Implementations must not block and, on the tick side, must not allocate.

use crate::frame::CanFrame;

/// A frame with the time it was received (end of its transmission on the bus).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TimestampedFrame {
    /// Receive time in ns: bus time for the virtual bus, CLOCK_MONOTONIC for real interfaces.
    pub t_ns: u64,
    /// The frame.
    pub frame: CanFrame,
}

/// Why a port refused a frame or could not deliver one.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The transmit queue is full; the frame was not sent (counted by the port).
    #[error("transmit queue full")]
    TxQueueFull,
    /// The controller is bus-off and sends nothing until it recovers.
    #[error("controller is bus-off")]
    BusOff,
    /// The frame cannot be sent (DLC > 8, error frame, identifier out of range).
    #[error("invalid frame: {0}")]
    InvalidFrame(&'static str),
    /// The port was closed or its peer went away.
    #[error("port closed")]
    Closed,
    /// An operating-system error from a real interface.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// A CAN port: non-blocking send and receive.
pub trait Transport {
    /// Queues `frame` for transmission; never blocks.
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError>;

    /// The next received frame, if one is waiting; never blocks.
    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError>;
}
