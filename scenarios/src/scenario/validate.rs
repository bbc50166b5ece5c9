//! Raw (serde) scenario -> validated [`Scenario`], collecting every error with its position.

use std::ops::Range;
use std::path::Path;

use io_adapters::dbc::Network;
use plant_rt::params::{closest, ConventionalParams, HybridParams};
use plant_rt::units::kmh_to_m_s;

use super::raw::{RawCheck, RawFault, RawScenario, RawValue, S};
use super::*;
use crate::checks::{plant_signal, HYBRID_ONLY_SIGNALS, PLANT_SIGNALS, RENAMED_SIGNALS};
use crate::cycles::{DriveCycle, NAMED_CYCLES};
use crate::design_checks::SCENARIO_FUEL_TO_BATTERY_EFFICIENCY;
use crate::drive::{Drive, DriveKind, Grade, GradeOver, Segment};

/// The longest scenario name, in characters (ASCII, so also bytes). The name is the folder a
/// run writes its results into: the file system refuses one longer than 255 bytes only when
/// the run has ended and writes them, and they are lost. The default output folder of a
/// one-scenario run, `runs/<timestamp>-<name>/`, adds 16 bytes to it; 100 keeps well inside
/// 255 and the tables of results readable.
pub const MAX_NAME_LEN: usize = 100;

struct Ctx<'a> {
    file: &'a str,
    text: &'a str,
    errors: Vec<ScenarioError>,
}

impl Ctx<'_> {
    fn pos(&self, span: &Range<usize>) -> Pos {
        Pos::of(self.text, span.start)
    }
    fn err(&mut self, span: Range<usize>, message: impl Into<String>, hint: impl Into<String>) {
        let pos = self.pos(&span);
        self.err_at(pos, message, hint);
    }
    fn err_at(&mut self, pos: Pos, message: impl Into<String>, hint: impl Into<String>) {
        self.errors.push(ScenarioError {
            file: self.file.to_string(),
            pos,
            message: message.into(),
            hint: hint.into(),
        });
    }
    /// A value that must lie in `range`.
    fn ranged(&mut self, key: &str, v: &S<f64>, lo: f64, hi: f64) -> f64 {
        self.ranged_at(key, *v.get_ref(), v.span(), lo, hi)
    }
    fn ranged_at(&mut self, key: &str, x: f64, span: Range<usize>, lo: f64, hi: f64) -> f64 {
        if !(lo..=hi).contains(&x) {
            self.err(
                span,
                format!("`{key}` = {x} is outside {lo} ..= {hi}"),
                format!("give a value between {lo} and {hi}"),
            );
        }
        x
    }
    /// A value that must be a finite number (TOML also reads `nan` and `inf`).
    fn finite(&mut self, key: &str, v: &S<f64>) -> f64 {
        self.finite_at(key, *v.get_ref(), v.span())
    }
    fn finite_at(&mut self, key: &str, x: f64, span: Range<usize>) -> f64 {
        if !x.is_finite() {
            self.err(
                span,
                format!("`{key}` = {x} is not a finite number"),
                "give a number (`nan` and `inf` are not values here)",
            );
        }
        x
    }
    fn choice<T: Copy>(&mut self, key: &str, v: &S<String>, options: &[(&str, T)]) -> Option<T> {
        let s = v.get_ref().as_str();
        if let Some((_, t)) = options.iter().find(|(n, _)| *n == s) {
            return Some(*t);
        }
        let names: Vec<String> = options.iter().map(|(n, _)| n.to_string()).collect();
        self.err(
            v.span(),
            format!("`{key}` = \"{s}\" is not one of {}", names.join(", ")),
            hint_for(s, &names),
        );
        None
    }
}

fn hint_for(word: &str, known: &[String]) -> String {
    match closest(word, known) {
        Some(k) => format!("did you mean `{k}`?"),
        None => format!("known: {}", known.join(", ")),
    }
}

/// Turns serde's message into the project's: unknown keys get the closest known key.
fn serde_error(file: &str, text: &str, e: &toml::de::Error) -> ScenarioError {
    let pos = e.span().map_or(Pos::START, |s| Pos::of(text, s.start));
    let msg = e.message().trim().to_string();
    let (message, hint) = if let Some(rest) = msg.strip_prefix("unknown field `") {
        let key = rest.split('`').next().unwrap_or("").to_string();
        let expected: Vec<String> = rest
            .split_once("expected")
            .map(|(_, list)| {
                list.split('`')
                    .skip(1)
                    .step_by(2)
                    .map(str::to_string)
                    .collect()
            })
            .unwrap_or_default();
        (format!("unknown key `{key}`"), hint_for(&key, &expected))
    } else if let Some(rest) = msg.strip_prefix("missing field `") {
        let key = rest.split('`').next().unwrap_or("");
        (
            format!("missing key `{key}`"),
            "add it; docs/scenarios.md lists every key".to_string(),
        )
    } else if msg.starts_with("invalid type") || msg.starts_with("invalid value") {
        (
            format!("wrong type: {msg}"),
            "see docs/scenarios.md for the key's type (numbers unquoted, names in quotes)"
                .to_string(),
        )
    } else {
        (msg, "see docs/scenarios.md".to_string())
    };
    ScenarioError {
        file: file.to_string(),
        pos,
        message,
        hint,
    }
}

fn window(
    c: &mut Ctx,
    at: Option<&S<f64>>,
    from: Option<&S<f64>>,
    to: Option<&S<f64>>,
    whole: Range<usize>,
) -> Window {
    if let (Some(a), Some(_)) = (at, from) {
        c.err(
            a.span(),
            "both `at` and `from` given",
            "use `at` for a fault that starts at a time and lasts, or `from`/`to` for a window",
        );
    }
    if let (Some(a), Some(_)) = (at, to) {
        c.err(
            a.span(),
            "`at` with `to`",
            "write the window as `from` and `to`",
        );
    }
    let start = at.or(from);
    let from_s = start.map_or(0.0, |v| c.ranged("from", v, 0.0, 1e7));
    let to_s = to.map(|v| *v.get_ref());
    if let (Some(t), Some(tv)) = (to_s, to) {
        if !t.is_finite() {
            c.err(
                tv.span(),
                format!("`to` = {t} is not a finite time"),
                "give the end in s, or leave `to` out for a window to the end of the run",
            );
        } else if t <= from_s {
            c.err(
                tv.span(),
                format!("the window ends at {t} s, before it starts at {from_s} s"),
                "`to` must be later than `from` (or `at`)",
            );
        }
    }
    let _ = whole;
    Window { from_s, to_s }
}

/// A fault whose window starts at or after the run's longest possible end would never open:
/// refused at its `at`/`from` key. `max_s` is [`Scenario::max_duration_s`] (None = unbounded).
fn faults_start_within_run(c: &mut Ctx, raw: &[S<RawFault>], max_s: Option<f64>) {
    let Some(max_s) = max_s else {
        return;
    };
    for (i, f) in raw.iter().enumerate() {
        let r = f.get_ref();
        let (key, start) = match (&r.at, &r.from) {
            (Some(a), _) => ("at", a),
            (None, Some(f)) => ("from", f),
            (None, None) => continue,
        };
        let t = *start.get_ref();
        // Out-of-range and non-finite starts have their own error.
        if (0.0..=1e7).contains(&t) && t >= max_s {
            c.err(
                start.span(),
                format!(
                    "fault #{} starts at {t} s (`{key}`), but the run ends by {max_s} s",
                    i + 1
                ),
                format!(
                    "the fault would never open; give `{key}` below {max_s} s \
                     (the cycle's length or `[end] time_s`), or lengthen the run"
                ),
            );
        }
    }
}

