//! Scenarios, drive cycles and the design checks.

pub mod can_checks;
pub mod can_loop;
pub mod can_runner;
pub mod checks;
pub mod conventional_runner;
pub mod cycles;
pub mod design_checks;
pub mod direct;
pub mod drive;
pub mod faults;
pub mod host_steal;
pub mod realtime_runner;
pub mod report;
pub mod report_html;
mod run_logs;
pub mod runner;
pub mod scenario;
pub mod svg_plot;
pub mod sweep;
pub mod tap;
