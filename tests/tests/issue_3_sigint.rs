//! Issue 3, end to end: SIGINT stops a long real-time `bench perf` run cleanly, and the timing
//! report still comes out on stdout, with its timing windows and the host's steal in each.

use std::io::Read;
use std::time::{Duration, Instant};

/// The `bench` binary of the same profile as this test: target/<profile>/deps/<test> ->
/// target/<profile>/bench.

#[test]
fn sigint_stops_a_realtime_perf_run_with_a_report() {
    // Wait for the real-time phase to begin (the lockstep phase comes first).
    let mut child = tests::spawn_bench_until(
        &[
            "perf",
            "--json",
            "--rt-seconds",
            "30",
            "--timing-window-ms",
            "250",
        ],
        "real-time run started",
        Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_secs(1));

    let sent = Instant::now();
    // SAFETY: kill(2) on our own child's pid.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0, "sending SIGINT");

    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if sent.elapsed() > Duration::from_secs(5) {
            let _ = child.kill();
            panic!("bench perf did not exit within 5 s of SIGINT");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stdout = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    assert!(
        status.success(),
        "bench perf exited with {status}; stdout: {stdout}"
    );

    let report: serde_json::Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON report ({e}): {stdout}"));
    assert_eq!(report["rt_stop_reason"], "stop-requested");
    let rt_s = report["rt_seconds"].as_f64().expect("rt_seconds");
    assert!(rt_s > 0.0 && rt_s < 30.0, "rt_seconds = {rt_s}");
    assert!(report["rt_wake_latency_us_p99"].is_number());
    assert!(report["rt_overruns"].is_number());
    // The windows add up to the run; each says how much of its CPU the host took (measured
    // from /proc/stat, so a number between 0 and 100 on Linux).
    let windows = report["rt_timing_windows"].as_array().expect("windows");
    assert!(windows.len() >= 2, "{} windows", windows.len());
    let ticks: u64 = windows
        .iter()
        .map(|w| w["ticks_run"].as_u64().unwrap())
        .sum();
    assert_eq!(Some(ticks), report["rt_ticks"].as_u64());
    let measured = windows
        .iter()
        .filter_map(|w| w["host_steal_pct"].as_f64())
        .collect::<Vec<_>>();
    assert!(!measured.is_empty(), "no window has its steal");
    assert!(
        measured.iter().all(|s| (0.0..=100.0).contains(s)),
        "{measured:?}"
    );
}
