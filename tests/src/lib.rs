//! End-to-end tests live in `tests/tests/`; this library holds what they share.

use std::path::PathBuf;

/// The `bench` binary built with the same profile as the running test (target/<profile>/bench).
pub fn bench_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let profile_dir = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("test binary lives in target/<profile>/deps");
    let bench = profile_dir.join("bench");
    assert!(
        bench.exists(),
        "{} not found: build it first (`cargo build -p bench` with the same profile, or run the \
         whole workspace: `cargo nextest run --workspace --release`)",
        bench.display()
    );
    bench
}
