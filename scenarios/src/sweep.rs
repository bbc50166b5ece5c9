//! Design by simulation, the paper's own method: run the design checks of `bench validate` for
//! every combination of the parameters a sweep file names, and say which designs meet the
//! requirements and which of them uses the least fuel.
//!
//! Combinations are numbered in a fixed order (the cartesian product, last parameter fastest);
//! shard `I/N` runs the combinations whose number is `I mod N`, so shards are disjoint and their
//! merge is identical to an unsharded run.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::design_checks::{validate, DesignCase, DesignReport, ACCEL_0_60_RUN_S};
use crate::scenario::Pos;

/// `:line:column`, or nothing.
fn at(pos: &Option<Pos>) -> String {
    pos.map_or_else(String::new, |p| format!(":{}:{}", p.line, p.column))
}

/// Where the value at `keys` (then array `indices`) starts in `text`, if it is there.
fn position(text: &str, keys: &[&str], indices: &[usize]) -> Option<Pos> {
    let root = toml::de::DeTable::parse(text).ok()?;
    let (first, rest) = keys.split_first()?;
    let mut v = root.get_ref().get(*first)?;
    for k in rest {
        v = v.get_ref().get(*k)?;
    }
    for &i in indices {
        v = v.get_ref().get(i)?;
    }
    Some(Pos::of(text, v.span().start))
}

/// What was wrong with a sweep file or a set of shard results.
#[derive(Debug, Error)]
pub enum SweepError {
    /// The sweep file is not valid (TOML syntax, unknown key, wrong type), with file, line and
    /// column as the TOML parser reports them.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// The parser's message (it names the line, column and key).
        message: String,
    },
    /// A value outside what the model accepts, with the value's line and column when the file
    /// shows it.
    #[error("{file}{}: {message}", at(.pos))]
    Invalid {
        /// The file.
        file: String,
        /// Where the value is (None: no one value is to blame, e.g. too many combinations).
        pos: Option<Pos>,
        /// What was wrong (it names the key).
        message: String,
    },
    /// A shard specification that is not `I/N` with I < N.
    #[error("shard `{0}` must be I/N with 0 <= I < N (for example 0/4)")]
    Shard(String),
    /// Shard results that do not belong together or leave combinations out.
    #[error("cannot merge: {0}")]
    Merge(String),
}

/// The requirement set (paper section 2.1 and 6 by default).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Requirements {
    /// Top speed at least this, km/h (paper: 100).
    pub top_speed_kmh_min: f64,
    /// 0-60 km/h in at most this, s (paper: 25).
    pub accel_0_60_s_max: f64,
    /// Gradeability at least this, percent (paper: 30).
    pub gradeability_pct_min: f64,
    /// Fuel improvement over the conventional minibus at least this, percent (paper: 20).
    pub fuel_improvement_pct_min: f64,
}

impl Default for Requirements {
    /// The paper's: 100 km/h, 25 s, 30 %, 20 %.
    fn default() -> Self {
        Requirements {
            top_speed_kmh_min: 100.0,
            accel_0_60_s_max: 25.0,
            gradeability_pct_min: 30.0,
            fuel_improvement_pct_min: 20.0,
        }
    }
}

/// The parameters a sweep may vary; each is a list of values, absent = the default design's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepParameters {
    /// Main reducer ratio (paper's allowed set: 3.62, 3.91, 4.18, 4.44, 4.56, 4.88, 5.22).
    pub main_reducer_ratio: Option<Vec<f64>>,
    /// The three gearbox ratios, each [climbing, 0-80 km/h, 80-100 km/h].
    #[serde(default, deserialize_with = "exact_lists")]
    pub gearbox_ratios: Option<Vec<[f64; 3]>>,
    /// Battery modules in series.
    pub battery_modules: Option<Vec<u32>>,
    /// Battery module capacity, Ah.
    pub battery_capacity_ah: Option<Vec<f64>>,
    /// Pure electric below this speed, km/h (paper: 17).
    pub electric_max_speed_kmh: Option<Vec<f64>>,
    /// Gear 0.26 above this speed, km/h (paper: 80).
    pub cruise_gear_speed_kmh: Option<Vec<f64>>,
    /// SOC window [min, max] (paper: [0.5, 0.8]); the SOC target is its middle.
    #[serde(default, deserialize_with = "exact_lists")]
    pub soc_window: Option<Vec<[f64; 2]>>,
    /// ECMS equivalence factor at the SOC target (the strategy's `equivalence_factor`; default
    /// 2.56): kg of fuel charged per kg-equivalent of battery energy.
    pub equivalence_factor: Option<Vec<f64>>,
    /// Change of the equivalence factor per unit SOC below the target (the strategy's
    /// `equivalence_soc_gain`; default 60): how hard the ECMS holds the charge.
    pub equivalence_soc_gain: Option<Vec<f64>>,
}

