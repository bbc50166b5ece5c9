//! Issue 7, faults of the measurement path: a logger `kill -9`'d during a real-time run (the
//! tick does not notice, a new logger attaches and continues), a `kill -9`'d publishing bench
//! (the next start cleans up by itself), SIGTERM to loggers (valid files). Needs python3 with
//! asammdf and python-can for the MDF4 check (`.ci/setup`).

use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::Duration;

use io_adapters::candump::CandumpReader;
use io_adapters::telemetry::{TelemetryNode, SIGNALS};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn prefix(test: &str) -> String {
    format!("e2e_mfault_{test}_{}", std::process::id())
}

fn spawn_until(args: &[&str], ready: &str) -> Child {
    tests::spawn_bench_until(args, ready, Duration::from_secs(30))
}

/// A logger's report; it must end within a minute of being asked to (or of its run's end).
fn json_stdout(child: Child) -> serde_json::Value {
    tests::json_stdout_within(child, Duration::from_secs(60))
}

fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, sig) }, 0);
}

/// A real-time `telemetry-demo` of `seconds` (1 kHz on the wall clock).
fn realtime_demo(p: &str, seconds: &str) -> Child {
    spawn_until(
        &["telemetry-demo", "--seconds", seconds, "--prefix", p],
        "publishing",
    )
}

#[test]
fn a_logger_killed_during_a_real_time_run_does_not_disturb_the_tick_and_a_new_one_continues() {
    // Baseline: the same real-time run at the same time (so under the same machine load), with
    // one logger that stays.
    let dir = std::env::temp_dir();
    let pb = prefix("base");
    let base_log = tests::spawn_logger("csv", &dir.join(format!("{pb}.csv")), &pb, &[]);
    let p = prefix("kill");
    let victim = tests::spawn_logger("mf4", &dir.join(format!("{p}.mf4")), &p, &[]);
    let base_demo = realtime_demo(&pb, "5");
    let demo = realtime_demo(&p, "5");
    std::thread::sleep(Duration::from_millis(1500));
    signal(&victim, libc::SIGKILL);
    let _ = victim.wait_with_output();
    std::thread::sleep(Duration::from_millis(500));
    let successor = tests::spawn_logger("csv", &dir.join(format!("{p}.csv")), &p, &[]);
    let run = json_stdout(demo);
    let report = json_stdout(successor);
    let base = json_stdout(base_demo);
    let base_report = json_stdout(base_log);
    assert_eq!(base_report["telemetry"]["lost"].as_u64(), Some(0));

    let ticks = run["ticks_run"].as_u64().unwrap();
    eprintln!(
        "overruns: baseline {} in {} ticks, with a logger killed {} in {ticks} ticks",
        base["overruns"], base["ticks_run"], run["overruns"]
    );
    // The tick never waited for the dead logger: nothing was dropped on the way out, and every
    // tick published its sample.
    assert_eq!(run["dropped_in_ring"].as_u64(), Some(0));
    assert_eq!(run["published"].as_u64(), Some(ticks));
    // The new logger took over mid-run and has everything from its first sample to the end.
    let t = &report["telemetry"];
    assert_eq!(report["stop_reason"], "run-stop");
    assert_eq!(t["lost"].as_u64(), Some(0));
    let first = t["first_seq"].as_u64().unwrap();
    assert!(first > 0, "attached mid-run");
    assert_eq!(t["last_seq"].as_u64(), Some(ticks - 1));
    assert_eq!(t["received"].as_u64(), Some(ticks - first));
    // No extra overruns: a tick held up by the dead logger would overrun on every tick after
    // the kill (thousands). The bound is loose because the machine is shared with other work.
    let (b, k) = (
        base["overruns"].as_u64().unwrap(),
        run["overruns"].as_u64().unwrap(),
    );
    assert!(
        k <= 2 * b + 100,
        "overruns with a killed logger {k}, baseline {b}"
    );
}

