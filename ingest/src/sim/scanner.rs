//! The 3D scanner: the as-built wall's surface as a point cloud in the scanner's own frame.
//!
//! Each bead element shows its two side faces (a slight bulge: full half-width at mid-height,
//! three quarters of it where it meets the layers above and below) and, on the top layer, its
//! parabolic cap. Points every 0.5 mm along the bead, with uniform noise of ±`noise_mm`.

use nalgebra::Point3;
use rand::Rng;
use rand::rngs::SmallRng;
use waam_pipeline::kin::Iso;
use waam_pipeline::vec3::Vec3;

use crate::sim::deposition::Bead;

/// Relative heights (0 = the bead's base, 1 = its crest) the side faces are sampled at.
const SIDE_HEIGHTS: [f64; 5] = [0.1, 0.3, 0.5, 0.7, 0.9];

/// The mean width the scanner sees of a bead of width `w` (the side bulge averaged over
/// [`SIDE_HEIGHTS`]): what an evaluator should measure on a noise-free scan.
pub fn seen_width(w: f64) -> f64 {
    w * SIDE_HEIGHTS.iter().map(|t| side_profile(*t)).sum::<f64>() / SIDE_HEIGHTS.len() as f64
}

fn side_profile(t: f64) -> f64 {
    1.0 - 0.25 * (2.0 * t - 1.0).powi(2)
}

/// Scans `beads` (part frame); points are `scanner_from_part` of the surface, flattened xyz.
pub fn scan(
    beads: &[Bead],
    scanner_from_part: &Iso,
    noise_mm: f64,
    rng: &mut SmallRng,
) -> Vec<f32> {
    let top_layer = beads.iter().map(|b| b.layer).max();
    let mut points = Vec::new();
    let mut push = |p: Vec3, rng: &mut SmallRng| {
        let p = scanner_from_part * Point3::from(p);
        for v in [p.x, p.y, p.z] {
            points.push((v + rng.random_range(-noise_mm..noise_mm)) as f32);
        }
    };
    for b in beads {
        let dir = b.end - b.start;
        // Across the bead: perpendicular to the travel and to the build direction (on a
        // leaning wall that is the wall's normal, not the horizontal).
        let side = dir.cross(&b.up).try_normalize(1e-9).unwrap_or_else(Vec3::x);
        let n = (dir.norm() / 0.5).ceil().max(1.0) as usize;
        for k in 0..n {
            let crest = b.start + dir * (k as f64 / n as f64);
            for t in SIDE_HEIGHTS {
                let half = 0.5 * b.width_mm * side_profile(t);
                let at = crest - b.up * (b.height_mm * (1.0 - t));
                push(at + side * half, rng);
                push(at - side * half, rng);
            }
            if Some(b.layer) == top_layer {
                for s in [-0.3, -0.15, 0.0, 0.15, 0.3] {
                    let drop = b.height_mm * 4.0 * s * s;
                    push(crest + side * (s * b.width_mm) - b.up * drop, rng);
                }
            }
        }
    }
    points
}
