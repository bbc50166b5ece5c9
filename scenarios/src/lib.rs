//! Scenarios, drive cycles and the design checks.
