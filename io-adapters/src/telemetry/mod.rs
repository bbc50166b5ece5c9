//! Telemetry: the signal list, the fixed-layout samples, iceoryx2 publishers and subscribers,
//! and the file writers of `bench log` (CSV, MDF4; candump is [`crate::candump`]).
//!
//! See `docs/telemetry.md` for the services, the sample layout and how to log.

pub mod bridge;
pub mod csv;
pub mod ipc;
pub mod mdf4;
pub mod samples;
pub mod signals;

pub use bridge::{BridgeCapacity, BridgeStats, TelemetryBridge};
pub use ipc::{
    wall_ns, Delivery, LossCounter, Sequenced, Stream, TelemetryConfig, TelemetryError,
    TelemetryNode, TelemetryPublisher, TelemetrySubscriber,
};
pub use samples::{
    can_flags, direction, AttachSample, CanSample, EventKind, EventSample, EVENT_TEXT_LEN,
};
pub use signals::{
    fill_sample, BmsView, Signal, TelemetryInputs, TelemetrySample, TickTiming, SIGNALS,
};
