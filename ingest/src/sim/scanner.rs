//! The 3D scanner: the as-built wall's surface as a point cloud in the scanner's own frame.
//!
//! The wall's cross-section, bead by bead (*assumed* shape, mm across `side` and up `up`): each
//! bead's side bulges to its full half-width at mid-height and narrows to three quarters of it
//! where it meets the layers above and below, `u(t) = w/2 (1 - (2t - 1)²/4)` at relative height
//! `t` (0 its base, 1 its crest); the top layer's upper half is a quarter ellipse from the
//! widest point to the crest, `u(t) = w/2 sqrt(1 - (2t - 1)²)`, meeting the side without a kink.
//!
//! Where a bead begins or ends in the open (an open wall's ends) its end face is that
//! cross-section turned half round about the build direction; a closed wall's seam shows none.
//!
//! Points are spread uniformly over that surface and the plate around it (stratified: one per
//! cell of [`SPACING_MM`] along the bead and along the cross-section's arc), as a fused scan
//! mesh sampled by area would be. A [`Scan`] takes frames from the scanner's true poses: each
//! gives the points [`visible`] from there that no earlier frame gave (the Spider's range and
//! field of view, the incidence limit, self-occlusion by a depth buffer), with Gaussian noise
//! along the line of sight ([`NOISE_LOS_MM`]) and across it ([`NOISE_ACROSS_MM`]), in the
//! frame of the scanner at its first frame.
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

/// The wall's faces, noise-free (plate frame).
pub fn faces(beads: &[Bead], rng: &mut SmallRng) -> Vec<Vec3> {
    face_samples(beads, rng).into_iter().map(|s| s.p).collect()
}

/// A point of the as-built surface and its outward unit normal (plate frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub p: Vec3,
    pub n: Vec3,
}

/// d[`profile`]/dt (for the faces' normals; steep but finite at the crest).
fn profile_slope(t: f64, top: bool) -> f64 {
    let x = 2.0 * t - 1.0;
    if top && x > 0.0 { -2.0 * x / (1.0 - x * x).max(1e-6).sqrt() } else { -x }
}

/// The wall's faces with their normals, noise-free (plate frame).
fn face_samples(beads: &[Bead], rng: &mut SmallRng) -> Vec<Sample> {
    let top_layer = beads.iter().map(|b| b.layer).max();
    let mut out = Vec::new();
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
                    let p = b.start + dir * a - b.up * (b.height_mm * (1.0 - t))
                        + side * (sign * 0.5 * b.width_mm * profile(t, top));
                    // The cross-section's outward normal: (sign h, -w/2 profile'(t)) across
                    // and up.
                    let normal = side * (sign * b.height_mm)
                        - b.up * (0.5 * b.width_mm * profile_slope(t, top));
                    out.push(Sample { p, n: normal.try_normalize(1e-12).unwrap_or(b.up) });
                }
            }
        }
    }
    out
}

/// The end faces of the wall's beads with their normals, noise-free (plate frame): where a
/// bead begins or ends in the open (an open wall's ends, a bead broken off), its cross-section
/// turned half round about the build direction at its end (*assumed* shape: a bead's end as
/// round as its side, no start hump or end crater). Where a bead's end runs into its own
/// layer (a closed wall's seam) it has no face to show.
fn cap_samples(beads: &[Bead], rng: &mut SmallRng) -> Vec<Sample> {
    let top_layer = beads.iter().map(|b| b.layer).max();
    let linked = |a: &Bead, b: &Bead| a.layer == b.layer && (b.start - a.end).norm() < 1e-9;
    let mut out = Vec::new();
    for (i, b) in beads.iter().enumerate() {
        let begins = i == 0 || !linked(&beads[i - 1], b);
        let ends = beads.get(i + 1).is_none_or(|n| !linked(b, n));
        for (open, at, out_dir) in
            [(begins, b.start, b.start - b.end), (ends, b.end, b.end - b.start)]
        {
            let Some(o) = out_dir.try_normalize(1e-9) else { continue };
            if !open || runs_into_its_layer(beads, i, &at, b.width_mm) {
                continue;
            }
            let top = Some(b.layer) == top_layer;
            let side = o.cross(&b.up).try_normalize(1e-9).unwrap_or_else(Vec3::x);
            let table = arc_table(b.width_mm, b.height_mm, top);
            let arc = table[ARC_STEPS].1;
            let m = (arc / SPACING_MM).ceil().max(1.0) as usize;
            for j in 0..m {
                let t = t_at(&table, (j as f64 + rng.random_range(0.0..1.0)) / m as f64 * arc);
                let r = 0.5 * b.width_mm * profile(t, top);
                // Half a turn at radius r: cells of the spacing along it.
                let k_n = (std::f64::consts::PI * r / SPACING_MM).ceil().max(1.0) as usize;
                for k in 0..k_n {
                    let phi = std::f64::consts::PI
                        * ((k as f64 + rng.random_range(0.0..1.0)) / k_n as f64 - 0.5);
                    let radial = o * phi.cos() + side * phi.sin();
                    let p = at - b.up * (b.height_mm * (1.0 - t)) + radial * r;
                    let normal =
                        radial * b.height_mm - b.up * (0.5 * b.width_mm * profile_slope(t, top));
                    out.push(Sample { p, n: normal.try_normalize(1e-12).unwrap_or(b.up) });
                }
            }
        }
    }
    out
}

