//! Run ids: `YYYYMMDDTHHMMSSZ-<part>-<material>-<short random>`, validated wherever one is
//! parsed, because a run id becomes a directory name (no separators, no `..`).

use crate::time::{Timestamp, utc_compact};
use crate::{Error, Result};

/// A validated run id.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub struct RunId(String);

fn valid_word(s: &str) -> bool {
    !s.is_empty()
        && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.' || b == b'-')
}

impl RunId {
    /// A new id for a run of `part` in `material` started at `t`; `suffix` is a short random
    /// tag (hex) that the caller draws (schemas reads no entropy or clock).
    pub fn new(t: Timestamp, part: &str, material: &str, suffix: u32) -> Result<Self> {
        let clean = |s: &str| -> String {
            let s: String = s
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || c == '_' || c == '.' || c == '-' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            s.replace("..", "_")
        };
        RunId::parse(&format!(
            "{}-{}-{}-{:04x}",
            utc_compact(t),
            clean(part),
            clean(material),
            suffix & 0xFFFF
        ))
    }

    /// Validates a run id.
    pub fn parse(s: &str) -> Result<Self> {
        let bad = |why: &str| {
            Error::Invalid(format!(
                "run id {s:?}: {why} (expected YYYYMMDDTHHMMSSZ-part-material-tag)"
            ))
        };
        if s.len() > 128 {
            return Err(bad("longer than 128 characters"));
        }
        let (stamp, rest) = s.split_at_checked(16).ok_or_else(|| bad("too short"))?;
        let b = stamp.as_bytes();
        let digits = |r: std::ops::Range<usize>| r.into_iter().all(|i| b[i].is_ascii_digit());
        if !(digits(0..8) && b[8] == b'T' && digits(9..15) && b[15] == b'Z') {
            return Err(bad("does not start with a UTC time"));
        }
        let rest = rest.strip_prefix('-').ok_or_else(|| bad("no part after the time"))?;
        if !valid_word(rest) || rest.contains("..") {
            return Err(bad(
                "only letters, digits, '_', '.', '-' may follow the time, and no '..'",
            ));
        }
        if rest.matches('-').count() < 2 {
            return Err(bad("needs part, material and tag"));
        }
        Ok(RunId(s.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for RunId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_and_parse() {
        let id =
            RunId::new(Timestamp(1_797_053_186_000_000_000), "blade", "ER70S-6", 0xBEEF).unwrap();
        assert_eq!(id.as_str(), "20261212T052626Z-blade-ER70S-6-beef");
        assert_eq!(RunId::parse(id.as_str()).unwrap(), id);
        let odd = RunId::new(Timestamp(0), "my part/../x", "ER4043", 1).unwrap();
        assert!(!odd.as_str().contains('/'), "{odd}");
    }

    #[test]
    fn refuses_paths() {
        for bad in [
            "",
            "../etc",
            "20261212T052626Z-a/b-c-d",
            "20261212T052626Z-..-c-d",
            "2026-12-12-blade-ER4043-aa",
            "20261212T052626Z-blade",
        ] {
            assert!(RunId::parse(bad).is_err(), "{bad}");
        }
    }
}
