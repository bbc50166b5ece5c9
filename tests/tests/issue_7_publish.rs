//! Issue 7: scenario runs publish their telemetry, frames and events (`bench run --publish`), and
//! what `bench log` writes from them is the same as the run's own files, with nothing lost.
//!
//! "The same" means, precisely:
//! - CAN: the candump log of `bench log --format candump --timestamps sim` is byte for byte the
//!   run's `can.log` (same frames, same order, same simulated timestamps).
//! - Telemetry: the logger's CSV has one row per tick of the run (`seq` 0 .. ticks-1, no gap),
//!   and at every row of the run's `telemetry.csv` (one every `telemetry_period_ms`, plus the
//!   last tick) the logger's row with the same `t_s` prints the same text (decimal, or empty for
//!   NaN) for every signal both files carry; a quantity has one name and unit in both files, so
//!   the signals both carry are the header cells they share: all 23 that are in both lists.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn prefix(test: &str) -> String {
    format!("e2e_pub_{test}_{}", std::process::id())
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn spawn_until(args: &[&str], ready: &str) -> Child {
    tests::spawn_bench_until(args, ready, Duration::from_secs(30))
}

/// A logger's report; it must end within a minute of being asked to (or of its run's end).
fn json_stdout(child: Child) -> serde_json::Value {
    tests::json_stdout_within(child, Duration::from_secs(60))
}

/// A CSV file as its header cells (`name [unit]`) and rows of text cells.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

/// The number of quantities both `scenarios::checks::PLANT_SIGNALS` (the run's telemetry.csv)
/// and the loggers' signal list carry (docs/telemetry.md).
const SHARED_SIGNALS: usize = 25;

/// The column whose header cell's name (before ` [unit]`) is `name`.
fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h.split(" [").next() == Some(name))
        .unwrap_or_else(|| panic!("no column `{name}` in {header:?}"))
}

/// Asserts the logger's CSV is the run's telemetry.csv (see the module comment); returns the
/// number of rows compared.
fn assert_same_telemetry(run_csv: &Path, log_csv: &Path, ticks: u64) -> usize {
    let (rh, rrows) = read_csv(run_csv);
    let (lh, lrows) = read_csv(log_csv);
    assert_eq!(lrows.len() as u64, ticks, "one logger row per tick");
    let seq = col(&lh, "seq");
    for (i, r) in lrows.iter().enumerate() {
        assert_eq!(r[seq], i.to_string(), "logger row {i}: sequence gap");
    }
    let lt = col(&lh, "t_s");
    let by_t: HashMap<&str, &Vec<String>> = lrows.iter().map(|r| (r[lt].as_str(), r)).collect();
    // A quantity has one name and one unit in both files: the shared header cells.
    let pairs: Vec<(usize, usize, &str)> = rh
        .iter()
        .enumerate()
        .filter_map(|(ri, cell)| {
            let li = lh.iter().position(|l| l == cell)?;
            Some((ri, li, cell.as_str()))
        })
        .collect();
    let names = |h: &[String]| -> Vec<String> {
        h.iter()
            .map(|c| c.split(" [").next().unwrap().to_owned())
            .collect()
    };
    let (rn, ln) = (names(&rh), names(&lh));
    for (ri, name) in rn.iter().enumerate() {
        if let Some(li) = ln.iter().position(|l| l == name) {
            assert_eq!(rh[ri], lh[li], "`{name}` has two units");
        }
    }
    assert_eq!(
        pairs.len(),
        SHARED_SIGNALS,
        "signals both files carry: {:?}",
        pairs.iter().map(|p| p.2).collect::<Vec<_>>()
    );
    for r in &rrows {
        let t = &r[col(&rh, "t_s")];
        let l = by_t
            .get(t.as_str())
            .unwrap_or_else(|| panic!("the logger has no row at t_s = {t}"));
        for &(ri, li, name) in &pairs {
            assert_eq!(
                r[ri], l[li],
                "{name} at t_s = {t}: run {:?}, logger {:?}",
                r[ri], l[li]
            );
        }
    }
    rrows.len()
}

