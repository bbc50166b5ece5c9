//! Stopping a run from outside the tick: a shared flag.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A cloneable handle that asks a run to stop. The executive checks it before every tick (one
/// relaxed atomic load, no lock) and stops cleanly: the current tick finishes, tasks' `stop` runs,
/// and the run returns its summary.
///
/// The flag is an `Arc<AtomicBool>`, so a signal handler can set it (e.g. `signal-hook`'s
/// `flag::register(SIGINT, handle.flag())` in the binary); the executive itself never installs
/// signal handlers.
#[derive(Clone, Debug, Default)]
pub struct StopHandle(Arc<AtomicBool>);

impl StopHandle {
    /// A new handle, not yet stopped.
    pub fn new() -> Self {
        Self::default()
    }

    /// A handle over an existing flag (`true` means stop).
    pub fn from_flag(flag: Arc<AtomicBool>) -> Self {
        Self(flag)
    }

    /// The shared flag, for signal handlers and other code that speaks `Arc<AtomicBool>`.
    pub fn flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.0)
    }

    /// Asks the run to stop before its next tick.
    pub fn request_stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether a stop has been requested.
    #[inline]
    pub fn is_stop_requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}
