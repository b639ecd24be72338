//! The slice stage (REFERENCE.md §3): dense non-planar layers from a mesh (projection slicer)
//! or an analytic surface of revolution, optional spiral warping, and the `/plan/slices`
//! events. Pure and deterministic: the same input and config give the same bits, whatever
//! the number of threads.

mod analytic;
mod mesh_slicer;
pub mod project;
pub mod spill;
mod spiral;
pub mod stage;

pub use analytic::{slice_revolution, slice_revolution_each};
pub use mesh_slicer::{slice_mesh, slice_mesh_each};
pub use spiral::spiral_warp;
pub use stage::{
    SliceSummary, layer_rows, read_slices, slice_source, slice_source_each, slices_from_rows,
    slices_to_rows, write_slices,
};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::vec3::Vec3;

/// Slicing parameters; defaults from REFERENCE.md §3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SliceConfig {
    /// Layer separation along the increment direction (mm).
    pub h_mm: f64,
    /// Point spacing along a layer (mm).
    pub spacing_mm: f64,
    /// Mesh vertices of the local plane fit.
    pub neighbours: usize,
    /// A point within this distance (mm) of a vertex skips the hull test (REFERENCE.md §3).
    pub near_mm: f64,
    /// A point whose nearest vertex is farther than this (mm) is off the surface.
    pub far_mm: f64,
    /// Step and reach of the extension of segment ends towards the mesh edge (mm).
    pub extend_step_mm: f64,
    pub extend_max_mm: f64,
    /// Moving-average window of the increment directions (points).
    pub smooth: usize,
    /// Stop after this many layers whatever happens.
    pub max_layers: usize,
    /// Join consecutive closed layers into one continuous spiral.
    pub spiral: bool,
    /// Analytic parts: planar base layers of concentric circles below the wall.
    pub base_layers: usize,
    /// Height of one base layer (mm).
    pub base_h_mm: f64,
    /// Distance between the concentric circles of a base layer (mm).
    pub base_pitch_mm: f64,
}

impl Default for SliceConfig {
    fn default() -> Self {
        SliceConfig {
            h_mm: 0.1,
            spacing_mm: 0.5,
            neighbours: 50,
            near_mm: 1.0,
            far_mm: 10.0,
            extend_step_mm: 0.5,
            extend_max_mm: 5.0,
            smooth: 5,
            max_layers: 100_000,
            spiral: false,
            base_layers: 0,
            base_h_mm: 1.0,
            base_pitch_mm: 3.0,
        }
    }
}

impl SliceConfig {
    /// Checks every field; errors name the field.
    pub fn validate(&self) -> Result<()> {
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(field, format!("must be a positive number of mm, got {v}")))
            }
        };
        positive("h_mm", self.h_mm)?;
        positive("spacing_mm", self.spacing_mm)?;
        positive("far_mm", self.far_mm)?;
        if !(self.near_mm.is_finite() && self.near_mm >= 0.0 && self.near_mm <= self.far_mm) {
            return Err(Error::config("near_mm", "must be between 0 and far_mm"));
        }
        positive("extend_step_mm", self.extend_step_mm)?;
        positive("base_h_mm", self.base_h_mm)?;
        positive("base_pitch_mm", self.base_pitch_mm)?;
        if !(self.extend_max_mm.is_finite() && self.extend_max_mm >= 0.0) {
            return Err(Error::config("extend_max_mm", "must be >= 0"));
        }
        if self.neighbours < 3 {
            return Err(Error::config("neighbours", "a plane fit needs at least 3 vertices"));
        }
        if self.smooth == 0 {
            return Err(Error::config("smooth", "the window must hold at least 1 point"));
        }
        if self.h_mm > 10.0 * self.spacing_mm.max(1.0) {
            return Err(Error::config("h_mm", "layer separation is implausibly large"));
        }
        Ok(())
    }

    /// sha256 of the canonical JSON of the config: recorded with the stage's outputs.
    pub fn hash(&self) -> String {
        use sha2::Digest;
        let json = serde_json::to_vec(self).unwrap_or_default();
        hex::encode(sha2::Sha256::digest(json))
    }
}

/// A run of points along a layer, with their frames.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Segment {
    pub points: Vec<Vec3>,
    /// Outward unit normals.
    pub normals: Vec<Vec3>,
    /// Unit tangents along the direction of travel.
    pub tangents: Vec<Vec3>,
    /// Unit increment directions a = t x n (towards the next layer, along the surface).
    pub increments: Vec<Vec3>,
    /// The last point connects back to the first.
    pub closed: bool,
}

impl Segment {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Path length (mm), including the closing edge of a closed segment.
    pub fn length(&self) -> f64 {
        let open: f64 = self.points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        match (self.closed, self.points.first(), self.points.last()) {
            (true, Some(a), Some(b)) => open + (a - b).norm(),
            _ => open,
        }
    }

