//! The one time type of waam, and clock domains.
//!
//! Every row carries `t_ns`: nanoseconds since the Unix epoch on the run's host clock, as an
//! `i64`. Devices with their own clocks (a controller's millisecond counter, the simulation
//! clock) are mapped onto it through `/clock/sync` rows.

use serde::{Deserialize, Serialize};

/// Nanoseconds since the Unix epoch on the run's host clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Timestamp(pub i64);

impl Timestamp {
    /// The epoch itself; a valid time (the time-zero tests use it).
    pub const ZERO: Timestamp = Timestamp(0);

    /// From nanoseconds.
    pub const fn from_ns(ns: i64) -> Self {
        Timestamp(ns)
    }

    /// From seconds as a float (rounded to the nearest nanosecond).
    pub fn from_secs_f64(secs: f64) -> Self {
        Timestamp((secs * 1e9).round() as i64)
    }

    /// Nanoseconds since the epoch.
    pub const fn as_ns(self) -> i64 {
        self.0
    }

    /// Seconds since the epoch.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// `self + duration_ns`, saturating.
    pub const fn add_ns(self, duration_ns: i64) -> Self {
        Timestamp(self.0.saturating_add(duration_ns))
    }

    /// `self - earlier` in nanoseconds.
    pub const fn ns_since(self, earlier: Timestamp) -> i64 {
        self.0 - earlier.0
    }

    /// As an MCAP time (u64 ns). MCAP has no negative times: times before the epoch clamp to 0.
    pub fn to_mcap(self) -> u64 {
        self.0.max(0) as u64
    }

    /// From an MCAP time.
    pub fn from_mcap(t: u64) -> Self {
        Timestamp(i64::try_from(t).unwrap_or(i64::MAX))
    }

    /// Parses a time or duration in ns: `123456789` (ns), `12.5s`, `250ms`, `40us`, `7ns`.
    pub fn parse_ns(text: &str) -> Option<i64> {
        let t = text.trim();
        let (number, scale) = if let Some(n) = t.strip_suffix("ms") {
            (n, 1e6)
        } else if let Some(n) = t.strip_suffix("us") {
            (n, 1e3)
        } else if let Some(n) = t.strip_suffix("ns") {
            (n, 1.0)
        } else if let Some(n) = t.strip_suffix('s') {
            (n, 1e9)
        } else {
            return t.parse::<i64>().ok();
        };
        let v: f64 = number.trim().parse().ok()?;
        v.is_finite().then(|| (v * scale).round() as i64)
    }
}

impl std::fmt::Display for Timestamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{:09}s", self.0.div_euclid(1_000_000_000), self.0.rem_euclid(1_000_000_000))
    }
}

/// Where a device's timestamps come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockDomain {
    /// The recording host's clock (the reference of every `t_ns`).
    Host,
    /// A robot controller's own clock (the DX200 millisecond counter).
    Controller,
    /// The virtual cell's simulation clock.
    Sim,
}

impl ClockDomain {
    /// The name used in `/clock/sync` rows.
    pub fn as_str(self) -> &'static str {
        match self {
            ClockDomain::Host => "host",
            ClockDomain::Controller => "controller",
            ClockDomain::Sim => "sim",
        }
    }

    /// Parses a `/clock/sync` domain name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "host" => Some(ClockDomain::Host),
            "controller" => Some(ClockDomain::Controller),
            "sim" => Some(ClockDomain::Sim),
            _ => None,
        }
    }
}

/// A linear map from a device clock onto the host clock:
/// `host_ns = offset_ns + device_ns * (1 + drift_ppm * 1e-6)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ClockMap {
    pub offset_ns: i64,
    pub drift_ppm: f64,
}

impl ClockMap {
    /// Maps a device time onto the host clock.
    pub fn to_host(&self, device_ns: i64) -> Timestamp {
        let scaled = device_ns as f64 * (self.drift_ppm * 1e-6);
        Timestamp(self.offset_ns + device_ns + scaled.round() as i64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_durations() {
        assert_eq!(Timestamp::parse_ns("1500"), Some(1500));
        assert_eq!(Timestamp::parse_ns("1.5s"), Some(1_500_000_000));
        assert_eq!(Timestamp::parse_ns("250ms"), Some(250_000_000));
        assert_eq!(Timestamp::parse_ns("40us"), Some(40_000));
        assert_eq!(Timestamp::parse_ns("x"), None);
    }

    #[test]
    fn display_and_mcap_clamp() {
        assert_eq!(Timestamp(1_500_000_000).to_string(), "1.500000000s");
        assert_eq!(Timestamp(-1).to_mcap(), 0);
        assert_eq!(Timestamp::from_mcap(u64::MAX), Timestamp(i64::MAX));
    }

    #[test]
    fn clock_map_drift() {
        // 100 ppm fast device: after 1 s of device time the host saw 1.0001 s.
        let map = ClockMap { offset_ns: 10, drift_ppm: 100.0 };
        assert_eq!(map.to_host(1_000_000_000), Timestamp(10 + 1_000_100_000));
    }
}
