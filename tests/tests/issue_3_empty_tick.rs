//! Issue 3, end to end: `bench perf --rt-tasks none` runs the real-time part with no task, the
//! control experiment that tells the host's stalls from the tick's, and says so in its report;
//! it refuses `--publish`, which needs the closed loop's samples.

use std::process::Command;

#[test]
fn an_empty_real_time_run_counts_its_ticks_and_names_its_tasks() {
    let o = Command::new(tests::bench_binary())
        .args([
            "perf",
            "--json",
            "--rt-seconds",
            "0.3",
            "--rt-tasks",
            "none",
        ])
        .output()
        .expect("run bench");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "bench perf exited with {}; stderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON report ({e}): {stdout}"));
    assert_eq!(report["rt_tasks"], "none");
    let run = report["rt_ticks"].as_u64().expect("rt_ticks");
    let skipped = report["rt_ticks_skipped"]
        .as_u64()
        .expect("rt_ticks_skipped");
    assert_eq!(run + skipped, 300, "{stdout}");
    // The lockstep run is the closed loop whatever the real-time run registers.
    assert_eq!(report["lockstep_ticks"], 1_180_000);

    let o = Command::new(tests::bench_binary())
        .args([
            "perf",
            "--rt-seconds",
            "0.1",
            "--rt-tasks",
            "none",
            "--publish",
        ])
        .output()
        .expect("run bench");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--publish") && stderr.contains("--rt-tasks none"),
        "{stderr}"
    );
    assert!(
        o.stdout.is_empty(),
        "nothing runs: {}",
        String::from_utf8_lossy(&o.stdout)
    );
}