/// A list of lists of exactly `N` numbers. serde reads `[f64; N]` from a longer list and drops
/// the rest without a word; this refuses it.
fn exact_lists<'de, D, const N: usize>(d: D) -> Result<Option<Vec<[f64; N]>>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    let lists: Vec<Vec<f64>> = Vec::deserialize(d)?;
    lists
        .into_iter()
        .enumerate()
        .map(|(i, l)| {
            <[f64; N]>::try_from(l.as_slice()).map_err(|_| {
                serde::de::Error::custom(format!(
                    "entry {} has {} numbers, expected exactly {N}",
                    i + 1,
                    l.len()
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

/// The gearbox's convention (`plant_rt::gearbox`): a ratio is input speed over output speed, and
/// first gear is the lowest gear, with the highest ratio (Table 1: 1.26 / 0.352 / 0.26), each
/// next gear a lower one. The shift control and the paper's gear roles (climbing, 0-80 km/h,
/// 80-100 km/h) take gear 1 as the one that multiplies the torque most; a set in another order
/// (or with two equal ratios) would run and give figures for a gearbox that is not one. Returns
/// the entry and gear index (0-based) of the first ratio out of order, with the message.
fn gearbox_ratios_in_order(sets: &[[f64; 3]]) -> Result<(), (usize, usize, String)> {
    for (i, set) in sets.iter().enumerate() {
        if let Some(g) = (1..set.len()).find(|&g| set[g] >= set[g - 1]) {
            return Err((
                i,
                g,
                format!(
                    "parameters.gearbox_ratios: entry {} {:?}: gear {} has ratio {}, not below \
                     gear {}'s {}: ratios are input over output speed, first gear the highest \
                     and each next gear lower (as 1.26, 0.352, 0.26)",
                    i + 1,
                    set,
                    g + 1,
                    set[g],
                    g,
                    set[g - 1]
                ),
            ));
        }
    }
    Ok(())
}

/// Most combinations a sweep may have: each is a full set of design checks (seconds of CPU),
/// and all of them are listed before the first runs.
pub const MAX_COMBINATIONS: usize = 100_000;

/// A sweep file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// Name, used in the outputs.
    pub name: String,
    /// What the sweep asks.
    #[serde(default)]
    pub description: String,
    /// The parameters and their values.
    #[serde(default)]
    pub parameters: SweepParameters,
    /// The requirement set.
    #[serde(default)]
    pub requirements: Requirements,
}

/// One parameter's value in a combination.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    /// A number.
    Number(f64),
    /// A list of numbers (gearbox ratios, SOC window).
    List(Vec<f64>),
}

/// One design: its number and its parameter values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Combination {
    /// Position in the fixed order of the sweep.
    pub index: usize,
    /// Parameter name to value, for the parameters the sweep varies.
    pub values: BTreeMap<String, ParamValue>,
}

/// The figures of one design and the verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesignResult {
    /// The design.
    pub combination: Combination,
    /// Top speed, km/h.
    pub top_speed_kmh: f64,
    /// 0-60 km/h, s (NaN when not reached, written as null).
    pub accel_0_60_s: Option<f64>,
    /// Gradeability, percent.
    pub gradeability_pct: f64,
    /// Hybrid NEDC fuel, l/100 km.
    pub nedc_hybrid_l_per_100km: f64,
    /// Conventional NEDC fuel, l/100 km (the baseline).
    pub nedc_conventional_l_per_100km: f64,
    /// Improvement, percent.
    pub fuel_improvement_pct: f64,
    /// SOC at the end of the NEDC (start 0.65 unless the window moves it).
    pub nedc_soc_end: f64,
    /// Meets every requirement.
    pub feasible: bool,
    /// The requirements it misses, in words.
    pub reasons: Vec<String>,
}

/// The result of a sweep (or of one shard of it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepResult {
    /// The sweep's name.
    pub name: String,
    /// Fingerprint of the sweep file's content (shards of one sweep share it).
    pub fingerprint: String,
    /// Number of combinations of the whole sweep.
    pub total: usize,
    /// The shard this result covers, `I/N` (`0/1` for a whole run).
    pub shard: String,
    /// The requirement set.
    pub requirements: Requirements,
    /// Every design of this shard, by index.
    pub designs: Vec<DesignResult>,
    /// Index of the feasible design with the least hybrid fuel, if any (whole runs only).
    pub chosen: Option<usize>,
}

/// FNV-1a over the text: a stable fingerprint for matching shards.
fn fingerprint(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

impl SweepFile {
    /// Parses and checks a sweep file; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<Self, SweepError> {
        let sweep: SweepFile = toml::from_str(text).map_err(|e| SweepError::Parse {
            file: file.to_string(),
            message: e.to_string().trim().to_string(),
        })?;
        let invalid_at = |keys: &[&str], indices: &[usize], message: String| SweepError::Invalid {
            file: file.to_string(),
            pos: position(text, keys, indices),
            message,
        };
        let invalid = |message: String| SweepError::Invalid {
            file: file.to_string(),
            pos: None,
            message,
        };
        if sweep.name.is_empty()
            || !sweep
                .name
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || "_-".contains(ch))
        {
            return Err(invalid_at(
                &["name"],
                &[],
                format!(
                    "name `{}` is not usable as a folder name: use letters, digits, `_` and `-`",
                    sweep.name
                ),
            ));
        }
        let req = &sweep.requirements;
        for (key, v, lo, hi) in [
            ("top_speed_kmh_min", req.top_speed_kmh_min, 0.0, 300.0),
            ("accel_0_60_s_max", req.accel_0_60_s_max, 0.0, 1000.0),
            ("gradeability_pct_min", req.gradeability_pct_min, 0.0, 100.0),
            (
                "fuel_improvement_pct_min",
                req.fuel_improvement_pct_min,
                -100.0,
                100.0,
            ),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(invalid_at(
                    &["requirements", key],
                    &[],
                    format!("requirements.{key}: {v} is outside {lo} ..= {hi}"),
                ));
            }
        }
        let p = &sweep.parameters;
        // `width` numbers an entry (1, or the length of the lists in a list of lists): the
        // position is the bad number's.
        let check = |key: &str, values: &[f64], width: usize, lo: f64, hi: f64| {
            if values.is_empty() {
                return Err(invalid_at(
                    &["parameters", key],
                    &[],
                    format!("parameters.{key} is an empty list"),
                ));
            }
            match values.iter().position(|v| !(lo..=hi).contains(v)) {
                Some(i) => {
                    let indices: &[usize] = if width == 1 {
                        &[i]
                    } else {
                        &[i / width, i % width]
                    };
                    Err(invalid_at(
                        &["parameters", key],
                        indices,
                        format!("parameters.{key}: {} is outside {lo} ..= {hi}", values[i]),
                    ))
                }
                None => Ok(()),
            }
        };
        if let Some(v) = &p.main_reducer_ratio {
            check("main_reducer_ratio", v, 1, 1.0, 15.0)?;
        }
        if let Some(v) = &p.gearbox_ratios {
            let flat: Vec<f64> = v.iter().flatten().copied().collect();
            check("gearbox_ratios", &flat, 3, 0.05, 20.0)?;
            gearbox_ratios_in_order(v).map_err(|(entry, gear, message)| {
                invalid_at(&["parameters", "gearbox_ratios"], &[entry, gear], message)
            })?;
        }
        if let Some(v) = &p.battery_modules {
            let f: Vec<f64> = v.iter().map(|&m| f64::from(m)).collect();
            check("battery_modules", &f, 1, 1.0, 100.0)?;
        }
        if let Some(v) = &p.battery_capacity_ah {
            check("battery_capacity_ah", v, 1, 1.0, 200.0)?;
        }
        if let Some(v) = &p.electric_max_speed_kmh {
            check("electric_max_speed_kmh", v, 1, 5.0, 60.0)?;
        }
        if let Some(v) = &p.cruise_gear_speed_kmh {
            check("cruise_gear_speed_kmh", v, 1, 20.0, 120.0)?;
        }
        if let Some(v) = &p.soc_window {
            let flat: Vec<f64> = v.iter().flatten().copied().collect();
            check("soc_window", &flat, 2, 0.05, 0.95)?;
            if let Some(i) = v.iter().position(|w| w[0] >= w[1]) {
                return Err(invalid_at(
                    &["parameters", "soc_window"],
                    &[i],
                    format!(
                        "parameters.soc_window: [{}, {}] must have min < max",
                        v[i][0], v[i][1]
                    ),
                ));
            }
        }
        if let Some(v) = &p.equivalence_factor {
            check("equivalence_factor", v, 1, 0.5, 10.0)?;
        }
        if let Some(v) = &p.equivalence_soc_gain {
            check("equivalence_soc_gain", v, 1, 0.0, 1000.0)?;
        }
        let lens = [
            p.main_reducer_ratio.as_ref().map(Vec::len),
            p.gearbox_ratios.as_ref().map(Vec::len),
            p.battery_modules.as_ref().map(Vec::len),
            p.battery_capacity_ah.as_ref().map(Vec::len),
            p.electric_max_speed_kmh.as_ref().map(Vec::len),
            p.cruise_gear_speed_kmh.as_ref().map(Vec::len),
            p.soc_window.as_ref().map(Vec::len),
            p.equivalence_factor.as_ref().map(Vec::len),
            p.equivalence_soc_gain.as_ref().map(Vec::len),
        ];
        let total = lens
            .iter()
            .flatten()
            .try_fold(1usize, |acc, &n| acc.checked_mul(n))
            .filter(|&t| t <= MAX_COMBINATIONS);
        if total.is_none() {
            let shown: Vec<String> = lens.iter().flatten().map(|n| n.to_string()).collect();
            return Err(invalid(format!(
                "[parameters] make {} combinations, more than {MAX_COMBINATIONS}: fewer values, \
                 or several sweep files",
                shown.join(" x ")
            )));
        }
        Ok(sweep)
    }

    /// Every combination in the fixed order (last parameter varies fastest).
    pub fn combinations(&self) -> Vec<Combination> {
        let p = &self.parameters;
        let mut axes: Vec<(&str, Vec<ParamValue>)> = Vec::new();
        let num = |v: &Option<Vec<f64>>| {
            v.as_ref()
                .map(|v| v.iter().map(|&x| ParamValue::Number(x)).collect::<Vec<_>>())
        };
        if let Some(v) = num(&p.main_reducer_ratio) {
            axes.push(("main_reducer_ratio", v));
        }
        if let Some(v) = &p.gearbox_ratios {
            axes.push((
                "gearbox_ratios",
                v.iter().map(|r| ParamValue::List(r.to_vec())).collect(),
            ));
        }
        if let Some(v) = &p.battery_modules {
            axes.push((
                "battery_modules",
                v.iter()
                    .map(|&m| ParamValue::Number(f64::from(m)))
                    .collect(),
            ));
        }
        if let Some(v) = num(&p.battery_capacity_ah) {
            axes.push(("battery_capacity_ah", v));
        }
        if let Some(v) = num(&p.electric_max_speed_kmh) {
            axes.push(("electric_max_speed_kmh", v));
        }
        if let Some(v) = num(&p.cruise_gear_speed_kmh) {
            axes.push(("cruise_gear_speed_kmh", v));
        }
        if let Some(v) = &p.soc_window {
            axes.push((
                "soc_window",
                v.iter().map(|w| ParamValue::List(w.to_vec())).collect(),
            ));
        }
        if let Some(v) = num(&p.equivalence_factor) {
            axes.push(("equivalence_factor", v));
        }
        if let Some(v) = num(&p.equivalence_soc_gain) {
            axes.push(("equivalence_soc_gain", v));
        }
        let total: usize = axes.iter().map(|(_, v)| v.len()).product();
        (0..total)
            .map(|index| {
                let mut rest = index;
                let mut values = BTreeMap::new();
                for (name, options) in axes.iter().rev() {
                    values.insert(name.to_string(), options[rest % options.len()].clone());
                    rest /= options.len();
                }
                Combination { index, values }
            })
            .collect()
    }
}