/// Whether the end `at` of element `i` lies within its bead's half-width of an element of its
/// own layer other than the few behind it in its chain (a closed path's start under its end).
/// Only the layer's own run of elements is searched (they are laid in layer order).
fn runs_into_its_layer(beads: &[Bead], i: usize, at: &Vec3, width_mm: f64) -> bool {
    let layer = beads[i].layer;
    let lo = beads[..i].iter().rposition(|e| e.layer != layer).map_or(0, |k| k + 1);
    let hi = beads[i..].iter().position(|e| e.layer != layer).map_or(beads.len(), |k| i + k);
    // The chain's own elements within two widths of this end do not count.
    let near_chain = |k: usize| {
        let (lo, hi) = (i.min(k), i.max(k));
        let mut len = 0.0;
        for e in &beads[lo..=hi] {
            if e.layer != layer {
                return false;
            }
            len += (e.end - e.start).norm();
            if len > 2.0 * width_mm {
                return false;
            }
        }
        true
    };
    (lo..hi).any(|k| {
        let e = &beads[k];
        crate::sim::deposition::segment_distance(&e.start, &e.end, at) < 0.5 * width_mm
            && !near_chain(k)
    })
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

/// The Spider's working distance (mm, Artec's specification: 0.17-0.35 m).
pub const RANGE_MM: [f64; 2] = [170.0, 350.0];

/// Half the field of view as tangents across and along (Artec's specification of the
/// Spider: 90 x 70 mm at its closest range).
pub const HALF_FOV_TAN: [f64; 2] = [45.0 / 170.0, 35.0 / 170.0];

/// The steepest incidence the scanner still returns (degrees between the line of sight
/// and the surface normal; *assumed*: structured light loses surfaces seen edge-on).
pub const MAX_INCIDENCE_DEG: f64 = 75.0;

/// The noise along the line of sight and across it (mm, one sigma): the depth of a
/// structured-light scanner is its least certain coordinate; the Spider's "3D point accuracy
/// up to 0.05 mm" is taken as two sigma along the line of sight and 0.01 mm across
/// (*assumed*).
pub const NOISE_LOS_MM: f64 = NOISE_SIGMA_MM;
pub const NOISE_ACROSS_MM: f64 = 0.01;

/// The occlusion test's depth buffer: cells of this tangent (1 mm at 250 mm: at least
/// twice the points' spacing, so that a surface seen from any side leaves no cell it spans
/// empty, as every cell then holds one of its stratification cells whole).
const PIXEL_TAN: f64 = 0.004;

/// Which of `samples` (plate frame) the scanner sees from `plate_from_scanner` (its z the
/// line of sight): inside its working range and field of view, facing it at most
/// [`MAX_INCIDENCE_DEG`] off, and the nearest surface in its cell of a depth buffer of
/// every sample (within 0.5 mm plus what its own surface's slant spans across a cell).
pub fn visible(samples: &[Sample], plate_from_scanner: &Iso) -> Vec<bool> {
    let scanner_from_plate = plate_from_scanner.inverse();
    let (nx, ny) = (
        (2.0 * HALF_FOV_TAN[0] / PIXEL_TAN).ceil() as usize + 1,
        (2.0 * HALF_FOV_TAN[1] / PIXEL_TAN).ceil() as usize + 1,
    );
    let cell = |q: &Point3<f64>| -> Option<usize> {
        if !(q.z >= RANGE_MM[0] && q.z <= RANGE_MM[1]) {
            return None;
        }
        let (u, v) = (q.x / q.z, q.y / q.z);
        if u.abs() > HALF_FOV_TAN[0] || v.abs() > HALF_FOV_TAN[1] {
            return None;
        }
        let i = (((u + HALF_FOV_TAN[0]) / PIXEL_TAN) as usize).min(nx - 1);
        let j = (((v + HALF_FOV_TAN[1]) / PIXEL_TAN) as usize).min(ny - 1);
        Some(j * nx + i)
    };
    let local: Vec<Point3<f64>> =
        samples.iter().map(|s| scanner_from_plate * Point3::from(s.p)).collect();
    let mut depth = vec![f64::INFINITY; nx * ny];
    for q in &local {
        if let Some(c) = cell(q) {
            depth[c] = depth[c].min(q.z);
        }
    }
    let cos_max = MAX_INCIDENCE_DEG.to_radians().cos();
    samples
        .iter()
        .zip(&local)
        .map(|(s, q)| {
            let Some(c) = cell(q) else { return false };
            let n = scanner_from_plate.rotation * s.n;
            let cos = -n.dot(&q.coords) / q.coords.norm();
            if cos < cos_max {
                return false;
            }
            let slant = (1.0 - cos * cos).sqrt() / cos;
            q.z <= depth[c] + 0.5 + q.z * PIXEL_TAN * slant
        })
        .collect()
}

/// One scan in progress: the as-built surface sampled once (as the scanner's fused mesh
/// would be, at [`SPACING_MM`]), and which of it the frames so far have seen. The fused
/// scan is in the frame of the scanner at its first frame, as a scanner's own fusion
/// leaves it.
#[derive(Debug)]
pub struct Scan {
    samples: Vec<Sample>,
    seen: Vec<bool>,
    plate_from_scan: Option<Iso>,
    last_pose: Option<Iso>,
    /// Frames taken.
    pub frames: u32,
}

impl Scan {
    /// The surface of `beads` (plate frame) and the plate around them.
    pub fn new(beads: &[Bead], rng: &mut SmallRng) -> Scan {
        let mut samples = face_samples(beads, rng);
        samples.extend(cap_samples(beads, rng));
        samples.extend(plate(beads, rng).into_iter().map(|p| Sample { p, n: Vec3::z() }));
        Scan {
            seen: vec![false; samples.len()],
            samples,
            plate_from_scan: None,
            last_pose: None,
            frames: 0,
        }
    }

    /// A frame from the scanner's true pose `plate_from_scanner`: the surface it sees that
    /// no earlier frame saw, in the scan's frame (flattened xyz), with noise along and
    /// across this frame's lines of sight.
    pub fn frame(&mut self, plate_from_scanner: &Iso, rng: &mut SmallRng) -> Vec<f32> {
        let scan_from_plate = self.plate_from_scan.get_or_insert(*plate_from_scanner).inverse();
        self.frames += 1;
        // Standing still, a frame sees what the last one saw: nothing new.
        if self.last_pose.replace(*plate_from_scanner) == Some(*plate_from_scanner) {
            return Vec::new();
        }
        let eye = plate_from_scanner.translation.vector;
        let mut out = Vec::new();
        for (k, v) in visible(&self.samples, plate_from_scanner).into_iter().enumerate() {
            if !v || self.seen[k] {
                continue;
            }
            self.seen[k] = true;
            let p = self.samples[k].p;
            let los = (p - eye).normalize();
            let a = los.cross(&Vec3::z()).try_normalize(1e-9).unwrap_or_else(Vec3::x);
            let b = los.cross(&a);
            let noisy = p
                + los * (NOISE_LOS_MM * gauss(rng))
                + a * (NOISE_ACROSS_MM * gauss(rng))
                + b * (NOISE_ACROSS_MM * gauss(rng));
            let q = scan_from_plate * Point3::from(noisy);
            out.extend([q.x as f32, q.y as f32, q.z as f32]);
        }
        out
    }

    /// The scan's frame in the plate frame (the first frame's true scanner pose).
    pub fn plate_from_scan(&self) -> Option<Iso> {
        self.plate_from_scan
    }

    /// Surface points seen so far, and all there are.
    pub fn coverage(&self) -> (usize, usize) {
        (self.seen.iter().filter(|s| **s).count(), self.samples.len())
    }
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
    }

    #[test]
    fn an_open_walls_ends_show_their_faces_and_a_closed_walls_seam_none() {
        let beads = [bead(0, 1.6), bead(1, 3.2)];
        let mut rng = SmallRng::seed_from_u64(4);
        let caps = cap_samples(&beads, &mut rng);
        // Every point beyond an end, at the profile's radius from the end's axis, its normal
        // pointing away from the axis and outward.
        for c in &caps {
            let (top, t) =
                if c.p.z > 1.6 { (true, (c.p.z - 1.6) / 1.6) } else { (false, c.p.z / 1.6) };
            let axis_x = if c.p.x < 5.0 { 0.0 } else { 10.0 };
            let r = ((c.p.x - axis_x).powi(2) + c.p.y.powi(2)).sqrt();
            assert!((r - 2.5 * profile(t, top)).abs() < 3e-3, "{c:?}");
            assert!((c.p.x - axis_x) * (axis_x - 5.0) >= -1e-9, "beyond its end: {c:?}");
            let radial = Vec3::new(c.p.x - axis_x, c.p.y, 0.0);
            assert!(c.n.dot(&radial) >= -1e-9, "{c:?}");
        }
        // Density: four half turns of the cross-section (Pappus: pi times the integral of
        // the radius along the arc), by quadrature here.
        let half_turn = |top: bool| {
            let n = 100_000;
            (0..n)
                .map(|i| {
                    let (t0, t1) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                    let (r0, r1) = (2.5 * profile(t0, top), 2.5 * profile(t1, top));
                    let ds = ((r1 - r0).powi(2) + (1.6 * (t1 - t0)).powi(2)).sqrt();
                    std::f64::consts::PI * 0.5 * (r0 + r1) * ds
                })
                .sum::<f64>()
        };
        let expect = 2.0 * (half_turn(false) + half_turn(true)) / (SPACING_MM * SPACING_MM);
        let got = caps.len() as f64;
        assert!(got >= expect && got < expect * 1.3, "{got} cap points for {expect}");
        // A closed square (10 mm sides, one layer): its start lies under its end, no faces.
        let corners = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 0.0)];
        let square: Vec<Bead> = corners
            .windows(2)
            .map(|w| Bead {
                start: Vec3::new(w[0].0, w[0].1, 1.6),
                end: Vec3::new(w[1].0, w[1].1, 1.6),
                ..bead(0, 1.6)
            })
            .collect();
        assert!(cap_samples(&square, &mut rng).is_empty());
        // Broken open (its last side left out): two ends, two faces.
        let open = cap_samples(&square[..3], &mut rng);
        assert!(open.len() as f64 > 0.9 * half_turn(true) / (SPACING_MM * SPACING_MM) * 2.0);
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

    /// The scanner looking at the middle of `beads`' wall (along x) from +y, `elevation_deg`
    /// above the plate, 250 mm away; its x along the wall.
    fn view_from_side(centre: Vec3, elevation_deg: f64) -> Iso {
        let e = elevation_deg.to_radians();
        let eye = centre + Vec3::new(0.0, e.cos(), e.sin()) * 250.0;
        let z = (centre - eye).normalize();
        let x = Vec3::x();
        let y = z.cross(&x);
        let r =
            nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        Iso::from_parts(
            nalgebra::Translation3::from(eye),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r),
        )
    }

    fn long_wall(layers: u32) -> Vec<Bead> {
        (0..layers)
            .map(|l| Bead {
                layer: l,
                start: Vec3::new(0.0, 0.0, 1.6 * (l + 1) as f64),
                end: Vec3::new(60.0, 0.0, 1.6 * (l + 1) as f64),
                height_mm: 1.6,
                width_mm: 5.0,
                t_s: 0.0,
                up: Vec3::z(),
            })
            .collect()
    }

    #[test]
    fn a_wall_hides_its_far_face_and_the_plate_in_its_shadow() {
        // Four layers (6.4 mm) seen from +y at 40 degrees: the plate behind the wall is in its
        // shadow where the line of sight passes through the wall. Truth by the ray's height
        // where it crosses the wall (no depth buffer): certainly hidden where it passes the
        // wall's middle plane more than 1 mm under the crest, certainly seen where it clears
        // the whole wall (out to its far foot) by 2 mm (a cell of the depth buffer).
        let beads = long_wall(4);
        let h = 6.4;
        let pose = view_from_side(Vec3::new(30.0, 0.0, 3.2), 40.0);
        let eye = pose.translation.vector;
        let mut scan = Scan::new(&beads, &mut SmallRng::seed_from_u64(11));
        let seen = visible(&scan.samples, &pose);
        let ray_z = |p: &Vec3, y: f64| eye.z * (1.0 - (y - eye.y) / (p.y - eye.y));
        let (mut hidden, mut hidden_seen, mut open, mut open_seen) = (0, 0, 0, 0);
        let (mut back, mut back_seen, mut front, mut front_seen) = (0, 0, 0, 0);
        for (s, v) in scan.samples.iter().zip(&seen) {
            // Away from the wall's ends (the view is oblique there).
            if s.p.x < 10.0 || s.p.x > 50.0 {
                continue;
            }
            if s.p.z == 0.0 && s.p.y < -3.0 {
                if ray_z(&s.p, 0.0) < h - 1.0 {
                    hidden += 1;
                    hidden_seen += *v as usize;
                } else if ray_z(&s.p, -2.5) > h + 2.0 {
                    open += 1;
                    open_seen += *v as usize;
                }
            } else if s.p.z > 0.0 && s.n.z.abs() < 0.3 {
                // The wall's steep faces: the far one faces away.
                if s.n.y < 0.0 {
                    back += 1;
                    back_seen += *v as usize;
                } else {
                    front += 1;
                    front_seen += *v as usize;
                }
            }
        }
        // The shadow's length: about h / tan(40 deg) = 7.6 mm behind the wall's middle.
        assert!(hidden > 300 && open > 200, "{hidden} hidden, {open} open plate points");
        assert_eq!(hidden_seen, 0, "{hidden_seen} of {hidden} plate points in the shadow seen");
        assert!(open_seen as f64 > 0.99 * open as f64, "{open_seen} of {open} open plate seen");
        assert!(back > 150 && back_seen == 0, "{back_seen} of {back} far-face points seen");
        assert!(front_seen as f64 > 0.99 * front as f64, "{front_seen} of {front} near face");
        // A frame gives what is seen, once: a second frame from the same pose gives nothing.
        let first = scan.frame(&pose, &mut SmallRng::seed_from_u64(1));
        assert_eq!(first.len() / 3, seen.iter().filter(|v| **v).count());
        assert!(scan.frame(&pose, &mut SmallRng::seed_from_u64(2)).is_empty());
        assert_eq!(scan.plate_from_scan(), Some(pose));
    }

    #[test]
    fn the_noise_lies_along_the_line_of_sight() {
        // Seen head-on, 250 mm away: each point's displacement from its clean sample across
        // the wall (within 2.3 degrees of the line of sight) is the noise along the line of
        // sight, along the wall the noise across it.
        let beads = long_wall(2);
        let pose = view_from_side(Vec3::new(30.0, 0.0, 0.8), 0.0);
        let mut scan = Scan::new(&beads, &mut SmallRng::seed_from_u64(3));
        let clean: Vec<Sample> = scan.samples.clone();
        let seen = visible(&clean, &pose);
        let pts = scan.frame(&pose, &mut SmallRng::seed_from_u64(4));
        // Back in the plate frame, paired with the clean points in order.
        let mut depth = Vec::new();
        let mut along = Vec::new();
        for (c, q) in
            clean.iter().zip(&seen).filter(|(_, v)| **v).map(|(c, _)| c).zip(pts.chunks(3))
        {
            let p = pose * Point3::new(q[0] as f64, q[1] as f64, q[2] as f64);
            if c.p.z > 0.0 && (c.p.x - 30.0).abs() < 10.0 {
                depth.push(p.y - c.p.y);
                along.push(p.x - c.p.x);
            }
        }
        let sd = |r: &[f64]| (r.iter().map(|x| x * x).sum::<f64>() / r.len() as f64).sqrt();
        assert!(depth.len() > 100, "{} points", depth.len());
        assert!((sd(&depth) / NOISE_LOS_MM - 1.0).abs() < 0.15, "depth sigma {}", sd(&depth));
        assert!((sd(&along) / NOISE_ACROSS_MM - 1.0).abs() < 0.15, "across {}", sd(&along));
    }
}