/// The present optional keys of a fault, with spans.
fn fault_keys(f: &RawFault) -> Vec<(&'static str, Range<usize>)> {
    let mut v = Vec::new();
    macro_rules! k {
        ($($field:ident),*) => {$(
            if let Some(x) = &f.$field { v.push((stringify!($field), x.span())); }
        )*};
    }
    k!(
        message,
        signal,
        node,
        port,
        sensor,
        component,
        probability,
        delay_ms,
        dlc,
        count,
        depth,
        id,
        period_ms,
        mode,
        value,
        temp_c,
        every,
        jitter_ms,
        valid_checksum,
        bits,
        load_pct,
        recovery
    );
    v
}

/// A run keeps its telemetry rows and its can.log in memory until it ends (reserved up front, so
/// that the tick never reallocates): its length and its number of rows are bounded
/// ([`MAX_RUN_S`], [`MAX_TELEMETRY_ROWS`]) so that a long drive is refused with its position
/// instead of aborting the process on a failed allocation.
fn run_length(c: &mut Ctx, raw: &RawScenario, max_s: f64, period_ms: u64) {
    let period_span = raw
        .output
        .as_ref()
        .and_then(|o| o.telemetry_period_ms.as_ref())
        .map(|v| v.span());
    if max_s > MAX_RUN_S {
        c.err(
            raw.drive.span(),
            format!("the drive lasts {max_s} s, longer than a run may last ({MAX_RUN_S} s, 24 h)"),
            "a run keeps its telemetry and can.log in memory until it ends: add `[end] time_s` \
             or split the drive into several runs",
        );
        return;
    }
    let rows = (max_s * 1000.0 / period_ms as f64).ceil();
    if rows > MAX_TELEMETRY_ROWS as f64 {
        let least_ms = (max_s * 1000.0 / MAX_TELEMETRY_ROWS as f64).ceil();
        c.err(
            period_span.unwrap_or_else(|| raw.drive.span()),
            format!(
                "a row every {period_ms} ms for up to {max_s} s is {rows} telemetry rows, more \
                 than the {MAX_TELEMETRY_ROWS} a run keeps"
            ),
            format!(
                "give `[output] telemetry_period_ms` of at least {least_ms}, or shorten the run"
            ),
        );
    }
}

fn check_keys(f: &RawCheck) -> Vec<(&'static str, Range<usize>)> {
    let mut v = Vec::new();
    macro_rules! k {
        ($($field:ident),*) => {$(
            if let Some(x) = &f.$field { v.push((stringify!($field), x.span())); }
        )*};
    }
    k!(
        at_end,
        signal,
        message,
        min,
        max,
        margin_a,
        reaction_ms,
        within_ms,
        tolerance_kmh,
        time_tolerance_s,
        max_l_per_100km,
        soc_corrected,
        fuel_to_battery_efficiency,
        max_m_s3,
        min_hz,
        max_hz
    );
    v
}

/// Keys a fault kind takes besides `kind`, `at`, `from`, `to`: (targets, parameters, required).
fn fault_rules(
    kind: FaultKind,
) -> (
    &'static [&'static str],
    &'static [&'static str],
    &'static [&'static str],
) {
    use FaultKind::*;
    const MNP: &[&str] = &["message", "node", "port"];
    const NP: &[&str] = &["node", "port"];
    const M: &[&str] = &["message"];
    match kind {
        Drop => (MNP, &["probability", "every"], &[]),
        Corrupt => (MNP, &["probability", "valid_checksum", "bits"], &[]),
        Delay => (
            MNP,
            &["delay_ms", "jitter_ms", "probability"],
            &["delay_ms"],
        ),
        Dlc => (M, &["dlc"], &["dlc"]),
        Freeze | Checksum => (M, &[], &[]),
        Duplicate => (MNP, &["count", "probability"], &[]),
        Reorder => (MNP, &["depth"], &[]),
        Silence => (NP, &[], &[]),
        BusOff => (NP, &["recovery"], &[]),
        Babble => (NP, &["id", "period_ms", "load_pct"], &["id"]),
        Counter => (M, &["mode"], &[]),
        SignalOverride => (&["signal"], &["value"], &["value"]),
        SensorOffset => (&["sensor"], &["value"], &["value"]),
        SensorStuck => (&["sensor"], &["value"], &[]),
        OverTemperature => (&["component"], &["temp_c"], &["temp_c"]),
        ContactorOpen | ContactorWelded => (&["component"], &[], &[]),
    }
}

fn check_rules(kind: &str) -> (&'static [&'static str], &'static [&'static str]) {
    match kind {
        "bms_current_limit" => (&["margin_a", "reaction_ms"], &[]),
        "safe_state_within" => (&["within_ms"], &["within_ms"]),
        "speed_trace" => (&["tolerance_kmh", "time_tolerance_s"], &[]),
        "signal_range" => (&["signal", "min", "max", "at_end"], &["signal"]),
        "soc_range" => (&["min", "max", "at_end"], &[]),
        "fuel_max" => (
            &[
                "max_l_per_100km",
                "soc_corrected",
                "fuel_to_battery_efficiency",
            ],
            &["max_l_per_100km"],
        ),
        "no_overruns" => (&["max"], &[]),
        "frame_rate" => (&["message", "min_hz", "max_hz"], &["message"]),
        "jerk_max" => (&["max_m_s3"], &["max_m_s3"]),
        _ => (&[], &[]),
    }
}

fn dbc_signal(c: &mut Ctx, net: &Network, v: &S<String>) -> Option<(String, String)> {
    let s = v.get_ref();
    let Some((m, sig)) = s.split_once('.') else {
        c.err(
            v.span(),
            format!("`{s}` is not a DBC signal name"),
            "write it as `Message.Signal`, e.g. `BMS_Limits.DischargeCurrentLimit`",
        );
        return None;
    };
    match net.message(m) {
        Err(_) => {
            let names: Vec<String> = net.messages().iter().map(|x| x.name.clone()).collect();
            c.err(
                v.span(),
                format!("unknown DBC message `{m}`"),
                hint_for(m, &names),
            );
            None
        }
        Ok(info) => match info.signal_info(sig) {
            Ok(_) => Some((m.to_string(), sig.to_string())),
            Err(_) => {
                let names: Vec<String> = info.signals.iter().map(|x| x.name.clone()).collect();
                c.err(
                    v.span(),
                    format!("message `{m}` has no signal `{sig}`"),
                    hint_for(sig, &names),
                );
                None
            }
        },
    }
}

fn dbc_message<'n>(
    c: &mut Ctx,
    net: &'n Network,
    v: &S<String>,
) -> Option<&'n io_adapters::dbc::MessageInfo> {
    match net.message(v.get_ref()) {
        Ok(m) => Some(m),
        Err(_) => {
            let names: Vec<String> = net.messages().iter().map(|x| x.name.clone()).collect();
            c.err(
                v.span(),
                format!("unknown DBC message `{}`", v.get_ref()),
                hint_for(v.get_ref(), &names),
            );
            None
        }
    }
}

