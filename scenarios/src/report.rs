//! Result files: `result.json` (no wall-clock time in it for lockstep runs, so the same scenario
//! gives the same bytes; real-time runs add their timing under `realtime`), `junit.xml` (a
//! testsuite per scenario, a testcase per check), and the summary table.

use std::io;
use std::path::Path;

use crate::checks::CheckResult;
use crate::runner::RunOutput;
use crate::scenario::{Clock, Fault, Scenario};

/// Figures of the whole run.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Why it stopped: `time`, `drive finished`, `end condition`, `stopped` (asked to stop).
    pub end_reason: String,
    /// Simulated time at the end, s.
    pub end_t_s: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Distance, m.
    pub distance_m: f64,
    /// Highest speed, km/h.
    pub speed_max_kmh: f64,
    /// Fuel burnt, kg.
    pub fuel_kg: f64,
    /// SOC at the start.
    pub soc_start: f64,
    /// SOC at the end.
    pub soc_end: f64,
    /// Overruns (0 in lockstep).
    pub overruns: u64,
    /// Set when the end condition held at the first tick: it is armed only once it has not
    /// held, and this says when that was, or that it never was (absent otherwise, so results
    /// without such a condition are unchanged).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_condition_note: Option<String>,
}

/// What a publishing run (`bench run --publish`) sent on the telemetry services. `dropped` and
/// `failed_sends` are lost for every logger (sequence gaps); what one logger lost on its side
/// (a full buffer in a real-time run) it reports itself.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PublishedTelemetry {
    /// Telemetry samples the run produced (one a tick).
    pub telemetry: u64,
    /// CAN samples (one a frame).
    pub can: u64,
    /// Events.
    pub events: u64,
    /// Samples dropped before publication because a ring was full (real-time runs only).
    pub dropped: u64,
    /// Publishes iceoryx2 refused.
    pub failed_sends: u64,
}

/// What one CAN fault did to the frames (`result.json`'s `fault_frames`): the counts behind
/// its `faults.log` lines.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct FaultFrames {
    /// The fault's number in the file's `[[fault]]` order, from 1 (as `fault=N` in faults.log).
    pub fault: usize,
    /// Its kind.
    pub kind: String,
    /// Frames it touched (changed, dropped, delayed, duplicated, injected, reordered, lost) and
    /// the bus-offs and recoveries it caused: its lines in faults.log.
    pub touched: u64,
    /// Of them, frames it lost without meaning to: a `delay` whose line was full
    /// (`action=lost reason=delay_line_full`). 0 in a run that lost nothing.
    pub lost: u64,
}

/// The recorded bus log a run replayed onto its bus (`bench run --replay FILE`), so that a
/// result says how it was produced.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Replay {
    /// The log's path, as given on the command line.
    pub file: String,
    /// Its classic CAN frames: the ones queued on the bus.
    pub frames: u64,
    /// Its lines the replay skipped (CAN FD and error frames: the bench runs classic CAN).
    pub skipped: u64,
}

/// One scenario's result (`result.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ScenarioResult {
    /// Scenario name.
    pub name: String,
    /// Description.
    pub description: String,
    /// The file, as given.
    pub file: String,
    /// The loop that ran it: `direct` or `can`.
    #[serde(rename = "loop")]
    pub loop_kind: String,
    /// Clock.
    pub clock: Clock,
    /// Seed.
    pub seed: u64,
    /// The drive's name.
    pub drive: String,
    /// Faults applied.
    pub faults: Vec<Fault>,
    /// Figures of the run.
    pub summary: Summary,
    /// Every check's verdict.
    pub checks: Vec<CheckResult>,
    /// All checks passed.
    pub pass: bool,
    /// What the run published (`bench run --publish`); absent when it did not publish.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telemetry: Option<PublishedTelemetry>,
    /// CAN-loop runs with CAN faults: what each did to the frames (absent otherwise).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub fault_frames: Vec<FaultFrames>,
    /// Real-time runs only: timing, gateway and external devices (absent in lockstep, so
    /// lockstep results stay byte-identical).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<crate::realtime_runner::RealtimeFigures>,
    /// The bus log replayed into the run (absent without a replay).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay: Option<Replay>,
}

impl ScenarioResult {
    /// Assembles the result of `s`.
    pub fn new(s: &Scenario, summary: Summary, checks: Vec<CheckResult>, pass: bool) -> Self {
        ScenarioResult {
            name: s.name.clone(),
            description: s.description.clone(),
            file: s.file.clone(),
            loop_kind: "direct".into(),
            clock: s.clock,
            seed: s.seed,
            drive: s.drive.name.clone(),
            faults: s.faults.clone(),
            summary,
            checks,
            pass,
            telemetry: None,
            fault_frames: Vec::new(),
            realtime: None,
            replay: None,
        }
    }
}

/// Escapes text for an XML attribute or element.
pub fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\n' && c != '\t' => {}
            c => o.push(c),
        }
    }
    o
}

