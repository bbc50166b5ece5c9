//! Issue 6, `bench run` in real time as a user runs it: SIGINT ends a real-time run cleanly with
//! its files written (end reason `stopped`, the timing and its windows in result.json), and asking for lockstep
//! with an external device is refused (exit 2) with the reason, before anything runs.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("issue6_cli_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const SCENARIO: &str = r#"
name = "rt_long"
description = "60 s at 20 km/h"
[end]
time_s = 60.0
[[drive.segment]]
kind = "hold"
speed_kmh = 20.0
duration_s = 60.0
[[check]]
name = "overruns"
kind = "no_overruns"
max = 1000000
"#;

#[test]
fn sigint_ends_a_realtime_scenario_with_its_files() {
    let dir = temp("sigint");
    let file = dir.join("rt_long.toml");
    std::fs::write(&file, SCENARIO).unwrap();
    let out = dir.join("out");
    let mut child = tests::spawn_bench_until(
        &[
            "run",
            file.to_str().unwrap(),
            "--realtime",
            "--timing-window-ms",
            "250",
            "--out",
            out.to_str().unwrap(),
        ],
        "real-time run started",
        Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_secs(1));
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) },
        0
    );
    let sent = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if sent.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("bench run did not end after SIGINT");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(0), "{status}");
    let result: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join("rt_long/result.json")).expect("result.json written"),
    )
    .unwrap();
    assert_eq!(result["summary"]["end_reason"], "stopped");
    assert_eq!(result["clock"], "realtime");
    let ticks = result["summary"]["ticks"].as_u64().unwrap();
    assert!(ticks > 0 && ticks < 60_000, "{ticks}");
    assert!(result["realtime"]["wake_latency"]["p99_us"].is_number());
    assert_eq!(
        result["realtime"]["overruns"],
        result["summary"]["overruns"]
    );
    // --timing-window-ms 250: the windows add up to the run.
    let windows = result["realtime"]["timing_windows"].as_array().unwrap();
    assert!(!windows.is_empty());
    let sum = |key: &str| -> u64 { windows.iter().map(|w| w[key].as_u64().unwrap()).sum() };
    // The executive's last tick is the one that noticed the stop and ran no scenario step.
    assert!(
        [ticks, ticks + 1].contains(&sum("ticks_run")),
        "{} ticks in the windows, {ticks} in the run",
        sum("ticks_run")
    );
    assert_eq!(
        Some(sum("overruns")),
        result["realtime"]["overruns"].as_u64()
    );
    // Each window says how much of the tick's CPU the host took (/proc/stat, 0-100 %).
    let steal: Vec<f64> = windows
        .iter()
        .filter_map(|w| w["host_steal_pct"].as_f64())
        .collect();
    assert!(!steal.is_empty(), "no window has its steal: {windows:?}");
    assert!(steal.iter().all(|s| (0.0..=100.0).contains(s)), "{steal:?}");
    for f in ["junit.xml", "telemetry.csv", "can.log", "report.html"] {
        assert!(out.join("rt_long").join(f).exists(), "{f} missing");
    }
    // can.log is written off the tick; nothing was dropped, and it holds the run's traffic
    // (the minibus network carries about 0.9 frames a millisecond).
    assert_eq!(result["realtime"]["log_entries_lost"], 0);
    let lines = std::fs::read_to_string(out.join("rt_long/can.log"))
        .unwrap()
        .lines()
        .count() as u64;
    assert!(
        lines > ticks / 2,
        "{lines} frames in can.log for {ticks} ticks"
    );
}

#[test]
fn lockstep_with_an_external_device_is_refused_with_the_reason() {
    let dir = temp("refuse");
    let file = dir.join("rt_long.toml");
    std::fs::write(&file, SCENARIO).unwrap();
    let o = Command::new(tests::bench_binary())
        .args(["run", file.to_str().unwrap(), "--external", "hcu", "--out"])
        .arg(dir.join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("need the real-time clock"), "{stderr}");
    assert!(stderr.contains("--realtime"), "{stderr}");
    assert!(!dir.join("out").exists(), "nothing runs");
    // An unknown device is named.
    let o = Command::new(tests::bench_binary())
        .args([
            "run",
            file.to_str().unwrap(),
            "--realtime",
            "--external",
            "xcu",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--external xcu: unknown device"));
    // Real time with an external device and no port.
    let o = Command::new(tests::bench_binary())
        .args([
            "run",
            file.to_str().unwrap(),
            "--realtime",
            "--external",
            "bms",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no bench port"));
}
