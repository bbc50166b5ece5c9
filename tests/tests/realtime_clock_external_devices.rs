//! `[devices] X = "external"` in a scenario file counts with the clock the run will use: the
//! file's own `clock = "realtime"`, `bench run --realtime` or a `bench serve` request's
//! `"clock": "realtime"`. Until stop 22 the file's `clock` alone decided, so `--realtime` (and
//! the request's clock) was refused with "set `clock = \"realtime\"`", which the user had done
//! in the other way. A file with external devices and no real-time clock from either source is
//! still refused with the reason, and other errors keep the file's positions.

mod issue_8_common;

use std::path::PathBuf;
use std::process::Command;

use issue_8_common::Server;

/// External HCU, no `clock` key: real time only through the flag or the request.
const EXTERNAL_HCU: &str = "name = \"ext_hcu\"\n[drive]\ncycle = \"ece15\"\n[end]\ntime_s = 0.5\n\
                            [devices]\nhcu = \"external\"\n";

fn temp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rt_clock_ext_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bench_run(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(tests::bench_binary())
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn bench_run_realtime_flag_counts_for_external_devices_in_the_file() {
    let dir = temp("cli");
    let file = dir.join("ext_hcu.toml");
    std::fs::write(&file, EXTERNAL_HCU).unwrap();
    let file = file.to_str().unwrap();
    let out = dir.join("out");
    let (code, stderr) = bench_run(&[
        "run",
        file,
        "--realtime",
        "--socketcand",
        "127.0.0.1:0",
        "--wait-external",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(matches!(code, Some(0 | 1)), "{code:?} {stderr}");
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("ext_hcu/result.json")).expect("result.json written"),
    )
    .unwrap();
    assert_eq!(result["clock"], "realtime", "{result}");
    let external = &result["realtime"]["external"];
    assert_eq!(
        external[0]["device"], "hcu",
        "the HCU ran as external: {external}"
    );

    // No real-time clock from anywhere: refused, with the reason, nothing run.
    let out2 = dir.join("out2");
    let (code, stderr) = bench_run(&["run", file, "--out", out2.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("ext_hcu.toml:6:1:") && stderr.contains("lockstep"),
        "{stderr}"
    );
    assert!(!out2.exists(), "nothing runs");

    // With --realtime and no port: the refusal of the run's own clock, at `[devices]`.
    let (code, stderr) = bench_run(&["run", file, "--realtime", "--out", out2.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("ext_hcu.toml:6:1: external device(s) hcu but no bench port"),
        "{stderr}"
    );
}

#[test]
fn other_errors_keep_their_positions_under_the_realtime_flag() {
    let dir = temp("pos");
    let file = dir.join("bad.toml");
    // A literal string for the HCU, a bad mode for the BMS on the next line, a bad key after.
    std::fs::write(
        &file,
        "name = \"bad\"\n[drive]\ncycle = \"ece15\"\n[devices]\nhcu = 'external'\n\
         bms = \"externall\"\n[end]\ntime_s = 1.0\nbogus = 1\n",
    )
    .unwrap();
    let (code, stderr) = bench_run(&[
        "run",
        file.to_str().unwrap(),
        "--realtime",
        "--socketcand",
        "127.0.0.1:0",
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(!stderr.contains("lockstep"), "{stderr}");
    // toml reports the first serde error (the unknown key); its line and column are the file's.
    assert!(
        stderr.contains("bad.toml:9:1: unknown key `bogus`"),
        "{stderr}"
    );
    std::fs::write(
        &file,
        "name = \"bad\"\n[drive]\ncycle = \"ece15\"\n[devices]\nhcu = 'external'\n\
         bms = \"externall\"\n",
    )
    .unwrap();
    let (code, stderr) = bench_run(&[
        "run",
        file.to_str().unwrap(),
        "--realtime",
        "--socketcand",
        "127.0.0.1:0",
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("bad.toml:6:7:"), "{stderr}");
    assert!(stderr.contains("externall"), "{stderr}");
    assert!(!stderr.contains("lockstep"), "{stderr}");
}

#[test]
fn bench_serve_request_clock_counts_for_external_devices_in_the_file() {
    let s = Server::start(
        "rt_clock_ext",
        &["--socketcand", "127.0.0.1:0", "--wait-external", "0"],
    );
    let r = s.send_json(
        "POST",
        "/runs",
        &serde_json::json!({ "toml": EXTERNAL_HCU, "clock": "realtime" }),
    );
    assert_eq!(r.status, 201, "{}", r.text());
    let id = r.json()["id"].as_str().unwrap().to_string();
    let v = s.wait_until_ended(&id);
    assert_eq!(v["result"]["clock"], "realtime", "{v}");
    assert_eq!(
        v["result"]["realtime"]["external"][0]["device"], "hcu",
        "{v}"
    );

    // Without a real-time clock: 400 with the reason at `[devices]`.
    for body in [
        serde_json::json!({ "toml": EXTERNAL_HCU }),
        serde_json::json!({ "toml": EXTERNAL_HCU, "clock": "lockstep" }),
    ] {
        let r = s.send_json("POST", "/runs", &body);
        assert_eq!(r.status, 400, "{body}: {}", r.text());
        assert!(r.text().contains("request.toml:6:1:"), "{}", r.text());
        assert!(r.text().contains("lockstep"), "{}", r.text());
    }
}
