//! CAN frames and codec, transports, telemetry types, and the emulated devices.

pub mod bus;
pub mod dbc;
pub mod frame;
pub mod hcu;

pub use frame::CanFrame;
