//! A counting global allocator, for the proofs that nothing in the tick allocates (issue 3:
//! "nothing in the tick allocates, locks or blocks"). It forwards every call to the system
//! allocator unchanged and counts, per thread, the allocations (allocation, zeroed allocation,
//! reallocation) and, apart, the frees: a free in the tick is a heap operation too (it may take
//! the allocator's lock), so [`calls_so_far`] counts both.
//!
//! A test binary installs it and measures the thread that runs the tick (the harness's other
//! threads may allocate meanwhile without counting):
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: plant_rt::alloc_probe::CountingAllocator = plant_rt::alloc_probe::CountingAllocator;
//!
//! let (_, calls) = plant_rt::alloc_probe::allocations_during(|| run_a_thousand_ticks());
//! assert_eq!(calls, 0);
//! ```
//!
//! Not installed in any binary of the bench: it is test support, kept here so that every crate's
//! tests use the same one.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
}

fn count_allocation() {
    // `try_with`: the thread-local may already be gone while a thread exits.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

fn count_free() {
    let _ = FREES.try_with(|c| c.set(c.get() + 1));
}

/// The counting allocator; see the module documentation.
pub struct CountingAllocator;

// SAFETY: every call forwards to the system allocator with the same arguments; counting only
// touches a const-initialised thread-local, which never allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        // SAFETY: the caller's contract for `alloc` is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_allocation();
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_allocation();
        // SAFETY: `ptr` came from this allocator, that is from `System`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count_free();
        // SAFETY: `ptr` came from this allocator, that is from `System`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations (with reallocations) the calling thread has made so far, when
/// [`CountingAllocator`] is the global allocator (else always 0).
pub fn allocations_so_far() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// Allocator calls, allocations and frees, the calling thread has made so far (0 without
/// [`CountingAllocator`]).
pub fn calls_so_far() -> u64 {
    allocations_so_far() + FREES.with(Cell::get)
}

/// Runs `f` and returns its result with the allocations (not the frees) the calling thread made
/// inside it.
pub fn allocations_during<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = allocations_so_far();
    let r = f();
    (r, allocations_so_far() - before)
}
