//! CAN frames and codec, transports, telemetry types, and the emulated devices.

pub mod frame;

pub use frame::CanFrame;
