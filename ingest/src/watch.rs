//! The recorder's watch on each sensor stream: a stream that stops delivering is reported
//! once when it has been silent for a few periods, and again, with the whole gap, when it
//! comes back. The recording of every other stream goes on meanwhile.

/// What a [`StreamWatch`] noticed.
#[derive(Debug, Clone, PartialEq)]
pub enum WatchEvent {
    /// Noticed at `at_s`: nothing arrived for `silent_s`; the last sample is stamped `last_s`
    /// (or the watch began then).
    Silent { topic: &'static str, last_s: f64, silent_s: f64, at_s: f64 },
    /// Samples again at `resumed_s`: the gap ran from `gap_start_s` (one period after the
    /// last sample) and about `missing` samples were never delivered.
    Resumed { topic: &'static str, gap_start_s: f64, resumed_s: f64, missing: u64 },
    /// The stream itself broke at `at_s` (cut mid-message, or not the sensor's schema):
    /// nothing more comes from it in this run; the other streams go on.
    Broken { topic: &'static str, at_s: f64, why: String },
}

/// Watches one stream of nominal rate `rate_hz`.
#[derive(Debug, Clone)]
pub struct StreamWatch {
    pub topic: &'static str,
    period_s: f64,
    limit_s: f64,
    last_s: f64,
    silent: bool,
    /// Extra silence allowed for the transport (rows that come in batches over a network).
    pub slack_s: f64,
    /// When rows last arrived (the recorder's clock), if the watch is told
    /// ([`StreamWatch::arrived`]): silence is then judged by arrivals, not by the rows' own
    /// stamps, so a device whose clock runs behind is not taken for a stopped one.
    last_arrival_s: Option<f64>,
}

impl StreamWatch {
    /// Silence beyond three periods, and at least 50 ms, counts as a stop.
    pub fn new(topic: &'static str, rate_hz: f64, start_s: f64) -> Self {
        let period_s = 1.0 / rate_hz.max(1e-9);
        StreamWatch {
            topic,
            period_s,
            limit_s: (3.0 * period_s).max(0.05),
            last_s: start_s,
            silent: false,
            slack_s: 0.0,
            last_arrival_s: None,
        }
    }

    /// A sample stamped `t_s` arrived.
    pub fn sample(&mut self, t_s: f64) -> Option<WatchEvent> {
        let event = self.silent.then(|| WatchEvent::Resumed {
            topic: self.topic,
            gap_start_s: self.last_s + self.period_s,
            resumed_s: t_s,
            missing: (((t_s - self.last_s) / self.period_s).round() as u64).saturating_sub(1),
        });
        self.silent = false;
        self.last_s = self.last_s.max(t_s);
        event
    }

    /// Rows arrived at `now_s` (the recorder's clock).
    pub fn arrived(&mut self, now_s: f64) {
        self.last_arrival_s = Some(now_s);
    }

    /// The time is `now_s`: reports the stream silent, once per gap.
    pub fn check(&mut self, now_s: f64) -> Option<WatchEvent> {
        let last = self.last_arrival_s.unwrap_or(self.last_s);
        if self.silent || now_s - last <= self.limit_s + self.slack_s {
            return None;
        }
        self.silent = true;
        Some(WatchEvent::Silent {
            topic: self.topic,
            last_s: self.last_s,
            silent_s: now_s - last,
            at_s: now_s,
        })
    }

    /// The stream broke at `now_s` (`why`): reported once, and never as silent after it.
    pub fn broken(&mut self, now_s: f64, why: String) -> WatchEvent {
        self.silent = true;
        WatchEvent::Broken { topic: self.topic, at_s: now_s, why }
    }

    /// Whether the stream is in a reported gap.
    pub fn is_silent(&self) -> bool {
        self.silent
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stream_that_stops_is_reported_once_and_its_gap_measured_when_it_resumes() {
        let mut w = StreamWatch::new("/mocap/markers", 240.0, 0.0);
        let period = 1.0 / 240.0;
        // 1 s of samples, then 0.5 s of nothing, then samples again; checked every 1 ms.
        let mut events = Vec::new();
        let mut next = period;
        for ms in 1..=2000 {
            let now = ms as f64 * 1e-3;
            while next <= now {
                if !(1.0..1.5).contains(&next) {
                    events.extend(w.sample(next));
                }
                next += period;
            }
            events.extend(w.check(now));
        }
        assert_eq!(events.len(), 2, "{events:?}");
        let WatchEvent::Silent { last_s, silent_s, .. } = events[0] else { panic!("{events:?}") };
        assert!((last_s - 1.0).abs() <= period, "{last_s}");
        // Reported within 50 ms (three periods are 12.5 ms, the floor is 50 ms) and a step.
        assert!(silent_s > 0.05 && silent_s <= 0.05 + 1e-3 + 1e-9, "{silent_s}");
        let WatchEvent::Resumed { gap_start_s, resumed_s, missing, .. } = events[1] else {
            panic!("{events:?}")
        };
        assert!((gap_start_s - 1.0).abs() <= period && (resumed_s - 1.5).abs() <= period);
        // 0.5 s at 240 Hz: 120 samples missing, give or take the edges.
        assert!((119..=121).contains(&missing), "{missing}");
        assert!(!w.is_silent());
    }

    #[test]
    fn a_steady_stream_is_never_reported() {
        let mut w = StreamWatch::new("/ir/frame", 30.0, 0.0);
        for k in 1..=300 {
            let t = k as f64 / 30.0;
            assert!(w.sample(t).is_none());
            assert!(w.check(t + 0.09).is_none());
        }
    }
}
