//! Issue 6, a real controller on the bench: a Python HCU (`tests/interop/hcu_controller.py`,
//! python-can's socketcand interface, cantools with the project's DBC, its own rolling counters
//! and CRC-8 checksums) joins `bench run --realtime --external hcu --socketcand 127.0.0.1:0` for
//! the 30 s scenario `tests/interop/python_hcu_30s.toml`.
//!
//! - The first run: the minibus follows the controller's commands (the plant's motor torque is
//!   the commanded one while it drives, the speed reaches and holds the scenario's 30 km/h, the
//!   minibus stops when it brakes) and the battery current stays inside the BMS's limits (the
//!   scenario's check, and again here from telemetry.csv).
//! - The second run: the controller stops sending halfway; the bench reports the HCU missing
//!   (warning, `realtime.external[].missing` in result.json, the `hcu_present` check fails: exit
//!   1) and the emulated MCU's watchdog takes the motor torque to zero.
//!
//! Wall time is only the run's pace: no duration is asserted. Needs python3 with python-can and
//! cantools (.ci/setup).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

struct Run {
    code: Option<i32>,
    stderr: String,
    stdout: String,
    result: serde_json::Value,
    /// telemetry.csv: header -> column.
    telemetry: Vec<std::collections::HashMap<String, f64>>,
    /// The controller's own log.
    controller: Vec<std::collections::HashMap<String, f64>>,
    controller_out: String,
}

fn read_csv(path: &Path) -> Vec<std::collections::HashMap<String, f64>> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(|h| h.split(" [").next().unwrap().to_string())
        .collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)))
                .collect()
        })
        .collect()
}

/// Kills the bench if the test fails before it ended.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn run_with_controller(tag: &str, stop_after_s: Option<f64>) -> Run {
    let out = std::env::temp_dir().join(format!("issue6_hil_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let scenario = root().join("tests/interop/python_hcu_30s.toml");
    let mut bench = Command::new(tests::bench_binary())
        .args(["run", scenario.to_str().unwrap(), "--realtime"])
        .args(["--external", "hcu", "--socketcand", "127.0.0.1:0"])
        .args(["--wait-external", "20", "--out", out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start bench");
    let stderr = bench.stderr.take().unwrap();
    let mut stdout = bench.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line.clone());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let stdout_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    let mut bench = Guard(bench);
    // The server's address (port 0: the bench picked one).
    let addr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("bench printed no socketcand address");
        if let Some(rest) = line.split("socketcand server listening on ").nth(1) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    let (host, port) = addr.rsplit_once(':').unwrap();
    let log = out.join("controller.csv");
    let mut py = Command::new("python3");
    py.arg(root().join("tests/interop/hcu_controller.py"))
        .args([host, port])
        .arg(root().join("io-adapters/dbc/minibus.dbc"))
        .arg(&log)
        .args(["--duration", "60"]);
    if let Some(s) = stop_after_s {
        py.args(["--stop-after", &s.to_string()]);
    }
    let py = py
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 must be installed: run .ci/setup");
    let py_out = py.wait_with_output().unwrap();
    let controller_out = format!(
        "{}\n{}",
        String::from_utf8_lossy(&py_out.stdout),
        String::from_utf8_lossy(&py_out.stderr)
    );
    assert_ne!(
        py_out.status.code(),
        Some(3),
        "python-can or cantools missing: run .ci/setup\n{controller_out}"
    );
    assert!(
        py_out.status.success(),
        "controller failed:\n{controller_out}"
    );
    // The bench ends on its own after the scenario's 30 s.
    drop(rx);
    let status = bench.0.wait().unwrap().code();
    let stderr = reader.join().unwrap();
    let stdout = stdout_reader.join().unwrap();
    let dir = out.join("python_hcu_30s");
    let result: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("result.json"))
            .unwrap_or_else(|e| panic!("no result.json ({e}):\n{stdout}\n{stderr}")),
    )
    .unwrap();
    Run {
        code: status,
        stderr,
        stdout,
        result,
        telemetry: read_csv(&dir.join("telemetry.csv")),
        controller: read_csv(&log),
        controller_out,
    }
}

fn at(
    rows: &[std::collections::HashMap<String, f64>],
    from_s: f64,
    to_s: f64,
) -> impl Iterator<Item = &std::collections::HashMap<String, f64>> {
    rows.iter()
        .filter(move |r| r["t_s"] >= from_s && r["t_s"] < to_s)
}

fn max_of<'a>(
    rows: impl Iterator<Item = &'a std::collections::HashMap<String, f64>>,
    k: &str,
) -> f64 {
    rows.map(|r| r[k]).fold(f64::NEG_INFINITY, f64::max)
}

fn min_of<'a>(
    rows: impl Iterator<Item = &'a std::collections::HashMap<String, f64>>,
    k: &str,
) -> f64 {
    rows.map(|r| r[k]).fold(f64::INFINITY, f64::min)
}

fn context(r: &Run) -> String {
    format!(
        "exit {:?}\n--- stdout\n{}\n--- stderr (tail)\n{}\n--- controller\n{}",
        r.code,
        r.stdout,
        r.stderr
            .lines()
            .filter(|l| !l.contains(": t "))
            .rev()
            .take(30)
            .collect::<Vec<_>>()
            .join("\n"),
        r.controller_out
    )
}

/// The checks' verdicts by name.
fn check<'a>(r: &'a Run, name: &str) -> &'a serde_json::Value {
    r.result["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no check {name}"))
}

