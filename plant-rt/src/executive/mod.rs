//! The fixed-step executive: tasks, clocks, timing statistics.