/// The design case of one combination: the base case with the combination's values applied.
pub fn apply(base: &DesignCase, combination: &Combination) -> DesignCase {
    let mut case = base.clone();
    for (name, value) in &combination.values {
        match (name.as_str(), value) {
            ("main_reducer_ratio", ParamValue::Number(x)) => {
                case.hybrid.gearbox.main_reducer_ratio = *x
            }
            ("gearbox_ratios", ParamValue::List(r)) => case.hybrid.gearbox.ratios = r.clone(),
            ("battery_modules", ParamValue::Number(x)) => {
                case.hybrid.battery.modules_in_series = *x as u32
            }
            ("battery_capacity_ah", ParamValue::Number(x)) => case.hybrid.battery.capacity_ah = *x,
            ("electric_max_speed_kmh", ParamValue::Number(x)) => {
                case.strategy.electric_max_speed_kmh = *x;
                case.strategy.electric_return_speed_kmh = (*x - 3.0).max(1.0);
            }
            ("cruise_gear_speed_kmh", ParamValue::Number(x)) => {
                case.strategy.cruise_gear_speed_kmh = *x;
                case.strategy.urban_gear_return_kmh = *x - 4.0;
            }
            ("soc_window", ParamValue::List(w)) => {
                case.strategy.soc_min = w[0];
                case.strategy.soc_max = w[1];
                case.strategy.soc_target = 0.5 * (w[0] + w[1]);
                case.init.soc = case.strategy.soc_target;
            }
            ("equivalence_factor", ParamValue::Number(x)) => case.strategy.equivalence_factor = *x,
            ("equivalence_soc_gain", ParamValue::Number(x)) => {
                case.strategy.equivalence_soc_gain = *x
            }
            _ => unreachable!("combinations() only makes the names matched here"),
        }
    }
    case
}

