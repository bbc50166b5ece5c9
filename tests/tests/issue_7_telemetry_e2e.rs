//! Issue 7 end to end: `bench log` writes an MDF4 file that asammdf and python-can read, SIGINT
//! leaves a valid file, and a SIGKILLed publisher's iceoryx2 resources are cleaned at the next
//! start. Needs python3 with asammdf and python-can (`.ci/setup`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

use io_adapters::telemetry::{TelemetryNode, SIGNALS};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn prefix(test: &str) -> String {
    format!("e2e_{test}_{}", std::process::id())
}

fn spawn_until(args: &[&str], ready: &str) -> Child {
    tests::spawn_bench_until(args, ready, Duration::from_secs(30))
}

/// A logger's report; it must end within a minute of being asked to (or of its run's end).
fn json_stdout(child: Child) -> serde_json::Value {
    tests::json_stdout_within(child, Duration::from_secs(60))
}

fn check_mf4(path: &Path, samples: u64, can_frames: u64) {
    let expected = serde_json::json!({
        "channels": SIGNALS.iter().map(|s| [s.name, s.unit]).collect::<Vec<_>>(),
        "samples": samples,
        "can_frames": can_frames,
    });
    let exp_path = path.with_extension("json");
    std::fs::write(&exp_path, expected.to_string()).unwrap();
    let out = Command::new("python3")
        .arg(root().join("tests/interop/mdf_check.py"))
        .arg(path)
        .arg(&exp_path)
        .output()
        .expect("python3 must be installed: run .ci/setup");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(
        out.status.code(),
        Some(3),
        "asammdf is not importable: run .ci/setup\n{stderr}"
    );
    assert!(out.status.success(), "mdf check failed:\n{stderr}");
}

#[test]
fn bench_log_writes_an_mf4_that_asammdf_and_python_can_read() {
    let p = prefix("mf4");
    let out = std::env::temp_dir().join(format!("{p}.mf4"));
    let logger = tests::spawn_logger("mf4", &out, &p, &[]);
    let demo = Command::new(tests::bench_binary())
        .args(["telemetry-demo", "--seconds", "1.5", "--prefix", &p])
        .output()
        .unwrap();
    assert!(demo.status.success());
    let demo: serde_json::Value = serde_json::from_slice(&demo.stdout).unwrap();
    let ticks = demo["ticks_run"].as_u64().unwrap();
    let log = json_stdout(logger);
    assert_eq!(log["stop_reason"], "run-stop");
    assert_eq!(log["telemetry"]["received"].as_u64(), Some(ticks));
    assert_eq!(log["telemetry"]["lost"].as_u64(), Some(0));
    let frames = log["can"]["received"].as_u64().unwrap();
    assert!(frames > 0);
    check_mf4(&out, ticks, frames);
    let _ = std::fs::remove_file(out);
}

#[test]
fn sigint_to_bench_log_leaves_a_valid_file() {
    let p = prefix("sigint");
    let out = std::env::temp_dir().join(format!("{p}.mf4"));
    let logger = tests::spawn_logger("mf4", &out, &p, &[]);
    let mut demo = spawn_until(
        &["telemetry-demo", "--seconds", "60", "--prefix", &p],
        "publishing",
    );
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: kill(2) on our own child.
    assert_eq!(
        unsafe { libc::kill(logger.id() as libc::pid_t, libc::SIGINT) },
        0
    );
    let log = json_stdout(logger);
    let _ = demo.kill();
    let _ = demo.wait();
    assert_eq!(log["stop_reason"], "signal");
    let n = log["telemetry"]["received"].as_u64().unwrap();
    assert!(n > 0);
    check_mf4(&out, n, log["can"]["received"].as_u64().unwrap());
    let _ = std::fs::remove_file(out);
}

/// A publisher that leaves without a run-stop event (here: one made in this test, dropped after
/// two samples) ends the logger, which says so; it does not wait for ever.
#[test]
fn a_publisher_gone_without_run_stop_ends_the_logger() {
    use io_adapters::telemetry::{Delivery, TelemetryConfig, TelemetryPublisher, TelemetrySample};
    let p = prefix("gone");
    let out = std::env::temp_dir().join(format!("{p}.csv"));
    let logger = tests::spawn_logger("csv", &out, &p, &[]);
    // Lossless: created once the logger has announced that it is attached.
    let mut publisher =
        TelemetryPublisher::create_with(&TelemetryConfig::with_prefix(&p), Delivery::LOSSLESS)
            .unwrap();
    for seq in 0..2 {
        let sample = TelemetrySample {
            seq,
            ..TelemetrySample::default()
        };
        assert!(publisher.publish_telemetry(&sample));
    }
    drop(publisher);
    let log = json_stdout(logger);
    assert_eq!(log["stop_reason"], "publisher-gone");
    assert_eq!(log["telemetry"]["received"].as_u64(), Some(2));
    assert_eq!(log["event_kinds"], serde_json::json!({}));
    let _ = std::fs::remove_file(out);
}

#[test]
fn a_sigkilled_publisher_is_cleaned_up_at_the_next_start() {
    let p = prefix("kill");
    let mut victim = spawn_until(
        &["telemetry-demo", "--seconds", "60", "--prefix", &p],
        "publishing",
    );
    let pid = victim.id() as i32;
    // SAFETY: kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    let _ = victim.wait();
    let next = Command::new(tests::bench_binary())
        .args(["telemetry-demo", "--seconds", "0.3", "--prefix", &p])
        .output()
        .unwrap();
    assert!(
        next.status.success(),
        "{}",
        String::from_utf8_lossy(&next.stderr)
    );
    // The killed node is gone (cleaned by this start, or by any other start meanwhile).
    let dead = TelemetryNode::dead_node_pids().unwrap();
    assert!(
        !dead.contains(&pid),
        "dead node of pid {pid} still listed: {dead:?}"
    );
}
