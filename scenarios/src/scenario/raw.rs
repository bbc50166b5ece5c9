//! The scenario file as serde reads it: every key optional where the file may leave it out,
//! every value wrapped in [`Spanned`] where validation may need to point at it.
//! `deny_unknown_fields` everywhere, so a typo is an error with its position.

use serde::Deserialize;
use toml::Spanned;

/// A spanned value.
pub type S<T> = Spanned<T>;

/// The top level of a scenario file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenario {
    pub name: S<String>,
    #[serde(default)]
    pub description: Option<S<String>>,
    #[serde(default)]
    pub vehicle: Option<S<String>>,
    #[serde(default)]
    pub powertrain: Option<S<String>>,
    #[serde(default)]
    pub clock: Option<S<String>>,
    #[serde(default)]
    pub seed: Option<S<u64>>,
    #[serde(default)]
    pub devices: Option<S<RawDevices>>,
    #[serde(default)]
    pub initial: Option<RawInitial>,
    #[serde(default)]
    pub end: Option<S<RawEnd>>,
    pub drive: S<RawDrive>,
    #[serde(default)]
    pub output: Option<RawOutput>,
    #[serde(default)]
    pub fault: Vec<S<RawFault>>,
    #[serde(default)]
    pub check: Vec<S<RawCheck>>,
}

/// `[devices]`: each `"emulated"` (default) or `"external"`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDevices {
    #[serde(default)]
    pub hcu: Option<S<String>>,
    #[serde(default)]
    pub mcu: Option<S<String>>,
    #[serde(default)]
    pub bms: Option<S<String>>,
    #[serde(default)]
    pub ecu: Option<S<String>>,
}

/// `[initial]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawInitial {
    #[serde(default)]
    pub soc: Option<S<f64>>,
    #[serde(default)]
    pub battery_temp_c: Option<S<f64>>,
    #[serde(default)]
    pub ambient_c: Option<S<f64>>,
}

/// `[end]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawEnd {
    #[serde(default)]
    pub time_s: Option<S<f64>>,
    #[serde(default)]
    pub signal: Option<S<String>>,
    #[serde(default)]
    pub above: Option<S<f64>>,
    #[serde(default)]
    pub below: Option<S<f64>>,
}

/// `[drive]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDrive {
    #[serde(default)]
    pub cycle: Option<S<String>>,
    #[serde(default)]
    pub csv: Option<S<String>>,
    #[serde(default)]
    pub segment: Vec<S<RawSegment>>,
    #[serde(default)]
    pub grade: Option<S<RawGrade>>,
}

/// `[[drive.segment]]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSegment {
    pub kind: S<String>,
    #[serde(default)]
    pub until_kmh: Option<S<f64>>,
    #[serde(default)]
    pub speed_kmh: Option<S<f64>>,
    #[serde(default)]
    pub duration_s: Option<S<f64>>,
    #[serde(default)]
    pub decel_m_s2: Option<S<f64>>,
}

/// `[drive.grade]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawGrade {
    #[serde(default)]
    pub over: Option<S<String>>,
    /// `[x, grade_pct]` pairs; a list, not `[f64; 2]`, so that validation sees a third number
    /// (serde would drop it).
    pub points: S<Vec<Vec<f64>>>,
}

/// `[output]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawOutput {
    #[serde(default)]
    pub telemetry_period_ms: Option<S<u64>>,
}

/// `[[fault]]`: one struct for every kind; which keys a kind takes is checked in validation.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFault {
    pub kind: S<String>,
    #[serde(default)]
    pub at: Option<S<f64>>,
    #[serde(default)]
    pub from: Option<S<f64>>,
    #[serde(default)]
    pub to: Option<S<f64>>,
    // Targets.
    #[serde(default)]
    pub message: Option<S<String>>,
    #[serde(default)]
    pub signal: Option<S<String>>,
    #[serde(default)]
    pub node: Option<S<String>>,
    #[serde(default)]
    pub port: Option<S<String>>,
    #[serde(default)]
    pub sensor: Option<S<String>>,
    #[serde(default)]
    pub component: Option<S<String>>,
    // Parameters.
    #[serde(default)]
    pub probability: Option<S<f64>>,
    #[serde(default)]
    pub delay_ms: Option<S<f64>>,
    #[serde(default)]
    pub dlc: Option<S<i64>>,
    #[serde(default)]
    pub count: Option<S<i64>>,
    #[serde(default)]
    pub depth: Option<S<i64>>,
    #[serde(default)]
    pub id: Option<S<i64>>,
    #[serde(default)]
    pub period_ms: Option<S<f64>>,
    #[serde(default)]
    pub mode: Option<S<String>>,
    #[serde(default)]
    pub value: Option<S<RawValue>>,
    #[serde(default)]
    pub temp_c: Option<S<f64>>,
    #[serde(default)]
    pub every: Option<S<i64>>,
    #[serde(default)]
    pub jitter_ms: Option<S<f64>>,
    #[serde(default)]
    pub valid_checksum: Option<S<bool>>,
    #[serde(default)]
    pub bits: Option<S<i64>>,
    #[serde(default)]
    pub load_pct: Option<S<f64>>,
    #[serde(default)]
    pub recovery: Option<S<bool>>,
}

/// `[[check]]`: one struct for every kind, as for faults.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawCheck {
    pub name: S<String>,
    pub kind: S<String>,
    #[serde(default)]
    pub from: Option<S<f64>>,
    #[serde(default)]
    pub to: Option<S<f64>>,
    #[serde(default)]
    pub at_end: Option<S<bool>>,
    #[serde(default)]
    pub signal: Option<S<String>>,
    #[serde(default)]
    pub message: Option<S<String>>,
    #[serde(default)]
    pub min: Option<S<f64>>,
    #[serde(default)]
    pub max: Option<S<f64>>,
    #[serde(default)]
    pub margin_a: Option<S<f64>>,
    #[serde(default)]
    pub reaction_ms: Option<S<f64>>,
    #[serde(default)]
    pub within_ms: Option<S<f64>>,
    #[serde(default)]
    pub tolerance_kmh: Option<S<f64>>,
    #[serde(default)]
    pub time_tolerance_s: Option<S<f64>>,
    #[serde(default)]
    pub max_l_per_100km: Option<S<f64>>,
    #[serde(default)]
    pub soc_corrected: Option<S<bool>>,
    #[serde(default)]
    pub fuel_to_battery_efficiency: Option<S<f64>>,
    #[serde(default)]
    pub max_m_s3: Option<S<f64>>,
    #[serde(default)]
    pub min_hz: Option<S<f64>>,
    #[serde(default)]
    pub max_hz: Option<S<f64>>,
}

/// A fault's `value`: a number, or (for a `signal_override` of a signal with a DBC value table)
/// the name of one of its values in quotes, `value = "Open"`.
#[derive(Clone, Debug, PartialEq)]
pub enum RawValue {
    Number(f64),
    Name(String),
}

impl<'de> Deserialize<'de> for RawValue {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = RawValue;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number, or a value name in quotes")
            }
            fn visit_f64<E>(self, x: f64) -> Result<RawValue, E> {
                Ok(RawValue::Number(x))
            }
            fn visit_i64<E>(self, x: i64) -> Result<RawValue, E> {
                Ok(RawValue::Number(x as f64))
            }
            fn visit_u64<E>(self, x: u64) -> Result<RawValue, E> {
                Ok(RawValue::Number(x as f64))
            }
            fn visit_str<E>(self, x: &str) -> Result<RawValue, E> {
                Ok(RawValue::Name(x.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}
