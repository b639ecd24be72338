//! Spiral warping (REFERENCE.md §3): p'_{i+1}(s) = s p_{i+1}(s) + (1 - s) p_i(s), s the path
//! length fraction, so each closed layer ends where the next begins and the arc never stops.
//! Layers are matched by path fraction, so consecutive layers may hold different counts.

use super::{Layer, Sample, Segment, Slices};
use crate::vec3::Vec3;

/// Warps every run of consecutive single-loop layers into one continuous spiral. A warped
/// layer is an open segment from the start of the layer below to its own start (which the
/// next warped layer starts from). Layers that are not one closed loop are left as they are.
pub fn spiral_warp(slices: &Slices) -> Slices {
    let single_loop = |l: &Layer| l.segments.len() == 1 && l.segments[0].closed;
    let mut out = slices.clone();
    for i in 1..slices.layers.len() {
        let (below, this) = (&slices.layers[i - 1], &slices.layers[i]);
        if !(single_loop(below) && single_loop(this)) {
            continue;
        }
        let (lo, hi) = (&below.segments[0], &this.segments[0]);
        let hi_pts = closed_polyline(hi);
        let fractions = path_fractions(&hi_pts);
        let lo_pts = closed_polyline(lo);
        let lo_f = path_fractions(&lo_pts);
        let mut points = Vec::with_capacity(hi_pts.len());
        let mut normals = Vec::with_capacity(hi_pts.len());
        for (k, &s) in fractions.iter().enumerate() {
            let below_at = at_fraction(&lo_pts, &lo_f, s);
            let p = hi_pts[k].p * s + below_at.p * (1.0 - s);
            let n = (hi_pts[k].n * s + below_at.n * (1.0 - s))
                .try_normalize(0.0)
                .unwrap_or(hi_pts[k].n);
            points.push(p);
            normals.push(n);
        }
        out.layers[i].segments =
            vec![Segment::from_points(points, normals, false, slices.config.smooth)];
    }
    out
}

/// A closed segment's samples with the first repeated at the end.
fn closed_polyline(seg: &Segment) -> Vec<Sample> {
    let mut v: Vec<Sample> =
        seg.points.iter().zip(&seg.normals).map(|(&p, &n)| Sample { p, n }).collect();
    if let Some(&first) = v.first() {
        v.push(first);
    }
    v
}

fn path_fractions(pts: &[Sample]) -> Vec<f64> {
    let mut cum = vec![0.0];
    for w in pts.windows(2) {
        cum.push(cum[cum.len() - 1] + (w[1].p - w[0].p).norm());
    }
    let total = cum[cum.len() - 1].max(f64::MIN_POSITIVE);
    let mut f: Vec<f64> = cum.iter().map(|c| c / total).collect();
    if let Some(last) = f.last_mut() {
        *last = 1.0;
    }
    f
}

/// The point at path fraction s of a closed polyline with fractions `f`.
fn at_fraction(pts: &[Sample], f: &[f64], s: f64) -> Sample {
    let k = f.partition_point(|&x| x < s).clamp(1, pts.len() - 1);
    let (a, b) = (pts[k - 1], pts[k]);
    let span = f[k] - f[k - 1];
    let u = if span > 0.0 { ((s - f[k - 1]) / span).clamp(0.0, 1.0) } else { 0.0 };
    let n: Vec3 = (a.n * (1.0 - u) + b.n * u).try_normalize(0.0).unwrap_or(a.n);
    Sample { p: a.p * (1.0 - u) + b.p * u, n }
}
