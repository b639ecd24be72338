//! The one time type of waam, and clock domains.
//!
//! Every row carries `t_ns`: nanoseconds since the Unix epoch on the run's host clock, as an
//! `i64`. Devices with their own clocks (a controller's millisecond counter, the simulation
//! clock) are mapped onto it through `/clock/sync` rows.

use serde::{Deserialize, Serialize};

/// Nanoseconds since the Unix epoch on the run's host clock.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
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

/// `YYYY-MM-DDTHH:MM:SS.mmmZ` of a time (UTC).
pub fn utc_rfc3339_ms(t: Timestamp) -> String {
    let c = utc_compact(t);
    let ms = t.0.rem_euclid(1_000_000_000) / 1_000_000;
    format!(
        "{}-{}-{}T{}:{}:{}.{ms:03}Z",
        &c[0..4],
        &c[4..6],
        &c[6..8],
        &c[9..11],
        &c[11..13],
        &c[13..15]
    )
}

/// `yyyy-mm-dd hh:mm:ss` of a time (UTC), as program headers want it.
pub fn utc_date_time(t: Timestamp) -> String {
    let c = utc_compact(t);
    format!("{}-{}-{} {}:{}:{}", &c[0..4], &c[4..6], &c[6..8], &c[9..11], &c[11..13], &c[13..15])
}

/// `YYYYMMDDTHHMMSSZ` of a time (UTC), as run ids use it.
pub fn utc_compact(t: Timestamp) -> String {
    let secs = t.0.div_euclid(1_000_000_000);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z", rem / 3600, (rem / 60) % 60, rem % 60)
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
    fn utc_dates() {
        assert_eq!(utc_compact(Timestamp(0)), "19700101T000000Z");
        // 2026-12-12T05:26:26Z = 1797053186 s (date -d @1797053186 -u).
        assert_eq!(utc_compact(Timestamp(1_797_053_186_000_000_000)), "20261212T052626Z");
        // A leap day.
        assert_eq!(utc_compact(Timestamp(951_782_400_000_000_000)), "20000229T000000Z");
        assert_eq!(utc_rfc3339_ms(Timestamp(951_782_400_123_456_789)), "2000-02-29T00:00:00.123Z");
    }

    #[test]
    fn clock_map_drift() {
        // 100 ppm fast device: after 1 s of device time the host saw 1.0001 s.
        let map = ClockMap { offset_ns: 10, drift_ppm: 100.0 };
        assert_eq!(map.to_host(1_000_000_000), Timestamp(10 + 1_000_100_000));
    }
}
