//! CAN frames and codec, transports, telemetry types, and the emulated devices.
#![warn(missing_docs)]

pub mod bms;
pub mod bus;
pub mod candump;
pub mod conformance;
pub mod dbc;
pub mod device;
pub mod ecu;
pub mod frame;
pub mod hcu;
pub mod mcu;
pub mod plant_node;
pub mod socketcan_port;
pub mod socketcand;
pub mod telemetry;
pub mod transport;
pub mod uri;

pub use frame::CanFrame;
pub use transport::{TimestampedFrame, Transport, TransportError};
