//! What the scenario-file tests share: run a scenario's text, find a check's result, read
//! telemetry columns. Each test binary uses some of it.
#![allow(dead_code)]

use scenarios::checks::CheckResult;
use scenarios::runner::RunOutput;

/// Parses and runs the scenario `text`; panics with the error's text.
pub fn run(text: &str) -> RunOutput {
    let s = scenarios::scenario::parse("s.toml", text, std::path::Path::new("."))
        .unwrap_or_else(|e| panic!("{e}"));
    scenarios::runner::run(&s, &|_| {}).unwrap_or_else(|e| panic!("{e}"))
}

/// Parses and runs the scenario `text`: its checks' results.
pub fn checks(text: &str) -> Vec<CheckResult> {
    run(text).result.checks
}

/// `c` failed because it judged nothing, and its message says `why`, with no NaN in it.
pub fn judged_nothing(c: &CheckResult, why: &str) {
    assert!(!c.pass, "{}: {}", c.name, c.message);
    assert!(c.measured.is_nan() && c.at_s.is_none(), "{c:?}");
    let head = format!("{}: judged nothing: ", c.name);
    assert!(c.message.starts_with(&head), "{}", c.message);
    assert!(c.message.contains(why), "{}", c.message);
    assert!(!c.message.contains("NaN"), "{}", c.message);
}

/// The result of the check `name`.
pub fn check<'a>(out: &'a RunOutput, name: &str) -> &'a CheckResult {
    out.result
        .checks
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no check {name}"))
}

/// The columns `names` of the telemetry, one row per sample (an empty cell is NaN).
pub fn columns(out: &RunOutput, names: &[&str]) -> Vec<Vec<f64>> {
    let mut lines = out.telemetry_csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let idx: Vec<usize> = names
        .iter()
        .map(|n| {
            header
                .iter()
                .position(|h| h.split(' ').next() == Some(*n))
                .unwrap_or_else(|| panic!("no column {n}"))
        })
        .collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            idx.iter()
                .map(|&i| f[i].parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect()
}