#[test]
fn a_killed_publishing_bench_is_cleaned_up_by_the_next_run() {
    let p = prefix("bench");
    let out = std::env::temp_dir().join(&p);
    let _ = std::fs::remove_dir_all(&out);
    let lib = root().join("scenarios/library");
    let scenario = lib.join("nedc_hybrid.toml");
    // A logger that holds the lockstep run back now and then keeps it running long enough.
    let log = tests::spawn_logger("mf4", &out.with_extension("mf4"), &p, &[]);
    let victim = spawn_until(
        &[
            "run",
            scenario.to_str().unwrap(),
            "--publish",
            "--prefix",
            &p,
            "--out",
            out.join("killed").to_str().unwrap(),
        ],
        "publishing the run",
    );
    let pid = victim.id() as i32;
    std::thread::sleep(Duration::from_millis(300));
    signal(&victim, libc::SIGKILL);
    let _ = victim.wait_with_output();
    signal(&log, libc::SIGTERM);
    let _ = log.wait_with_output();
    // One publisher per service: without the dead node's cleanup this would be refused.
    let next = Command::new(tests::bench_binary())
        .args(["run", lib.join("top_speed.toml").to_str().unwrap()])
        .args(["--publish", "--prefix", &p, "--out"])
        .arg(out.join("next"))
        .output()
        .unwrap();
    assert!(
        next.status.code() == Some(0) || next.status.code() == Some(1),
        "{}",
        String::from_utf8_lossy(&next.stderr)
    );
    let dead = TelemetryNode::dead_node_pids().unwrap();
    assert!(!dead.contains(&pid), "dead node of {pid} still listed");
    let _ = std::fs::remove_dir_all(&out);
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
fn sigterm_to_loggers_leaves_valid_files() {
    let p = prefix("term");
    let dir = std::env::temp_dir();
    let (mf4, candump, csv) = (
        dir.join(format!("{p}.mf4")),
        dir.join(format!("{p}.log")),
        dir.join(format!("{p}.csv")),
    );
    let loggers = [
        tests::spawn_logger("mf4", &mf4, &p, &[]),
        tests::spawn_logger("candump", &candump, &p, &[]),
        tests::spawn_logger("csv", &csv, &p, &[]),
    ];
    let mut demo = realtime_demo(&p, "60");
    std::thread::sleep(Duration::from_millis(1200));
    for l in &loggers {
        signal(l, libc::SIGTERM);
    }
    let [m, c, v] = loggers.map(json_stdout);
    signal(&demo, libc::SIGTERM);
    let _ = demo.wait();
    for r in [&m, &c, &v] {
        assert_eq!(r["stop_reason"], "signal");
    }
    // MDF4: asammdf opens it, every channel has every sample, python-can reads every frame.
    check_mf4(
        &mf4,
        m["telemetry"]["received"].as_u64().unwrap(),
        m["can"]["received"].as_u64().unwrap(),
    );
    // candump: every line parses, one per frame received.
    let frames = c["can"]["received"].as_u64().unwrap();
    assert!(frames > 0);
    let entries: Vec<_> =
        CandumpReader::new(BufReader::new(std::fs::File::open(&candump).unwrap()))
            .collect::<Result<_, _>>()
            .expect("every candump line parses");
    assert_eq!(entries.len() as u64, frames);
    // CSV: the header, then one complete row per sample.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let columns = lines.next().unwrap().split(',').count();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(
        rows.len() as u64,
        v["telemetry"]["received"].as_u64().unwrap()
    );
    assert!(rows.iter().all(|r| r.split(',').count() == columns));
    assert!(text.ends_with('\n'));
    for f in [mf4, candump, csv] {
        let _ = std::fs::remove_file(f);
    }
}

#[test]
fn sigint_to_a_publishing_bench_run_stops_it_with_valid_files_and_tells_the_loggers() {
    let p = prefix("runint");
    let out = std::env::temp_dir().join(&p);
    let _ = std::fs::remove_dir_all(&out);
    let csv = out.with_extension("csv");
    let log = tests::spawn_logger("csv", &csv, &p, &[]);
    let scenario = root().join("scenarios/library/nedc_hybrid.toml");
    let run = spawn_until(
        &[
            "run",
            scenario.to_str().unwrap(),
            "--publish",
            "--prefix",
            &p,
            "--json",
            "--out",
            out.to_str().unwrap(),
        ],
        "publishing the run",
    );
    std::thread::sleep(Duration::from_millis(200));
    signal(&run, libc::SIGINT);
    let done = run.wait_with_output().unwrap();
    // 0 or 1: the checks are judged on what ran.
    assert!(matches!(done.status.code(), Some(0 | 1)), "{}", done.status);
    let results: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
    let r = &results[0];
    let ticks = r["summary"]["ticks"].as_u64().unwrap();
    assert_eq!(r["summary"]["end_reason"], "stopped");
    assert!(ticks < 1_180_000, "stopped early");
    let result_json = out.join("nedc_hybrid/result.json");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(result_json).unwrap()).unwrap();
    assert_eq!(written["summary"]["ticks"].as_u64(), Some(ticks));
    assert_eq!(written["telemetry"]["telemetry"].as_u64(), Some(ticks));
    // The logger saw the run stop, and has every tick.
    let report = json_stdout(log);
    assert_eq!(report["stop_reason"], "run-stop");
    assert_eq!(report["telemetry"]["received"].as_u64(), Some(ticks));
    assert_eq!(report["telemetry"]["lost"].as_u64(), Some(0));
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() as u64;
    assert_eq!(rows, ticks + 1);
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_file(csv);
}
