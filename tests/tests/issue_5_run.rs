//! Guards issue 5 end to end: `bench run` on a library scenario as a user runs it (exit code,
//! result.json, junit.xml parsed by python's xml.etree, telemetry.csv, can.log), a CAN scenario
//! on the CAN loop (can.log in candump format, faults.log), the negative control (exit 1), and
//! invalid input (exit 2, file:line:column, nothing written).

use std::path::{Path, PathBuf};
use std::process::Command;

fn library(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/library")
        .join(name)
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("issue5_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn bench_run(args: &[&str]) -> std::process::Output {
    Command::new(tests::bench_binary())
        .arg("run")
        .args(args)
        .output()
        .expect("run bench")
}

#[test]
fn library_scenario_runs_and_writes_valid_results() {
    let out = out_dir("lib");
    let o = bench_run(&[
        library("accel_0_60.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains("time_0_60") && stdout.contains("pass"),
        "{stdout}"
    );
    let dir = out.join("accel_0_60");
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("result.json")).unwrap()).unwrap();
    assert_eq!(result["pass"], true);
    assert_eq!(result["loop"], "direct");
    let t = result["checks"][1]["measured"].as_f64().unwrap();
    assert!((18.0..=24.0).contains(&t), "0-60 in {t} s");
    let junit = dir.join("junit.xml");
    let py = Command::new("python3")
        .args([
            "-c",
            "import sys, xml.etree.ElementTree as E\n\
             r = E.parse(sys.argv[1]).getroot()\n\
             s = r.findall('testsuite')\n\
             print(len(s), s[0].get('name'), len(s[0].findall('testcase')), sum(1 for _ in r.iter('failure')))",
            junit.to_str().unwrap(),
        ])
        .output()
        .expect("python3");
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&py.stdout).trim(),
        "1 accel_0_60 3 0"
    );
    let csv = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    assert!(
        csv.starts_with("t_s [s],vehicle_speed_kmh [km/h]"),
        "{}",
        &csv[..80]
    );
    assert_eq!(
        std::fs::read(dir.join("can.log")).unwrap().len(),
        0,
        "direct loop: no frames"
    );
    // Same scenario, same bytes.
    let out2 = out_dir("lib2");
    let o2 = bench_run(&[
        library("accel_0_60.toml").to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(o2.status.code(), Some(0));
    let printed: serde_json::Value = serde_json::from_slice(&o2.stdout).unwrap();
    assert_eq!(printed[0]["name"], "accel_0_60");
    for f in ["result.json", "junit.xml", "telemetry.csv"] {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap(),
            std::fs::read(out2.join("accel_0_60").join(f)).unwrap(),
            "{f} differs between two runs"
        );
    }
    let _ = std::fs::remove_dir_all(out);
    let _ = std::fs::remove_dir_all(out2);
}

#[test]
fn failing_check_exits_1_with_the_measured_value() {
    let out = out_dir("neg");
    std::fs::create_dir_all(&out).unwrap();
    let file = out.join("neg.toml");
    std::fs::write(
        &file,
        "name = \"neg\"\n[drive]\ncycle = \"ece15\"\n[[check]]\nname = \"trace\"\nkind = \"speed_trace\"\ntolerance_kmh = 0.01\n",
    )
    .unwrap();
    let o = bench_run(&[
        file.to_str().unwrap(),
        "--out",
        out.join("r").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let junit = std::fs::read_to_string(out.join("r/neg/junit.xml")).unwrap();
    assert!(
        junit.contains("<failure type=\"speed_trace\" message=\"measured "),
        "{junit}"
    );
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn can_scenario_runs_on_the_can_loop_and_logs_the_bus() {
    let out = out_dir("can");
    let o = bench_run(&[
        library("mcu_watchdog.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let dir = out.join("mcu_watchdog");
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("result.json")).unwrap()).unwrap();
    assert_eq!(result["loop"], "can");
    let log = std::fs::read_to_string(dir.join("can.log")).unwrap();
    let mut motor_cmds_in_fault = 0;
    let mut lines = 0;
    for line in log.lines() {
        let e = io_adapters::candump::parse_line(line).unwrap_or_else(|e| panic!("{line}: {e}"));
        let f = e.classic().unwrap();
        let t_s = e.t_ns as f64 * 1e-9;
        if f.id == 0x110 && (125.0..126.0).contains(&t_s) {
            motor_cmds_in_fault += 1;
        }
        lines += 1;
    }
    // About 1000 frames a second on the minibus network for the 195 s of the ECE-15.
    assert!(lines > 150_000, "{lines} frames logged");
    assert_eq!(
        motor_cmds_in_fault, 0,
        "the dropped HCU_MotorCmd must not be on the bus"
    );
    let faults = std::fs::read_to_string(dir.join("faults.log")).unwrap();
    assert_eq!(
        faults.lines().count(),
        100,
        "1 s of 10 ms HCU_MotorCmd dropped"
    );
    assert!(faults
        .lines()
        .all(|l| l.contains("110#") && l.ends_with("kind=drop action=dropped")));
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn invalid_input_exits_2_and_runs_nothing() {
    let out = out_dir("bad");
    std::fs::create_dir_all(&out).unwrap();
    let file = out.join("bad.toml");
    std::fs::write(&file, "name = \"bad\"\n[drive]\ncycle = \"nedc_10\"\n").unwrap();
    let o = bench_run(&[
        file.to_str().unwrap(),
        "--out",
        out.join("r").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.toml:3:9: unknown cycle `nedc_10`"),
        "{err}"
    );
    assert!(err.contains("hint: did you mean `nedc_100`?"), "{err}");
    assert!(!out.join("r").exists(), "nothing may be written");
    // A fault no port runs (`reorder` holds frames for a node; on a port only drop, silence,
    // corrupt and duplicate act) is refused the same way, never ignored.
    let port = out.join("port.toml");
    std::fs::write(
        &port,
        "name = \"port\"\n[drive]\ncycle = \"ece15\"\n\
         [[fault]]\nkind = \"reorder\"\nport = \"can0\"\nat = 10.0\ndepth = 4\n",
    )
    .unwrap();
    let o = bench_run(&[
        port.to_str().unwrap(),
        "--out",
        out.join("r").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(
            "port.toml:4:1: fault `reorder` on port `can0`: only `drop`, `silence`, \
             `corrupt`, `duplicate` act on a bench port"
        ),
        "{err}"
    );
    assert!(!out.join("r").exists(), "nothing may be written");
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn the_conventional_minibus_runs_its_nedc_scenario() {
    let out = out_dir("conv");
    let o = bench_run(&[
        library("nedc_conventional.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let dir = out.join("nedc_conventional");
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("result.json")).unwrap()).unwrap();
    assert_eq!(result["loop"], "conventional");
    let fuel = result["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "fuel")
        .unwrap()["measured"]
        .as_f64()
        .unwrap();
    // `bench validate`'s conventional figure (docs/model.md, 13.09 l/100 km since the overrun
    // fuel cut): the same plant and shift control.
    assert!((12.8..13.3).contains(&fuel), "{fuel} l/100 km");
    assert!(result["summary"]["soc_start"].is_null(), "no battery");
    let csv = std::fs::read_to_string(dir.join("telemetry.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let soc = header
        .iter()
        .position(|h| h.starts_with("battery_soc "))
        .unwrap();
    let row: Vec<&str> = lines.nth(100).unwrap().split(',').collect();
    assert_eq!(row[soc], "", "hybrid-only columns are empty");
    assert!(dir.join("report.html").exists());
    let _ = std::fs::remove_dir_all(out);
}
