//! The 3D scanner: the as-built wall's surface as a point cloud in the scanner's own frame.
//!
//! The wall's cross-section, bead by bead (*assumed* shape, mm across `side` and up `up`): each
//! bead's side bulges to its full half-width at mid-height and narrows to three quarters of it
//! where it meets the layers above and below, `u(t) = w/2 (1 - (2t - 1)²/4)` at relative height
//! `t` (0 its base, 1 its crest); the top layer's upper half is a quarter ellipse from the
//! widest point to the crest, `u(t) = w/2 sqrt(1 - (2t - 1)²)`, meeting the side without a kink.
//!
//! Points are spread uniformly over that surface (stratified: one per cell of
//! [`SPACING_MM`] along the bead and along the cross-section's arc), as a scan mesh sampled
//! by area would be, with Gaussian noise of [`NOISE_SIGMA_MM`] on every coordinate.
//!
//! [`profile`] is the shape itself: what a ground truth of the as-built wall starts from.

use nalgebra::Point3;
use rand::Rng;
use rand::rngs::SmallRng;
use waam_pipeline::kin::Iso;
use waam_pipeline::vec3::Vec3;

use crate::sim::deposition::Bead;

/// Point spacing on the surface (mm). The Artec Spider resolves 0.1 mm (Artec's
/// specification, "3D resolution up to 0.1 mm"); a lab's exported scan is decimated, and
/// 0.5 mm is *assumed* here (about 16 points per mm of wall, both faces).
pub const SPACING_MM: f64 = 0.5;

/// Noise on each coordinate (mm, one sigma): Artec's specification of the Spider gives
/// "3D point accuracy up to 0.05 mm", taken here as two sigma (*assumed*).
pub const NOISE_SIGMA_MM: f64 = 0.025;

/// Steps of the cross-section's arc-length table.
const ARC_STEPS: usize = 128;

/// The half-width at relative height `t`, as a share of the bead's half-width.
pub fn profile(t: f64, top: bool) -> f64 {
    let x = 2.0 * t - 1.0;
    if top && x > 0.0 { (1.0 - x * x).max(0.0).sqrt() } else { 1.0 - 0.25 * x * x }
}

/// The cross-section of one face from the base up: `(t, arc length from the base)` in
/// [`ARC_STEPS`] steps, for a bead of width `w` and height `h`.
fn arc_table(w: f64, h: f64, top: bool) -> Vec<(f64, f64)> {
    let mut table = Vec::with_capacity(ARC_STEPS + 1);
    let (mut s, mut prev) = (0.0, (0.5 * w * profile(0.0, top), 0.0));
    table.push((0.0, 0.0));
    for i in 1..=ARC_STEPS {
        let t = i as f64 / ARC_STEPS as f64;
        let q = (0.5 * w * profile(t, top), h * t);
        s += ((q.0 - prev.0).powi(2) + (q.1 - prev.1).powi(2)).sqrt();
        table.push((t, s));
        prev = q;
    }
    table
}

/// The relative height at arc length `s` of `table`.
fn t_at(table: &[(f64, f64)], s: f64) -> f64 {
    let i = table.partition_point(|e| e.1 < s).clamp(1, table.len() - 1);
    let (a, b) = (table[i - 1], table[i]);
    if b.1 > a.1 { a.0 + (b.0 - a.0) * (s - a.1) / (b.1 - a.1) } else { b.0 }
}