#[test]
fn python_hcu_drives_the_minibus_inside_the_bms_limits() {
    let r = run_with_controller("follow", None);
    let ctx = context(&r);
    assert_eq!(r.code, Some(0), "{ctx}");
    assert_eq!(r.result["clock"], "realtime", "{ctx}");
    assert_eq!(r.result["summary"]["end_reason"], "time", "{ctx}");
    let ext = &r.result["realtime"]["external"][0];
    assert_eq!(ext["device"], "hcu");
    // Three commands every 10 ms for 30 s, less what a loaded machine delays.
    assert!(ext["frames"].as_u64().unwrap() > 3_000, "{ext}");
    assert_eq!(ext["missing"].as_array().unwrap().len(), 0, "{ext}");
    assert_eq!(
        check(&r, "battery_current_in_bms_limits")["pass"],
        true,
        "{ctx}"
    );
    assert_eq!(check(&r, "hcu_present")["pass"], true, "{ctx}");

    // The controller saw the bench: the driver's pedals and the BMS's limits.
    let c = &r.controller;
    assert!(max_of(c.iter(), "accel") > 0.5, "{ctx}");
    assert!(max_of(c.iter(), "dcl_a") > 50.0, "{ctx}");
    assert!(max_of(c.iter(), "torque_cmd_nm") > 150.0, "{ctx}");

    // The minibus followed the commands: pulling away on the motor the controller commands
    // (the emulated HCU is off; only the controller's HCU_MotorCmd can make this torque), then
    // holding 30 km/h, then braking to a stop.
    let t = &r.telemetry;
    assert!(min_of(at(t, 3.0, 7.0), "motor_torque_nm") > 100.0, "{ctx}");
    assert!(
        min_of(at(t, 3.0, 7.0), "engine_speed_rpm") < 1.0,
        "engine off: {ctx}"
    );
    let hold = at(t, 14.0, 21.0);
    let (lo, hi) = hold.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
        let v = r["vehicle_speed_kmh"];
        (lo.min(v), hi.max(v))
    });
    assert!(lo > 26.0 && hi < 34.0, "held {lo}..{hi} km/h: {ctx}");
    assert!(
        max_of(at(t, 28.0, 31.0), "vehicle_speed_kmh") < 1.0,
        "stopped: {ctx}"
    );
    assert!(
        max_of(at(t, 24.0, 31.0), "motor_torque_nm").abs() < 1.0,
        "{ctx}"
    );

    // And independently of the check: battery current inside DCL/CCL + 20 A on every row.
    for row in t {
        let i = row["battery_current_a"];
        assert!(
            i <= row["discharge_limit_a"] + 20.0 && i >= -row["charge_limit_a"] - 20.0,
            "battery current {i} A outside the BMS limits at {} s: {ctx}",
            row["t_s"]
        );
    }
}

#[test]
fn mcu_watchdog_takes_the_torque_to_zero_when_the_python_hcu_stops() {
    let r = run_with_controller("stop", Some(12.0));
    let ctx = context(&r);
    // The scenario's `hcu_present` check judges the missing HCU: the run fails.
    assert_eq!(r.code, Some(1), "{ctx}");
    let present = check(&r, "hcu_present");
    assert_eq!(present["pass"], false, "{ctx}");
    assert!(present["measured"].as_f64().unwrap() > 5_000.0, "{present}");
    assert!(r.stderr.contains("external device missing"), "{ctx}");
    let missing = &r.result["realtime"]["external"][0]["missing"];
    let from_s = missing[0]["from_s"].as_f64().unwrap_or(f64::NAN);
    // The controller stopped 12 s after its first frame from the bench (the run starts then,
    // give or take the wait), and the bench declares it missing 0.5 s after its last frame.
    assert!((10.0..16.0).contains(&from_s), "{missing}: {ctx}");
    assert!(missing[0]["to_s"].is_null(), "{missing}");
    assert_eq!(r.result["realtime"]["external_ok"], false);

    let t = &r.telemetry;
    // Driving on the controller's torque before it stopped...
    assert!(
        max_of(at(t, 5.0, from_s - 1.0), "motor_torque_nm") > 10.0,
        "{ctx}"
    );
    // ...and the MCU's watchdog (50 ms, then a 0.1 s ramp) took it to zero well before the
    // bench called the HCU missing (0.5 s after its last frame), to the end of the run.
    let after = at(t, from_s, 31.0).map(|r| r["motor_torque_nm"].abs());
    let worst = after.fold(0.0, f64::max);
    assert!(
        worst < 0.5,
        "motor torque {worst} Nm after the HCU went silent: {ctx}"
    );
    let mcu_watchdog = std::fs::read_to_string(
        std::env::temp_dir()
            .join(format!("issue6_hil_stop_{}", std::process::id()))
            .join("python_hcu_30s/can.log"),
    )
    .unwrap();
    // MCU_Status (0x180) flags the watchdog: bit 35 = byte 4, bit 3.
    let tripped = mcu_watchdog.lines().any(|l| {
        l.split_whitespace()
            .nth(2)
            .and_then(|f| f.strip_prefix("180#"))
            .and_then(|d| u8::from_str_radix(d.get(8..10)?, 16).ok())
            .is_some_and(|b| b & 0x08 != 0)
    });
    assert!(
        tripped,
        "no MCU_Status with McuFaultWatchdog in can.log: {ctx}"
    );
}
