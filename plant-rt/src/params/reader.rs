//! Reading parameter files: every value is looked up by its key, range-checked, and every
//! error names the file, the line and column, the key and the allowed range.
//!
//! Keys that no model reads are reported before any other error (a typo that replaces a
//! required key, `mass_kgs` for `mass_kg` or `[batery]` for `[battery]`, is then reported as
//! the typo with a did-you-mean rather than as the key it replaced going missing).

use std::collections::{BTreeSet, HashMap};
use std::fmt;
use std::ops::RangeInclusive;

use thiserror::Error;

/// A position in a text file (a parameter file, a scenario, a sweep), 1-based; the column
/// counts characters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
pub struct Pos {
    /// Line, from 1.
    pub line: usize,
    /// Column (characters), from 1.
    pub column: usize,
}

impl Pos {
    /// The start of the file: where errors that belong to no key present in the file point.
    pub const START: Pos = Pos { line: 1, column: 1 };

    /// The position of byte `offset` in `text`.
    pub fn of(text: &str, offset: usize) -> Pos {
        let mut offset = offset.min(text.len());
        while !text.is_char_boundary(offset) {
            offset -= 1;
        }
        let before = &text[..offset];
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        Pos {
            line: before.matches('\n').count() + 1,
            column: before[line_start..].chars().count() + 1,
        }
    }
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.column)
    }
}

/// What was wrong with a parameter file. `pos` is where: the offending value or key, or for a
/// missing key the header of its section (1:1 when the section is absent too).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ParamError {
    /// The text is not valid TOML.
    #[error("{file}:{pos}: not valid TOML: {message}")]
    Syntax {
        file: String,
        pos: Pos,
        message: String,
    },
    /// A required key is absent.
    #[error("{file}:{pos}: missing key `{key}` (allowed range {range})")]
    Missing {
        file: String,
        pos: Pos,
        key: String,
        range: String,
    },
    /// A key has the wrong type.
    #[error("{file}:{pos}: key `{key}` must be {expected}")]
    WrongType {
        file: String,
        pos: Pos,
        key: String,
        expected: String,
    },
    /// A value lies outside its physical range.
    #[error("{file}:{pos}: key `{key}` = {value} is outside the allowed range {range}")]
    OutOfRange {
        file: String,
        pos: Pos,
        key: String,
        value: String,
        range: String,
    },
    /// A key that no model reads (often a typo), or a section no model reads (`key` is then
    /// the section's name).
    #[error("{file}:{pos}: unknown key `{key}`{hint}")]
    Unknown {
        file: String,
        pos: Pos,
        key: String,
        hint: String,
    },
    /// Values that are each in range but do not fit together.
    #[error("{file}: {message}")]
    Inconsistent { file: String, message: String },
}

impl ParamError {
    /// Where in the file the error is (none for values that do not fit together).
    pub fn pos(&self) -> Option<Pos> {
        match self {
            ParamError::Syntax { pos, .. }
            | ParamError::Missing { pos, .. }
            | ParamError::WrongType { pos, .. }
            | ParamError::OutOfRange { pos, .. }
            | ParamError::Unknown { pos, .. } => Some(*pos),
            ParamError::Inconsistent { .. } => None,
        }
    }
}

fn range_text(range: &RangeInclusive<f64>) -> String {
    format!("{} ..= {}", range.start(), range.end())
}

/// Byte offsets of a key present in the file: the key itself and its value.
#[derive(Clone, Copy, Debug)]
struct Span {
    key: usize,
    value: usize,
}

/// Where every section, key and array element of `text` is, by its dotted name
/// (`vehicle`, `vehicle.mass_kg`, `gearbox.ratios[1]`). Empty if `toml` cannot parse it.
fn spans(text: &str) -> HashMap<String, Span> {
    let mut out = HashMap::new();
    let Ok(root) = toml::de::DeTable::parse(text) else {
        return out;
    };
    for (section, value) in root.get_ref() {
        let name = section.get_ref().to_string();
        out.insert(
            name.clone(),
            Span {
                key: section.span().start,
                value: value.span().start,
            },
        );
        let Some(table) = value.get_ref().as_table() else {
            continue;
        };
        for (key, value) in table {
            let full = format!("{name}.{}", key.get_ref());
            if let Some(items) = value.get_ref().as_array() {
                for (i, item) in items.iter().enumerate() {
                    let start = item.span().start;
                    let span = Span {
                        key: start,
                        value: start,
                    };
                    out.insert(format!("{full}[{i}]"), span);
                }
            }
            out.insert(
                full,
                Span {
                    key: key.span().start,
                    value: value.span().start,
                },
            );
        }
    }
    out
}

/// Walks a parsed TOML document, remembering which keys were read so that unknown keys can be
/// reported at the end.
pub struct ParamReader {
    file: String,
    text: String,
    root: toml::Table,
    spans: HashMap<String, Span>,
    read: BTreeSet<String>,
}

