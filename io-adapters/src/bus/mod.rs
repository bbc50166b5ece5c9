//! The in-process virtual CAN bus (`virtual://`).
