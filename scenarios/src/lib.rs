//! Scenarios, drive cycles and the design checks.

pub mod can_loop;
pub mod cycles;
pub mod design_checks;
pub mod direct;