/// JUnit XML for `results`: one `<testsuite>` per scenario, one `<testcase>` per check, a
/// `<failure message=...>` with the measured value for each failed check.
pub fn junit(results: &[&ScenarioResult]) -> String {
    let tests: usize = results.iter().map(|r| r.checks.len()).sum();
    let failures: usize = results
        .iter()
        .map(|r| r.checks.iter().filter(|c| !c.pass).count())
        .sum();
    let mut x = String::new();
    x.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(&format!(
        "<testsuites name=\"bench run\" tests=\"{tests}\" failures=\"{failures}\" errors=\"0\">\n"
    ));
    for r in results {
        let f = r.checks.iter().filter(|c| !c.pass).count();
        x.push_str(&format!(
            "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{f}\" errors=\"0\" skipped=\"0\">\n",
            xml_escape(&r.name),
            r.checks.len()
        ));
        for c in &r.checks {
            x.push_str(&format!(
                "    <testcase classname=\"{}\" name=\"{}\">\n",
                xml_escape(&r.name),
                xml_escape(&c.name)
            ));
            if !c.pass {
                x.push_str(&format!(
                    "      <failure type=\"{}\" message=\"{}\">{}</failure>\n",
                    xml_escape(&c.kind),
                    xml_escape(&format!(
                        "measured {} (limit {})",
                        with_unit(c.measured, &c.unit),
                        c.limit
                    )),
                    xml_escape(&c.message)
                ));
            }
            x.push_str(&format!(
                "      <system-out>{}</system-out>\n",
                xml_escape(&c.message)
            ));
            x.push_str("    </testcase>\n");
        }
        x.push_str("  </testsuite>\n");
    }
    x.push_str("</testsuites>\n");
    x
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "none".into()
    }
}

/// A measured value with its unit for people to read: a ratio's unit `1` and a code's empty
/// unit are left out (`0.583`, not `0.583 1`).
fn with_unit(value: f64, unit: &str) -> String {
    match unit {
        "" | "1" => num(value),
        u => format!("{} {u}", num(value)),
    }
}

/// The summary table: scenario, check, pass/fail, measured worst value.
pub fn summary_table(results: &[&ScenarioResult]) -> String {
    let mut rows: Vec<[String; 5]> = vec![[
        "scenario".into(),
        "check".into(),
        "result".into(),
        "measured".into(),
        "limit".into(),
    ]];
    for r in results {
        for c in &r.checks {
            rows.push([
                r.name.clone(),
                c.name.clone(),
                if c.pass { "pass" } else { "FAIL" }.into(),
                with_unit(c.measured, &c.unit),
                c.limit.clone(),
            ]);
        }
    }
    let mut width = [0usize; 5];
    for row in &rows {
        for (w, cell) in width.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = String::new();
    for row in &rows {
        let cells: Vec<String> = row
            .iter()
            .zip(width)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
    }
    for r in results {
        for n in notes(r) {
            out.push_str(&format!("note: {}: {n}\n", r.name));
        }
    }
    out
}

/// What a result says beside its verdicts that a reader of the summary must not miss: an end
/// condition that held at the start, an external device that was never seen or went missing
/// (the checks decide the verdict; this says it happened), and the log replayed into the run.
pub fn notes(r: &ScenarioResult) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(n) = &r.summary.end_condition_note {
        out.push(n.clone());
    }
    for d in r.realtime.iter().flat_map(|rt| &rt.external) {
        let first_from = d.missing.first().map_or(0.0, |i| i.from_s);
        if d.never_seen {
            out.push(format!(
                "external device `{}` was never seen: no frame in the whole run ({:.3} s), \
                 missing from {first_from:.3} s to the end ({:.3} s)",
                d.device, r.summary.end_t_s, d.missing_s
            ));
        } else if !d.missing.is_empty() {
            out.push(format!(
                "external device `{}` was missing {} time(s), {:.3} s in all (first from \
                 {first_from:.3} s)",
                d.device,
                d.missing.len(),
                d.missing_s
            ));
        }
    }
    if let Some(rp) = &r.replay {
        out.push(format!(
            "replayed {} frame(s) of {}{}",
            rp.frames,
            rp.file,
            if rp.skipped > 0 {
                format!(" ({} CAN FD or error frame(s) skipped)", rp.skipped)
            } else {
                String::new()
            }
        ));
    }
    out
}

/// Writes one scenario's files into `dir`: `result.json`, `junit.xml`, `telemetry.csv` and
/// `can.log` (candump format; empty on the direct loop) and `faults.log` (the frames CAN faults
/// touched; empty without CAN faults).
pub fn write_outputs(dir: &Path, out: &RunOutput) -> io::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join("result.json"), result_json(&out.result) + "\n")?;
    std::fs::write(dir.join("junit.xml"), junit(&[&out.result]))?;
    std::fs::write(dir.join("telemetry.csv"), &out.telemetry_csv)?;
    std::fs::write(dir.join("can.log"), &out.can_log)?;
    std::fs::write(dir.join("faults.log"), &out.fault_log)?;
    Ok(())
}

/// `result.json` text.
pub fn result_json(r: &ScenarioResult) -> String {
    serde_json::to_string_pretty(r).expect("results serialize")
}
