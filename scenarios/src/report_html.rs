//! The run report (`report.html`): one self-contained page (inline SVG, no script, no network)
//! built from a run folder's `result.json` and `telemetry.csv` only, so `bench report RUN_DIR`
//! rebuilds the same bytes. Pure: text in, text out.
//!
//! Plots: vehicle speed against the drive's target; SOC; battery voltage and current with the
//! discharge/charge current limits (DCL/CCL); engine operating points over its BSFC map
//! ([`EngineParams::bsfc_g_kwh`] under [`EngineParams::full_load_torque_nm`]); motor operating
//! points over its efficiency map ([`motor::efficiency`] under [`motor::torque_limit_nm`]); the
//! power split over time. Fault windows are shaded; the checks table gives each verdict and worst
//! value; the paper's figures (section 4, [`paper`]) are compared where the scenario is one of
//! the paper's.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::fmt::Write as _;

use plant_rt::engine::EngineParams;
use plant_rt::motor::{self, MotorParams};
use plant_rt::params::HybridParams;
use serde_json::Value;
use thiserror::Error;

use crate::design_checks::paper;
use crate::report::xml_escape;
use crate::svg_plot::{decimate, Axis, Band, Grid, LinePlot, MapPlot, Series};

/// Largest number of points per time series in the page.
pub const MAX_POINTS: usize = 2000;
/// Largest number of operating points per map.
pub const MAX_MAP_POINTS: usize = 2500;
/// DC voltage at which the motor envelope is drawn, V (the pack's nominal range is 250-400 V).
const MAP_DC_VOLTAGE_V: f64 = 320.0;

/// Why a report cannot be built.
#[derive(Debug, Error)]
pub enum ReportError {
    /// `result.json` is not JSON or lacks a field.
    #[error("result.json: {0}")]
    Result(String),
    /// `telemetry.csv` is malformed.
    #[error("telemetry.csv line {line}: {message}")]
    Telemetry {
        /// 1-based line.
        line: usize,
        /// What is wrong.
        message: String,
    },
}

/// The telemetry CSV as columns by signal name (the header's `name [unit]` without the unit).
#[derive(Clone, Debug, Default)]
pub struct Telemetry {
    columns: BTreeMap<String, Vec<f64>>,
    rows: usize,
}

impl Telemetry {
    /// Parses the CSV `bench run` writes; an empty cell is NaN.
    pub fn parse(csv: &str) -> Result<Telemetry, ReportError> {
        let mut lines = csv.lines();
        let header = lines.next().ok_or(ReportError::Telemetry {
            line: 1,
            message: "empty file (no header)".into(),
        })?;
        let names: Vec<String> = header
            .split(',')
            .map(|h| h.split(" [").next().unwrap_or(h).trim().to_string())
            .collect();
        let mut cols: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
        let mut rows = 0;
        for (n, line) in lines.enumerate() {
            if line.is_empty() {
                continue;
            }
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != names.len() {
                return Err(ReportError::Telemetry {
                    line: n + 2,
                    message: format!("{} cells, the header has {}", cells.len(), names.len()),
                });
            }
            for (c, cell) in cols.iter_mut().zip(cells) {
                let v = if cell.is_empty() {
                    f64::NAN
                } else {
                    cell.parse().map_err(|_| ReportError::Telemetry {
                        line: n + 2,
                        message: format!("`{cell}` is not a number"),
                    })?
                };
                c.push(v);
            }
            rows += 1;
        }
        Ok(Telemetry {
            columns: names.into_iter().zip(cols).collect(),
            rows,
        })
    }

    /// A column by signal name.
    pub fn col(&self, name: &str) -> Option<&[f64]> {
        self.columns.get(name).map(Vec::as_slice)
    }

    /// Rows.
    pub fn rows(&self) -> usize {
        self.rows
    }
}

fn f(v: &Value, key: &str) -> f64 {
    v.get(key).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

fn s<'a>(v: &'a Value, key: &str) -> &'a str {
    v.get(key).and_then(Value::as_str).unwrap_or("")
}

fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "-".into()
    }
}

fn rad_s(rpm: f64) -> f64 {
    rpm * PI / 30.0
}

/// The fault windows of `result.json` as shaded bands (an open end runs to `end_t_s`).
fn fault_bands(result: &Value, end_t_s: f64) -> Vec<Band> {
    let Some(faults) = result.get("faults").and_then(Value::as_array) else {
        return Vec::new();
    };
    faults
        .iter()
        .map(|fl| {
            let w = fl.get("window").cloned().unwrap_or(Value::Null);
            let from = f(&w, "from_s");
            let to = w.get("to_s").and_then(Value::as_f64).unwrap_or(end_t_s);
            Band {
                from: if from.is_finite() { from } else { 0.0 },
                to,
                label: s(fl, "kind").to_string(),
            }
        })
        .collect()
}

/// The key-offs of the run (the telemetry's `ignition` at 0, stop 27) as shaded bands, each from
/// its first row at 0 to its first row back at 1 (the run's end when it never is).
fn key_off_bands(t: &Telemetry, time: &[f64]) -> Vec<Band> {
    let Some(ignition) = t.col("ignition") else {
        return Vec::new();
    };
    let mut bands = Vec::new();
    let mut from = None;
    for (&t_s, &on) in time.iter().zip(ignition) {
        match (from, on < 0.5) {
            (None, true) => from = Some(t_s),
            (Some(f), false) => {
                bands.push(Band {
                    from: f,
                    to: t_s,
                    label: "key off".into(),
                });
                from = None;
            }
            _ => {}
        }
    }
    if let (Some(f), Some(&end)) = (from, time.last()) {
        bands.push(Band {
            from: f,
            to: end,
            label: "key off".into(),
        });
    }
    bands
}

struct Page<'a> {
    t: &'a Telemetry,
    time: &'a [f64],
    bands: Vec<Band>,
    t_axis: Axis,
    svgs: usize,
    body: String,
}

impl Page<'_> {
    fn series(&self, name: &str, label: &str, color: &'static str, dashed: bool) -> Option<Series> {
        let y = self.t.col(name)?;
        Some(self.series_of(y, label, color, dashed))
    }

    fn series_of(&self, y: &[f64], label: &str, color: &'static str, dashed: bool) -> Series {
        let pts: Vec<(f64, f64)> = self.time.iter().copied().zip(y.iter().copied()).collect();
        Series {
            name: label.to_string(),
            color,
            points: decimate(&pts, MAX_POINTS),
            dashed,
        }
    }

    fn line_plot(&mut self, title: &str, y_label: &str, series: Vec<Series>, note: &str) {
        let mut series = series;
        series.retain(|s| s.points.iter().any(|p| p.1.is_finite()));
        let _ = write!(self.body, "<h2>{}</h2>", xml_escape(title));
        if series.is_empty() {
            self.body
                .push_str("<p class=\"note\">Not in this run's telemetry.</p>");
            return;
        }
        let y = Axis::fit(
            y_label,
            series.iter().flat_map(|s| s.points.iter().map(|p| &p.1)),
        );
        let plot = LinePlot {
            title: title.to_string(),
            x: self.t_axis.clone(),
            y,
            series,
            bands: self.bands.clone(),
        };
        self.svgs += 1;
        self.body.push_str(&plot.to_svg(&format!("p{}", self.svgs)));
        if !note.is_empty() {
            let _ = write!(self.body, "<p class=\"note\">{}</p>", xml_escape(note));
        }
    }

    fn map_plot(&mut self, title: &str, plot: MapPlot, note: &str) {
        let _ = write!(self.body, "<h2>{}</h2>", xml_escape(title));
        self.svgs += 1;
        self.body.push_str(&plot.to_svg(&format!("p{}", self.svgs)));
        let _ = write!(self.body, "<p class=\"note\">{}</p>", xml_escape(note));
    }
}

