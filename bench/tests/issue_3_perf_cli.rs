//! Issue 3: `bench perf` takes the real-time flags and prints its report. (Also makes cargo build
//! the `bench` binary for the end-to-end tests in the `tests` crate.)

use std::process::Command;

fn bench() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bench"))
}

#[test]
fn perf_help_lists_the_realtime_flags() {
    let out = bench().args(["perf", "--help"]).output().unwrap();
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    for flag in [
        "--rt-seconds",
        "--rt-priority",
        "--cpu",
        "--spin-us",
        "--overrun",
        "--json",
    ] {
        assert!(
            help.contains(flag),
            "`bench perf --help` lacks {flag}:\n{help}"
        );
    }
}

#[test]
fn perf_refuses_an_unknown_overrun_policy() {
    let out = bench()
        .args(["perf", "--overrun", "sometimes"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("halt-after=N"), "{err}");
}

#[test]
fn perf_json_has_the_documented_keys() {
    let out = bench()
        .args([
            "perf",
            "--json",
            "--rt-seconds",
            "0.2",
            "--overrun",
            "catch-up",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "lockstep_nedc_wall_s",
        "lockstep_realtime_factor",
        "tick_ns_p50",
        "tick_ns_p99",
        "rt_seconds",
        "rt_overruns",
        "rt_wake_latency_us_p50",
        "rt_wake_latency_us_p99",
        "rt_wake_latency_us_p999",
        "rt_wake_latency_us_max",
        "rt_exec_us_p99",
        "max_rss_mb",
    ] {
        assert!(
            v[key].is_number(),
            "key {key} missing or not a number in {v}"
        );
    }
    assert_eq!(v["lockstep"]["ticks_run"], 1_180_000);
    // Catch-up runs every tick of the 0.2 s real-time run.
    assert_eq!(v["realtime"]["ticks_run"], 200);
    assert_eq!(v["rt_stop_reason"], "end-tick");
}
