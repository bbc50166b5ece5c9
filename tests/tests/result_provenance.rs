//! Stop 22: what a result must say about how it was produced, with the built binary: the bus
//! log replayed into it (`--replay`), and an external device that was never on the bus
//! (docs/bad-input.md, "Fixed later (stop 22)").

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("stop22_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bench(cwd: &Path, args: &[&str]) -> Output {
    Command::new(tests::bench_binary())
        .args(args)
        .current_dir(cwd)
        .env("NO_COLOR", "1")
        .output()
        .unwrap()
}

fn result(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn result_json_records_the_replayed_log_and_its_frames() {
    // Before: result.json had no trace of `--replay`; the same file read as a plain run.
    let d = dir("replay");
    std::fs::write(
        d.join("s.toml"),
        "name = \"replayed\"\n[[drive.segment]]\nkind = \"idle\"\nduration_s = 1.0\n",
    )
    .unwrap();
    std::fs::write(
        d.join("r.log"),
        "(1609779922.000000) can0 7F0#0102\n\
         (1609779922.250000) can0 7F1#03\n\
         (1609779922.300000) can0 123##1DEADBEEF\n\
         (1609779922.500000) can0 7F0#0405\n",
    )
    .unwrap();
    let o = bench(&d, &["run", "s.toml", "--replay", "r.log", "--out", "out"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = result(&d.join("out/replayed/result.json"));
    assert_eq!(
        r["replay"],
        serde_json::json!({ "file": "r.log", "frames": 3, "skipped": 1 }),
        "{r:#}"
    );
    let all = result(&d.join("out/results.json"));
    assert_eq!(all[0]["replay"]["frames"], 3);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains(
            "note: replayed: replayed 3 frame(s) of r.log (1 CAN FD or error frame(s) skipped)"
        ),
        "{stdout}"
    );
    // Without --replay there is no `replay` key (lockstep results are unchanged).
    let o = bench(&d, &["run", "s.toml", "--out", "plain"]);
    assert!(o.status.success());
    let r = result(&d.join("plain/replayed/result.json"));
    assert!(r.get("replay").is_none(), "{r:#}");
}

#[test]
fn an_external_device_never_seen_is_named_in_the_result_and_the_summary() {
    // Before: exit 0, a warning on stderr among the log lines, and a result whose only trace
    // was `first_frame_s: null` and a missing interval.
    let d = dir("never_seen");
    std::fs::write(
        d.join("rt.toml"),
        "name = \"rt_alone\"\n[end]\ntime_s = 1.5\n\
         [[drive.segment]]\nkind = \"idle\"\nduration_s = 1.5\n\
         [[check]]\nname = \"overruns\"\nkind = \"no_overruns\"\nmax = 1000000\n",
    )
    .unwrap();
    let o = bench(
        &d,
        &[
            "run",
            "rt.toml",
            "--realtime",
            "--external",
            "hcu",
            "--socketcand",
            "127.0.0.1:0",
            "--wait-external",
            "0",
            "--out",
            "out",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    // Issue 6: the checks decide what a missing device means; this scenario has none on it.
    assert_eq!(
        o.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        stdout.contains(
            "note: rt_alone: external device `hcu` was never seen: no frame in the whole run \
             (1.500 s), missing from 0.500 s to the end (1.000 s)"
        ),
        "{stdout}"
    );
    let r = result(&d.join("out/rt_alone/result.json"));
    let rt = &r["realtime"];
    assert_eq!(rt["never_seen"], serde_json::json!(["hcu"]), "{rt:#}");
    let hcu = &rt["external"][0];
    assert_eq!(hcu["device"], "hcu");
    assert_eq!(hcu["never_seen"], true);
    assert_eq!(hcu["missing_s"], 1.0, "{hcu:#}");
    assert_eq!(rt["external_ok"], false);
}

#[test]
fn a_missing_device_fails_the_run_only_when_a_check_says_so() {
    // The same run with a check on `external_silent_ms`: the check fails, exit 1.
    let d = dir("never_seen_check");
    std::fs::write(
        d.join("rt.toml"),
        "name = \"rt_checked\"\n[end]\ntime_s = 1.0\n\
         [[drive.segment]]\nkind = \"idle\"\nduration_s = 1.0\n\
         [[check]]\nname = \"hcu_present\"\nkind = \"signal_range\"\n\
         signal = \"external_silent_ms\"\nmax = 500\n",
    )
    .unwrap();
    let o = bench(
        &d,
        &[
            "run",
            "rt.toml",
            "--realtime",
            "--external",
            "hcu",
            "--socketcand",
            "127.0.0.1:0",
            "--wait-external",
            "0",
            "--out",
            "out",
        ],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{stdout}");
    assert!(stdout.contains("hcu_present  FAIL"), "{stdout}");
    assert!(
        stdout.contains("note: rt_checked: external device `hcu` was never seen"),
        "{stdout}"
    );
}