/// Operating points (x, y) where both are finite and `keep` holds, thinned to distinct 2-px cells
/// of the plot (and at most [`MAX_MAP_POINTS`]).
fn thin_points(pts: impl Iterator<Item = (f64, f64)>, x: &Axis, y: &Axis) -> Vec<(f64, f64)> {
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    for (a, b) in pts {
        if !(a.is_finite() && b.is_finite()) || a < x.min || a > x.max || b < y.min || b > y.max {
            continue;
        }
        let cell = (
            ((a - x.min) / (x.max - x.min) * 330.0) as i64,
            ((b - y.min) / (y.max - y.min) * 115.0) as i64,
        );
        if seen.insert(cell) {
            out.push((a, b));
        }
    }
    if out.len() > MAX_MAP_POINTS {
        let step = out.len().div_ceil(MAX_MAP_POINTS);
        out = out.into_iter().step_by(step).collect();
    }
    out
}

/// The engine's BSFC map over speed x torque, NaN above the full-load curve.
pub fn bsfc_map(e: &EngineParams, points: Vec<(f64, f64)>) -> MapPlot {
    let x = Axis {
        label: "engine speed [rpm]".into(),
        min: (e.idle_speed_rpm - 100.0).max(0.0),
        max: e.max_speed_rpm + 100.0,
    };
    let t_max = (0..=200)
        .map(|k| e.full_load_torque_nm(rad_s(x.min + (x.max - x.min) * f64::from(k) / 200.0)))
        .fold(0.0, f64::max);
    let y = Axis {
        label: "engine torque [Nm]".into(),
        min: 0.0,
        max: t_max * 1.08,
    };
    let (nx, ny) = (120, 60);
    let mut values = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let n = x.min + (x.max - x.min) * i as f64 / (nx - 1) as f64;
            let t = y.min + (y.max - y.min) * j as f64 / (ny - 1) as f64;
            let w = rad_s(n);
            let inside = t > 0.0 && t <= e.full_load_torque_nm(w) && n <= e.max_speed_rpm;
            values.push(if inside { e.bsfc_g_kwh(t, w) } else { f64::NAN });
        }
    }
    let boundary: Vec<(f64, f64)> = (0..=200)
        .map(|k| {
            let n = x.min + (e.max_speed_rpm - x.min) * f64::from(k) / 200.0;
            (n, e.full_load_torque_nm(rad_s(n)))
        })
        .collect();
    let points = thin_points(points.into_iter(), &x, &y);
    MapPlot {
        title: "Engine operating points over BSFC".into(),
        x,
        y,
        grid: Grid { nx, ny, values },
        levels: vec![
            205.0, 210.0, 220.0, 230.0, 250.0, 275.0, 300.0, 350.0, 450.0, 600.0,
        ],
        value_label: "BSFC [g/kWh]".into(),
        low_is_good: true,
        boundary: vec![boundary],
        points,
    }
}

/// The motor's efficiency map over speed x torque (motoring above 0, generating below), NaN
/// outside the envelope at [`MAP_DC_VOLTAGE_V`] and 25 degC.
pub fn motor_map(m: &MotorParams, points: Vec<(f64, f64)>) -> MapPlot {
    let limit = |n: f64| motor::torque_limit_nm(m, rad_s(n), MAP_DC_VOLTAGE_V, 25.0);
    let x = Axis {
        label: "motor speed [rpm]".into(),
        min: 0.0,
        max: m.max_speed_rpm,
    };
    let t_max = m.peak_torque_nm * 1.08;
    let y = Axis {
        label: "motor torque [Nm]".into(),
        min: -t_max,
        max: t_max,
    };
    let (nx, ny) = (120, 80);
    let mut values = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let n = x.min + (x.max - x.min) * i as f64 / (nx - 1) as f64;
            let t = y.min + (y.max - y.min) * j as f64 / (ny - 1) as f64;
            let inside = t.abs() <= limit(n) && n > 0.0;
            values.push(if inside {
                motor::efficiency(m, t, rad_s(n))
            } else {
                f64::NAN
            });
        }
    }
    let upper: Vec<(f64, f64)> = (0..=200)
        .map(|k| {
            let n = m.max_speed_rpm * f64::from(k) / 200.0;
            (n, limit(n))
        })
        .collect();
    let lower = upper.iter().map(|(n, t)| (*n, -t)).collect();
    let points = thin_points(points.into_iter(), &x, &y);
    MapPlot {
        title: "Motor operating points over efficiency".into(),
        x,
        y,
        grid: Grid { nx, ny, values },
        levels: vec![0.6, 0.7, 0.8, 0.85, 0.88, 0.9, 0.92, 0.94],
        value_label: "efficiency [-]".into(),
        low_is_good: false,
        boundary: vec![upper, lower],
        points,
    }
}

