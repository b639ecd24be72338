//! The virtual MTI line profiler (REFERENCE.md §1): a laser line across the bead a fixed
//! distance behind the torch, the profile measured from the as-built beads.
//!
//! The profile plane is perpendicular to the travel direction through the path point
//! `behind_mm` behind the wire tip. Each bead element crossing the plane contributes its
//! parabolic cap `z(x) = top - h (2x / w)²` for |x| ≤ w/2 (x across the bead from its centre
//! line); the surface is the highest cap at each x, or the plate. The profile is reported in
//! the scanner's frame: x across, z the distance down from the scanner (`standoff_mm` above
//! the nominal top), `points` samples over `width_mm`, with seeded noise; the intensity is
//! high on metal and low where nothing is hit. Geometry constants are *assumed*.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::vec3::Vec3;

use super::deposition::Bead;

/// Settings of the virtual profiler (*assumed*).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserModel {
    pub points: usize,
    pub width_mm: f64,
    pub standoff_mm: f64,
    pub behind_mm: f64,
    pub noise_mm: f64,
}

impl Default for LaserModel {
    fn default() -> Self {
        LaserModel {
            points: 1024,
            width_mm: 30.0,
            standoff_mm: 100.0,
            behind_mm: 20.0,
            noise_mm: 0.02,
        }
    }
}

/// The profiler with its noise source.
#[derive(Debug)]
pub struct Laser {
    model: LaserModel,
    rng: SmallRng,
}

impl Laser {
    pub fn new(model: LaserModel, seed: u64) -> Self {
        Laser { model, rng: SmallRng::seed_from_u64(seed) }
    }

    /// One profile at the section through `at` (part frame) across the horizontal direction
    /// `across` (unit, perpendicular to travel), over `beads`; `plate_z` where nothing else is.
    /// Returns (x, z, intensity) in the scanner frame.
    pub fn profile(
        &mut self,
        beads: &[Bead],
        at: &Vec3,
        across: &Vec3,
        plate_z: f64,
    ) -> (Vec<f32>, Vec<f32>, Vec<u16>) {
        let m = self.model;
        // The caps crossing the plane: (centre offset along `across`, top z, height, width).
        let travel = across.cross(&Vec3::z()).normalize();
        let mut caps = Vec::new();
        for b in beads {
            let (sa, sb) = ((b.start - at).dot(&travel), (b.end - at).dot(&travel));
            if sa.signum() == sb.signum() && sa != 0.0 {
                continue;
            }
            let u = if (sa - sb).abs() > 1e-12 { sa / (sa - sb) } else { 0.0 };
            let p = b.start + (b.end - b.start) * u;
            let off = (p - at).dot(across);
            if off.abs() <= m.width_mm / 2.0 + b.width_mm {
                caps.push((off, p.z, b.height_mm, b.width_mm));
            }
        }
        let top_ref = caps.iter().map(|c| c.1).fold(plate_z, f64::max);
        let mut xs = Vec::with_capacity(m.points);
        let mut zs = Vec::with_capacity(m.points);
        let mut is = Vec::with_capacity(m.points);
        for k in 0..m.points {
            let x = -m.width_mm / 2.0 + m.width_mm * k as f64 / (m.points - 1).max(1) as f64;
            let mut surface = plate_z;
            let mut metal = false;
            for &(off, top, h, w) in &caps {
                let d = 2.0 * (x - off) / w;
                if d.abs() <= 1.0 {
                    let z = top - h * d * d;
                    if z > surface {
                        surface = z;
                        metal = true;
                    }
                }
            }
            let noise = (self.rng.random_range(-1.0..1.0) + self.rng.random_range(-1.0..1.0))
                * m.noise_mm
                * 1.2247;
            xs.push(x as f32);
            zs.push((m.standoff_mm + (top_ref - surface) + noise) as f32);
            is.push(if metal {
                3000 + self.rng.random_range(0..200)
            } else {
                400 + self.rng.random_range(0..100)
            });
        }
        (xs, zs, is)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_single_bead_profiles_as_its_parabolic_cap() {
        let bead = Bead {
            layer: 0,
            start: Vec3::new(-10.0, 0.0, 1.6),
            end: Vec3::new(10.0, 0.0, 1.6),
            height_mm: 1.6,
            width_mm: 6.0,
            t_s: 0.0,
            up: Vec3::z(),
        };
        let mut laser = Laser::new(LaserModel { noise_mm: 0.0, ..LaserModel::default() }, 1);
        let (x, z, i) = laser.profile(&[bead], &Vec3::new(0.0, 0.0, 1.6), &Vec3::y(), 0.0);
        assert_eq!(x.len(), 1024);
        // The crest at x = 0 is the standoff; the toes at ±3 mm are 1.6 mm further; the plate beyond.
        let at = |xv: f32| x.iter().position(|v| (*v - xv).abs() < 0.02).unwrap();
        assert!((z[at(0.0)] - 100.0).abs() < 0.01);
        assert!((z[at(1.5)] - (100.0 + 1.6 * 0.25)).abs() < 0.02, "{}", z[at(1.5)]);
        assert!((z[at(10.0)] - 101.6).abs() < 1e-3);
        assert!(i[at(0.0)] > 2000 && i[at(10.0)] < 1000);
        // Width between the toes: 6 mm.
        let hits = i.iter().filter(|v| **v > 2000).count() as f64 * 30.0 / 1023.0;
        assert!((hits - 6.0).abs() < 0.1, "{hits}");
    }
}
