//! Guards issue 9's run report: `bench run` writes `report.html` next to result.json; it parses
//! as XML (python's xml.etree), has an inline `<svg>` per plot, no network reference, the checks
//! with their verdicts, the paper's figures and the fault window; `bench report RUN_DIR`
//! rebuilds the same bytes, and a folder without the run's files is refused with a clear error.

use std::path::{Path, PathBuf};
use std::process::Command;

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("issue9_report_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(tests::bench_binary())
        .args(args)
        .output()
        .expect("run bench")
}

/// The library's NEDC scenario with a motor over-temperature window added.
fn nedc_with_fault(dir: &Path) -> PathBuf {
    let lib = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/library/nedc_hybrid.toml");
    let text = std::fs::read_to_string(lib).unwrap();
    let text = text.replacen(
        "[[check]]",
        "[[fault]]\nkind = \"over_temperature\"\ncomponent = \"motor\"\nfrom = 300.0\nto = 400.0\n\
         temp_c = 170.0\n\n[[check]]",
        1,
    );
    let p = dir.join("nedc_fault.toml");
    std::fs::write(&p, text).unwrap();
    p
}

const CHECK_PAGE: &str = r#"
import sys, xml.etree.ElementTree as ET
text = open(sys.argv[1], encoding="utf-8").read()
root = ET.fromstring(text.split("\n", 1)[1])  # after <!DOCTYPE html>
svg = "{http://www.w3.org/2000/svg}svg"
svgs = list(root.iter(svg))
print("svgs", len(svgs))
for s in svgs:
    t = s.find("{http://www.w3.org/2000/svg}title")
    print("plot", t.text)
rows = [["".join(td.itertext()) for td in tr] for tr in root.iter("tr")]
for r in rows:
    print("row", "|".join(r))
"#;

#[test]
fn bench_run_writes_a_self_contained_report_that_bench_report_rebuilds() {
    let dir = out_dir("nedc");
    let scenario = nedc_with_fault(&dir);
    let out = dir.join("out");
    let r = bench(&[
        "run",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        r.status.code() == Some(0) || r.status.code() == Some(1),
        "bench run: {}\n{}",
        r.status,
        String::from_utf8_lossy(&r.stderr)
    );
    let run_dir = out.join("nedc_hybrid");
    let report = run_dir.join("report.html");
    let html = std::fs::read_to_string(&report).expect("bench run writes report.html");
    assert!(html.len() < 1_500_000, "report is {} bytes", html.len());

    // No network: the only URL is the SVG namespace; no script.
    let stripped = html.replace("http://www.w3.org/2000/svg", "");
    assert!(!stripped.contains("http://") && !stripped.contains("https://"));
    assert!(!html.contains("<script"));

    let py = Command::new("python3")
        .args(["-c", CHECK_PAGE, report.to_str().unwrap()])
        .output()
        .expect("python3");
    assert!(
        py.status.success(),
        "report.html does not parse as XML: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let lines = String::from_utf8(py.stdout).unwrap();
    let plots: Vec<&str> = lines
        .lines()
        .filter_map(|l| l.strip_prefix("plot "))
        .collect();
    for want in [
        "Vehicle speed",
        "State of charge",
        "Battery voltage",
        "Battery current and the limits the BMS published",
        "Power split",
        "Engine operating points over BSFC",
        "Motor operating points over efficiency",
    ] {
        assert!(plots.contains(&want), "no `{want}` plot in {plots:?}");
    }
    let rows: Vec<&str> = lines
        .lines()
        .filter_map(|l| l.strip_prefix("row "))
        .collect();
    // Every check of result.json is in the table with its verdict.
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("result.json")).unwrap()).unwrap();
    for c in result["checks"].as_array().unwrap() {
        let name = c["name"].as_str().unwrap();
        let verdict = if c["pass"].as_bool().unwrap() {
            "pass"
        } else {
            "FAIL"
        };
        assert!(
            rows.iter()
                .any(|r| r.starts_with(&format!("{name}|")) && r.contains(&format!("|{verdict}|"))),
            "check {name} ({verdict}) not in the table: {rows:?}"
        );
    }
    // The paper's NEDC figure and the fault window.
    assert!(rows
        .iter()
        .any(|r| r.starts_with("NEDC fuel") && r.contains("|10.54|")));
    assert!(rows
        .iter()
        .any(|r| r == &"over_temperature|300.00 s|400.00 s"));
    assert!(html.contains("fault window"));

    // `bench report` rebuilds the same bytes (from the scenario folder and from the batch folder).
    std::fs::remove_file(&report).unwrap();
    let r = bench(&["report", run_dir.to_str().unwrap()]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(std::fs::read_to_string(&report).unwrap(), html);
    let r = bench(&["report", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(std::fs::read_to_string(&report).unwrap(), html);
}

#[test]
fn bench_report_refuses_a_folder_without_the_run_files() {
    let dir = out_dir("empty");
    let r = bench(&["report", dir.to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(2));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("no result.json"), "{err}");

    std::fs::write(dir.join("result.json"), "{}").unwrap();
    let r = bench(&["report", dir.to_str().unwrap()]);
    assert_eq!(r.status.code(), Some(2));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("telemetry.csv"), "{err}");
}
