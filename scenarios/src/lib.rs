//! Scenarios, drive cycles and the design checks.

pub mod cycles;
pub mod design_checks;
pub mod direct;
pub mod sweep;
