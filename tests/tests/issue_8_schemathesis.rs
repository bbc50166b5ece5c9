//! Guards issue 8 (bad input): `schemathesis` (pip, installed by `.ci/setup`) fuzzes the API
//! from its own `/openapi.json` against a server on loopback, bounded in time (`--max-time`),
//! while a long run is active (so `/signals` reads and writes reach a live run). Every response
//! must match the document (status codes, content types, schemas, headers), there must be no
//! 5xx and no crash, and the server must still answer `/health` and stop cleanly afterwards.
//!
//! Excluded check: `positive_data_acceptance` ("schema-valid requests are accepted"): a
//! schema-valid inline scenario is any string, and a schema-valid signal value is any number,
//! but the server rightly answers 400 to text that is not a scenario and to a value outside the
//! signal's range; the document cannot say which TOML text is a scenario.

mod issue_8_common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use issue_8_common::{crawl_toml, Server};

#[test]
fn schemathesis_finds_no_5xx_and_no_response_outside_the_document() {
    let s = Server::start("fuzz", &[]);
    let id = s.start_inline(&crawl_toml("fuzz_crawl", 80_000.0));
    s.wait_running(&id);
    let report = std::env::temp_dir().join(format!("issue8_fuzz_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&report);
    let work = report.join("cwd");
    std::fs::create_dir_all(&work).unwrap();
    let mut child = Command::new("schemathesis")
        .args(["run", &format!("http://{}/openapi.json", s.base())])
        .args([
            "--checks",
            "all",
            "--exclude-checks",
            "positive_data_acceptance",
        ])
        .args(["--max-time", "25", "--max-examples", "40", "--seed", "8"])
        .args(["--workers", "1", "--request-timeout", "10"])
        .args(["--report", "junit", "--report-dir"])
        .arg(&report)
        .env("NO_COLOR", "1")
        // Its caches (.schemathesis/, .hypothesis/) go there, not into the source tree.
        .current_dir(&work)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("schemathesis must be installed: run .ci/setup");
    // --max-time bounds the fuzzing; this bounds everything around it.
    let deadline = Instant::now() + Duration::from_secs(120);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("schemathesis still running after 120 s");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let out = child.wait_with_output().unwrap();
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "schemathesis found problems:\n{text}");
    let doc = s.get("/openapi.json").json();
    let operations: usize = doc["paths"]
        .as_object()
        .unwrap()
        .values()
        .map(|p| p.as_object().unwrap().len())
        .sum();
    // "Selected: a/b" and "Tested: c": every operation it selected was tested, and it selected
    // all of them (schemathesis 4 leaves out one, the document's own endpoint).
    let number_after = |key: &str| -> Vec<usize> {
        let at = text
            .find(key)
            .unwrap_or_else(|| panic!("no `{key}` in:\n{text}"))
            + key.len();
        text[at..]
            .split(|c: char| !c.is_ascii_digit() && c != '/')
            .find(|w| !w.is_empty())
            .unwrap()
            .split('/')
            .map(|n| n.parse().unwrap())
            .collect()
    };
    let selected = number_after("Selected: ");
    let tested = number_after("Tested: ");
    assert!(
        selected[0] == selected[1] && tested[0] == selected[0] && selected[1] + 1 >= operations,
        "selected {selected:?}, tested {tested:?} of {operations} operations:\n{text}"
    );

    // Still alive, the active run unharmed, and a clean stop. Unharmed: still running, or
    // (on a quiet machine the 80,000 s crawl in lockstep can end within the fuzzing's 25 s)
    // finished at its end time with every tick run and no error.
    assert_eq!(s.get("/health").status, 200);
    let v = s.get(&format!("/runs/{id}")).json();
    let ran_to_its_end = v["state"] == "finished"
        && v["error"].is_null()
        && v["result"]["summary"]["end_reason"] == "time"
        && v["result"]["summary"]["ticks"] == 80_000_000u64;
    assert!(
        matches!(v["state"].as_str(), Some("running" | "stopped")) || ran_to_its_end,
        "{v}"
    );
    let mut s = s;
    unsafe { libc::kill(s.child.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(st) = s.child.try_wait().unwrap() {
            break st;
        }
        assert!(Instant::now() < deadline, "no exit within 30 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(status.code(), Some(0));
}
