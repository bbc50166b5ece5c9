//! Reading parameter files: every value is looked up by its key, range-checked, and every
//! error names the file, the key and the allowed range.

use std::collections::BTreeSet;
use std::ops::RangeInclusive;

use thiserror::Error;

/// What was wrong with a parameter file.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ParamError {
    /// The text is not valid TOML.
    #[error("{file}: not valid TOML: {message}")]
    Syntax { file: String, message: String },
    /// A required key is absent.
    #[error("{file}: missing key `{key}` (allowed range {range})")]
    Missing {
        file: String,
        key: String,
        range: String,
    },
    /// A key has the wrong type.
    #[error("{file}: key `{key}` must be {expected}")]
    WrongType {
        file: String,
        key: String,
        expected: String,
    },
    /// A value lies outside its physical range.
    #[error("{file}: key `{key}` = {value} is outside the allowed range {range}")]
    OutOfRange {
        file: String,
        key: String,
        value: String,
        range: String,
    },
    /// A key that no model reads (often a typo).
    #[error("{file}: unknown key `{key}`{hint}")]
    Unknown {
        file: String,
        key: String,
        hint: String,
    },
    /// Values that are each in range but do not fit together.
    #[error("{file}: {message}")]
    Inconsistent { file: String, message: String },
}

fn range_text(range: &RangeInclusive<f64>) -> String {
    format!("{} ..= {}", range.start(), range.end())
}

/// Walks a parsed TOML document, remembering which keys were read so that unknown keys can be
/// reported at the end.
pub struct ParamReader {
    file: String,
    root: toml::Table,
    read: BTreeSet<String>,
}

impl ParamReader {
    /// Parse `text`; `file` is only used in error messages.
    pub fn parse(file: &str, text: &str) -> Result<Self, ParamError> {
        let root: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ParamError::Syntax {
                file: file.to_string(),
                message: e.to_string().trim().replace('\n', " "),
            })?;
        Ok(ParamReader {
            file: file.to_string(),
            root,
            read: BTreeSet::new(),
        })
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
        let file = self.file.clone();
        let full = format!("{section}.{key}");
        let value = self
            .lookup(section, key)
            .ok_or_else(|| ParamError::Missing {
                file: file.clone(),
                key: full.clone(),
                range: range_text(&range),
            })?;
        let x = Self::number(value).ok_or_else(|| ParamError::WrongType {
            file: file.clone(),
            key: full.clone(),
            expected: format!("a number in {}", range_text(&range)),
        })?;
        if !x.is_finite() || !range.contains(&x) {
            return Err(ParamError::OutOfRange {
                file,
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
            return Err(ParamError::WrongType {
                file: self.file.clone(),
                key: format!("{section}.{key}"),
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
        let file = self.file.clone();
        let full = format!("{section}.{key}");
        let expected = format!(
            "an array of {} to {} numbers, each in {}",
            len.start(),
            len.end(),
            range_text(&range)
        );
        let value = self
            .lookup(section, key)
            .ok_or_else(|| ParamError::Missing {
                file: file.clone(),
                key: full.clone(),
                range: expected.clone(),
            })?;
        let array = value.as_array().ok_or_else(|| ParamError::WrongType {
            file: file.clone(),
            key: full.clone(),
            expected: expected.clone(),
        })?;
        if !len.contains(&array.len()) {
            return Err(ParamError::WrongType {
                file,
                key: full,
                expected,
            });
        }
        let mut out = Vec::with_capacity(array.len());
        for (i, item) in array.iter().enumerate() {
            let x = Self::number(item).ok_or_else(|| ParamError::WrongType {
                file: file.clone(),
                key: format!("{full}[{i}]"),
                expected: format!("a number in {}", range_text(&range)),
            })?;
            if !x.is_finite() || !range.contains(&x) {
                return Err(ParamError::OutOfRange {
                    file: file.clone(),
                    key: format!("{full}[{i}]"),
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

    /// Fails on the first key in the file that was never read, suggesting the closest known key.
    pub fn finish(self) -> Result<(), ParamError> {
        for (section, value) in &self.root {
            let Some(table) = value.as_table() else {
                return Err(ParamError::Unknown {
                    file: self.file.clone(),
                    key: section.clone(),
                    hint: " (top-level keys must be [sections])".to_string(),
                });
            };
            for key in table.keys() {
                let full = format!("{section}.{key}");
                if !self.read.contains(&full) {
                    let hint = closest(&full, &self.read)
                        .map(|k| format!(" (did you mean `{k}`?)"))
                        .unwrap_or_default();
                    return Err(ParamError::Unknown {
                        file: self.file.clone(),
                        key: full,
                        hint,
                    });
                }
            }
        }
        Ok(())
    }
}

/// The known key with the smallest edit distance to `key`, if it is close.
pub fn closest<'a>(key: &str, known: impl IntoIterator<Item = &'a String>) -> Option<&'a str> {
    known
        .into_iter()
        .map(|k| (edit_distance(key, k), k))
        .filter(|(d, k)| *d <= 3.max(k.len() / 4))
        .min_by_key(|(d, _)| *d)
        .map(|(_, k)| k.as_str())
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
