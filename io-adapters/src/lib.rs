//! CAN frames and codec, transports, telemetry types, and the emulated devices.
#![warn(missing_docs)]

pub mod bms;
pub mod bus;
pub mod dbc;
pub mod device;
pub mod ecu;
pub mod frame;
pub mod hcu;
pub mod mcu;
pub mod transport;

pub use frame::CanFrame;
pub use transport::{TimestampedFrame, Transport, TransportError};