/// The verdict of one design against the requirements.
/// `soc_window` is the design's strategy's [min, max] SOC: the SOC the strategy settles at
/// (the end of its NEDC from the start SOC) must lie inside it.
pub fn judge(
    combination: Combination,
    r: &DesignReport,
    req: &Requirements,
    soc_window: (f64, f64),
) -> DesignResult {
    let mut d = DesignResult {
        combination,
        top_speed_kmh: r.top_speed_kmh,
        accel_0_60_s: r.accel_0_60_s.is_finite().then_some(r.accel_0_60_s),
        gradeability_pct: r.gradeability_pct,
        nedc_hybrid_l_per_100km: r.nedc_hybrid_l_per_100km,
        nedc_conventional_l_per_100km: r.nedc_conventional_l_per_100km,
        fuel_improvement_pct: r.fuel_improvement_pct,
        nedc_soc_end: r.nedc_soc_end,
        feasible: false,
        reasons: Vec::new(),
    };
    d.reasons = misses(&d, r.nedc_charge_balance.extrapolated, req, soc_window);
    d.feasible = d.reasons.is_empty();
    d
}

/// What a design misses, in words: each requirement, a charge balance that had to be
/// extrapolated, and a settled SOC outside the strategy's window.
fn misses(
    d: &DesignResult,
    extrapolated: bool,
    req: &Requirements,
    soc_window: (f64, f64),
) -> Vec<String> {
    let mut reasons = Vec::new();
    if d.top_speed_kmh < req.top_speed_kmh_min {
        reasons.push(format!(
            "top speed {:.1} km/h < {} km/h",
            d.top_speed_kmh, req.top_speed_kmh_min
        ));
    }
    match d.accel_0_60_s {
        // Not a figure to compare: say what happened (stop 22: the reason read "NaN s > 25 s").
        None => reasons.push(format!(
            "0-60 km/h not reached in {ACCEL_0_60_RUN_S} s (top speed {:.1} km/h)",
            d.top_speed_kmh
        )),
        Some(s) if s > req.accel_0_60_s_max => {
            reasons.push(format!("0-60 km/h {s:.1} s > {} s", req.accel_0_60_s_max))
        }
        Some(_) => {}
    }
    if d.gradeability_pct < req.gradeability_pct_min {
        reasons.push(format!(
            "gradeability {:.1} % < {} %",
            d.gradeability_pct, req.gradeability_pct_min
        ));
    }
    // A NaN improvement (no charge balance could be fitted) is refused too, in words.
    if d.fuel_improvement_pct.is_nan() {
        reasons.push(
            "fuel improvement unknown: no charge balance could be fitted (the NEDC runs do not \
             differ in net battery energy)"
                .into(),
        );
    } else if d.fuel_improvement_pct < req.fuel_improvement_pct_min {
        reasons.push(format!(
            "fuel improvement {:.1} % < {} %",
            d.fuel_improvement_pct, req.fuel_improvement_pct_min
        ));
    }
    if extrapolated {
        reasons.push(
            "hybrid fuel extrapolated: the charge-balance runs do not bracket zero net battery \
             energy"
                .into(),
        );
    }
    if !(soc_window.0..=soc_window.1).contains(&d.nedc_soc_end) {
        reasons.push(format!(
            "SOC settles at {:.3}, outside the strategy's window {} ..= {}",
            d.nedc_soc_end, soc_window.0, soc_window.1
        ));
    }
    reasons
}

/// Parses `I/N`.
pub fn parse_shard(text: &str) -> Result<(usize, usize), SweepError> {
    let bad = || SweepError::Shard(text.to_string());
    let (i, n) = text.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Runs shard `(i, n)` of a sweep over `threads` worker threads; `progress` is called after each
/// design with (done, of). The text is the sweep file's, for the fingerprint.
pub fn run(
    sweep: &SweepFile,
    text: &str,
    base: &DesignCase,
    (shard_i, shard_n): (usize, usize),
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> SweepResult {
    let all = sweep.combinations();
    let total = all.len();
    let mine: Vec<Combination> = all
        .into_iter()
        .filter(|c| c.index % shard_n == shard_i)
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::with_capacity(mine.len()));
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let Some(c) = mine.get(k) else { break };
                // The loops' agreement is the bench's check, not a design requirement.
                let case = DesignCase {
                    loop_agreement: false,
                    ..apply(base, c)
                };
                let report = validate(&case);
                let window = (case.strategy.soc_min, case.strategy.soc_max);
                let result = judge(c.clone(), &report, &sweep.requirements, window);
                results
                    .lock()
                    .expect("no worker panics holding the lock")
                    .push(result);
                let d = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                progress(d, mine.len());
            });
        }
    });
    let mut designs = results.into_inner().expect("workers joined");
    designs.sort_by_key(|d| d.combination.index);
    let mut result = SweepResult {
        name: sweep.name.clone(),
        fingerprint: fingerprint(text),
        total,
        shard: format!("{shard_i}/{shard_n}"),
        requirements: sweep.requirements,
        designs,
        chosen: None,
    };
    if shard_n == 1 {
        result.chosen = choose(&result.designs);
    }
    result
}