    /// A segment from points and normals: tangents by central differences, increments
    /// a = t x n smoothed over `window` points and kept orthogonal to n.
    pub fn from_points(points: Vec<Vec3>, normals: Vec<Vec3>, closed: bool, window: usize) -> Self {
        let n = points.len();
        let at = |i: isize| -> Vec3 {
            if closed {
                points[i.rem_euclid(n as isize) as usize]
            } else {
                points[i.clamp(0, n as isize - 1) as usize]
            }
        };
        let tangents: Vec<Vec3> = (0..n as isize)
            .map(|i| (at(i + 1) - at(i - 1)).try_normalize(0.0).unwrap_or_else(Vec3::x))
            .collect();
        let raw: Vec<Vec3> = tangents.iter().zip(&normals).map(|(t, nn)| t.cross(nn)).collect();
        let half = (window.max(1) / 2) as isize;
        let increments = (0..n as isize)
            .map(|i| {
                let mut sum = Vec3::zeros();
                for k in -half..=half {
                    let j = if closed {
                        (i + k).rem_euclid(n as isize)
                    } else {
                        (i + k).clamp(0, n as isize - 1)
                    };
                    sum += raw[j as usize];
                }
                let nn = normals[i as usize];
                let a = sum - nn * sum.dot(&nn);
                a.try_normalize(0.0).unwrap_or(raw[i as usize])
            })
            .collect();
        Segment { points, normals, tangents, increments, closed }
    }
}

/// One dense layer.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Layer {
    pub segments: Vec<Segment>,
    /// Distance from layer 0 along the increments (mm): index x h for wall layers.
    pub height_mm: f64,
}

impl Layer {
    pub fn points(&self) -> usize {
        self.segments.iter().map(Segment::len).sum()
    }
}

/// Why slicing stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// A layer had no points: the top of the surface was reached.
    EmptyLayer,
    /// An analytic profile reached its height.
    ProfileEnd,
    /// `max_layers` was reached.
    MaxLayers,
}

/// The result of slicing.
#[derive(Debug, Clone, PartialEq)]
pub struct Slices {
    /// What was sliced (a part name or a mesh file).
    pub source: String,
    pub config: SliceConfig,
    pub layers: Vec<Layer>,
    pub stop: StopReason,
}

pub use project::Sample;

/// Resamples a polyline of samples to uniform spacing by arc length. Open: both ends kept,
/// round(L / spacing) intervals. Closed: floor(L / spacing) points from the first sample.
pub(crate) fn resample(samples: &[Sample], closed: bool, spacing: f64) -> Vec<Sample> {
    if samples.len() < 2 {
        return samples.to_vec();
    }
    let mut pts: Vec<Sample> = samples.to_vec();
    if closed {
        pts.push(samples[0]);
    }
    let mut cum = Vec::with_capacity(pts.len());
    cum.push(0.0);
    for w in pts.windows(2) {
        cum.push(cum[cum.len() - 1] + (w[1].p - w[0].p).norm());
    }
    let total = cum[cum.len() - 1];
    if total <= 0.0 {
        return vec![samples[0]];
    }
    let (count, step) = if closed {
        let n = ((total / spacing).floor() as usize).max(3);
        (n, total / n as f64)
    } else {
        let n = ((total / spacing).round() as usize).max(1);
        (n + 1, total / n as f64)
    };
    // Tangents (per unit of chord length) for cubic Hermite interpolation: a point between
    // two samples then lies on the curve to O(spacing^4), where a chord would cut inside a
    // curved layer by spacing^2 / 8r and bias every later layer.
    let m = pts.len();
    let tangent = |i: usize| -> Vec3 {
        let (prev, next) = match (i, closed) {
            (0, true) => (m - 2, 1),
            (i, true) if i == m - 1 => (m - 2, 1),
            (0, false) => (0, 1),
            (i, false) if i == m - 1 => (m - 2, m - 1),
            (i, _) => (i - 1, i + 1),
        };
        let d = pts[next].p - pts[prev].p;
        let len = d.norm();
        if len > 0.0 { d / len } else { Vec3::zeros() }
    };
    // At a sharp corner (a turn of more than ~15 degrees between chords) a cubic would
    // round the corner off the surface: interpolate linearly there.
    let sharp = |i: usize| -> bool {
        let (prev, next) = match (i, closed) {
            (0, true) | (_, true) if i == 0 || i == m - 1 => (m - 2, 1),
            (0, false) => return false,
            (i, false) if i == m - 1 => return false,
            (i, _) => (i - 1, i + 1),
        };
        let at = if i == m - 1 { 0 } else { i };
        let (d0, d1) = (pts[at].p - pts[prev].p, pts[next].p - pts[at].p);
        d0.dot(&d1) < (15f64.to_radians()).cos() * d0.norm() * d1.norm()
    };
    let tangents: Vec<Vec3> = (0..m).map(tangent).collect();
    let linear: Vec<bool> = (0..m - 1).map(|i| sharp(i) || sharp(i + 1)).collect();
    let mut out = Vec::with_capacity(count);
    let mut seg = 0;
    for k in 0..count {
        let s = if !closed && k == count - 1 { total } else { k as f64 * step };
        while seg + 1 < cum.len() - 1 && cum[seg + 1] < s {
            seg += 1;
        }
        let len = cum[seg + 1] - cum[seg];
        let f = if len > 0.0 { ((s - cum[seg]) / len).clamp(0.0, 1.0) } else { 0.0 };
        let (a, b) = (pts[seg], pts[seg + 1]);
        let n = (a.n * (1.0 - f) + b.n * f).try_normalize(0.0).unwrap_or(a.n);
        let (f2, f3) = (f * f, f * f * f);
        let p = if linear[seg] {
            a.p * (1.0 - f) + b.p * f
        } else {
            a.p * (2.0 * f3 - 3.0 * f2 + 1.0)
                + tangents[seg] * (len * (f3 - 2.0 * f2 + f))
                + b.p * (3.0 * f2 - 2.0 * f3)
                + tangents[seg + 1] * (len * (f3 - f2))
        };
        out.push(Sample { p, n });
    }
    out
}