fn min_max(v: Option<&[f64]>) -> (f64, f64) {
    v.unwrap_or(&[])
        .iter()
        .filter(|x| x.is_finite())
        .fold((f64::NAN, f64::NAN), |(lo, hi), x| (lo.min(*x), hi.max(*x)))
}

/// Rows against the paper (figure, paper, this run, unit) when the scenario is one of the paper's.
fn paper_rows(result: &Value, t: &Telemetry) -> Vec<[String; 4]> {
    let name = s(result, "name");
    let drive = s(result, "drive");
    let summary = result.get("summary").cloned().unwrap_or(Value::Null);
    let check = |kind: &str| {
        result
            .get("checks")
            .and_then(Value::as_array)
            .and_then(|cs| cs.iter().find(|c| s(c, "kind") == kind).cloned())
    };
    let mut rows = Vec::new();
    if drive.starts_with("nedc") {
        if let Some(c) = check("fuel_max") {
            // A conventional run has no battery (no SOC in its summary).
            let hybrid = summary.get("soc_start").is_some_and(|v| !v.is_null());
            let (label, paper_l_100km) = if hybrid {
                (
                    format!("NEDC fuel, hybrid, one run ({})", s(&c, "limit")),
                    paper::NEDC_HYBRID_L_100KM,
                )
            } else {
                (
                    "NEDC fuel, conventional".to_string(),
                    paper::NEDC_CONVENTIONAL_L_100KM,
                )
            };
            rows.push([
                label,
                num(paper_l_100km, 2),
                num(f(&c, "measured"), 2),
                "l/100 km".into(),
            ]);
        }
        let (v_lo, v_hi) = min_max(t.col("battery_voltage_v"));
        rows.push([
            "battery voltage range".into(),
            format!(
                "{} .. {}",
                num(paper::BATTERY_VOLTAGE_V.0, 0),
                num(paper::BATTERY_VOLTAGE_V.1, 0)
            ),
            format!("{} .. {}", num(v_lo, 0), num(v_hi, 0)),
            "V".into(),
        ]);
        let (i_lo, i_hi) = min_max(t.col("battery_current_a"));
        rows.push([
            "battery current range".into(),
            format!(
                "{} .. {}",
                num(paper::BATTERY_CURRENT_A.0, 0),
                num(paper::BATTERY_CURRENT_A.1, 0)
            ),
            format!("{} .. {}", num(i_lo, 0), num(i_hi, 0)),
            "A".into(),
        ]);
    }
    match name {
        "top_speed" => rows.push([
            "top speed".into(),
            num(paper::TOP_SPEED_KMH, 1),
            num(f(&summary, "speed_max_kmh"), 1),
            "km/h".into(),
        ]),
        "accel_0_60" => rows.push([
            "0-60 km/h".into(),
            num(paper::ACCEL_0_60_S, 1),
            num(f(&summary, "end_t_s"), 1),
            "s".into(),
        ]),
        "gradeability_30" => rows.push([
            "gradeability (starts and crawls)".into(),
            num(paper::GRADEABILITY_PCT, 0),
            if result.get("pass").and_then(Value::as_bool) == Some(true) {
                num(paper::GRADEABILITY_PCT, 0)
            } else {
                "failed".into()
            },
            "%".into(),
        ]),
        _ => {}
    }
    rows
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:960px;color:#222}\
table{border-collapse:collapse;margin:8px 0 16px}td,th{border:1px solid #ccc;padding:3px 8px;\
text-align:left;font-size:13px}th{background:#f0f0f0}.pass{color:#1a7f37;font-weight:bold}\
.fail{color:#c62828;font-weight:bold}.note{color:#666;font-size:12px;margin-top:0}\
h2{font-size:16px;margin:20px 0 4px}svg{display:block}";

fn verdict(pass: bool) -> &'static str {
    if pass {
        "<span class=\"pass\">pass</span>"
    } else {
        "<span class=\"fail\">FAIL</span>"
    }
}

/// What `result.json` says beside the verdicts, as the summary table's notes
/// (`report::notes`) say it: an end condition that held at the start, external devices never
/// seen or missing, the log replayed into the run.
fn notes(result: &Value) -> Vec<String> {
    let mut out = Vec::new();
    let summary = result.get("summary").unwrap_or(&Value::Null);
    if let Some(n) = summary.get("end_condition_note").and_then(Value::as_str) {
        out.push(n.to_string());
    }
    let external = result
        .get("realtime")
        .and_then(|r| r.get("external"))
        .and_then(Value::as_array);
    for d in external.into_iter().flatten() {
        let missing = d
            .get("missing")
            .and_then(Value::as_array)
            .map_or(0, Vec::len);
        if d.get("never_seen").and_then(Value::as_bool) == Some(true) {
            out.push(format!(
                "external device `{}` was never seen: no frame in the whole run, missing {} s",
                s(d, "device"),
                num(f(d, "missing_s"), 3)
            ));
        } else if missing > 0 {
            out.push(format!(
                "external device `{}` was missing {missing} time(s), {} s in all",
                s(d, "device"),
                num(f(d, "missing_s"), 3)
            ));
        }
    }
    if let Some(r) = result.get("replay") {
        out.push(format!(
            "replayed {} frame(s) of {} ({} skipped)",
            f(r, "frames"),
            s(r, "file"),
            f(r, "skipped")
        ));
    }
    out
}

/// Builds `report.html` from the contents of `result.json` and `telemetry.csv`; the maps are
/// drawn from `params` (the vehicle the run used).
pub fn build(
    result_json: &str,
    telemetry_csv: &str,
    params: &HybridParams,
) -> Result<String, ReportError> {
    let result: Value =
        serde_json::from_str(result_json).map_err(|e| ReportError::Result(e.to_string()))?;
    let name = result
        .get("name")
        .and_then(Value::as_str)
        .ok_or_else(|| ReportError::Result("no `name`".into()))?;
    let summary = result
        .get("summary")
        .ok_or_else(|| ReportError::Result("no `summary`".into()))?;
    let pass = result.get("pass").and_then(Value::as_bool).unwrap_or(false);
    let t = Telemetry::parse(telemetry_csv)?;
    let time = t.col("t_s").ok_or(ReportError::Telemetry {
        line: 1,
        message: "no `t_s` column".into(),
    })?;
    let end_t_s = f(summary, "end_t_s");
    let t_end = time.last().copied().unwrap_or(end_t_s).max(1e-3);

    let mut o = String::new();
    o.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"/>");
    let _ = write!(
        o,
        "<title>{} - run report</title><style>{STYLE}</style></head><body>",
        xml_escape(name)
    );
    let _ = write!(
        o,
        "<h1>{} {}</h1><p>{}</p>",
        xml_escape(name),
        verdict(pass),
        xml_escape(s(&result, "description"))
    );
    let _ = write!(
        o,
        "<table><tr><th>file</th><td>{}</td><th>loop</th><td>{} ({})</td></tr>\
         <tr><th>drive</th><td>{}</td><th>end</th><td>{} at {} s</td></tr>\
         <tr><th>distance</th><td>{} km</td><th>top speed</th><td>{} km/h</td></tr>\
         <tr><th>fuel</th><td>{} kg</td><th>SOC</th><td>{} to {}</td></tr></table>",
        xml_escape(s(&result, "file")),
        xml_escape(s(&result, "loop")),
        xml_escape(s(&result, "clock")),
        xml_escape(s(&result, "drive")),
        xml_escape(s(summary, "end_reason")),
        num(end_t_s, 1),
        num(f(summary, "distance_m") / 1e3, 3),
        num(f(summary, "speed_max_kmh"), 1),
        num(f(summary, "fuel_kg"), 3),
        num(f(summary, "soc_start"), 3),
        num(f(summary, "soc_end"), 3),
    );

    let notes = notes(&result);
    if !notes.is_empty() {
        o.push_str("<ul>");
        for n in &notes {
            let _ = write!(o, "<li>{}</li>", xml_escape(n));
        }
        o.push_str("</ul>");
    }

    o.push_str("<h2>Checks</h2><table><tr><th>check</th><th>kind</th><th>verdict</th><th>worst value</th><th>at</th><th>requirement</th></tr>");
    for c in result
        .get("checks")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
    {
        let at = c.get("at_s").and_then(Value::as_f64);
        let _ = write!(
            o,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{} {}</td><td>{}</td><td>{}</td></tr>",
            xml_escape(s(c, "name")),
            xml_escape(s(c, "kind")),
            verdict(c.get("pass").and_then(Value::as_bool) == Some(true)),
            num(f(c, "measured"), 3),
            // A ratio's unit `1` is left out, as in the summary table.
            xml_escape(match s(c, "unit") {
                "1" => "",
                u => u,
            }),
            at.map_or("end".into(), |a| format!("{a:.2} s")),
            xml_escape(s(c, "limit")),
        );
    }
    o.push_str("</table>");

    let mut bands = fault_bands(&result, t_end);
    let key_offs = key_off_bands(&t, time);
    let heading = if key_offs.is_empty() {
        "Faults"
    } else {
        "Faults and key-offs"
    };
    bands.extend(key_offs);
    if !bands.is_empty() {
        let _ = write!(
            o,
            "<h2>{heading}</h2><table><tr><th>kind</th><th>from</th><th>to</th></tr>"
        );
        for b in &bands {
            let _ = write!(
                o,
                "<tr><td>{}</td><td>{} s</td><td>{} s</td></tr>",
                xml_escape(&b.label),
                num(b.from, 2),
                num(b.to, 2)
            );
        }
        o.push_str("</table>");
    }

    let rows = paper_rows(&result, &t);
    if !rows.is_empty() {
        o.push_str("<h2>Against the paper</h2><table><tr><th>figure</th><th>paper</th><th>this run</th><th>unit</th></tr>");
        for r in &rows {
            let _ = write!(
                o,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                xml_escape(&r[0]),
                xml_escape(&r[1]),
                xml_escape(&r[2]),
                xml_escape(&r[3])
            );
        }
        o.push_str("</table>");
    }

    let mut p = Page {
        t: &t,
        time,
        bands,
        t_axis: Axis {
            label: "time [s]".into(),
            min: 0.0,
            max: t_end,
        },
        svgs: 0,
        body: String::new(),
    };
    let speed = [
        p.series("target_speed_kmh", "target", "#888", true),
        p.series("vehicle_speed_kmh", "vehicle", "#1f77b4", false),
    ];
    p.line_plot(
        "Vehicle speed",
        "speed [km/h]",
        speed.into_iter().flatten().collect(),
        "",
    );
    let soc = [
        p.series("battery_soc", "plant (truth)", "#1f77b4", false),
        p.series("bms_soc_estimate", "BMS estimate", "#ff7f0e", true),
    ];
    let has_estimate = t
        .col("bms_soc_estimate")
        .is_some_and(|c| c.iter().any(|x| x.is_finite()));
    let soc_note = if has_estimate {
        ""
    } else {
        "The direct loop has no BMS estimator: the strategy reads the plant SOC."
    };
    p.line_plot(
        "State of charge",
        "SOC [-]",
        soc.into_iter().flatten().collect(),
        soc_note,
    );
    let mut volts: Vec<Series> = p
        .series("battery_voltage_v", "terminal voltage", "#2ca02c", false)
        .into_iter()
        .collect();
    // The DC link is the pack's terminals while the main contactor is closed: drawn only where a
    // run opened it (key-on, a BMS trip, a fault), so that its collapse is not hidden.
    let link_differs = match (t.col("hv_link_voltage_v"), t.col("battery_voltage_v")) {
        (Some(link), Some(pack)) => link.iter().zip(pack).any(|(a, b)| (a - b).abs() > 1e-9),
        _ => false,
    };
    let volts_note = if link_differs {
        volts.extend(p.series(
            "hv_link_voltage_v",
            "DC link (inverter side)",
            "#d62728",
            true,
        ));
        "The DC link is the pack's terminals while the main contactor is closed; apart, the pack \
         is disconnected (docs/model.md, the main contactor)."
    } else {
        ""
    };
    p.line_plot("Battery voltage", "voltage [V]", volts, volts_note);
    let charge = t
        .col("charge_limit_a")
        .map(|c| c.iter().map(|v| -v).collect::<Vec<f64>>());
    let mut amps: Vec<Series> = [
        p.series(
            "discharge_limit_a",
            "DCL (discharge limit)",
            "#d62728",
            true,
        ),
        charge
            .as_deref()
            .map(|c| p.series_of(c, "-CCL (charge limit)", "#9467bd", true)),
        p.series("battery_current_a", "current", "#1f77b4", false),
    ]
    .into_iter()
    .flatten()
    .collect();
    if let Some(sensed) = t.col("battery_current_sensed_a") {
        let truth = t.col("battery_current_a").unwrap_or(&[]);
        if sensed.iter().zip(truth).any(|(a, b)| (a - b).abs() > 1e-9) {
            amps.push(p.series_of(sensed, "current as sensed", "#ff7f0e", false));
        }
    }
    p.line_plot(
        "Battery current and the limits the BMS published",
        "current [A] (+ discharging)",
        amps,
        "Charge current is negative; the charge limit is drawn as -CCL.",
    );

    let power = |torque: &str, speed_rpm: &str, sign: f64| -> Option<Vec<f64>> {
        let (tq, sp) = (t.col(torque)?, t.col(speed_rpm)?);
        Some(
            tq.iter()
                .zip(sp)
                .map(|(a, b)| sign * a * rad_s(*b) / 1e3)
                .collect(),
        )
    };
    let engine_kw = power("engine_torque_nm", "engine_speed_rpm", 1.0);
    let motor_kw = power("motor_torque_nm", "motor_speed_rpm", 1.0);
    let brake_kw = power("friction_brake_nm", "wheel_speed_rpm", -1.0);
    let battery_kw = match (t.col("battery_voltage_v"), t.col("battery_current_a")) {
        (Some(v), Some(i)) => Some(v.iter().zip(i).map(|(a, b)| a * b / 1e3).collect()),
        _ => None,
    };
    let split: Vec<Series> = [
        (engine_kw, "engine (shaft)", "#8c564b"),
        (motor_kw, "motor (shaft)", "#1f77b4"),
        (battery_kw, "battery (DC)", "#2ca02c"),
        (brake_kw, "friction brakes", "#d62728"),
    ]
    .into_iter()
    .filter_map(|(v, n, c)| v.map(|v| p.series_of(&v, n, c, false)))
    .collect();
    p.line_plot(
        "Power split",
        "power [kW]",
        split,
        "Positive: delivered to the driveline (battery: discharging); negative: absorbed.",
    );

    let pts = |xs: &str, ys: &str| -> Vec<(f64, f64)> {
        match (t.col(xs), t.col(ys)) {
            (Some(a), Some(b)) => a.iter().copied().zip(b.iter().copied()).collect(),
            _ => Vec::new(),
        }
    };
    let engine_pts: Vec<(f64, f64)> = pts("engine_speed_rpm", "engine_torque_nm")
        .into_iter()
        .filter(|(n, tq)| *n > 100.0 && *tq > 0.0)
        .collect();
    p.map_plot(
        "Engine operating points",
        bsfc_map(&params.engine, engine_pts),
        "Points with the engine firing (positive brake torque); BSFC from the Willans fuel model.",
    );
    let motor_pts = pts("motor_speed_rpm", "motor_torque_nm");
    p.map_plot(
        "Motor operating points",
        motor_map(&params.motor, motor_pts),
        "Envelope at 320 V and 25 degC; above zero motoring, below generating.",
    );
    o.push_str(&p.body);
    let _ = write!(
        o,
        "<p class=\"note\">{} telemetry rows; each time series shows at most {MAX_POINTS} points \
         (minimum and maximum per bucket). Regenerate with <code>bench report RUN_DIR</code>.</p>",
        t.rows()
    );
    o.push_str("</body></html>\n");
    Ok(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bsfc_map_has_its_sweet_spot_inside_the_envelope() {
        let e = HybridParams::minibus().engine;
        let m = bsfc_map(&e, Vec::new());
        let best = m
            .grid
            .values
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(f64::INFINITY, f64::min);
        assert!((180.0..260.0).contains(&best), "best BSFC {best} g/kWh");
    }

    #[test]
    fn the_report_tells_a_replay_a_device_never_seen_and_an_end_condition_held_at_the_start() {
        let r: Value = serde_json::from_str(
            r#"{"summary": {"end_condition_note": "the end condition held at the start; it was armed at 11.000 s, when it first did not hold"},
                "realtime": {"external": [{"device": "hcu", "never_seen": true, "missing_s": 1.5,
                                           "missing": [{"from_s": 0.5, "to_s": null}]},
                                          {"device": "bms", "never_seen": false, "missing_s": 0.25,
                                           "missing": [{"from_s": 2.0, "to_s": 2.25}]}]},
                "replay": {"file": "r.log", "frames": 3, "skipped": 1}}"#,
        )
        .unwrap();
        assert_eq!(
            notes(&r),
            [
                "the end condition held at the start; it was armed at 11.000 s, when it first did not hold",
                "external device `hcu` was never seen: no frame in the whole run, missing 1.500 s",
                "external device `bms` was missing 1 time(s), 0.250 s in all",
                "replayed 3 frame(s) of r.log (1 skipped)",
            ]
        );
        assert!(notes(&serde_json::json!({"summary": {}})).is_empty());
    }

    /// Stop 27: each run of `ignition` at 0 is one band, from its first row at 0 to the first
    /// row back at 1, or to the run's last row; none without the column.
    #[test]
    fn the_key_offs_are_bands_from_the_ignition_column() {
        let t = Telemetry::parse("t_s [s],ignition\n0,1\n1,0\n2,0\n3,1\n4,1\n5,0\n6,0\n").unwrap();
        let time = t.col("t_s").unwrap();
        let b = key_off_bands(&t, time);
        let spans: Vec<(f64, f64)> = b.iter().map(|b| (b.from, b.to)).collect();
        assert_eq!(spans, [(1.0, 3.0), (5.0, 6.0)]);
        assert!(b.iter().all(|b| b.label == "key off"));
        let none = Telemetry::parse("t_s [s],gear\n0,1\n1,0\n").unwrap();
        assert!(key_off_bands(&none, none.col("t_s").unwrap()).is_empty());
    }

    #[test]
    fn a_telemetry_row_with_the_wrong_width_is_named() {
        let e = Telemetry::parse("t_s [s],a [x]\n0,1\n0\n").unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
    }
}
