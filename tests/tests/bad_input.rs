//! Bad input on the command line gets a clear error naming what and where, and nothing runs
//! (docs/bad-input.md). Each case here was a panic, a silent acceptance or a lost result before.

use std::path::PathBuf;
use std::process::{Command, Output};

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bad_input_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A short lockstep scenario in `d`.
fn scenario(d: &std::path::Path) -> PathBuf {
    let p = d.join("short.toml");
    std::fs::write(
        &p,
        "name = \"short\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 1.0\n",
    )
    .unwrap();
    p
}

fn bench(args: &[&str]) -> Output {
    Command::new(tests::bench_binary())
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .expect("run bench")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_refused(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    for n in needles {
        assert!(e.contains(n), "`{n}` not in: {e}");
    }
}

/// `--wait-external inf` panicked in `Duration::from_secs_f64` (exit 101); `nan` was taken as 0.
#[test]
fn wait_external_must_be_a_finite_time() {
    let d = dir("wait");
    let s = scenario(&d);
    for bad in ["inf", "nan", "1e300"] {
        let o = bench(&[
            "run",
            s.to_str().unwrap(),
            "--realtime",
            "--external",
            "hcu",
            "--socketcand",
            "127.0.0.1:0",
            &format!("--wait-external={bad}"),
        ]);
        assert_refused(&o, &["--wait-external", "0 ..= 1e9 s"]);
    }
    let o = bench(&["perf", "--rt-seconds=nan"]);
    assert_refused(&o, &["--rt-seconds", "0 ..= 1e9 s"]);
    // A negative time written as its own argument reaches the same check (clap took `-1` for
    // an unknown flag and said "unexpected argument").
    let o = bench(&["perf", "--rt-seconds", "-1"]);
    assert_refused(&o, &["--rt-seconds", "-1 s is not a time in 0 ..= 1e9 s"]);
    let o = bench(&[
        "run",
        s.to_str().unwrap(),
        "--realtime",
        "--wait-external",
        "-1",
    ]);
    assert_refused(
        &o,
        &["--wait-external", "-1 s is not a time in 0 ..= 1e9 s"],
    );
}

/// `--out` naming a file: the scenario ran, then its files could not be written and were lost.
#[test]
fn an_unusable_out_folder_is_refused_before_the_run() {
    let d = dir("out");
    let s = scenario(&d);
    let o = bench(&["run", s.to_str().unwrap(), "--out", s.to_str().unwrap()]);
    assert_refused(
        &o,
        &[
            "--out",
            "short.toml",
            "cannot create the folder",
            "nothing was run",
        ],
    );
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

/// An empty `--replay` log ran as if no replay had been asked for; a log of only CAN FD frames
/// too. Skipped FD frames among classic ones are counted on stderr.
#[test]
fn a_replay_without_frames_is_refused_and_skipped_frames_are_told() {
    let d = dir("replay");
    let s = scenario(&d);
    let log = d.join("r.log");
    for text in ["", "\n\n", "(0.000000) can0 123##1DEADBEEF\n"] {
        std::fs::write(&log, text).unwrap();
        let o = bench(&[
            "run",
            s.to_str().unwrap(),
            "--replay",
            log.to_str().unwrap(),
        ]);
        assert_refused(&o, &["--replay", "r.log", "no frame to replay"]);
    }
    std::fs::write(
        &log,
        "(0.000000) can0 123#11\n(0.001000) can0 123##1DEADBEEF\n",
    )
    .unwrap();
    let out = d.join("out");
    let o = bench(&[
        "run",
        s.to_str().unwrap(),
        "--replay",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{e}");
    assert!(
        e.contains("warning: --replay") && e.contains("1 CAN FD or error frame(s) of 2"),
        "{e}"
    );
}

/// A log line that is not text names its line, as a parse error does.
#[test]
fn a_replay_line_that_is_not_text_names_its_line() {
    let d = dir("replay_bin");
    let s = scenario(&d);
    let log = d.join("bin.log");
    let mut bytes = b"(0.000000) can0 123#11\n".to_vec();
    bytes.extend_from_slice(&[0xC3, 0x28, 0xFF, b'\n']);
    std::fs::write(&log, bytes).unwrap();
    let o = bench(&[
        "run",
        s.to_str().unwrap(),
        "--replay",
        log.to_str().unwrap(),
    ]);
    assert_refused(&o, &["bin.log", "line 2: cannot read"]);
}

/// A port that cannot be opened is named with its OS error once (it was printed twice: the
/// socketcand error holds its cause in its message and as its source).
#[test]
fn a_port_that_cannot_open_names_its_os_error_once() {
    let d = dir("ports");
    let s = scenario(&d);
    for (flag, value, says) in [
        (
            "--socketcand",
            "192.0.2.1:29536",
            "cannot listen on 192.0.2.1:29536",
        ),
        (
            "--port",
            "socketcand://127.0.0.1:1/can0",
            "cannot connect to socketcand at 127.0.0.1:1",
        ),
    ] {
        let o = bench(&["run", s.to_str().unwrap(), "--realtime", flag, value]);
        assert_refused(&o, &[value, says, "(os error"]);
        let e = stderr(&o);
        assert_eq!(e.matches("(os error").count(), 1, "{e}");
    }
}

/// `--jobs 0` was taken as 1 by `bench run` and would have left `bench serve` without a worker;
/// `--threads 0` likewise for `bench sweep`.
#[test]
fn zero_workers_are_refused() {
    let d = dir("workers");
    let s = scenario(&d);
    let o = bench(&["run", s.to_str().unwrap(), "--jobs", "0"]);
    assert_refused(&o, &["--jobs", "0 workers: give at least 1"]);
    let o = bench(&[
        "sweep",
        "scenarios/sweeps/cruise_gear.toml",
        "--threads",
        "0",
    ]);
    assert_refused(&o, &["--threads", "0 workers"]);
    let o = bench(&["serve", "--jobs", "0"]);
    assert_refused(&o, &["--jobs", "0 workers"]);
}

/// A busy-spin as long as the 1 ms tick busy-waits all of it (215 overruns in 5 s): refused.
#[test]
fn a_spin_as_long_as_the_tick_is_refused() {
    let d = dir("spin");
    let s = scenario(&d);
    for spin in ["1000", "999999999"] {
        let o = bench(&["run", s.to_str().unwrap(), "--realtime", "--spin-us", spin]);
        assert_refused(&o, &["--spin-us", "not in 0..1000"]);
    }
}

/// `bench run` with its stdout or stderr closed (a `| head` or a log collector that went away)
/// writes its results and exits 0. Both panicked with exit 101; with stderr closed the tracing
/// subscriber's own error report panicked a worker and the results were lost.
#[test]
fn closed_stdout_or_stderr_does_not_cost_the_results() {
    use std::process::Stdio;
    let d = dir("closed_pipes");
    // A CAN-loop run: the bus-off recovery scenario's first seconds log bus events to stderr.
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../scenarios/library/can_bus_off_recovery.toml");
    for closed in ["stdout", "stderr"] {
        let out = d.join(format!("out_{closed}"));
        let mut cmd = Command::new(tests::bench_binary());
        cmd.args(["run", p.to_str().unwrap(), "--out", out.to_str().unwrap()])
            .env("RUST_LOG", "debug");
        // A pipe whose reading end is closed before the bench writes: every write gets EPIPE.
        if closed == "stdout" {
            cmd.stdout(Stdio::piped()).stderr(Stdio::null());
        } else {
            cmd.stderr(Stdio::piped()).stdout(Stdio::null());
        }
        let mut child = cmd.spawn().expect("run bench");
        drop(child.stdout.take());
        drop(child.stderr.take());
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(0), "{closed} closed: {status}");
        let result = out.join("can_bus_off_recovery").join("result.json");
        assert!(result.is_file(), "{closed} closed: no {}", result.display());
    }
}

/// HIL review, finding B: a `signal_override` value off the signal's value table (sent as
/// "Welded") and one of a protected message's checksum (overwritten by the re-sealing) ran.
/// Both are refused before anything runs, with no output folder written.
#[test]
fn impossible_signal_overrides_are_refused_before_the_run() {
    let d = dir("override");
    for (name, signal, value, says) in [
        (
            "b1",
            "BMS_State.ContactorState",
            "2.5",
            "b1.toml:7:9: `value` = 2.5 is not a value of `BMS_State.ContactorState`",
        ),
        (
            "b2",
            "BMS_Limits.Checksum",
            "0",
            "b2.toml:6:10: a `signal_override` cannot set `BMS_Limits.Checksum`",
        ),
    ] {
        let p = d.join(format!("{name}.toml"));
        std::fs::write(
            &p,
            format!(
                "name = \"{name}\"\n[drive]\ncycle = \"ece15\"\n[[fault]]\n\
                 kind = \"signal_override\"\nsignal = \"{signal}\"\nvalue = {value}\nfrom = 5.0\n"
            ),
        )
        .unwrap();
        let out = d.join(format!("out_{name}"));
        let o = bench(&["run", p.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert_refused(&o, &[says, "nothing was run"]);
        assert!(!out.join(name).exists(), "{name} ran");
    }
}