/// The feasible design with the least hybrid fuel (ties: lower index).
pub fn choose(designs: &[DesignResult]) -> Option<usize> {
    designs
        .iter()
        .filter(|d| d.feasible)
        .min_by(|a, b| {
            a.nedc_hybrid_l_per_100km
                .total_cmp(&b.nedc_hybrid_l_per_100km)
                .then(a.combination.index.cmp(&b.combination.index))
        })
        .map(|d| d.combination.index)
}

/// Joins shard results into the result of the whole sweep; fails when they belong to different
/// sweeps, overlap, or leave combinations out.
pub fn merge(shards: Vec<SweepResult>) -> Result<SweepResult, SweepError> {
    let first = shards
        .first()
        .ok_or_else(|| SweepError::Merge("no shard results given".into()))?
        .clone();
    let mut designs = Vec::with_capacity(first.total);
    for s in &shards {
        if s.fingerprint != first.fingerprint || s.total != first.total {
            return Err(SweepError::Merge(format!(
                "shard {} is from another sweep (fingerprint {} vs {})",
                s.shard, s.fingerprint, first.fingerprint
            )));
        }
        designs.extend(s.designs.iter().cloned());
    }
    designs.sort_by_key(|d| d.combination.index);
    for (k, d) in designs.iter().enumerate() {
        if d.combination.index != k {
            return Err(SweepError::Merge(if d.combination.index < k {
                format!("combination {} appears twice", d.combination.index)
            } else {
                format!("combination {k} is missing (run every shard I/N)")
            }));
        }
    }
    if designs.len() != first.total {
        return Err(SweepError::Merge(format!(
            "{} of {} combinations present (run every shard I/N)",
            designs.len(),
            first.total
        )));
    }
    let chosen = choose(&designs);
    Ok(SweepResult {
        shard: "0/1".into(),
        designs,
        chosen,
        ..first
    })
}

fn value_text(v: &ParamValue) -> String {
    match v {
        ParamValue::Number(x) => format!("{x}"),
        ParamValue::List(l) => l
            .iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(" / "),
    }
}

/// One figure of `sweep.csv` with `decimals` decimals; a value that is not finite (NaN: no such
/// figure, e.g. a 0-60 km/h never reached or a charge balance that could not be fitted) is an
/// empty cell, as `telemetry.csv` and `bench log --format csv` write it.
fn csv_cell(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        String::new()
    }
}

/// `sweep.csv`: one row per design, every figure, feasible or not and why.
pub fn to_csv(result: &SweepResult) -> String {
    let names: Vec<String> = result
        .designs
        .first()
        .map(|d| d.combination.values.keys().cloned().collect())
        .unwrap_or_default();
    let mut out = String::from("index");
    for n in &names {
        let _ = write!(out, ",{n}");
    }
    out.push_str(
        ",top_speed_kmh,accel_0_60_s,gradeability_pct,nedc_hybrid_l_per_100km,\
         nedc_conventional_l_per_100km,fuel_improvement_pct,nedc_soc_end,feasible,reasons\n",
    );
    for d in &result.designs {
        let _ = write!(out, "{}", d.combination.index);
        for n in &names {
            let _ = write!(out, ",{}", value_text(&d.combination.values[n]));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{},{},{},{},\"{}\"",
            csv_cell(d.top_speed_kmh, 3),
            csv_cell(d.accel_0_60_s.unwrap_or(f64::NAN), 3),
            csv_cell(d.gradeability_pct, 2),
            csv_cell(d.nedc_hybrid_l_per_100km, 3),
            csv_cell(d.nedc_conventional_l_per_100km, 3),
            csv_cell(d.fuel_improvement_pct, 2),
            csv_cell(d.nedc_soc_end, 4),
            d.feasible,
            d.reasons.join("; ")
        );
    }
    out
}

