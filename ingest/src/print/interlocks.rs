//! The safety interlocks as a pure function of what the drivers know (DESIGN.md §4): joint
//! feedback silent, the weld state unknown while welding, a weld-source error while welding,
//! the torch off the planned path, an operator stop. The session acts on a trip: arc off over
//! Modbus, hold over HSES, then it records why.

use super::options::{FEEDBACK_SILENCE_LIMIT_S, PATH_DEVIATION_LIMIT_MM, WELD_UNKNOWN_LIMIT_S};

/// A sensor stream's batches are at most 20 ms of cell time apart: 50 ms late is a stop.
pub const STREAM_SLACK_S: f64 = 0.05;

/// The driver state the interlocks look at, all in cell time (s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriverState {
    pub now_s: f64,
    /// When the last feedback datagram arrived (or the job started, before the first).
    pub last_feedback_s: f64,
    /// Weld start is commanded.
    pub welding: bool,
    /// Since when the weld source has not answered (`None`: it answers).
    pub weld_unknown_since_s: Option<f64>,
    /// The error code the weld source reports (0: none).
    pub weld_error: u16,
    /// The largest distance of the torch from the planned path while welding, this layer (mm).
    pub deviation_mm: f64,
    /// The operator asked to stop.
    pub stop_requested: bool,
    /// The controller reports an alarm (its HSES status): it has stopped the job, and the
    /// host acts as on its own faults.
    pub controller_alarm: bool,
    /// Its code, when read.
    pub controller_alarm_code: Option<u32>,
}

/// The limits (defaults: the numbers).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub feedback_silence_s: f64,
    pub weld_unknown_s: f64,
    pub path_deviation_mm: f64,
    /// What a sensor stream may be late beyond its own silence limit (three periods, at least
    /// 50 ms) before it counts as stopped: rows come over a network in batches (s).
    pub stream_slack_s: f64,
}

/// The shortest host time a limit may stand for (s): a shared host cannot promise to
/// schedule a thread more tightly than this, so at speed s a limit of cell time is at least
/// `s x HOST_FLOOR_S` (at speed 1, real hardware, the limits are the configured ones).
/// 50 ms was too tight: two-process debug prints of an hour on 2 cores tripped on host
/// stalls of about 110 ms (feedback silent at 8x, the source's watchdog at 4x) with the
/// simulation's own longest step at 26 ms.
pub const HOST_FLOOR_S: f64 = 0.1;

/// The host time a sensor stream may be late on a fast clock (s): the stream watch is a
/// diagnostic, not an interlock, and under load (parallel tests beside a 20x two-process
/// print) a sensor's rows were seen 89 ms of host time late, none missing.
pub const STREAM_HOST_FLOOR_S: f64 = 0.15;

impl Limits {
    /// The limits on a cell whose clock runs at `speed` times real time.
    pub fn for_speed(speed: f64) -> Self {
        let d = Limits::default();
        let floor = HOST_FLOOR_S * speed.max(1.0);
        Limits {
            feedback_silence_s: d.feedback_silence_s.max(floor),
            weld_unknown_s: d.weld_unknown_s.max(2.0 * floor),
            path_deviation_mm: d.path_deviation_mm,
            // At speed 1 (real hardware) the sensors' own timing; faster, the host's.
            stream_slack_s: if speed > 1.0 {
                d.stream_slack_s.max(STREAM_HOST_FLOOR_S * speed)
            } else {
                d.stream_slack_s
            },
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            feedback_silence_s: FEEDBACK_SILENCE_LIMIT_S,
            weld_unknown_s: WELD_UNKNOWN_LIMIT_S,
            path_deviation_mm: PATH_DEVIATION_LIMIT_MM,
            stream_slack_s: STREAM_SLACK_S,
        }
    }
}

/// Why the interlock tripped.
#[derive(Debug, Clone, PartialEq)]
pub struct Trip {
    /// A short cause (`joint feedback silent`, ...).
    pub cause: &'static str,
    /// The sentence recorded as the fault.
    pub why: String,
}

