//! Unit conversions at the edges of the system. Inside code: mm, s, rad, A, V; the unit is
//! in the name whenever it is not SI (`speed_mm_per_s`, `feed_ipm`).

/// 1 inch per minute in mm/s (25.4 / 60).
pub const MM_PER_S_PER_IPM: f64 = 25.4 / 60.0;
/// 1 inch per minute in m/min.
pub const M_PER_MIN_PER_IPM: f64 = 0.0254;

/// Wire feed from inches per minute to mm/s.
pub fn ipm_to_mm_per_s(feed_ipm: f64) -> f64 {
    feed_ipm * MM_PER_S_PER_IPM
}

/// Wire feed from mm/s to inches per minute.
pub fn mm_per_s_to_ipm(feed_mm_per_s: f64) -> f64 {
    feed_mm_per_s / MM_PER_S_PER_IPM
}

/// Wire feed from inches per minute to m/min (the Fronius unit).
pub fn ipm_to_m_per_min(feed_ipm: f64) -> f64 {
    feed_ipm * M_PER_MIN_PER_IPM
}

/// Wire feed from m/min (the Fronius unit) to inches per minute.
pub fn m_per_min_to_ipm(feed_m_per_min: f64) -> f64 {
    feed_m_per_min / M_PER_MIN_PER_IPM
}

/// Degrees to radians.
pub fn deg_to_rad(deg: f64) -> f64 {
    deg.to_radians()
}

/// Radians to degrees.
pub fn rad_to_deg(rad: f64) -> f64 {
    rad.to_degrees()
}

/// Joint angle (rad) to controller pulses: `round(deg x pulses_per_deg)`.
pub fn rad_to_pulses(rad: f64, pulses_per_deg: f64) -> i32 {
    (rad.to_degrees() * pulses_per_deg).round() as i32
}

/// Controller pulses to joint angle (rad).
pub fn pulses_to_rad(pulses: i32, pulses_per_deg: f64) -> f64 {
    (pulses as f64 / pulses_per_deg).to_radians()
}

/// Inches to mm (the research blade mesh is in inches).
pub const MM_PER_INCH: f64 = 25.4;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feed_units_match_reference() {
        // REFERENCE.md §6: 1 ipm = 0.0254 m/min = 0.42333 mm/s.
        assert!((ipm_to_mm_per_s(1.0) - 0.42333).abs() < 1e-5);
        assert!((ipm_to_m_per_min(110.0) - 2.794).abs() < 1e-12);
        assert!((mm_per_s_to_ipm(ipm_to_mm_per_s(130.0)) - 130.0).abs() < 1e-12);
    }

    #[test]
    fn pulses_round_trip_within_half_a_pulse() {
        let ppd = 1341.380023; // MA2010 S axis
        for i in -100..=100 {
            let q = i as f64 * 0.031;
            let back = pulses_to_rad(rad_to_pulses(q, ppd), ppd);
            assert!((back - q).abs() <= (0.5 / ppd).to_radians() + 1e-15);
        }
        assert_eq!(rad_to_pulses(90f64.to_radians(), ppd), 120724);
    }
}
