//! Linux SocketCAN transport (`socketcan://IFACE`), crate `socketcan`.
//!
//! A raw CAN socket in non-blocking mode, classic frames, with every error class subscribed (error
//! frames come in as [`CanFrame`]s with `error` set) and kernel receive time stamps
//! (`SO_TIMESTAMPNS`, converted to CLOCK_MONOTONIC). `send` and `try_recv` are single system
//! calls that never block, so the tick may own the port directly; no I/O thread is needed.
//!
//! Needs a kernel with `AF_CAN` (and, for tests, `vcan`); where there is none, [`SocketCanPort::open`]
//! says so.

use std::io::ErrorKind;

use socketcan::{CanSocket, EmbeddedFrame, Frame, Socket, SocketOptions};

use crate::candump::{CAN_ERR_FLAG, CAN_ERR_MASK};
use crate::frame::{CanFrame, EXTENDED_ID_MAX, STANDARD_ID_MAX};
use crate::transport::{TimestampedFrame, Transport, TransportError};
use crate::uri::TransportUri;

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;

/// Why a SocketCAN port could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SocketCanError {
    /// The kernel has no SocketCAN (`AF_CAN`).
    #[error("this kernel has no SocketCAN (AF_CAN): {0}; load the 'can' and 'can-raw' modules")]
    NoAfCan(#[source] std::io::Error),
    /// No interface of that name.
    #[error(
        "CAN interface '{0}' does not exist (for a virtual one: ip link add dev {0} type vcan)"
    )]
    NoInterface(String),
    /// The interface exists but is down.
    #[error("CAN interface '{0}' is down (ip link set up {0})")]
    InterfaceDown(String),
    /// The URI is not `socketcan://`.
    #[error("not a socketcan:// URI: {0}")]
    NotSocketCan(String),
    /// Another operating-system error while opening or configuring the socket.
    #[error("cannot open CAN interface '{iface}': {source}")]
    Io {
        /// Interface name.
        iface: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// A SocketCAN interface as a [`Transport`].
#[derive(Debug)]
pub struct SocketCanPort {
    socket: CanSocket,
    iface: String,
}

fn operstate_down(iface: &str) -> Option<bool> {
    let flags = std::fs::read_to_string(format!("/sys/class/net/{iface}/flags")).ok()?;
    let flags = u32::from_str_radix(flags.trim().trim_start_matches("0x"), 16).ok()?;
    Some(flags & libc::IFF_UP as u32 == 0)
}

impl SocketCanPort {
    /// Opens interface `iface` (e.g. `vcan0`), non-blocking, with error frames and time stamps on.
    pub fn open(iface: &str) -> Result<Self, SocketCanError> {
        if !std::path::Path::new(&format!("/sys/class/net/{iface}")).exists() {
            return Err(SocketCanError::NoInterface(iface.to_owned()));
        }
        if operstate_down(iface) == Some(true) {
            return Err(SocketCanError::InterfaceDown(iface.to_owned()));
        }
        let io = |source| SocketCanError::Io {
            iface: iface.to_owned(),
            source,
        };
        let socket = match CanSocket::open(iface) {
            Ok(s) => s,
            Err(e) if e.raw_os_error() == Some(libc::EAFNOSUPPORT) => {
                return Err(SocketCanError::NoAfCan(e))
            }
            Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {
                return Err(SocketCanError::NoInterface(iface.to_owned()))
            }
            Err(e) => return Err(io(e)),
        };
        socket.set_nonblocking(true).map_err(io)?;
        socket.set_error_filter_accept_all().map_err(io)?;
        socket.set_recv_timestamp(true).map_err(io)?;
        tracing::info!(iface, "SocketCAN port open");
        Ok(SocketCanPort {
            socket,
            iface: iface.to_owned(),
        })
    }

    /// Opens the interface a `socketcan://IFACE` URI names.
    pub fn open_uri(uri: &TransportUri) -> Result<Self, SocketCanError> {
        match uri {
            TransportUri::SocketCan { interface } => Self::open(interface),
            other => Err(SocketCanError::NotSocketCan(other.to_string())),
        }
    }

    /// The interface name.
    pub fn interface(&self) -> &str {
        &self.iface
    }
}

/// The bench frame as a SocketCAN `can_frame`.
pub fn to_raw(frame: &CanFrame) -> Result<libc::can_frame, TransportError> {
    if frame.len > 8 {
        return Err(TransportError::InvalidFrame("DLC above 8"));
    }
    // SAFETY-free construction: can_frame is plain data, all-zero is valid.
    let mut raw: libc::can_frame = unsafe { std::mem::zeroed() };
    raw.can_id = if frame.error {
        (frame.id & CAN_ERR_MASK) | CAN_ERR_FLAG
    } else if frame.extended {
        if frame.id > EXTENDED_ID_MAX {
            return Err(TransportError::InvalidFrame("extended id above 0x1FFFFFFF"));
        }
        frame.id | CAN_EFF_FLAG
    } else {
        if frame.id > STANDARD_ID_MAX {
            return Err(TransportError::InvalidFrame("standard id above 0x7FF"));
        }
        frame.id
    };
    if frame.rtr && !frame.error {
        raw.can_id |= CAN_RTR_FLAG;
    }
    raw.can_dlc = frame.len;
    if !frame.rtr {
        raw.data = frame.data;
    }
    Ok(raw)
}

/// A SocketCAN frame as the bench frame.
pub fn from_socketcan(f: &socketcan::CanFrame) -> CanFrame {
    let word = f.id_word();
    let error = word & CAN_ERR_FLAG != 0;
    let extended = !error && word & CAN_EFF_FLAG != 0;
    let rtr = !error && word & CAN_RTR_FLAG != 0;
    let mut out = CanFrame::standard(0, &[]);
    out.id = if error {
        word & CAN_ERR_MASK
    } else if extended {
        word & EXTENDED_ID_MAX
    } else {
        word & STANDARD_ID_MAX
    };
    out.extended = extended;
    out.rtr = rtr;
    out.error = error;
    out.len = f.dlc().min(8) as u8;
    if !rtr {
        let d = f.data();
        let n = d.len().min(8);
        out.data[..n].copy_from_slice(&d[..n]);
        out.len = n as u8;
    }
    out
}

fn realtime_to_monotonic_ns(t: std::time::SystemTime) -> u64 {
    let now_mono = plant_rt::executive::monotonic_ns();
    match std::time::SystemTime::now().duration_since(t) {
        Ok(age) => now_mono.saturating_sub(age.as_nanos() as u64),
        Err(_) => now_mono,
    }
}

impl Transport for SocketCanPort {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        let raw = socketcan::CanFrame::from(to_raw(frame)?);
        match self.socket.write_frame(&raw) {
            Ok(()) => Ok(()),
            Err(e)
                if e.kind() == ErrorKind::WouldBlock || e.raw_os_error() == Some(libc::ENOBUFS) =>
            {
                Err(TransportError::TxQueueFull)
            }
            Err(e) if e.raw_os_error() == Some(libc::ENETDOWN) => Err(TransportError::Closed),
            Err(e) => Err(TransportError::Io(e)),
        }
    }

    fn try_recv(&mut self) -> Result<Option<TimestampedFrame>, TransportError> {
        match self.socket.read_frame_with_timestamps() {
            Ok((f, ts)) => {
                let t_ns = match ts.socket {
                    Some(t) => realtime_to_monotonic_ns(t),
                    None => plant_rt::executive::monotonic_ns(),
                };
                Ok(Some(TimestampedFrame {
                    t_ns,
                    frame: from_socketcan(&f),
                }))
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => Ok(None),
            Err(e) if e.raw_os_error() == Some(libc::ENETDOWN) => Err(TransportError::Closed),
            Err(e) => Err(TransportError::Io(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_conversion_round_trips_every_kind() {
        let mut frames = vec![CanFrame::standard(0x123, &[1, 2, 3])];
        let mut ext = CanFrame::standard(0, &[9; 8]);
        ext.id = 0x1ABC_DEF0;
        ext.extended = true;
        frames.push(ext);
        let mut rtr = CanFrame::standard(0x7FF, &[]);
        rtr.rtr = true;
        rtr.len = 4;
        frames.push(rtr);
        let mut err = CanFrame::standard(0x4, &[0, 8, 0, 0, 0, 0, 0, 0]);
        err.error = true;
        frames.push(err);
        for f in frames {
            let back = from_socketcan(&socketcan::CanFrame::from(to_raw(&f).unwrap()));
            assert_eq!(back, f);
        }
    }

    #[test]
    fn missing_interface_is_named() {
        let e = SocketCanPort::open("nosuchcan7").unwrap_err();
        assert!(
            matches!(e, SocketCanError::NoInterface(ref n) if n == "nosuchcan7"),
            "{e}"
        );
        assert!(e.to_string().contains("nosuchcan7"));
    }
}
