//! Overrun policies: what the real-time clock does when a tick could not start before the next
//! deadline.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// What the real-time executive does when a tick misses its window, i.e. could not start before
/// the next tick's deadline (an *overrun*). Lockstep runs never overrun.
///
/// Parsed from and printed as `skip`, `catch-up` or `halt-after=N`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Drop the ticks whose window has passed and run the current one: tick numbers stay tied to
    /// wall time, the dropped ticks are never run (counted in `ticks_skipped`). The default.
    #[default]
    Skip,
    /// Run every missed tick, back to back, until the executive is on time again: no tick is
    /// lost, but tick numbers lag wall time meanwhile.
    CatchUp,
    /// Behave like [`OverrunPolicy::Skip`] until more than `N` overruns have happened in the run,
    /// then stop with [`ExecError::OverrunLimit`](super::ExecError::OverrunLimit) naming the tick
    /// (Simulink Real-Time's "overload limit"). `HaltAfter(0)` halts on the first overrun.
    HaltAfter(u64),
}

impl fmt::Display for OverrunPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OverrunPolicy::Skip => f.write_str("skip"),
            OverrunPolicy::CatchUp => f.write_str("catch-up"),
            OverrunPolicy::HaltAfter(n) => write!(f, "halt-after={n}"),
        }
    }
}

/// The error of parsing an [`OverrunPolicy`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParsePolicyError {
    /// Not a policy name.
    #[error("unknown overrun policy `{0}`: expected `skip`, `catch-up` or `halt-after=N`")]
    Unknown(String),
    /// `halt-after` with a count that is not a whole number >= 0.
    #[error(
        "overrun policy `{0}`: N in `halt-after=N` must be a whole number >= 0 (e.g. `halt-after=0` halts on the first overrun)"
    )]
    BadCount(String),
}

impl FromStr for OverrunPolicy {
    type Err = ParsePolicyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        match t {
            "skip" => return Ok(OverrunPolicy::Skip),
            "catch-up" | "catchup" | "catch_up" => return Ok(OverrunPolicy::CatchUp),
            _ => {}
        }
        let Some(rest) = t.strip_prefix("halt-after") else {
            return Err(ParsePolicyError::Unknown(s.to_owned()));
        };
        let n = rest.trim_start_matches(['=', ':', ' ']);
        // `halt-afterx` is no policy; `halt-after=-1`, `halt-after=x`, `halt-after` lack a count.
        if !(rest.is_empty() || rest.starts_with(['=', ':', ' '])) {
            return Err(ParsePolicyError::Unknown(s.to_owned()));
        }
        n.parse::<u64>()
            .map(OverrunPolicy::HaltAfter)
            .map_err(|_| ParsePolicyError::BadCount(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_each_policy() {
        for (text, policy) in [
            ("skip", OverrunPolicy::Skip),
            ("catch-up", OverrunPolicy::CatchUp),
            ("halt-after=3", OverrunPolicy::HaltAfter(3)),
        ] {
            assert_eq!(text.parse::<OverrunPolicy>().unwrap(), policy);
            assert_eq!(policy.to_string(), text);
        }
        assert_eq!(
            "halt-after 0".parse::<OverrunPolicy>().unwrap(),
            OverrunPolicy::HaltAfter(0)
        );
        assert!("halt-after=x".parse::<OverrunPolicy>().is_err());
        assert!("sometimes".parse::<OverrunPolicy>().is_err());
    }

    #[test]
    fn a_bad_halt_after_count_says_what_n_must_be() {
        for text in [
            "halt-after=-1",
            "halt-after=x",
            "halt-after=1.5",
            "halt-after",
        ] {
            let e = text.parse::<OverrunPolicy>().unwrap_err();
            assert_eq!(e, ParsePolicyError::BadCount(text.to_owned()));
            assert!(e.to_string().contains("must be a whole number >= 0"), "{e}");
        }
        for text in ["sometimes", "halt-afterwards"] {
            let e = text.parse::<OverrunPolicy>().unwrap_err();
            assert_eq!(e, ParsePolicyError::Unknown(text.to_owned()));
            assert!(e.to_string().starts_with("unknown overrun policy"), "{e}");
        }
    }
}
