//! The minibus plant model and the fixed-step executive.