fn run_published(
    scenario: &Path,
    p: &str,
    out: &Path,
) -> (std::process::Output, serde_json::Value) {
    let run = Command::new(tests::bench_binary())
        .args([
            "run",
            scenario.to_str().unwrap(),
            "--publish",
            "--prefix",
            p,
        ])
        .args(["--out", out.to_str().unwrap(), "--json"])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    let results: serde_json::Value =
        serde_json::from_slice(&run.stdout).unwrap_or(serde_json::Value::Null);
    (run, results)
}

#[test]
fn a_published_can_loop_run_logs_the_same_files_as_the_run() {
    let p = prefix("can");
    let dir = tmp(&p);
    let csv = dir.join("log.csv");
    let can = dir.join("log.candump");
    let csv_logger = tests::spawn_logger("csv", &csv, &p, &[]);
    let can_logger = tests::spawn_logger("candump", &can, &p, &["--timestamps", "sim"]);
    let scenario = root().join("scenarios/library/bms_timeout_safe_state.toml");
    let out = dir.join("run");
    let (run, results) = run_published(&scenario, &p, &out);
    assert!(
        run.status.success(),
        "bench run failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let r = &results[0];
    let ticks = r["summary"]["ticks"].as_u64().unwrap();
    let published = &r["telemetry"];
    assert_eq!(published["telemetry"].as_u64(), Some(ticks));
    assert_eq!(published["dropped"].as_u64(), Some(0));
    assert_eq!(published["failed_sends"].as_u64(), Some(0));

    let csv_report = json_stdout(csv_logger);
    let can_report = json_stdout(can_logger);
    assert_eq!(csv_report["stop_reason"], "run-stop");
    assert_eq!(csv_report["telemetry"]["received"].as_u64(), Some(ticks));
    assert_eq!(csv_report["telemetry"]["lost"].as_u64(), Some(0));
    assert_eq!(can_report["can"]["lost"].as_u64(), Some(0));
    assert_eq!(can_report["can"]["received"], published["can"]);
    // Run start, the drop fault's window opening and closing (at the end), run stop.
    assert_eq!(
        csv_report["event_kinds"],
        serde_json::json!({"run-start": 1, "fault-open": 1, "fault-close": 1, "run-stop": 1})
    );

    let run_dir = out.join("bms_timeout_safe_state");
    let run_can = std::fs::read(run_dir.join("can.log")).unwrap();
    assert!(!run_can.is_empty());
    assert!(
        std::fs::read(&can).unwrap() == run_can,
        "the logger's candump differs from the run's can.log"
    );
    let rows = assert_same_telemetry(&run_dir.join("telemetry.csv"), &csv, ticks);
    assert!(rows > 100);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_published_direct_loop_run_logs_the_same_telemetry_and_its_check_violation() {
    let p = prefix("direct");
    let dir = tmp(&p);
    // The direct loop (no CAN fault or bus check), a check violated at about 50 s (the first
    // ECE-15 reaches 50 km/h only later in the cycle: 15 km/h is passed at 15 s).
    let scenario = dir.join("violated.toml");
    std::fs::write(
        &scenario,
        r#"name = "violated"
description = "NEDC for 60 s with a speed limit the cycle exceeds."
[drive]
cycle = "nedc_100"
[end]
time_s = 60.0
[[check]]
name = "slow"
kind = "signal_range"
signal = "vehicle_speed_kmh"
max = 10.0
"#,
    )
    .unwrap();
    let csv = dir.join("log.csv");
    let csv_logger = tests::spawn_logger("csv", &csv, &p, &[]);
    let out = dir.join("run");
    let (run, results) = run_published(&scenario, &p, &out);
    assert_eq!(
        run.status.code(),
        Some(1),
        "the check fails: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let ticks = results[0]["summary"]["ticks"].as_u64().unwrap();
    let report = json_stdout(csv_logger);
    assert_eq!(report["telemetry"]["received"].as_u64(), Some(ticks));
    assert_eq!(report["telemetry"]["lost"].as_u64(), Some(0));
    assert_eq!(
        report["event_kinds"],
        serde_json::json!({"run-start": 1, "check-violation": 1, "run-stop": 1})
    );
    assert_same_telemetry(&out.join("violated/telemetry.csv"), &csv, ticks);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn publishing_is_one_run_at_a_time() {
    let p = prefix("busy");
    let dir = tmp(&p);
    let lib = root().join("scenarios/library");
    // Two scenarios with --publish: refused before running.
    let two = Command::new(tests::bench_binary())
        .args(["run", "--publish", "--prefix", &p, "--out"])
        .arg(dir.join("two"))
        .arg(lib.join("top_speed.toml"))
        .arg(lib.join("accel_0_60.toml"))
        .output()
        .unwrap();
    assert_eq!(two.status.code(), Some(2));
    let err = String::from_utf8_lossy(&two.stderr);
    assert!(err.contains("one run at a time"), "{err}");
    assert!(!dir.join("two").exists(), "nothing was run");

    // Another publisher on the prefix: refused with a message naming the service.
    let mut demo = spawn_until(
        &["telemetry-demo", "--seconds", "60", "--prefix", &p],
        "publishing",
    );
    let busy = Command::new(tests::bench_binary())
        .args(["run", "--publish", "--prefix", &p, "--out"])
        .arg(dir.join("busy"))
        .arg(lib.join("top_speed.toml"))
        .output()
        .unwrap();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(demo.id() as libc::pid_t, libc::SIGTERM) };
    let _ = demo.wait();
    assert_eq!(busy.status.code(), Some(2));
    let err = String::from_utf8_lossy(&busy.stderr);
    assert!(
        err.contains(&format!("already publishes on `{p}/")),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// Runs a python interop check; exit 3 means its packages are missing.
fn python(args: &[&std::ffi::OsStr]) {
    let out = Command::new("python3")
        .args(args)
        .output()
        .expect("python3 must be installed: run .ci/setup");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(
        out.status.code(),
        Some(3),
        "python packages missing: run .ci/setup\n{stderr}"
    );
    assert!(out.status.success(), "{args:?} failed:\n{stderr}");
}

#[test]
fn the_mf4_of_a_published_run_has_every_channel_and_tick_and_its_frames_decode_with_cantools() {
    let p = prefix("mf4");
    let dir = tmp(&p);
    // 30 s on the CAN loop (a bus check puts it there).
    let scenario = dir.join("short_can.toml");
    std::fs::write(
        &scenario,
        r#"name = "short_can"
description = "30 s of the NEDC on the CAN loop."
[drive]
cycle = "nedc_100"
[end]
time_s = 30.0
[[check]]
name = "bms_limits_rate"
kind = "frame_rate"
message = "BMS_Limits"
min_hz = 40.0
"#,
    )
    .unwrap();
    let mf4 = dir.join("run.mf4");
    let mf4_logger = tests::spawn_logger("mf4", &mf4, &p, &[]);
    let (run, results) = run_published(&scenario, &p, &dir.join("run"));
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let ticks = results[0]["summary"]["ticks"].as_u64().unwrap();
    let frames = results[0]["telemetry"]["can"].as_u64().unwrap();
    assert!(frames > 1000);
    let report = json_stdout(mf4_logger);
    assert_eq!(report["telemetry"]["lost"].as_u64(), Some(0));
    assert_eq!(report["can"]["received"].as_u64(), Some(frames));
    let expected = serde_json::json!({
        "channels": io_adapters::telemetry::SIGNALS
            .iter()
            .map(|s| [s.name, s.unit])
            .collect::<Vec<_>>(),
        "samples": ticks,
        "can_frames": frames,
    });
    let exp = dir.join("expected.json");
    std::fs::write(&exp, expected.to_string()).unwrap();
    python(&[
        root().join("tests/interop/mdf_check.py").as_os_str(),
        mf4.as_os_str(),
        exp.as_os_str(),
    ]);
    python(&[
        root()
            .join("tests/interop/mf4_cantools_check.py")
            .as_os_str(),
        mf4.as_os_str(),
        root().join("io-adapters/dbc/minibus.dbc").as_os_str(),
        std::ffi::OsStr::new(&frames.to_string()),
    ]);
    let _ = std::fs::remove_dir_all(dir);
}
