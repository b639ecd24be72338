//! Weld-source jobs: the programs a weld source stores, and the rule that picks one for a
//! wire feed (REFERENCE.md §6). A material's feed-rate jobs lie in 10 ipm steps from its
//! offset, `job = offset + round(feed_ipm / 10)`: ER70S-6 (offset 300) at 100 ipm is job 310.
//! This is the rule's one home: the planner, the INFORM, RAPID and FANUC emitters and the
//! virtual weld source all use it, with the offsets of `materials.toml`.

use serde::{Deserialize, Serialize};

/// The feed step between neighbouring feed-rate jobs (ipm).
pub const FEED_STEP_IPM: f64 = 10.0;

/// A weld-source job number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct WeldJob(pub u32);

impl WeldJob {
    /// The feed-rate job for `feed_ipm` among those from `offset`; `None` for a feed that is
    /// not a finite number of at least 0 ipm, or a job past `u32::MAX`.
    pub fn for_feed(offset: u32, feed_ipm: f64) -> Option<WeldJob> {
        if !(feed_ipm.is_finite() && feed_ipm >= 0.0) {
            return None;
        }
        let steps = (feed_ipm / FEED_STEP_IPM).round();
        if steps > f64::from(u32::MAX - offset) {
            return None;
        }
        // Integral, at least 0 and in range by the checks above.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        Some(WeldJob(offset + steps as u32))
    }

    /// The wire feed (ipm) this job sets among the feed-rate jobs from `offset`; `None` for a
    /// job below the offset.
    pub fn feed_ipm(self, offset: u32) -> Option<f64> {
        self.0.checked_sub(offset).map(|steps| f64::from(steps) * FEED_STEP_IPM)
    }
}

impl std::fmt::Display for WeldJob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// REFERENCE.md §6's examples, the rounding to the nearest step, and the inverse.
    #[test]
    fn feed_rate_jobs_round_to_the_nearest_ten_ipm_and_back() {
        assert_eq!(WeldJob::for_feed(300, 100.0), Some(WeldJob(310)));
        assert_eq!(WeldJob::for_feed(200, 110.0), Some(WeldJob(211)));
        assert_eq!(WeldJob::for_feed(200, 114.9), Some(WeldJob(211)));
        assert_eq!(WeldJob::for_feed(200, 115.0), Some(WeldJob(212)));
        assert_eq!(WeldJob::for_feed(400, 0.0), Some(WeldJob(400)));
        for bad in [-1.0, f64::NAN, f64::INFINITY, 1e12] {
            assert_eq!(WeldJob::for_feed(300, bad), None, "{bad}");
        }
        assert_eq!(WeldJob(310).feed_ipm(300), Some(100.0));
        assert_eq!(WeldJob(299).feed_ipm(300), None);
        for feed in [50.0, 110.0, 400.0] {
            let job = WeldJob::for_feed(200, feed).unwrap();
            assert_eq!(job.feed_ipm(200), Some(feed));
        }
    }
}
