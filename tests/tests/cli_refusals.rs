//! Edges of the command line (a review at stop 21): what was ignored or half done is refused or finished.
//!
//! - An unknown port name in any scenario's fault is refused before anything runs (a batch
//!   with it ran the others, then lost the refused one from junit.xml).
//! - Real-time flags (`--port`, `--socketcand`, `--rt-priority`, ...) in a run where every
//!   scenario is lockstep are refused, not ignored.
//! - `bench report` on a batch folder rebuilds every scenario folder it can, reports each one it
//!   cannot, exits 2 at the end, and names a sub-folder without result.json.
//! - `bench log` refuses services and timestamps its format does not write.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("issue21_edges_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bench(args: &[&str]) -> Output {
    Command::new(tests::bench_binary())
        .args(args)
        .output()
        .expect("run bench")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A 2 s lockstep scenario `name` in `dir`.
fn tiny(dir: &Path, name: &str) -> String {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!("name = \"{name}\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 2.0\n"),
    )
    .unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn an_unknown_port_name_in_a_batch_is_refused_before_any_scenario_runs() {
    let dir = temp("port");
    let rt = dir.join("rt_bad_port.toml");
    std::fs::write(
        &rt,
        "name = \"rt_bad_port\"\nclock = \"realtime\"\n[drive]\ncycle = \"ece15\"\n[end]\n\
         time_s = 2.0\n[[fault]]\nkind = \"drop\"\nport = \"nosuch\"\nat = 1.0\n",
    )
    .unwrap();
    let lockstep = tiny(&dir, "tiny");
    let out = dir.join("out");
    let r = bench(&[
        "run",
        rt.to_str().unwrap(),
        &lockstep,
        "--socketcand",
        "127.0.0.1:0",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&r);
    assert_eq!(r.status.code(), Some(2), "{err}");
    // At the name, line 9 column 8 (`port = "nosuch"`), with the ports there are.
    assert!(
        err.contains(
            "rt_bad_port.toml:9:8: port `nosuch` is not a bench port of this run \
                      (ports: port1 or socketcand)"
        ),
        "{err}"
    );
    assert!(err.contains("nothing was run"), "{err}");
    assert!(
        !out.join("tiny/result.json").exists(),
        "the lockstep scenario ran"
    );
    assert!(!out.join("junit.xml").exists());
}

#[test]
fn real_time_flags_in_a_lockstep_run_are_refused_and_nothing_runs() {
    let dir = temp("rtflags");
    let s = tiny(&dir, "tiny");
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    for (flags, named) in [
        (
            vec!["--port", "socketcan://vcan0"],
            "--port needs a real-time run",
        ),
        (vec!["--socketcand", "127.0.0.1:0"], "--socketcand needs"),
        (vec!["--rt-priority", "50"], "--rt-priority needs"),
        (
            vec!["--cpu", "1", "--spin-us", "0"],
            "--cpu, --spin-us need",
        ),
        (vec!["--overrun", "catch-up"], "--overrun needs"),
    ] {
        let mut args = vec!["run", s.as_str(), "--out", o];
        args.extend(&flags);
        let r = bench(&args);
        let err = stderr(&r);
        assert_eq!(r.status.code(), Some(2), "{flags:?}: {err}");
        assert!(
            err.contains(named) && err.contains("add --realtime"),
            "{err}"
        );
        assert!(!out.join("tiny/result.json").exists(), "{flags:?} ran");
    }
    // With --realtime they are a real-time run's (here: --overrun).
    let r = bench(&["run", &s, "--out", o, "--realtime", "--overrun", "catch-up"]);
    assert_eq!(r.status.code(), Some(0), "{}", stderr(&r));
}

#[test]
fn bench_report_rebuilds_every_folder_it_can_and_names_the_ones_it_cannot() {
    let dir = temp("report");
    let out = dir.join("out");
    let (a, b, c) = (tiny(&dir, "a"), tiny(&dir, "b"), tiny(&dir, "c"));
    let r = bench(&["run", &a, &b, &c, "--out", out.to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(0), "{}", stderr(&r));
    for n in ["a", "b", "c"] {
        std::fs::remove_file(out.join(n).join("report.html")).unwrap();
    }
    // `a` sorts first and is broken; `b` and `c` must still be rebuilt.
    std::fs::remove_file(out.join("a/telemetry.csv")).unwrap();
    std::fs::create_dir_all(out.join("notes")).unwrap();
    let r = bench(&["report", out.to_str().unwrap()]);
    let err = stderr(&r);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        out.join("b/report.html").exists() && out.join("c/report.html").exists(),
        "{err}"
    );
    assert!(!out.join("a/report.html").exists());
    assert!(err.contains("a/telemetry.csv"), "{err}");
    assert!(err.contains("1 of 3 scenario folder(s)"), "{err}");
    assert!(err.contains("notes has no result.json"), "{err}");
}

#[test]
fn bench_log_refuses_services_and_timestamps_its_format_does_not_write() {
    let dir = temp("log");
    let file = dir.join("x.log");
    let f = file.to_str().unwrap();
    for (args, says) in [
        (
            vec!["--format", "candump", "--services", "telemetry"],
            "--format candump writes the can service, not telemetry",
        ),
        (
            vec!["--format", "csv", "--services", "can"],
            "--format csv writes the telemetry service, not can",
        ),
        (
            vec!["--format", "csv", "--timestamps", "sim"],
            "--timestamps is for --format candump",
        ),
    ] {
        let mut all = vec!["log", "--out", f];
        all.extend(&args);
        let r = bench(&all);
        let err = stderr(&r);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!file.exists(), "{args:?} created its file");
    }
}