fn fault(c: &mut Ctx, net: &Network, sf: &S<RawFault>) -> Option<Fault> {
    let f = sf.get_ref();
    let kinds: Vec<(&str, FaultKind)> = FaultKind::ALL.to_vec();
    let kind = c.choice("kind", &f.kind, &kinds)?;
    let win = window(c, f.at.as_ref(), f.from.as_ref(), f.to.as_ref(), sf.span());
    let (targets, params, required) = fault_rules(kind);
    let present = fault_keys(f);
    for (k, span) in &present {
        if !targets.contains(k) && !params.contains(k) {
            let takes: Vec<&str> = targets.iter().chain(params.iter()).copied().collect();
            c.err(
                span.clone(),
                format!("a `{}` fault does not take `{k}`", kind.name()),
                format!("it takes: {} (and at, from, to)", takes.join(", ")),
            );
        }
    }
    for r in required {
        if !present.iter().any(|(k, _)| k == r) {
            c.err(
                sf.span(),
                format!("this `{}` fault needs `{r}`", kind.name()),
                format!("add `{r} = ...`"),
            );
        }
    }
    let given: Vec<&(&str, Range<usize>)> = present
        .iter()
        .filter(|(k, _)| targets.contains(k))
        .collect();
    if given.len() != 1 {
        let at = given.get(1).map_or(sf.span(), |g| g.1.clone());
        c.err(
            at,
            format!(
                "a `{}` fault needs exactly one target, found {}",
                kind.name(),
                given.len()
            ),
            format!("give one of: {}", targets.join(", ")),
        );
        return None;
    }
    let mut target_pos = c.pos(&given[0].1);
    let target = match given[0].0 {
        "message" => {
            let m = dbc_message(c, net, f.message.as_ref()?)?;
            let needs = match kind {
                FaultKind::Counter => Some("RollingCounter"),
                FaultKind::Checksum => Some("Checksum"),
                _ => None,
            };
            if let Some(sig) = needs {
                if m.signal_info(sig).is_err() {
                    c.err(
                        f.message.as_ref()?.span(),
                        format!("message `{}` has no `{sig}` signal", m.name),
                        "counter and checksum faults need a protected message (HCU_*, BMS_*, MCU_Status)",
                    );
                }
            }
            if let Some(v) = f.valid_checksum.as_ref().filter(|v| *v.get_ref()) {
                if m.protection.is_none() {
                    c.err(
                        v.span(),
                        format!(
                            "message `{}` has no checksum to keep valid",
                            m.name
                        ),
                        "`valid_checksum` needs a protected message (HCU_*, BMS_Limits, BMS_State, MCU_Status); leave it out for others",
                    );
                }
            }
            FaultTarget::Message(m.name.clone())
        }
        "signal" => {
            let sv = f.signal.as_ref()?;
            let (message, signal) = dbc_signal(c, net, sv)?;
            let m = net.message(&message).ok()?;
            let info = m.signal_info(&signal).ok()?;
            if let Some(pr) = m.protection {
                if info.handle == pr.checksum || info.handle == pr.counter {
                    c.err(
                        sv.span(),
                        format!(
                            "a `signal_override` cannot set `{message}.{signal}`: the fault re-seals \
                             the frame as the sender would (counter kept, checksum recomputed), \
                             which overwrites it"
                        ),
                        "for a wrong checksum use kind = \"checksum\"; for a wrong rolling counter \
                         kind = \"counter\" (mode freeze, skip, reverse or random)",
                    );
                }
            }
            FaultTarget::Signal { message, signal }
        }
        "node" => {
            let n = f.node.as_ref()?;
            if !net.nodes().iter().any(|x| x == n.get_ref()) {
                c.err(
                    n.span(),
                    format!("unknown DBC node `{}`", n.get_ref()),
                    hint_for(n.get_ref(), net.nodes()),
                );
            }
            FaultTarget::Node(n.get_ref().clone())
        }
        "port" => {
            let p = f.port.as_ref()?;
            target_pos = c.pos(&p.span());
            let ok = !p.get_ref().is_empty()
                && p.get_ref()
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || "_-.".contains(ch));
            if !ok {
                c.err(
                    p.span(),
                    format!("`{}` is not a port name", p.get_ref()),
                    "a bench port name such as `can0`",
                );
            }
            FaultTarget::Port(p.get_ref().clone())
        }
        "sensor" => FaultTarget::Sensor(c.choice(
            "sensor",
            f.sensor.as_ref()?,
            &[
                ("pack_current", Sensor::PackCurrent),
                ("pack_temp", Sensor::PackTemp),
            ],
        )?),
        _ => {
            let components: &[(&str, Component)] = if kind.is_contactor() {
                &[("main_contactor", Component::MainContactor)]
            } else {
                &[("motor", Component::Motor), ("battery", Component::Battery)]
            };
            FaultTarget::Component(c.choice("component", f.component.as_ref()?, components)?)
        }
    };
    let int = |c: &mut Ctx, key: &str, v: &Option<S<i64>>, lo: i64, hi: i64| -> Option<i64> {
        let v = v.as_ref()?;
        let x = *v.get_ref();
        if !(lo..=hi).contains(&x) {
            c.err(
                v.span(),
                format!("`{key}` = {x} is outside {lo} ..= {hi}"),
                format!("give an integer between {lo} and {hi}"),
            );
        }
        Some(x)
    };
    for (a, b) in [("probability", "every"), ("period_ms", "load_pct")] {
        let span = |k: &str| {
            present
                .iter()
                .find(|(x, _)| *x == k)
                .map(|(_, s)| s.clone())
        };
        if let (Some(_), Some(second)) = (span(a), span(b)) {
            c.err(
                second,
                format!("`{a}` and `{b}` both given"),
                format!("give one of them: `{a}` or `{b}`"),
            );
        }
    }
    let probability = f
        .probability
        .as_ref()
        .map(|p| c.ranged("probability", p, 0.0, 1.0));
    let jitter_ms = f
        .jitter_ms
        .as_ref()
        .map(|p| c.ranged("jitter_ms", p, 0.0, 60_000.0));
    let load_pct = f
        .load_pct
        .as_ref()
        .map(|p| c.ranged("load_pct", p, 0.1, 100.0));
    let delay_ms = f
        .delay_ms
        .as_ref()
        .map(|p| c.ranged("delay_ms", p, 0.001, 60_000.0));
    let period_ms = f
        .period_ms
        .as_ref()
        .map(|p| c.ranged("period_ms", p, 0.1, 60_000.0));
    let temp_c = f
        .temp_c
        .as_ref()
        .map(|p| c.ranged("temp_c", p, -40.0, 300.0));
    let dlc = int(c, "dlc", &f.dlc, 0, 8).map(|x| x.clamp(0, 8) as u8);
    let count = int(c, "count", &f.count, 1, 100).map(|x| x.clamp(1, 100) as u32);
    let depth = int(c, "depth", &f.depth, 2, 64).map(|x| x.clamp(2, 64) as u32);
    let id = int(c, "id", &f.id, 0, 0x7FF).map(|x| x.clamp(0, 0x7FF) as u32);
    let every = int(c, "every", &f.every, 1, 1_000_000).map(|x| x.clamp(1, 1_000_000) as u32);
    let bits = int(c, "bits", &f.bits, 1, 64).map(|x| x.clamp(1, 64) as u32);
    let mode = f.mode.as_ref().and_then(|m| {
        c.choice(
            "mode",
            m,
            &[
                ("freeze", "freeze"),
                ("skip", "skip"),
                ("reverse", "reverse"),
                ("random", "random"),
            ],
        )
        .map(str::to_string)
    });
    if let (FaultKind::Corrupt, Some(n), Some(v)) = (kind, bits, f.bits.as_ref()) {
        let keep_valid = f.valid_checksum.as_ref().is_some_and(|v| *v.get_ref());
        corrupt_bits_fit(c, net, &target, n, keep_valid, v.span());
    }
    let value = f.value.as_ref().and_then(|v| match &target {
        FaultTarget::Signal { message, signal } => {
            let info = net.message(message).ok()?.signal_info(signal).ok()?;
            override_value(c, message, info, v)
        }
        _ => number_value(c, kind, v),
    });
    Some(Fault {
        kind,
        window: win,
        target,
        probability,
        delay_ms,
        dlc,
        count,
        depth,
        id,
        period_ms,
        mode,
        value,
        temp_c,
        every,
        jitter_ms,
        valid_checksum: f.valid_checksum.as_ref().map(|v| *v.get_ref()),
        bits,
        load_pct,
        recovery: f.recovery.as_ref().map(|v| *v.get_ref()),
        pos: c.pos(&sf.span()),
        target_pos,
    })
}

