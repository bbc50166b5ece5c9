//! Guards issue 8 (the dashboard) in a real browser: Debian's `chromium`, headless, driven by
//! Python Playwright (`tests/interop/dashboard_check.py`, both installed by `.ci/setup`). From
//! the page: start a library scenario with a fault and see its plots, events, verdicts and
//! artifacts; start a long inline run, see the plots grow, stop it; start it again on the real-time
//! clock picked on the page and stop it. The screenshot is kept in
//! `target/artifacts/issue_8_dashboard.png` (a CI artifact; `docs/dashboard.png` is one).

mod issue_8_common;

use std::path::Path;
use std::process::Command;

use issue_8_common::Server;

#[test]
fn dashboard_runs_plots_and_stops_in_chromium() {
    let chromium = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).exists())
        .expect("Debian's chromium must be installed: run .ci/setup");
    let s = Server::start("dashboard", &[]);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let artifacts = root.join("target/artifacts");
    std::fs::create_dir_all(&artifacts).unwrap();
    let shot = artifacts.join("issue_8_dashboard.png");
    let _ = std::fs::remove_file(&shot);
    let out = Command::new("python3")
        .arg(root.join("tests/interop/dashboard_check.py"))
        .args(["--url", &format!("http://{}/", s.base())])
        .args(["--chromium", chromium])
        .arg("--screenshot")
        .arg(&shot)
        .output()
        .expect("python3 must be installed: run .ci/setup");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("No module named 'playwright'"),
        "python playwright is not importable: run .ci/setup\n{stderr}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "dashboard check failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        out.status
    );
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}:\n--- stdout\n{stdout}\n--- stderr\n{stderr}"));
    // What the page saw is what the server holds.
    let live = seen["live_samples"].as_array().unwrap();
    assert!(live[1].as_u64() > live[0].as_u64(), "{seen}");
    let stopped = seen["stopped"].as_str().unwrap();
    let v = s.get(&format!("/runs/{stopped}")).json();
    assert_eq!(v["state"], "stopped", "{v}");
    assert_eq!(v["result"]["summary"]["end_reason"], "stopped");
    // The clock picked on the page: a real-time run, with its real-time section.
    let rt = seen["realtime"].as_str().unwrap();
    let v = s.get(&format!("/runs/{rt}")).json();
    assert_eq!(v["clock"], "realtime", "{v}");
    assert_eq!(v["state"], "stopped", "{v}");
    assert!(v["result"]["realtime"].is_object(), "{v}");
    let png = std::fs::read(&shot).expect("the screenshot");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn with_a_token_the_page_asks_once_and_streams_with_it() {
    let chromium = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .find(|p| Path::new(p).exists())
        .expect("Debian's chromium must be installed: run .ci/setup");
    let s = Server::start("dashtoken", &["--token", "s3cret"]);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let shot = std::env::temp_dir().join(format!("issue8_dash_token_{}.png", std::process::id()));
    let out = Command::new("python3")
        .arg(root.join("tests/interop/dashboard_check.py"))
        .args(["--url", &format!("http://{}/", s.base())])
        .args([
            "--chromium",
            chromium,
            "--scenario",
            "accel_0_60",
            "--token",
            "s3cret",
        ])
        .arg("--screenshot")
        .arg(&shot)
        .output()
        .expect("python3 must be installed: run .ci/setup");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "dashboard check with a token failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        out.status
    );
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}:\n--- stdout\n{stdout}\n--- stderr\n{stderr}"));
    assert_eq!(seen["prompts"], 1, "{seen}");
    assert!(seen["samples"].as_u64().unwrap() > 50, "{seen}");
}