/// The first interlock that trips, in order of severity, or none.
pub fn check(s: &DriverState, limits: &Limits) -> Option<Trip> {
    let silent_s = s.now_s - s.last_feedback_s;
    if silent_s > limits.feedback_silence_s {
        return Some(Trip {
            cause: "joint feedback silent",
            why: format!(
                "joint feedback silent for {:.0} ms (limit {:.0} ms): arc off, robot held",
                silent_s * 1e3,
                limits.feedback_silence_s * 1e3
            ),
        });
    }
    if s.welding && s.weld_error != 0 {
        return Some(Trip {
            cause: "weld source error",
            why: format!(
                "the weld source reports error {} while welding: arc off, robot held",
                s.weld_error
            ),
        });
    }
    if let Some(since) = s.weld_unknown_since_s
        && s.welding
        && s.now_s - since > limits.weld_unknown_s
    {
        return Some(Trip {
            cause: "weld state unknown",
            why: format!(
                "weld state unknown for {:.0} ms (limit {:.0} ms) while welding: arc off, robot held",
                (s.now_s - since) * 1e3,
                limits.weld_unknown_s * 1e3
            ),
        });
    }
    if s.deviation_mm > limits.path_deviation_mm {
        return Some(Trip {
            cause: "torch off the planned path",
            why: format!(
                "the torch left the planned path by {:.2} mm (limit {:.1} mm) while welding: arc off, robot held",
                s.deviation_mm, limits.path_deviation_mm
            ),
        });
    }
    if s.controller_alarm {
        let which = s
            .controller_alarm_code
            .map_or_else(|| "an alarm (its code unread)".to_string(), |c| format!("alarm {c}"));
        return Some(Trip {
            cause: "controller alarm",
            why: format!(
                "the robot controller reports {which} (it stopped the job): arc off, robot held"
            ),
        });
    }
    if s.stop_requested {
        return Some(Trip {
            cause: "operator stop",
            why: "operator stop (Ctrl-C): arc off, robot held, log closed".into(),
        });
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok() -> DriverState {
        DriverState { now_s: 10.0, last_feedback_s: 9.996, ..DriverState::default() }
    }

    #[test]
    fn a_healthy_cell_does_not_trip() {
        let l = Limits::default();
        assert_eq!(check(&ok(), &l), None);
        // A weld source that is briefly silent, or in error while not welding, is no trip.
        let s = DriverState { weld_unknown_since_s: Some(9.9), welding: true, ..ok() };
        assert_eq!(check(&s, &l), None);
        assert_eq!(check(&DriverState { weld_error: 14, ..ok() }, &l), None);
        assert_eq!(check(&DriverState { weld_unknown_since_s: Some(0.0), ..ok() }, &l), None);
    }

    #[test]
    fn limits_have_a_floor_of_host_time_on_a_fast_cell() {
        assert_eq!(Limits::for_speed(1.0), Limits::default());
        let l = Limits::for_speed(5.0);
        assert!(
            (l.feedback_silence_s - 0.5).abs() < 1e-12 && (l.weld_unknown_s - 1.0).abs() < 1e-12
        );
        // A late sensor stream is judged on 150 ms of host time.
        assert!((l.stream_slack_s - 0.75).abs() < 1e-12, "{}", l.stream_slack_s);
    }

    #[test]
    fn each_limit_trips_just_past_it() {
        let l = Limits::default();
        let t = |s: DriverState| check(&s, &l).map(|t| t.cause);
        assert_eq!(t(DriverState { last_feedback_s: 9.901, ..ok() }), None);
        assert_eq!(
            t(DriverState { last_feedback_s: 9.899, ..ok() }),
            Some("joint feedback silent")
        );
        let w = DriverState { welding: true, ..ok() };
        assert_eq!(t(DriverState { weld_unknown_since_s: Some(9.801), ..w }), None);
        assert_eq!(
            t(DriverState { weld_unknown_since_s: Some(9.799), ..w }),
            Some("weld state unknown")
        );
        assert_eq!(t(DriverState { weld_error: 60, ..w }), Some("weld source error"));
        assert_eq!(t(DriverState { deviation_mm: 1.99, ..w }), None);
        assert_eq!(t(DriverState { deviation_mm: 2.01, ..w }), Some("torch off the planned path"));
        assert_eq!(t(DriverState { stop_requested: true, ..ok() }), Some("operator stop"));
        assert_eq!(t(DriverState { controller_alarm: true, ..ok() }), Some("controller alarm"));
        let why = |code| {
            let s = DriverState { controller_alarm: true, controller_alarm_code: code, ..ok() };
            check(&s, &l).map(|t| t.why).unwrap_or_default()
        };
        assert!(why(Some(4901)).contains("reports alarm 4901"), "{}", why(Some(4901)));
        assert!(why(None).contains("its code unread"), "{}", why(None));
        // The most severe first: silent feedback over an operator stop.
        let both = DriverState { last_feedback_s: 0.0, stop_requested: true, ..ok() };
        assert_eq!(t(both), Some("joint feedback silent"));
        let why = check(&DriverState { last_feedback_s: 9.85, ..ok() }, &l).map(|t| t.why);
        assert_eq!(
            why.as_deref(),
            Some("joint feedback silent for 150 ms (limit 100 ms): arc off, robot held")
        );
    }
}
