//! Issue 5, faults on a bench port: in a real-time run with `--socketcand`, a `drop` on port
//! `socketcand` removes the frames a client sends during its window (they never reach the bus:
//! not in `can.log`, logged as dropped in `faults.log`) and lets them through before and after.
//! A port fault in lockstep, and a port name the run does not have, are refused (exit 2) with
//! the reason, before anything runs.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("issue5_port_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scenario(port: &str) -> String {
    format!(
        r#"
name = "port_drop"
description = "A client's frames dropped on their way in from 1.5 s to 2.5 s"
[end]
time_s = 4.0
[[drive.segment]]
kind = "hold"
speed_kmh = 10.0
duration_s = 4.0
[[fault]]
kind = "drop"
port = "{port}"
from = 1.5
to = 2.5
"#
    )
}

/// Reads one `< ... >` message.
fn read_msg(r: &mut impl Read) -> String {
    let mut out = Vec::new();
    let mut b = [0u8; 1];
    loop {
        r.read_exact(&mut b).expect("socketcand message");
        out.push(b[0]);
        if b[0] == b'>' {
            return String::from_utf8_lossy(&out).trim().to_string();
        }
    }
}

/// Times (s) of the frames with identifier `id` (3 hex digits) in a candump log.
fn frame_times(log: &str, id: &str) -> Vec<f64> {
    log.lines()
        .filter_map(|l| {
            let (t, rest) = l.split_once(") ")?;
            let frame = rest.split_whitespace().nth(1)?;
            (frame.split_once('#')?.0 == id).then(|| t.trim_start_matches('(').parse().ok())?
        })
        .collect()
}

#[test]
fn drop_on_the_socketcand_port_removes_its_frames_in_the_window() {
    let dir = temp("drop");
    let file = dir.join("port_drop.toml");
    std::fs::write(&file, scenario("socketcand")).unwrap();
    let out = dir.join("out");
    let (mut child, addr) = tests::spawn_bench_picking(
        &[
            "run",
            file.to_str().unwrap(),
            "--realtime",
            "--socketcand",
            "127.0.0.1:0",
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(60),
        // Where the socketcand server listens.
        |line| {
            let rest = line.split("listening on ").nth(1)?;
            Some(rest.split_whitespace().next().unwrap_or("").to_string())
        },
    );
    let mut sock = TcpStream::connect(&addr).expect("connect to the bench's socketcand server");
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    assert_eq!(read_msg(&mut sock), "< hi >");
    sock.write_all(b"< open can0 >").unwrap();
    assert_eq!(read_msg(&mut sock), "< ok >");
    sock.write_all(b"< rawmode >").unwrap();
    assert_eq!(read_msg(&mut sock), "< ok >");
    // Drain what the bench sends (its bus) so that the server never has to drop us.
    let done = Arc::new(AtomicBool::new(false));
    let mut reader = sock.try_clone().unwrap();
    let d = Arc::clone(&done);
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while !d.load(Ordering::Relaxed) {
            if matches!(reader.read(&mut buf), Ok(0) | Err(_)) {
                break;
            }
        }
    });
    // 0x7F0 is in no DBC message: the emulated nodes ignore it; every 10 ms until the run ends.
    let mut seq: u8 = 0;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        let msg = format!("< send 7F0 1 {seq:02X} >");
        if sock.write_all(msg.as_bytes()).is_err() {
            break child.wait().unwrap();
        }
        seq = seq.wrapping_add(1);
        std::thread::sleep(Duration::from_millis(10));
    };
    done.store(true, Ordering::Relaxed);
    assert_eq!(status.code(), Some(0), "{status}");
    let run = out.join("port_drop");
    let can_log = std::fs::read_to_string(run.join("can.log")).expect("can.log");
    let times = frame_times(&can_log, "7F0");
    let before = times.iter().filter(|&&t| t > 0.5 && t < 1.49).count();
    let inside = times.iter().filter(|&&t| t > 1.51 && t < 2.49).count();
    let after = times.iter().filter(|&&t| t > 2.51 && t < 3.5).count();
    // About 100 frames a second reach the bus outside the window (the client's pace on a shared
    // machine varies; a third of it is plenty to tell "through" from "dropped").
    assert!(
        before > 30,
        "frames before the window: {before} ({} in all)",
        times.len()
    );
    assert!(after > 30, "frames after the window: {after}");
    assert_eq!(
        inside, 0,
        "frames on the bus while the drop window was open"
    );
    let faults_log = std::fs::read_to_string(run.join("faults.log")).expect("faults.log");
    let dropped = faults_log
        .lines()
        .filter(|l| l.contains("can0 7F0#") && l.ends_with("fault=1 kind=drop action=dropped"))
        .count();
    assert!(
        dropped > 30,
        "dropped frames logged: {dropped}\n{faults_log}"
    );
}

fn refused(args: &[&str], port: &str) -> String {
    let dir = temp(&format!("refuse_{port}_{}", args.len()));
    let file = dir.join("port_drop.toml");
    std::fs::write(&file, scenario(port)).unwrap();
    let out = Command::new(tests::bench_binary())
        .arg("run")
        .arg(&file)
        .args(args)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("bench run");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(!dir.join("out/port_drop/result.json").exists());
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_port_fault_in_lockstep_is_refused() {
    let err = refused(&[], "socketcand");
    assert!(
        err.contains("port_drop.toml:")
            && err.contains("needs a real-time run with that bench port"),
        "{err}"
    );
}

#[test]
fn a_port_the_run_does_not_have_is_refused() {
    let err = refused(&["--realtime", "--socketcand", "127.0.0.1:0"], "can7");
    assert!(
        err.contains("port `can7` is not a bench port of this run")
            && err.contains("port1 or socketcand"),
        "{err}"
    );
}