/// The designs on the Pareto front of hybrid fuel against 0-60 km/h time (lower is better in
/// both), by index, in order of 0-60 time.
pub fn pareto_front(designs: &[DesignResult]) -> Vec<usize> {
    let mut pts: Vec<(f64, f64, usize)> = designs
        .iter()
        .filter_map(|d| {
            d.accel_0_60_s
                .map(|a| (a, d.nedc_hybrid_l_per_100km, d.combination.index))
        })
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut front = Vec::new();
    let mut best_fuel = f64::INFINITY;
    for (_, fuel, i) in pts {
        if fuel < best_fuel {
            best_fuel = fuel;
            front.push(i);
        }
    }
    front
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// `sweep.html`: one self-contained page (inline SVG, no network): the designs in the plane of
/// 0-60 km/h time and hybrid fuel, feasible ones filled, the Pareto front drawn, the chosen design
/// ringed; and the table of every design.
pub fn to_html(result: &SweepResult) -> String {
    let (w, h, m) = (640.0, 400.0, 50.0);
    let pts: Vec<(&DesignResult, f64)> = result
        .designs
        .iter()
        .filter_map(|d| d.accel_0_60_s.map(|a| (d, a)))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (d, a) in &pts {
        x0 = x0.min(*a);
        x1 = x1.max(*a);
        y0 = y0.min(d.nedc_hybrid_l_per_100km);
        y1 = y1.max(d.nedc_hybrid_l_per_100km);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |lo: f64, hi: f64| {
        let span = (hi - lo).max(1e-6);
        (lo - 0.1 * span, hi + 0.1 * span)
    };
    let (x0, x1) = pad(x0, x1);
    let (y0, y1) = pad(y0, y1);
    let sx = |x: f64| m + (x - x0) / (x1 - x0) * (w - 2.0 * m);
    let sy = |y: f64| h - m - (y - y0) / (y1 - y0) * (h - 2.0 * m);
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" \
         viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">\
         <rect width=\"{w}\" height=\"{h}\" fill=\"white\"/>\
         <line x1=\"{m}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"black\"/>\
         <line x1=\"{m}\" y1=\"{m}\" x2=\"{m}\" y2=\"{}\" stroke=\"black\"/>\
         <text x=\"{}\" y=\"{}\" text-anchor=\"middle\">0-60 km/h time, s</text>\
         <text x=\"14\" y=\"{}\" transform=\"rotate(-90 14 {})\" text-anchor=\"middle\">\
         hybrid NEDC fuel, l/100 km</text>",
        h - m,
        w - m,
        h - m,
        h - m,
        w / 2.0,
        h - 12.0,
        h / 2.0,
        h / 2.0
    );
    for k in 0..=4 {
        let x = x0 + (x1 - x0) * f64::from(k) / 4.0;
        let y = y0 + (y1 - y0) * f64::from(k) / 4.0;
        let _ = write!(
            svg,
            "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{x:.1}</text>\
             <text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{y:.2}</text>",
            sx(x),
            h - m + 16.0,
            m - 4.0,
            sy(y) + 4.0
        );
    }
    let front = pareto_front(&result.designs);
    let line: Vec<String> = front
        .iter()
        .filter_map(|i| pts.iter().find(|(d, _)| d.combination.index == *i))
        .map(|(d, a)| format!("{:.1},{:.1}", sx(*a), sy(d.nedc_hybrid_l_per_100km)))
        .collect();
    let _ = write!(
        svg,
        "<polyline points=\"{}\" fill=\"none\" stroke=\"#1f77b4\" stroke-dasharray=\"4 3\"/>",
        line.join(" ")
    );
    for (d, a) in &pts {
        let (cx, cy) = (sx(*a), sy(d.nedc_hybrid_l_per_100km));
        let fill = if d.feasible { "#2ca02c" } else { "white" };
        let _ = write!(
            svg,
            "<circle cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"5\" fill=\"{fill}\" stroke=\"#333\">\
             <title>design {}</title></circle>\
             <text x=\"{:.1}\" y=\"{:.1}\">{}</text>",
            d.combination.index,
            cx + 7.0,
            cy - 6.0,
            d.combination.index
        );
        if result.chosen == Some(d.combination.index) {
            let _ = write!(
                svg,
                "<circle cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"10\" fill=\"none\" stroke=\"#d62728\" \
                 stroke-width=\"2\"/>"
            );
        }
    }
    svg.push_str("</svg>");
    let mut rows = String::new();
    for d in &result.designs {
        let values: Vec<String> = d
            .combination
            .values
            .iter()
            .map(|(k, v)| format!("{k} = {}", value_text(v)))
            .collect();
        let _ = write!(
            rows,
            "<tr{}><td>{}</td><td>{}</td><td>{:.1}</td><td>{}</td><td>{:.1}</td><td>{:.2}</td>\
             <td>{:.1}</td><td>{}</td><td>{}</td></tr>",
            if result.chosen == Some(d.combination.index) {
                " class=\"chosen\""
            } else {
                ""
            },
            d.combination.index,
            escape(&values.join(", ")),
            d.top_speed_kmh,
            d.accel_0_60_s
                .map(|a| format!("{a:.1}"))
                .unwrap_or_else(|| "not reached".into()),
            d.gradeability_pct,
            d.nedc_hybrid_l_per_100km,
            d.fuel_improvement_pct,
            if d.feasible { "yes" } else { "no" },
            escape(&d.reasons.join("; "))
        );
    }
    let chosen = match result.chosen {
        Some(i) => format!("Chosen design: {i} (feasible, least hybrid fuel)."),
        None => "No design meets every requirement.".to_string(),
    };
    let r = &result.requirements;
    format!(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>sweep {name}</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #ccc;padding:3px 8px}}tr.chosen{{background:#fde0dd}}</style>\
         </head><body><h1>Sweep: {name}</h1>\
         <p>Requirements: top speed &ge; {} km/h, 0-60 km/h &le; {} s, gradeability &ge; {} %, \
         fuel improvement &ge; {} %. {total} designs. {chosen}</p>\
         <p>Filled: feasible. Dashed: Pareto front of fuel against 0-60 time. Ringed: chosen.</p>\
         {svg}\
         <table><tr><th>#</th><th>parameters</th><th>top speed km/h</th><th>0-60 s</th>\
         <th>grade %</th><th>hybrid l/100 km</th><th>improvement %</th><th>feasible</th>\
         <th>why not</th></tr>{rows}</table></body></html>\n",
        r.top_speed_kmh_min,
        r.accel_0_60_s_max,
        r.gradeability_pct_min,
        r.fuel_improvement_pct_min,
        name = escape(&result.name),
        total = result.total,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
name = "t"
[parameters]
main_reducer_ratio = [4.44, 4.88]
electric_max_speed_kmh = [15.0, 17.0, 20.0]
"#;

    #[test]
    fn combinations_are_the_product_in_a_fixed_order() {
        let s = SweepFile::parse("t.toml", FILE).unwrap();
        let c = s.combinations();
        assert_eq!(c.len(), 6);
        assert_eq!(c[0].values["main_reducer_ratio"], ParamValue::Number(4.44));
        assert_eq!(
            c[0].values["electric_max_speed_kmh"],
            ParamValue::Number(15.0)
        );
        assert_eq!(
            c[1].values["electric_max_speed_kmh"],
            ParamValue::Number(17.0)
        );
        assert_eq!(c[3].values["main_reducer_ratio"], ParamValue::Number(4.88));
        assert!(c.iter().enumerate().all(|(k, c)| c.index == k));
    }

    #[test]
    fn the_ecms_tuning_reaches_the_strategy() {
        let s = SweepFile::parse(
            "e.toml",
            "name = \"e\"\n[parameters]\nequivalence_factor = [2.0, 3.0]\n\
             equivalence_soc_gain = [0.0, 120.0]\n",
        )
        .unwrap();
        let c = s.combinations();
        assert_eq!(c.len(), 4);
        let base = DesignCase::default();
        let last = apply(&base, &c[3]);
        assert_eq!(last.strategy.equivalence_factor, 3.0);
        assert_eq!(last.strategy.equivalence_soc_gain, 120.0);
        let first = apply(&base, &c[0]);
        assert_eq!(first.strategy.equivalence_factor, 2.0);
        assert_eq!(first.strategy.equivalence_soc_gain, 0.0);
        // Nothing else of the design moves.
        assert_eq!(first.strategy.soc_target, base.strategy.soc_target);
        assert_eq!(first.hybrid, base.hybrid);
        let e = parse_err("name = \"x\"\n[parameters]\nequivalence_factor = [0.1]\n");
        assert!(e.contains("parameters.equivalence_factor: 0.1"), "{e}");
        let e = parse_err("name = \"x\"\n[parameters]\nequivalence_soc_gain = [-1.0]\n");
        assert!(e.contains("parameters.equivalence_soc_gain: -1"), "{e}");
    }

    #[test]
    fn the_shipped_sweep_files_parse() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let text = std::fs::read_to_string(&path).unwrap();
            let sweep = SweepFile::parse(&path.display().to_string(), &text)
                .unwrap_or_else(|e| panic!("{e}"));
            assert!(!sweep.combinations().is_empty(), "{}", path.display());
            seen += 1;
        }
        assert!(seen >= 2, "{seen} sweep files in {}", dir.display());
    }

    #[test]
    fn bad_files_say_where_and_what() {
        let e = SweepFile::parse(
            "s.toml",
            "name = \"x\"\n[parameters]\nmain_reducer = [4.0]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("s.toml") && e.contains("main_reducer") && e.contains("line 3"),
            "{e}"
        );
        let e = SweepFile::parse(
            "s.toml",
            "name = \"x\"\n[parameters]\nmain_reducer_ratio = [40.0]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("main_reducer_ratio: 40"), "{e}");
        assert!(parse_shard("3/3").is_err() && parse_shard("x").is_err());
        assert_eq!(parse_shard("1/3").unwrap(), (1, 3));
    }

    fn parse_err(text: &str) -> String {
        SweepFile::parse("s.toml", text).unwrap_err().to_string()
    }

    #[test]
    fn bad_values_name_their_line_and_column() {
        let e = parse_err("name = \"x\"\n[parameters]\nmain_reducer_ratio = [4.44, -4.88]\n");
        assert_eq!(
            e,
            "s.toml:3:29: parameters.main_reducer_ratio: -4.88 is outside 1 ..= 15"
        );
        let e = parse_err(
            "name = \"x\"\n[parameters]\ngearbox_ratios = [[3.0, 1.0, 0.3], [3.0, 99.0, 0.3]]\n",
        );
        assert!(
            e.starts_with("s.toml:3:42: parameters.gearbox_ratios: 99"),
            "{e}"
        );
        let e = parse_err("name = \"x\"\n[parameters]\nsoc_window = [[0.5, 0.8],\n  [0.8, 0.5]]\n");
        assert!(
            e.starts_with("s.toml:4:3: parameters.soc_window: [0.8, 0.5]"),
            "{e}"
        );
        let e = parse_err("name = \"x\"\n[parameters]\nbattery_modules = []\n");
        assert!(
            e.starts_with("s.toml:3:19: parameters.battery_modules is an empty list"),
            "{e}"
        );
        let e = parse_err("name = \"x\"\n[requirements]\naccel_0_60_s_max = -5.0\n");
        assert!(
            e.starts_with("s.toml:3:20: requirements.accel_0_60_s_max"),
            "{e}"
        );
        let e = parse_err("name = \"../x\"\n");
        assert!(e.starts_with("s.toml:1:8: name"), "{e}");
    }

    #[test]
    fn bad_values_are_refused_with_their_key() {
        // A third SOC bound or a fourth gear ratio was dropped without a word.
        let e = parse_err("name = \"x\"\n[parameters]\nsoc_window = [[0.5, 0.8, 0.9]]\n");
        assert!(
            e.contains("s.toml") && e.contains("soc_window") && e.contains("3 numbers"),
            "{e}"
        );
        let e = parse_err("name = \"x\"\n[parameters]\ngearbox_ratios = [[3.0, 1.0, 0.3, 0.2]]\n");
        assert!(e.contains("gearbox_ratios") && e.contains("line 3"), "{e}");
        // A NaN requirement was met by every design (every comparison with NaN is false).
        let e = parse_err("name = \"x\"\n[requirements]\ntop_speed_kmh_min = nan\n");
        assert!(e.contains("requirements.top_speed_kmh_min: NaN"), "{e}");
        let e = parse_err("name = \"x\"\n[requirements]\naccel_0_60_s_max = -5.0\n");
        assert!(e.contains("requirements.accel_0_60_s_max: -5"), "{e}");
        // The name makes the default output folder.
        let e = parse_err("name = \"../../x\"\n");
        assert!(e.contains("name `../../x`"), "{e}");
        // 200^4 combinations were listed in memory before the first ran (out of memory).
        let list = |k: &str, lo: f64, step: f64| {
            let v: Vec<String> = (0..200)
                .map(|i| format!("{}", lo + step * f64::from(i)))
                .collect();
            format!("{k} = [{}]\n", v.join(", "))
        };
        let e = parse_err(&format!(
            "name = \"x\"\n[parameters]\n{}{}{}{}",
            list("main_reducer_ratio", 3.0, 0.01),
            list("battery_capacity_ah", 10.0, 0.5),
            list("electric_max_speed_kmh", 6.0, 0.2),
            list("cruise_gear_speed_kmh", 21.0, 0.4)
        ));
        assert!(e.contains("200 x 200 x 200 x 200 combinations"), "{e}");
    }

    fn design(index: usize, accel: f64, fuel: f64, feasible: bool) -> DesignResult {
        DesignResult {
            combination: Combination {
                index,
                values: BTreeMap::new(),
            },
            top_speed_kmh: 100.0,
            accel_0_60_s: Some(accel),
            gradeability_pct: 30.0,
            nedc_hybrid_l_per_100km: fuel,
            nedc_conventional_l_per_100km: 14.0,
            fuel_improvement_pct: 0.0,
            nedc_soc_end: 0.65,
            feasible,
            reasons: vec![],
        }
    }

    #[test]
    fn a_design_is_refused_for_a_nan_improvement_an_extrapolated_balance_or_its_soc() {
        let req = Requirements {
            fuel_improvement_pct_min: -5.0,
            ..Requirements::default()
        };
        let window = (0.5, 0.8);
        let good = design(0, 21.0, 12.0, true);
        assert!(misses(&good, false, &req, window).is_empty());
        let nan = DesignResult {
            fuel_improvement_pct: f64::NAN,
            ..good.clone()
        };
        let m = misses(&nan, false, &req, window);
        assert!(
            m.len() == 1 && m[0].starts_with("fuel improvement unknown: no charge balance"),
            "{m:?}"
        );
        let m = misses(&good, true, &req, window);
        assert!(m.len() == 1 && m[0].contains("extrapolated"), "{m:?}");
        let low = DesignResult {
            nedc_soc_end: 0.31,
            ..good.clone()
        };
        let m = misses(&low, false, &req, window);
        assert!(
            m.len() == 1 && m[0].contains("SOC settles at 0.310"),
            "{m:?}"
        );
        let slow = DesignResult {
            accel_0_60_s: None,
            ..good
        };
        let m = misses(&slow, false, &req, window);
        assert_eq!(
            m,
            ["0-60 km/h not reached in 60 s (top speed 100.0 km/h)"],
            "{m:?}"
        );
    }

    #[test]
    fn gearbox_ratios_out_of_order_are_refused_at_the_gear() {
        // Stop 22: a set with first gear the tallest ran and gave figures for a gearbox that is
        // not one. Ratios are input over output speed (plant_rt::gearbox): gear 1 highest.
        let e = parse_err(
            "name = \"x\"\n[parameters]\ngearbox_ratios = [[1.26, 0.352, 0.26],\n  [0.26, 0.352, 1.26]]\n",
        );
        assert_eq!(
            e,
            "s.toml:4:10: parameters.gearbox_ratios: entry 2 [0.26, 0.352, 1.26]: gear 2 has \
             ratio 0.352, not below gear 1's 0.26: ratios are input over output speed, first \
             gear the highest and each next gear lower (as 1.26, 0.352, 0.26)"
        );
        // Two equal gears are one gear twice.
        let e = parse_err("name = \"x\"\n[parameters]\ngearbox_ratios = [[1.26, 0.352, 0.352]]\n");
        assert!(
            e.starts_with("s.toml:3:33: parameters.gearbox_ratios: entry 1")
                && e.contains("gear 3"),
            "{e}"
        );
        // The paper's set and a shorter variant still parse.
        SweepFile::parse(
            "s.toml",
            "name = \"x\"\n[parameters]\ngearbox_ratios = [[1.26, 0.352, 0.26], [1.3, 0.4, 0.28]]\n",
        )
        .unwrap();
    }

    #[test]
    fn gearbox_ratios_must_be_three_positive_numbers() {
        // The minibus's gearbox has three gears: two or four ratios are refused on their line.
        for set in ["[1.26, 0.352]", "[1.26, 0.352, 0.26, 0.2]", "[]"] {
            let e = parse_err(&format!(
                "name = \"x\"\n[parameters]\ngearbox_ratios = [{set}]\n"
            ));
            assert!(
                e.contains("line 3")
                    && e.contains("gearbox_ratios")
                    && e.contains("expected exactly 3"),
                "{set}: {e}"
            );
        }
        // Zero and negative ratios are outside the model's range, at the number.
        for (set, col, v) in [
            ("[1.26, 0.0, -0.26]", 26, "0"),
            ("[-1.26, 0.352, 0.26]", 20, "-1.26"),
        ] {
            let e = parse_err(&format!(
                "name = \"x\"\n[parameters]\ngearbox_ratios = [{set}]\n"
            ));
            assert_eq!(
                e,
                format!("s.toml:3:{col}: parameters.gearbox_ratios: {v} is outside 0.05 ..= 20"),
                "{set}"
            );
        }
    }

    #[test]
    fn sweep_csv_writes_a_figure_that_is_not_finite_as_an_empty_cell() {
        // Stop 22: a NaN improvement was `NaN` while a 0-60 never reached was empty.
        let mut d = design(0, 21.0, 12.0, false);
        d.accel_0_60_s = None;
        d.fuel_improvement_pct = f64::NAN;
        d.nedc_soc_end = f64::INFINITY;
        let r = SweepResult {
            name: "t".into(),
            fingerprint: "a".into(),
            total: 1,
            shard: "0/1".into(),
            requirements: Requirements::default(),
            designs: vec![d],
            chosen: None,
        };
        let csv = to_csv(&r);
        let row = csv.lines().nth(1).unwrap();
        assert_eq!(row, "0,100.000,,30.00,12.000,14.000,,,false,\"\"", "{csv}");
        assert!(
            !csv.to_lowercase().contains("nan") && !csv.contains("inf"),
            "{csv}"
        );
    }

    #[test]
    fn pareto_front_and_choice() {
        let d = vec![
            design(0, 20.0, 12.0, true),
            design(1, 22.0, 11.0, false),
            design(2, 21.0, 12.5, true),
            design(3, 25.0, 10.5, true),
        ];
        assert_eq!(pareto_front(&d), vec![0, 1, 3]);
        assert_eq!(choose(&d), Some(3));
    }

    #[test]
    fn merge_refuses_missing_and_foreign_shards() {
        let r = |shard: &str, idx: &[usize], fp: &str| SweepResult {
            name: "t".into(),
            fingerprint: fp.into(),
            total: 3,
            shard: shard.into(),
            requirements: Requirements::default(),
            designs: idx.iter().map(|&i| design(i, 20.0, 12.0, true)).collect(),
            chosen: None,
        };
        let whole = merge(vec![r("0/2", &[0, 2], "a"), r("1/2", &[1], "a")]).unwrap();
        assert_eq!(whole.designs.len(), 3);
        assert_eq!(whole.chosen, Some(0));
        assert!(merge(vec![r("0/2", &[0, 2], "a")]).is_err());
        assert!(merge(vec![r("0/2", &[0, 2], "a"), r("1/2", &[1], "b")]).is_err());
        assert!(merge(vec![r("0/2", &[0, 2], "a"), r("1/2", &[1, 2], "a")]).is_err());
    }
}