/// A normal deviate (Box-Muller).
fn gauss(rng: &mut SmallRng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Across `b`: perpendicular to its travel and to the build direction (on a leaning wall
/// that is the wall's normal, not the horizontal).
fn side_of(b: &Bead) -> Vec3 {
    (b.end - b.start).cross(&b.up).try_normalize(1e-9).unwrap_or_else(Vec3::x)
}

/// Scans `beads` (plate frame) and the plate around them; points are `scanner_from_part` of
/// the surface, flattened xyz, with noise of `noise_sigma_mm`.
pub fn scan(
    beads: &[Bead],
    scanner_from_part: &Iso,
    noise_sigma_mm: f64,
    rng: &mut SmallRng,
) -> Vec<f32> {
    let mut surface = faces(beads, rng);
    surface.extend(plate(beads, rng));
    let mut points = Vec::with_capacity(3 * surface.len());
    for p in surface {
        let p = scanner_from_part * Point3::from(p);
        for v in [p.x, p.y, p.z] {
            points.push((v + noise_sigma_mm * gauss(rng)) as f32);
        }
    }
    points
}

/// The wall's faces, noise-free (plate frame).
pub fn faces(beads: &[Bead], rng: &mut SmallRng) -> Vec<Vec3> {
    let top_layer = beads.iter().map(|b| b.layer).max();
    let mut points = Vec::new();
    for b in beads {
        let top = Some(b.layer) == top_layer;
        let dir = b.end - b.start;
        let side = side_of(b);
        let table = arc_table(b.width_mm, b.height_mm, top);
        let arc = table[ARC_STEPS].1;
        let n = (dir.norm() / SPACING_MM).ceil().max(1.0) as usize;
        let m = (arc / SPACING_MM).ceil().max(1.0) as usize;
        for sign in [1.0, -1.0] {
            for k in 0..n {
                for j in 0..m {
                    let a = (k as f64 + rng.random_range(0.0..1.0)) / n as f64;
                    let t = t_at(&table, (j as f64 + rng.random_range(0.0..1.0)) / m as f64 * arc);
                    points.push(
                        b.start + dir * a - b.up * (b.height_mm * (1.0 - t))
                            + side * (sign * 0.5 * b.width_mm * profile(t, top)),
                    );
                }
            }
        }
    }
    points
}

/// How far around the part the scan keeps the plate (mm, *assumed*: a lab crops its scan to
/// the part and some of the plate it stands on).
pub const PLATE_MARGIN_MM: f64 = 10.0;

/// The plate's surface (z = 0 of the plate frame) within [`PLATE_MARGIN_MM`] of the part,
/// noise-free, less where the first layer's beads stand on it.
pub fn plate(beads: &[Bead], rng: &mut SmallRng) -> Vec<Vec3> {
    let Some(first) = beads.iter().map(|b| b.layer).min() else { return Vec::new() };
    let (mut lo, mut hi) = (Vec3::repeat(f64::MAX), Vec3::repeat(f64::MIN));
    for b in beads {
        lo = lo.inf(&b.start).inf(&b.end);
        hi = hi.sup(&b.start).sup(&b.end);
    }
    let reach = PLATE_MARGIN_MM + beads.iter().map(|b| b.width_mm).fold(0.0, f64::max);
    let (x0, y0) = (lo.x - reach, lo.y - reach);
    // The first layer's feet in a grid of `cell` mm, to leave out the plate under them.
    let cell = 4.0;
    let key = |v: f64, o: f64| ((v - o) / cell).floor() as i64;
    let mut grid: std::collections::HashMap<(i64, i64), Vec<&Bead>> = Default::default();
    for b in beads.iter().filter(|b| b.layer == first) {
        let r = 0.5 * b.width_mm;
        let (l, h) = (b.start.inf(&b.end), b.start.sup(&b.end));
        for i in key(l.x - r, x0)..=key(h.x + r, x0) {
            for j in key(l.y - r, y0)..=key(h.y + r, y0) {
                grid.entry((i, j)).or_default().push(b);
            }
        }
    }
    let under = |x: f64, y: f64| {
        grid.get(&(key(x, x0), key(y, y0))).is_some_and(|bs| {
            bs.iter().any(|b| {
                let (a, d) = (b.start.xy(), (b.end - b.start).xy());
                let q = nalgebra::Vector2::new(x, y);
                let s = if d.norm_squared() > 0.0 {
                    ((q - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                (a + d * s - q).norm() < 0.5 * b.width_mm * profile(0.0, false)
            })
        })
    };
    let nx = ((hi.x + reach - x0) / SPACING_MM).ceil() as usize;
    let ny = ((hi.y + reach - y0) / SPACING_MM).ceil() as usize;
    let mut points = Vec::new();
    for i in 0..nx {
        for j in 0..ny {
            let x = x0 + (i as f64 + rng.random_range(0.0..1.0)) * SPACING_MM;
            let y = y0 + (j as f64 + rng.random_range(0.0..1.0)) * SPACING_MM;
            if !under(x, y) {
                points.push(Vec3::new(x, y, 0.0));
            }
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn bead(layer: u32, z: f64) -> Bead {
        Bead {
            layer,
            start: Vec3::new(0.0, 0.0, z),
            end: Vec3::new(10.0, 0.0, z),
            height_mm: 1.6,
            width_mm: 5.0,
            t_s: 0.0,
            up: Vec3::z(),
        }
    }

    #[test]
    fn the_scan_lies_on_the_walls_faces_with_the_specified_noise_and_density() {
        let beads = [bead(0, 1.6), bead(1, 3.2)];
        let mut rng = SmallRng::seed_from_u64(3);
        let clean = faces(&beads, &mut rng);
        // Every point on a face: |y| = w/2 profile(t) at its height.
        for c in &clean {
            let (y, z) = (c[1], c[2]);
            let (top, t) = if z > 1.6 { (true, (z - 1.6) / 1.6) } else { (false, z / 1.6) };
            let expect = 2.5 * profile(t, top);
            assert!((y.abs() - expect).abs() < 3e-3, "{c:?}");
        }
        // Density: the faces' area over the spacing squared, within the stratification's
        // rounding up (ceil of cells per bead).
        // Each face's cross-section length by quadrature of the profile (not the sampler's
        // table): the sum of |d(u, v)| over 100k steps.
        let arc = |top: bool| {
            let n = 100_000;
            (0..n)
                .map(|i| {
                    let (t0, t1) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                    let du = 2.5 * (profile(t1, top) - profile(t0, top));
                    (du * du + (1.6 * (t1 - t0)).powi(2)).sqrt()
                })
                .sum::<f64>()
        };
        let area: f64 = beads.iter().map(|b| 2.0 * 10.0 * arc(b.layer == 1)).sum();
        let expect = area / (SPACING_MM * SPACING_MM);
        let got = clean.len() as f64;
        assert!(got >= expect && got < expect * 1.25, "{got} points for {expect}");
        // Noise: the residual off the face has the specified sigma (the lower bead about
        // t = 0.5, where the face is vertical, so noise in height moves nothing).
        let noisy = scan(&beads, &Iso::identity(), 0.1, &mut SmallRng::seed_from_u64(3));
        let r: Vec<f64> = noisy
            .chunks(3)
            .filter(|c| (c[2] as f64 - 0.8).abs() < 0.15 && c[0] > 0.0 && c[0] < 10.0)
            .map(|c| (c[1] as f64).abs() - 2.5 * profile(c[2] as f64 / 1.6, false))
            .collect();
        let sd = (r.iter().map(|x| x * x).sum::<f64>() / r.len() as f64).sqrt();
        assert!((sd / 0.1 - 1.0).abs() < 0.1, "sigma {sd} from {} points", r.len());
    }

    #[test]
    fn the_plate_surrounds_the_part_and_stops_at_the_first_beads_feet() {
        let beads = [bead(0, 1.6), bead(1, 3.2)];
        let pts = plate(&beads, &mut SmallRng::seed_from_u64(5));
        // The part's footprint (10 x 0 mm) grown by the margin and the widest bead, less the
        // first bead's foot (10 mm x 3.75 mm, rounded ends), at one point per spacing².
        let r = PLATE_MARGIN_MM + 5.0;
        let foot = 10.0 * 3.75 + std::f64::consts::PI * 1.875f64.powi(2);
        let expect = ((10.0 + 2.0 * r) * (2.0 * r) - foot) / (SPACING_MM * SPACING_MM);
        let got = pts.len() as f64;
        assert!((got / expect - 1.0).abs() < 0.02, "{got} plate points for {expect}");
        for p in &pts {
            assert!(p.z == 0.0 && p.x > -r - 1.0 && p.x < 10.0 + r + 1.0 && p.y.abs() < r + 1.0);
            let d = if p.x < 0.0 {
                p.xy().norm()
            } else if p.x > 10.0 {
                (p.xy() - nalgebra::Vector2::new(10.0, 0.0)).norm()
            } else {
                p.y.abs()
            };
            assert!(d >= 1.875 - 1e-9, "{p:?} under the bead");
        }
    }
}
