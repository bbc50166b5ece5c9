//! What the io-adapters test binaries share: the counting global allocator
//! ([`plant_rt::alloc_probe`]).
//!
//! A test binary that declares `mod common;` gets the allocator; [`allocations_during`] counts
//! the allocator calls of the calling thread only (the harness's own threads may allocate
//! meanwhile).

use plant_rt::alloc_probe::CountingAllocator;

pub use plant_rt::alloc_probe::allocations_during;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;
