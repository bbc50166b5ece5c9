//! socketcand: the TCP protocol that puts a CAN bus on the network (linux-can/socketcand).
//!
//! - [`protocol`]: pure, incremental parser and encoder of the protocol's elements;
//! - [`SocketcandServer`]: the bench as a socketcand server; its tick side is a
//!   [`SocketcandPort`], a [`Transport`](crate::Transport) like any other port;
//! - [`SocketcandClient`]: the bench as a client of a remote socketcand
//!   (`socketcand://HOST:PORT/BUS`), also a `Transport`.
//!
//! The protocol carries data frames (standard and extended) and, from server to client, error
//! frames (`< error .. >`); it has no remote frames, so both ports refuse them.

mod client;
pub mod protocol;
mod server;

pub use client::{ClientConfig, SocketcandClient};
pub use server::{ServerConfig, ServerStats, SocketcandPort, SocketcandServer};

use std::net::SocketAddr;

use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use crate::transport::{TimestampedFrame, TransportError};
use plant_rt::executive::RingReceiver;

/// Why a socketcand server or client could not start.
#[derive(Debug, thiserror::Error)]
pub enum SocketcandError {
    /// The listening address could not be bound.
    #[error("cannot listen on {0}: {1}")]
    Bind(SocketAddr, #[source] std::io::Error),
    /// The I/O thread or its runtime could not start.
    #[error("cannot start the socketcand I/O thread: {0}")]
    Runtime(#[source] std::io::Error),
    /// A bus name that socketcand does not allow (empty or longer than 16).
    #[error("bad bus name '{0}': 1 to 16 characters")]
    BadBusName(String),
    /// The server could not be reached.
    #[error("cannot connect to socketcand at {addr}: {source}")]
    Connect {
        /// `HOST:PORT` as given.
        addr: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The server answered the handshake with something else than expected.
    #[error("socketcand handshake failed: expected {expected}, got '{got}'")]
    Handshake {
        /// What the protocol requires at this point.
        expected: &'static str,
        /// What the server sent.
        got: String,
    },
}

/// Refuses frames socketcand cannot carry. `error_ok`: error frames are allowed (server side).
pub(crate) fn check_frame(frame: &CanFrame, error_ok: bool) -> Result<(), TransportError> {
    if frame.len > 8 {
        return Err(TransportError::InvalidFrame("DLC above 8"));
    }
    if frame.rtr {
        return Err(TransportError::InvalidFrame(
            "socketcand cannot carry remote frames",
        ));
    }
    if frame.error {
        return if error_ok {
            Ok(())
        } else {
            Err(TransportError::InvalidFrame(
                "a socketcand client cannot send error frames",
            ))
        };
    }
    let max = if frame.extended {
        EXTENDED_ID_MAX
    } else {
        STANDARD_ID_MAX
    };
    if frame.id > max {
        return Err(TransportError::InvalidFrame("identifier out of range"));
    }
    Ok(())
}

/// Wall-clock time in ns since the Unix epoch, as socketcand stamps frames.
/// The receive half of a port backed by an SPSC ring from an I/O thread: the next frame, none
/// yet, or `Closed` once the I/O thread has gone.
pub(crate) fn ring_try_recv(
    rx: &mut RingReceiver<TimestampedFrame>,
) -> Result<Option<TimestampedFrame>, TransportError> {
    match rx.pop() {
        Some(f) => Ok(Some(f)),
        None if rx.is_abandoned() => Err(TransportError::Closed),
        None => Ok(None),
    }
}

pub(crate) fn unix_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