impl ParamReader {
    /// Parse `text`; `file` is only used in error messages.
    pub fn parse(file: &str, text: &str) -> Result<Self, ParamError> {
        let root: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ParamError::Syntax {
                file: file.to_string(),
                pos: e.span().map_or(Pos::START, |s| Pos::of(text, s.start)),
                message: e.message().trim().replace('\n', " "),
            })?;
        Ok(ParamReader {
            file: file.to_string(),
            text: text.to_string(),
            root,
            spans: spans(text),
            read: BTreeSet::new(),
        })
    }

    /// The keys that reading the (valid) `text` with `read` looks up: every key a model reads.
    pub fn keys_read_by<T>(
        text: &str,
        read: impl FnOnce(&mut ParamReader) -> Result<T, ParamError>,
    ) -> BTreeSet<String> {
        let Ok(mut r) = ParamReader::parse("", text) else {
            return BTreeSet::new();
        };
        let _ = read(&mut r);
        r.read
    }

    /// Where the value of `full` (`section.key` or `section.key[i]`) starts, if it is present.
    fn value_pos(&self, full: &str) -> Pos {
        self.spans
            .get(full)
            .map_or(Pos::START, |s| Pos::of(&self.text, s.value))
    }

    /// Where the name `full` (a section or `section.key`) starts, if it is present.
    fn key_pos(&self, full: &str) -> Pos {
        self.spans
            .get(full)
            .map_or(Pos::START, |s| Pos::of(&self.text, s.key))
    }

    fn missing(&self, section: &str, key: &str, range: String) -> ParamError {
        ParamError::Missing {
            file: self.file.clone(),
            pos: self.key_pos(section),
            key: format!("{section}.{key}"),
            range,
        }
    }

    fn lookup(&mut self, section: &str, key: &str) -> Option<&toml::Value> {
        self.read.insert(format!("{section}.{key}"));
        self.root.get(section)?.as_table()?.get(key)
    }

    fn number(value: &toml::Value) -> Option<f64> {
        match value {
            toml::Value::Float(f) => Some(*f),
            toml::Value::Integer(i) => Some(*i as f64),
            _ => None,
        }
    }

    /// A required number within `range`.
    pub fn f64(
        &mut self,
        section: &str,
        key: &str,
        range: RangeInclusive<f64>,
    ) -> Result<f64, ParamError> {
        let full = format!("{section}.{key}");
        let Some(value) = self.lookup(section, key) else {
            return Err(self.missing(section, key, range_text(&range)));
        };
        let Some(x) = Self::number(value) else {
            return Err(ParamError::WrongType {
                file: self.file.clone(),
                pos: self.value_pos(&full),
                key: full,
                expected: format!("a number in {}", range_text(&range)),
            });
        };
        if !x.is_finite() || !range.contains(&x) {
            return Err(ParamError::OutOfRange {
                file: self.file.clone(),
                pos: self.value_pos(&full),
                key: full,
                value: x.to_string(),
                range: range_text(&range),
            });
        }
        Ok(x)
    }

    /// A required whole number within `range`.
    pub fn count(
        &mut self,
        section: &str,
        key: &str,
        range: RangeInclusive<f64>,
    ) -> Result<u32, ParamError> {
        let x = self.f64(section, key, range)?;
        if x.fract() != 0.0 {
            let full = format!("{section}.{key}");
            return Err(ParamError::WrongType {
                file: self.file.clone(),
                pos: self.value_pos(&full),
                key: full,
                expected: "a whole number".to_string(),
            });
        }
        Ok(x as u32)
    }

    /// A required array of numbers, each within `range`, with a length in `len`.
    pub fn f64_array(
        &mut self,
        section: &str,
        key: &str,
        len: RangeInclusive<usize>,
        range: RangeInclusive<f64>,
    ) -> Result<Vec<f64>, ParamError> {
        let full = format!("{section}.{key}");
        let expected = format!(
            "an array of {} to {} numbers, each in {}",
            len.start(),
            len.end(),
            range_text(&range)
        );
        let Some(value) = self.lookup(section, key) else {
            return Err(self.missing(section, key, expected));
        };
        let array = match value.as_array() {
            Some(a) if len.contains(&a.len()) => a.clone(),
            _ => {
                return Err(ParamError::WrongType {
                    file: self.file.clone(),
                    pos: self.value_pos(&full),
                    key: full,
                    expected,
                })
            }
        };
        let mut out = Vec::with_capacity(array.len());
        for (i, item) in array.iter().enumerate() {
            let element = format!("{full}[{i}]");
            let Some(x) = Self::number(item) else {
                return Err(ParamError::WrongType {
                    file: self.file.clone(),
                    pos: self.value_pos(&element),
                    key: element,
                    expected: format!("a number in {}", range_text(&range)),
                });
            };
            if !x.is_finite() || !range.contains(&x) {
                return Err(ParamError::OutOfRange {
                    file: self.file.clone(),
                    pos: self.value_pos(&element),
                    key: element,
                    value: x.to_string(),
                    range: range_text(&range),
                });
            }
            out.push(x);
        }
        Ok(out)
    }

    /// An error for values that do not fit together.
    pub fn inconsistent(&self, message: impl Into<String>) -> ParamError {
        ParamError::Inconsistent {
            file: self.file.clone(),
            message: message.into(),
        }
    }

    /// Ends reading: `read` is what reading the file gave. A key (or section) in the file that
    /// no model reads is reported first, the earliest in the file, with the closest known key:
    /// it is often a typo that replaced a required key, which `read` then reports missing.
    /// `known` lists every key the models read (see [`ParamReader::keys_read_by`]); it is only
    /// needed when `read` failed, since reading stopped before looking up the remaining keys.
    /// `other` lists the keys of the other powertrain's files and a note on them (a
    /// conventional file read as a hybrid one); it is only needed when a key is unknown.
    pub fn finish<T>(
        self,
        read: Result<T, ParamError>,
        known: impl FnOnce() -> BTreeSet<String>,
        other: impl FnOnce() -> (BTreeSet<String>, &'static str),
    ) -> Result<T, ParamError> {
        let known = if read.is_ok() {
            self.read.clone()
        } else {
            let mut k = known();
            k.extend(self.read.iter().cloned());
            k
        };
        match self.first_unknown(&known, other) {
            Some(e) => Err(e),
            None => read,
        }
    }

    /// The unknown key that comes first in the file, if any.
    fn first_unknown(
        &self,
        known: &BTreeSet<String>,
        other: impl FnOnce() -> (BTreeSet<String>, &'static str),
    ) -> Option<ParamError> {
        let sections = |keys: &BTreeSet<String>| -> BTreeSet<String> {
            keys.iter()
                .filter_map(|k| k.split_once('.').map(|(s, _)| s.to_string()))
                .collect()
        };
        let known_sections = sections(known);
        let mut unknown: Vec<(Pos, String, bool)> = Vec::new();
        for (section, value) in &self.root {
            let Some(table) = value.as_table() else {
                unknown.push((self.key_pos(section), section.clone(), false));
                continue;
            };
            if !known_sections.contains(section) && !table.is_empty() {
                unknown.push((self.key_pos(section), section.clone(), true));
                continue;
            }
            for key in table.keys() {
                let full = format!("{section}.{key}");
                if !known.contains(&full) {
                    unknown.push((self.key_pos(&full), full, false));
                }
            }
        }
        let (pos, key, is_section) = unknown.into_iter().min_by_key(|(pos, _, _)| *pos)?;
        let (other_keys, note) = other();
        let hint = if is_section {
            if sections(&other_keys).contains(&key) {
                format!(" ({note})")
            } else {
                match closest(&key, &known_sections) {
                    Some(s) => format!(" (did you mean section `[{s}]`?)"),
                    None => format!(" (no model reads a `[{key}]` section)"),
                }
            }
        } else if !key.contains('.') {
            " (top-level keys must be [sections])".to_string()
        } else if other_keys.contains(&key) {
            format!(" ({note})")
        } else {
            closest(&key, known)
                .map(|k| format!(" (did you mean `{k}`?)"))
                .unwrap_or_default()
        };
        Some(ParamError::Unknown {
            file: self.file.clone(),
            pos,
            key,
            hint,
        })
    }
}

/// The known key closest to `key`: the first that contains it when a few do
/// ([`part_of_few`]), else the one with the smallest edit distance, if that is close.
pub fn closest<'a>(key: &str, known: impl IntoIterator<Item = &'a String>) -> Option<&'a str> {
    let known: Vec<&'a str> = known.into_iter().map(String::as_str).collect();
    part_of_few(key, &known).or_else(|| {
        known
            .iter()
            .map(|k| (edit_distance(key, k), *k))
            .filter(|(d, k)| *d <= 3.max(k.len() / 4))
            .min_by_key(|(d, _)| *d)
            .map(|(_, k)| k)
    })
}

/// At most this many names containing the given one make it a hint (more, as for `_`, say
/// nothing about which was meant).
const PART_OF_FEW_MAX: usize = 5;

/// The first of `names` (in their order) that contains `part`, when 1 to [`PART_OF_FEW_MAX`]
/// do: `speed` -> `vehicle_speed_kmh`, where edit distance alone would say `gear`. Part of
/// every "did you mean" hint of the workspace, beside [`edit_distance`].
pub fn part_of_few<'a>(part: &str, names: &[&'a str]) -> Option<&'a str> {
    if part.is_empty() {
        return None;
    }
    let mut within = names.iter().filter(|n| n.contains(part));
    let first = within.next()?;
    (within.count() < PART_OF_FEW_MAX).then_some(*first)
}

/// Levenshtein distance between `a` and `b`, over characters (case-sensitive): the one measure
/// of "did you mean" hints in the workspace (parameter keys, scenario keys, DBC names, server
/// signals).
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}
