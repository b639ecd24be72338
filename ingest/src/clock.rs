//! The cell's clock: what the drivers, the recorder and the virtual cell measure time with.
//!
//! On real hardware it is the host's monotonic clock (speed 1). The virtual cell may run
//! faster: its clock is host monotonic time times the speed factor, from an origin. Every
//! timeout and rate of the drivers (the feedback-silence interlock, the 100 Hz weld cycle,
//! status polling) is in cell time, so a print at `--speed 20` sees the same cell-time
//! behaviour as one at speed 1, twenty times sooner. Timestamps are nanoseconds since the
//! Unix epoch on this clock: the origin is the host's wall time when the clock started.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Host monotonic time times a speed factor, from an origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellClock {
    origin: Instant,
    origin_ns: i64,
    speed: f64,
}

/// The host's wall time (ns since the Unix epoch).
pub fn host_now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

impl CellClock {
    /// A clock starting now at `speed` times real time (a non-positive or non-finite speed
    /// is taken as 1).
    pub fn start(speed: f64) -> Self {
        let speed = if speed.is_finite() && speed > 0.0 { speed } else { 1.0 };
        CellClock { origin: Instant::now(), origin_ns: host_now_ns(), speed }
    }

    /// The speed factor.
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// The clock's reading at its origin (ns since the epoch).
    pub fn origin_ns(&self) -> i64 {
        self.origin_ns
    }

    /// Cell seconds since the origin.
    pub fn elapsed_s(&self) -> f64 {
        self.origin.elapsed().as_secs_f64() * self.speed
    }

    /// Now, in ns since the epoch on the cell's clock.
    pub fn now_ns(&self) -> i64 {
        self.origin_ns + (self.elapsed_s() * 1e9) as i64
    }

    /// The host time it takes the cell's clock to advance `cell_s` seconds.
    pub fn wall(&self, cell_s: f64) -> Duration {
        Duration::from_secs_f64((cell_s / self.speed).max(0.0))
    }

    /// Sleeps until the cell's clock reads `elapsed_s` seconds since the origin, at most
    /// `max` of host time (returns at once if it already does).
    pub fn sleep_until(&self, elapsed_s: f64, max: Duration) {
        let due = Duration::from_secs_f64((elapsed_s / self.speed).max(0.0));
        if let Some(wait) = due.checked_sub(self.origin.elapsed()) {
            std::thread::sleep(wait.min(max));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cell_clock_runs_at_its_speed() {
        let c = CellClock::start(20.0);
        let a = c.elapsed_s();
        std::thread::sleep(Duration::from_millis(30));
        let b = c.elapsed_s();
        // 30 ms of host time is 0.6 s of cell time (sleep may overshoot, never undershoot).
        assert!(b - a >= 0.6 && b - a < 0.6 + 20.0 * 0.2, "{a} {b}");
        assert_eq!(c.wall(1.0), Duration::from_millis(50));
        assert_eq!(CellClock::start(-3.0).speed(), 1.0);
    }
}