/// A fault's `value` that must be a number (a sensor fault's).
fn number_value(c: &mut Ctx, kind: FaultKind, v: &S<RawValue>) -> Option<f64> {
    match v.get_ref() {
        RawValue::Number(x) => Some(c.finite_at("value", *x, v.span())),
        RawValue::Name(n) => {
            c.err(
                v.span(),
                format!(
                    "`value` = \"{n}\": a `{}` fault's value is a number",
                    kind.name()
                ),
                "give it without quotes; value names are for a `signal_override` of a signal with a DBC value table",
            );
            None
        }
    }
}

/// The physical value a `signal_override` puts on the wire: one the sender could send. Inside
/// the DBC range; on a signal with a value table (`VAL_`) one of its values, by number or by
/// name; otherwise on the signal's grid (`raw * factor + offset`, raw an integer): the codec
/// would round anything else to a value the file did not ask for (2.5 on `ContactorState`
/// became 3, "Welded").
fn override_value(
    c: &mut Ctx,
    message: &str,
    info: &io_adapters::dbc::SignalInfo,
    v: &S<RawValue>,
) -> Option<f64> {
    let signal = format!("{message}.{}", info.name);
    let physical = |raw: i64| raw as f64 * info.factor + info.offset;
    let decimals = grid_decimals(info);
    let show = |x: f64| format!("{x:.decimals$}");
    let table = || -> String {
        info.value_table
            .iter()
            .map(|e| format!("{} \"{}\"", show(physical(e.raw)), e.name))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let x = match v.get_ref() {
        RawValue::Name(n) => {
            if info.value_table.is_empty() {
                c.err(
                    v.span(),
                    format!("`value` = \"{n}\": `{signal}` has no value table (VAL_) to name a value in"),
                    format!(
                        "give a number between {} and {}{}",
                        info.min_physical,
                        info.max_physical,
                        if info.unit.is_empty() {
                            String::new()
                        } else {
                            format!(" {}", info.unit)
                        }
                    ),
                );
                return None;
            }
            match info.value_of(n) {
                Some(raw) => return Some(physical(raw)),
                None => {
                    let names: Vec<String> =
                        info.value_table.iter().map(|e| e.name.clone()).collect();
                    c.err(
                        v.span(),
                        format!(
                            "`value` = \"{n}\" is not a value of `{signal}`; its DBC value table: {}",
                            table()
                        ),
                        hint_for(n, &names),
                    );
                    return None;
                }
            }
        }
        RawValue::Number(x) => c.finite_at("value", *x, v.span()),
    };
    if !x.is_finite() {
        return Some(x);
    }
    let raw = (x - info.offset) / info.factor;
    let near = raw.round();
    let on_grid = (raw - near).abs() <= 1e-6;
    if !info.value_table.is_empty() {
        let known = on_grid && info.value_table.iter().any(|e| e.raw as f64 == near);
        if !known {
            c.err(
                v.span(),
                format!(
                    "`value` = {x} is not a value of `{signal}`; its DBC value table: {}",
                    table()
                ),
                "give one of these numbers, or its name in quotes (`value = \"NAME\"`): the sender sends no other",
            );
        }
        return Some(x);
    }
    let (lo, hi) = (info.min_physical, info.max_physical);
    if hi > lo && !(lo..=hi).contains(&x) {
        c.ranged_at("value", x, v.span(), lo, hi);
        return Some(x);
    }
    if !on_grid {
        let below = physical(raw.floor() as i64);
        let above = physical(raw.ceil() as i64);
        c.err(
            v.span(),
            format!(
                "`value` = {x} is not a value `{signal}` can carry: the nearest are {} and {}",
                show(below),
                show(above)
            ),
            format!(
                "the frame carries an integer raw value, physical = raw * {} + {}; give one of the two",
                info.factor, info.offset
            ),
        );
    }
    Some(x)
}

/// The decimals that show every value on a signal's grid exactly (factor 0.1: 1, 0.01: 2).
fn grid_decimals(info: &io_adapters::dbc::SignalInfo) -> usize {
    let exact = |x: f64, d: i32| {
        let s = x * 10f64.powi(d);
        (s - s.round()).abs() < 1e-6
    };
    (0..=9)
        .find(|&d| exact(info.factor, d) && exact(info.offset, d))
        .unwrap_or(9) as usize
}

/// The payload bits `corrupt` may flip in frames of `m`: all of its DBC length, or with
/// `valid_checksum` on a protected message only those it can re-seal (bytes 0..6 without the
/// rolling counter: 52 of 64), as the fault engine chooses them.
fn corruptible_bits(m: &io_adapters::dbc::MessageInfo, keep_valid: bool) -> u32 {
    let len_bits = u32::from(m.dlc().min(8)) * 8;
    match m.protection.filter(|_| keep_valid) {
        Some(pr) => crate::faults::resealable_bits(m.id(), pr)
            .count_ones()
            .min(len_bits),
        None => len_bits,
    }
}

/// `corrupt`'s `bits` are distinct bits of one frame: more than the target's frames have would
/// flip every bit there is, a different fault from the one asked for. A node's frames are held
/// to its shortest message. (A port's frames come from external devices, whose lengths the DBC
/// does not fix: at run time such a frame has all its bits flipped when it has fewer.)
fn corrupt_bits_fit(
    c: &mut Ctx,
    net: &Network,
    target: &FaultTarget,
    bits: u32,
    keep_valid: bool,
    span: Range<usize>,
) {
    let fewest = net
        .messages()
        .iter()
        .filter(|m| match target {
            FaultTarget::Message(name) => m.name == *name,
            FaultTarget::Node(node) => m.sender == *node,
            _ => false,
        })
        .map(|m| (corruptible_bits(m, keep_valid), m))
        .min_by_key(|(n, _)| *n);
    let Some((have, m)) = fewest else { return };
    if bits > have {
        let which = match target {
            FaultTarget::Node(node) => format!("`{node}`'s shortest frame, `{}`,", m.name),
            _ => format!("`{}`", m.name),
        };
        let what = if keep_valid && m.protection.is_some() {
            "bits it can flip and still re-seal"
        } else {
            "payload bits"
        };
        c.err(
            span,
            format!(
                "`bits` = {bits} is more than the {have} {what} {which} has ({} bytes)",
                m.dlc()
            ),
            format!("give `bits` between 1 and {have}"),
        );
    }
}

fn plant_or_dbc(c: &mut Ctx, net: &Network, v: &S<String>) -> Option<SignalRef> {
    let s = v.get_ref();
    if let Some(i) = plant_signal(s) {
        return Some(SignalRef::Plant(i));
    }
    if s.contains('.') {
        let (message, signal) = dbc_signal(c, net, v)?;
        return Some(SignalRef::Dbc { message, signal });
    }
    if let Some((_, new)) = RENAMED_SIGNALS.iter().find(|(old, _)| *old == s) {
        c.err(
            v.span(),
            format!("signal `{s}` was renamed"),
            format!("use `{new}` (the name `telemetry.csv` and `bench log` give it too)"),
        );
        return None;
    }
    let names: Vec<String> = PLANT_SIGNALS.iter().map(|p| p.name.to_string()).collect();
    c.err(
        v.span(),
        format!("unknown signal `{s}`"),
        format!(
            "{}; or a DBC signal as `Message.Signal`",
            hint_for(s, &names)
        ),
    );
    None
}

fn check(c: &mut Ctx, net: &Network, sc: &S<RawCheck>, has_cycle: bool) -> Option<Check> {
    let r = sc.get_ref();
    let kinds: Vec<String> = CheckSpec::KINDS.iter().map(|k| k.to_string()).collect();
    let kind = r.kind.get_ref().as_str();
    if !CheckSpec::KINDS.contains(&kind) {
        c.err(
            r.kind.span(),
            format!("unknown check kind `{kind}`"),
            hint_for(kind, &kinds),
        );
        return None;
    }
    let win = window(c, None, r.from.as_ref(), r.to.as_ref(), sc.span());
    // Checks of a whole-run figure: a window was accepted and ignored before stop 22's review.
    // `fuel_max`: the run's fuel (SOC-corrected by the run's net battery energy) over the run's
    // distance; `no_overruns`: the clock's overrun count at the run's end.
    let whole_run = match kind {
        "fuel_max" => Some("the whole run's fuel over the whole run's distance"),
        "no_overruns" => Some("the overruns the clock counted over the whole run"),
        _ => None,
    };
    if let Some(figure) = whole_run {
        for v in [&r.from, &r.to].into_iter().flatten() {
            c.err(
                v.span(),
                format!("a `{kind}` check takes no window: it judges {figure}"),
                "remove `from`/`to`; to judge part of a drive, make a scenario of that part",
            );
        }
    }
    let (allowed, required) = check_rules(kind);
    let present = check_keys(r);
    for (k, span) in &present {
        if !allowed.contains(k) {
            c.err(
                span.clone(),
                format!("a `{kind}` check does not take `{k}`"),
                format!(
                    "it takes: {} (and name, kind, from, to)",
                    allowed.join(", ")
                ),
            );
        }
    }
    for req in required {
        if !present.iter().any(|(k, _)| k == req) {
            c.err(
                sc.span(),
                format!("this `{kind}` check needs `{req}`"),
                format!("add `{req} = ...`"),
            );
        }
    }
    let positive = |c: &mut Ctx, key: &str, v: &Option<S<f64>>, default: f64| -> f64 {
        v.as_ref().map_or(default, |x| c.ranged(key, x, 1e-9, 1e9))
    };
    let min_max = |c: &mut Ctx| {
        let (min, max) = (
            r.min.as_ref().map(|v| c.finite("min", v)),
            r.max.as_ref().map(|v| c.finite("max", v)),
        );
        if min.is_none() && max.is_none() {
            c.err(
                sc.span(),
                format!("this `{kind}` check needs `min`, `max` or both"),
                "add `min = ...` and/or `max = ...`",
            );
        }
        if let (Some(a), Some(b), Some(bs)) = (min, max, &r.max) {
            if b < a {
                c.err(
                    bs.span(),
                    format!("`max` = {b} is below `min` = {a}"),
                    "swap them",
                );
            }
        }
        (min, max)
    };
    let spec = match kind {
        "bms_current_limit" => CheckSpec::BmsCurrentLimit {
            margin_a: r
                .margin_a
                .as_ref()
                .map_or(0.0, |x| c.ranged("margin_a", x, 0.0, 1000.0)),
            reaction_ms: r
                .reaction_ms
                .as_ref()
                .map_or(0.0, |x| c.ranged("reaction_ms", x, 0.0, 5000.0)),
        },
        "safe_state_within" => CheckSpec::SafeStateWithin {
            within_ms: positive(c, "within_ms", &r.within_ms, 100.0),
        },
        "speed_trace" => {
            if !has_cycle {
                c.err(
                    r.kind.span(),
                    "a `speed_trace` check needs a cycle to compare with",
                    "drive a named cycle (`cycle = ...`) or a CSV cycle (`csv = ...`)",
                );
            }
            CheckSpec::SpeedTrace {
                tolerance_kmh: positive(c, "tolerance_kmh", &r.tolerance_kmh, 2.0),
                time_tolerance_s: r
                    .time_tolerance_s
                    .as_ref()
                    .map_or(1.0, |x| c.ranged("time_tolerance_s", x, 0.0, 5.0)),
            }
        }
        "signal_range" => {
            let (min, max) = min_max(c);
            let signal = plant_or_dbc(c, net, r.signal.as_ref()?)?;
            CheckSpec::SignalRange { signal, min, max }
        }
        "soc_range" => {
            let (min, max) = min_max(c);
            for v in [&r.min, &r.max].into_iter().flatten() {
                if v.get_ref().is_finite() {
                    c.ranged("min/max", v, 0.0, 1.0);
                }
            }
            CheckSpec::SocRange { min, max }
        }
        "fuel_max" => CheckSpec::FuelMax {
            max_l_per_100km: positive(c, "max_l_per_100km", &r.max_l_per_100km, 1.0),
            soc_corrected: r.soc_corrected.as_ref().is_none_or(|b| *b.get_ref()),
            fuel_to_battery_efficiency: r
                .fuel_to_battery_efficiency
                .as_ref()
                .map_or(SCENARIO_FUEL_TO_BATTERY_EFFICIENCY, |x| {
                    c.ranged("fuel_to_battery_efficiency", x, 0.05, 1.0)
                }),
        },
        "no_overruns" => CheckSpec::NoOverruns {
            max: r
                .max
                .as_ref()
                .map_or(0.0, |x| c.ranged("max", x, 0.0, 1e12)),
        },
        "frame_rate" => {
            let m = dbc_message(c, net, r.message.as_ref()?)?.name.clone();
            let (min_hz, max_hz) = (
                r.min_hz.as_ref().map(|v| c.ranged("min_hz", v, 0.0, 1e5)),
                r.max_hz.as_ref().map(|v| c.ranged("max_hz", v, 0.0, 1e5)),
            );
            if min_hz.is_none() && max_hz.is_none() {
                c.err(
                    sc.span(),
                    "this `frame_rate` check needs `min_hz`, `max_hz` or both",
                    "add `min_hz = ...`",
                );
            }
            if let (Some(a), Some(b), Some(bs)) = (min_hz, max_hz, &r.max_hz) {
                if b < a {
                    c.err(
                        bs.span(),
                        format!("`max_hz` = {b} is below `min_hz` = {a}"),
                        "swap them",
                    );
                }
            }
            CheckSpec::FrameRate {
                message: m,
                min_hz,
                max_hz,
            }
        }
        _ => CheckSpec::JerkMax {
            max_m_s3: positive(c, "max_m_s3", &r.max_m_s3, 1.0),
        },
    };
    Some(Check {
        name: r.name.get_ref().clone(),
        spec,
        window: win,
        at_end: r.at_end.as_ref().is_some_and(|b| *b.get_ref()),
        pos: c.pos(&sc.span()),
    })
}

fn drive(c: &mut Ctx, raw: &S<super::raw::RawDrive>, dir: &Path) -> Option<Drive> {
    let d = raw.get_ref();
    let sources = usize::from(d.cycle.is_some())
        + usize::from(d.csv.is_some())
        + usize::from(!d.segment.is_empty());
    if sources != 1 {
        c.err(
            raw.span(),
            format!(
                "[drive] needs exactly one of `cycle`, `csv`, `[[drive.segment]]`; found {sources}"
            ),
            "e.g. `cycle = \"nedc_100\"`",
        );
        return None;
    }
    let grade = d.grade.as_ref().and_then(|g| {
        let over = match &g.get_ref().over {
            None => GradeOver::Distance,
            Some(o) => c.choice(
                "over",
                o,
                &[("distance", GradeOver::Distance), ("time", GradeOver::Time)],
            )?,
        };
        let pts = g.get_ref().points.get_ref();
        if pts.is_empty() {
            c.err(
                g.get_ref().points.span(),
                "`points` is empty",
                "give [[x, grade_pct], ...]",
            );
            return None;
        }
        if let Some((i, p)) = pts.iter().enumerate().find(|(_, p)| p.len() != 2) {
            c.err(
                g.get_ref().points.span(),
                format!(
                    "grade point {} has {} number(s); each point is [x, grade_pct]",
                    i + 1,
                    p.len()
                ),
                "give [[x, grade_pct], ...]",
            );
            return None;
        }
        if pts.iter().any(|p| !p[0].is_finite()) {
            c.err(
                g.get_ref().points.span(),
                "a grade breakpoint's x is not a finite number",
                "give x in m (or s with `over = \"time\"`); `nan` and `inf` are not values here",
            );
        } else if pts.windows(2).any(|w| w[1][0] <= w[0][0]) {
            c.err(
                g.get_ref().points.span(),
                "grade breakpoints must increase in x",
                "sort the points by time or distance",
            );
        }
        if pts.iter().any(|p| !(-60.0..=60.0).contains(&p[1])) {
            c.err(
                g.get_ref().points.span(),
                "a grade is outside -60 ..= 60 %",
                "grades are percent",
            );
        }
        Some(Grade {
            over,
            x: pts.iter().map(|p| p[0]).collect(),
            grade_pct: pts.iter().map(|p| p[1]).collect(),
        })
    });
    let mut key_off_pos = None;
    let (name, kind) = if let Some(n) = &d.cycle {
        let names: Vec<String> = NAMED_CYCLES.iter().map(|s| s.to_string()).collect();
        match DriveCycle::named(n.get_ref()) {
            Some(cy) => (n.get_ref().clone(), DriveKind::Cycle(cy)),
            None => {
                c.err(
                    n.span(),
                    format!("unknown cycle `{}`", n.get_ref()),
                    hint_for(n.get_ref(), &names),
                );
                return None;
            }
        }
    } else if let Some(p) = &d.csv {
        let path = dir.join(p.get_ref());
        let shown = path.display().to_string();
        match std::fs::read_to_string(&path) {
            Err(e) => {
                c.err(
                    p.span(),
                    format!("cannot read the cycle `{shown}`: {e}"),
                    "the path is relative to the scenario file",
                );
                return None;
            }
            Ok(text) => match parse_csv_cycle(&shown, p.get_ref(), &text) {
                Ok(cy) => (p.get_ref().clone(), DriveKind::Cycle(cy)),
                Err(e) => {
                    c.errors.push(e);
                    return None;
                }
            },
        }
    } else {
        let mut segs = Vec::new();
        for s in &d.segment {
            let r = s.get_ref();
            let kinds = [
                ("full_accelerator", 0),
                ("hold", 1),
                ("brake", 2),
                ("idle", 3),
                ("key_off", 4),
            ];
            let Some(k) = c.choice("kind", &r.kind, &kinds) else {
                continue;
            };
            let allowed: &[&str] = match k {
                0 => &["until_kmh", "duration_s"],
                1 => &["speed_kmh", "duration_s"],
                2 => &["decel_m_s2"],
                _ => &["duration_s"],
            };
            for (key, v) in [
                ("until_kmh", &r.until_kmh),
                ("speed_kmh", &r.speed_kmh),
                ("duration_s", &r.duration_s),
                ("decel_m_s2", &r.decel_m_s2),
            ] {
                if let Some(v) = v {
                    if !allowed.contains(&key) {
                        c.err(
                            v.span(),
                            format!("a `{}` segment does not take `{key}`", r.kind.get_ref()),
                            format!("it takes: {}", allowed.join(", ")),
                        );
                    }
                }
            }
            let dur = r
                .duration_s
                .as_ref()
                .map(|v| c.ranged("duration_s", v, 0.001, 1e6));
            let need = |c: &mut Ctx, key: &str, v: Option<f64>| {
                if v.is_none() {
                    c.err(
                        s.span(),
                        format!("a `{}` segment needs `{key}`", r.kind.get_ref()),
                        format!("add `{key} = ...`"),
                    );
                }
                v.unwrap_or(1.0)
            };
            segs.push(match k {
                0 => {
                    let until = r
                        .until_kmh
                        .as_ref()
                        .map(|v| kmh_to_m_s(c.ranged("until_kmh", v, 0.1, 300.0)));
                    if until.is_none() && dur.is_none() {
                        c.err(
                            s.span(),
                            "a `full_accelerator` segment needs `until_kmh`, `duration_s` or both",
                            "add `until_kmh = 60`",
                        );
                    }
                    Segment::FullAccelerator {
                        until_m_s: until,
                        duration_s: dur,
                    }
                }
                1 => {
                    let v = r
                        .speed_kmh
                        .as_ref()
                        .map(|v| kmh_to_m_s(c.ranged("speed_kmh", v, 0.0, 300.0)));
                    Segment::Hold {
                        speed_m_s: need(c, "speed_kmh", v),
                        duration_s: need(c, "duration_s", dur),
                    }
                }
                2 => Segment::Brake {
                    decel_m_s2: r
                        .decel_m_s2
                        .as_ref()
                        .map_or(1.5, |v| c.ranged("decel_m_s2", v, 0.1, 10.0)),
                },
                3 => Segment::Idle {
                    duration_s: need(c, "duration_s", dur),
                },
                _ => {
                    key_off_pos.get_or_insert(c.pos(&s.span()));
                    Segment::KeyOff {
                        duration_s: need(c, "duration_s", dur),
                    }
                }
            });
        }
        ("segments".to_string(), DriveKind::Segments(segs))
    };
    Some(Drive {
        name,
        kind,
        grade,
        key_off_pos,
    })
}

/// `vehicle` and `powertrain`: the embedded hybrid (default) or conventional minibus, or a
/// parameter file of the powertrain `powertrain` names (default hybrid).
fn vehicle(
    c: &mut Ctx,
    raw: &RawScenario,
    dir: &Path,
) -> (
    VehicleSource,
    Powertrain,
    HybridParams,
    Option<ConventionalParams>,
) {
    const NAMES_HINT: &str = "`minibus_hybrid` (the default), `minibus_conventional`, or a \
                              parameter file relative to the scenario";
    let powertrain = raw.powertrain.as_ref().and_then(|p| {
        c.choice(
            "powertrain",
            p,
            &[
                ("hybrid", Powertrain::Hybrid),
                ("conventional", Powertrain::Conventional),
            ],
        )
    });
    let embedded = |c: &mut Ctx, implied: Powertrain, name: &str| {
        if let (Some(given), Some(p)) = (powertrain, raw.powertrain.as_ref()) {
            if given != implied {
                c.err(
                    p.span(),
                    format!("`powertrain` contradicts `vehicle = \"{name}\"`"),
                    "leave `powertrain` out with an embedded vehicle (it is implied); it says what a parameter file describes",
                );
            }
        }
    };
    let hybrid = HybridParams::minibus;
    match &raw.vehicle {
        None if powertrain == Some(Powertrain::Conventional) => (
            VehicleSource::MinibusConventional,
            Powertrain::Conventional,
            hybrid(),
            Some(ConventionalParams::minibus()),
        ),
        None => (VehicleSource::Minibus, Powertrain::Hybrid, hybrid(), None),
        Some(v) if v.get_ref() == "minibus_hybrid" => {
            embedded(c, Powertrain::Hybrid, "minibus_hybrid");
            (VehicleSource::Minibus, Powertrain::Hybrid, hybrid(), None)
        }
        Some(v) if v.get_ref() == "minibus_conventional" => {
            embedded(c, Powertrain::Conventional, "minibus_conventional");
            (
                VehicleSource::MinibusConventional,
                Powertrain::Conventional,
                hybrid(),
                Some(ConventionalParams::minibus()),
            )
        }
        Some(v) => {
            let path = dir.join(v.get_ref());
            let shown = path.display().to_string();
            let conventional = powertrain == Some(Powertrain::Conventional);
            let read =
                std::fs::read_to_string(&path).map_err(|e| format!("cannot read `{shown}`: {e}"));
            let parsed = read.and_then(|t| {
                if conventional {
                    ConventionalParams::from_toml(&shown, &t)
                        .map(|p| (hybrid(), Some(p)))
                        .map_err(|e| e.to_string())
                } else {
                    HybridParams::from_toml(&shown, &t)
                        .map(|p| (p, None))
                        .map_err(|e| e.to_string())
                }
            });
            match parsed {
                Ok((h, conv)) => (
                    VehicleSource::File(path),
                    if conventional {
                        Powertrain::Conventional
                    } else {
                        Powertrain::Hybrid
                    },
                    h,
                    conv,
                ),
                Err(e) => {
                    let hint = if conventional {
                        "a conventional parameter file (as plant-rt/params/minibus_conventional.toml)".to_string()
                    } else {
                        format!("{NAMES_HINT}; a conventional parameter file needs `powertrain = \"conventional\"`")
                    };
                    c.err(v.span(), format!("vehicle parameters: {e}"), hint);
                    (VehicleSource::Minibus, Powertrain::Hybrid, hybrid(), None)
                }
            }
        }
    }
}

/// The conventional minibus has no battery, so `fuel_max` has no SOC correction to make: it is
/// turned off, so that the limit and the message do not claim one ("SOC-corrected at 0.21").
fn no_soc_correction(checks: &mut [Check]) {
    for ch in checks {
        if let CheckSpec::FuelMax { soc_corrected, .. } = &mut ch.spec {
            *soc_corrected = false;
        }
    }
}

/// What the conventional minibus cannot run: it has no motor, no battery and no CAN nodes.
fn conventional_limits(c: &mut Ctx, end: &End, end_pos: Pos, faults: &[Fault], checks: &[Check]) {
    const WHY: &str = "the conventional minibus has no motor, no battery and no CAN nodes \
                       (docs/scenarios.md, \"Vehicle\")";
    for f in faults {
        let what = if f.kind.is_can() {
            Some("CAN faults need the hybrid's CAN loop (HCU, MCU, BMS, ECU and PLANT nodes)")
        } else if f.kind.is_sensor() {
            Some("pack sensor faults need the hybrid's battery")
        } else if f.kind == FaultKind::OverTemperature {
            Some("over_temperature heats the hybrid's motor or pack")
        } else if f.kind.is_contactor() {
            Some("contactor faults need the hybrid's main contactor")
        } else {
            None
        };
        if let Some(what) = what {
            c.err_at(
                f.pos,
                format!(
                    "fault `{}` cannot run on the conventional minibus: {what}",
                    f.kind.name()
                ),
                WHY,
            );
        }
    }
    if let Some(cond) = end.condition {
        let name = PLANT_SIGNALS[cond.signal].name;
        if HYBRID_ONLY_SIGNALS.contains(&name) {
            c.err_at(
                end_pos,
                format!("end condition on `{name}`, a hybrid signal, on the conventional minibus"),
                WHY,
            );
        }
    }
    for ch in checks {
        let what = match &ch.spec {
            s if s.needs_can() => Some("it reads the CAN bus".to_string()),
            CheckSpec::BmsCurrentLimit { .. } => Some("it needs a battery and a BMS".into()),
            CheckSpec::SocRange { .. } => Some("it needs a battery".into()),
            CheckSpec::SignalRange {
                signal: SignalRef::Plant(i),
                ..
            } if HYBRID_ONLY_SIGNALS.contains(&PLANT_SIGNALS[*i].name) => {
                Some(format!("`{}` is a hybrid signal", PLANT_SIGNALS[*i].name))
            }
            _ => None,
        };
        if let Some(what) = what {
            c.err_at(
                ch.pos,
                format!(
                    "check `{}` ({}) cannot run on the conventional minibus: {what}",
                    ch.name,
                    ch.spec.kind()
                ),
                WHY,
            );
        }
    }
}

pub(super) fn parse(file: &str, text: &str, dir: &Path) -> Result<Scenario, ScenarioErrors> {
    let raw: RawScenario =
        toml::from_str(text).map_err(|e| ScenarioErrors(vec![serde_error(file, text, &e)]))?;
    let mut c = Ctx {
        file,
        text,
        errors: Vec::new(),
    };
    let net = Network::minibus().expect("the embedded DBC loads");
    let name = raw.name.get_ref().clone();
    if name.is_empty()
        || !name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || "_-".contains(ch))
    {
        c.err(
            raw.name.span(),
            format!("name `{name}` is not usable as a folder name"),
            "use letters, digits, `_` and `-`",
        );
    } else if name.len() > MAX_NAME_LEN {
        c.err(
            raw.name.span(),
            format!(
                "name is {} characters long, more than {MAX_NAME_LEN}",
                name.len()
            ),
            "the name is the run's folder name; shorten it (the description can say more)",
        );
    }
    let (vehicle, powertrain, params, conventional) = vehicle(&mut c, &raw, dir);
    let clock = raw
        .clock
        .as_ref()
        .and_then(|v| {
            c.choice(
                "clock",
                v,
                &[("lockstep", Clock::Lockstep), ("realtime", Clock::Realtime)],
            )
        })
        .unwrap_or(Clock::Lockstep);
    let clock_pos = raw.clock.as_ref().map_or(Pos::START, |v| c.pos(&v.span()));
    let modes = [
        ("emulated", DeviceMode::Emulated),
        ("external", DeviceMode::External),
    ];
    let mut devices = Devices {
        hcu: DeviceMode::Emulated,
        mcu: DeviceMode::Emulated,
        bms: DeviceMode::Emulated,
        ecu: DeviceMode::Emulated,
    };
    let mut devices_pos = Pos::START;
    if let Some(d) = &raw.devices {
        devices_pos = c.pos(&d.span());
        let r = d.get_ref();
        for (slot, v) in [
            (&mut devices.hcu, &r.hcu),
            (&mut devices.mcu, &r.mcu),
            (&mut devices.bms, &r.bms),
            (&mut devices.ecu, &r.ecu),
        ] {
            if let Some(v) = v {
                if let Some(m) = c.choice("device", v, &modes) {
                    *slot = m;
                }
            }
        }
        // External devices are judged against the clock the run uses (the file's, or
        // `--realtime` / a request's clock, applied after parsing): `runner::refusals_for`.
    }
    let initial = {
        let i = raw.initial.as_ref();
        let get = |c: &mut Ctx, key: &str, v: Option<&S<f64>>, lo: f64, hi: f64, d: f64| {
            v.map_or(d, |v| c.ranged(key, v, lo, hi))
        };
        Initial {
            soc: get(
                &mut c,
                "soc",
                i.and_then(|i| i.soc.as_ref()),
                0.0,
                1.0,
                0.65,
            ),
            battery_temp_c: get(
                &mut c,
                "battery_temp_c",
                i.and_then(|i| i.battery_temp_c.as_ref()),
                -40.0,
                80.0,
                25.0,
            ),
            ambient_c: get(
                &mut c,
                "ambient_c",
                i.and_then(|i| i.ambient_c.as_ref()),
                -40.0,
                60.0,
                25.0,
            ),
        }
    };
    let end = match &raw.end {
        None => End {
            time_s: None,
            condition: None,
        },
        Some(e) => {
            let r = e.get_ref();
            let time_s = r
                .time_s
                .as_ref()
                .map(|v| c.ranged("time_s", v, 0.001, MAX_RUN_S));
            let condition = match &r.signal {
                None => {
                    for v in [&r.above, &r.below].into_iter().flatten() {
                        c.err(
                            v.span(),
                            "`above`/`below` without `signal`",
                            "add `signal = \"vehicle_speed_kmh\"`",
                        );
                    }
                    None
                }
                Some(s) => {
                    let names: Vec<String> =
                        PLANT_SIGNALS.iter().map(|p| p.name.to_string()).collect();
                    match plant_signal(s.get_ref()) {
                        None => {
                            c.err(
                                s.span(),
                                format!("unknown signal `{}`", s.get_ref()),
                                hint_for(s.get_ref(), &names),
                            );
                            None
                        }
                        Some(i) => {
                            let (above, below) = (
                                r.above.as_ref().map(|v| c.finite("above", v)),
                                r.below.as_ref().map(|v| c.finite("below", v)),
                            );
                            if above.is_none() && below.is_none() {
                                c.err(
                                    s.span(),
                                    "an end condition needs `above` or `below`",
                                    "e.g. `above = 60`",
                                );
                            }
                            Some(EndCondition {
                                signal: i,
                                above,
                                below,
                                pos: c.pos(&s.span()),
                            })
                        }
                    }
                }
            };
            End { time_s, condition }
        }
    };
    let drive = drive(&mut c, &raw.drive, dir);
    let has_cycle = drive.as_ref().is_some_and(|d| d.cycle().is_some());
    let telemetry_period_ms = raw
        .output
        .as_ref()
        .and_then(|o| o.telemetry_period_ms.as_ref())
        .map_or(100, |v| {
            let x = *v.get_ref();
            if x == 0 || x > 60_000 {
                c.err(
                    v.span(),
                    format!("`telemetry_period_ms` = {x} is outside 1 ..= 60000"),
                    "100 gives 10 rows a second",
                );
            }
            x.max(1)
        });
    let faults: Vec<Fault> = raw
        .fault
        .iter()
        .filter_map(|f| fault(&mut c, &net, f))
        .collect();
    let mut checks: Vec<Check> = Vec::new();
    for rc in &raw.check {
        if let Some(ch) = check(&mut c, &net, rc, has_cycle) {
            if checks.iter().any(|x| x.name == ch.name) {
                c.err(
                    rc.get_ref().name.span(),
                    format!("a second check named `{}`", ch.name),
                    "check names must be unique (they name the JUnit test cases)",
                );
            }
            checks.push(ch);
        }
    }
    if powertrain == Powertrain::Conventional {
        let end_pos = raw.end.as_ref().map_or(Pos::START, |e| c.pos(&e.span()));
        conventional_limits(&mut c, &end, end_pos, &faults, &checks);
        no_soc_correction(&mut checks);
        if let Some(pos) = drive.as_ref().and_then(|d| d.key_off_pos) {
            c.err_at(
                pos,
                "a `key_off` segment cannot run on the conventional minibus: its loop has no \
                 devices for the ignition to switch off",
                "use the hybrid minibus (the CAN loop's HCU, MCU, ECU and BMS)",
            );
        }
    }
    let Some(drive) = drive else {
        return Err(ScenarioErrors(c.errors));
    };
    let scenario = Scenario {
        file: file.to_string(),
        name,
        description: raw
            .description
            .as_ref()
            .map(|d| d.get_ref().clone())
            .unwrap_or_default(),
        vehicle,
        powertrain,
        params,
        conventional,
        clock,
        seed: raw.seed.as_ref().map_or(0, |s| *s.get_ref()),
        devices,
        devices_pos,
        clock_pos,
        initial,
        end,
        drive,
        telemetry_period_ms,
        faults,
        checks,
    };
    faults_start_within_run(&mut c, &raw.fault, scenario.max_duration_s());
    match scenario.max_duration_s() {
        None => c.err(
            raw.drive.span(),
            "the run has no time bound (a `full_accelerator` segment with only `until_kmh`)",
            "add `[end] time_s = ...` or `duration_s` to the segment",
        ),
        Some(max_s) => run_length(&mut c, &raw, max_s, scenario.telemetry_period_ms),
    }
    if c.errors.is_empty() {
        Ok(scenario)
    } else {
        Err(ScenarioErrors(c.errors))
    }
}
