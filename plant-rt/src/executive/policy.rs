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
#[error("unknown overrun policy `{0}`: expected `skip`, `catch-up` or `halt-after=N`")]
pub struct ParsePolicyError(pub String);

impl FromStr for OverrunPolicy {
    type Err = ParsePolicyError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        match t {
            "skip" => return Ok(OverrunPolicy::Skip),
            "catch-up" | "catchup" | "catch_up" => return Ok(OverrunPolicy::CatchUp),
            _ => {}
        }
        let n = t
            .strip_prefix("halt-after")
            .map(|rest| rest.trim_start_matches(['=', ':', ' ']))
            .and_then(|n| n.parse::<u64>().ok());
        n.map(OverrunPolicy::HaltAfter)
            .ok_or_else(|| ParsePolicyError(s.to_owned()))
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
}
