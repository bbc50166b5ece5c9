//! The DBC: the single source of truth for frames and signals, and the codec driven by it.
