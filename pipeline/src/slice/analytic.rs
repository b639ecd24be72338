//! The analytic slicer for surfaces of revolution r(z): layers a constant arc length h apart
//! along the profile (dz = ds / sqrt(1 + r'(z)^2), integrated with RK4), floor(2 pi r / spacing)
//! points per circle, exact normals; optional planar base layers of concentric circles.

use std::f64::consts::PI;

use super::{Layer, Segment, SliceConfig, Slices, StopReason};
use crate::error::Result;
use crate::parts::Revolution;
use crate::vec3::{Vec3, v3};

/// Slices a surface of revolution. The path runs clockwise seen from above, so that with the
/// outward normal the increment a = t x n points up the profile.
pub fn slice_revolution(
    rev: Revolution,
    source: &str,
    cfg: &SliceConfig,
    progress: &mut dyn FnMut(&Layer),
) -> Result<Slices> {
    let mut layers = Vec::new();
    let stop = slice_revolution_each(rev, cfg, &mut |layer| {
        progress(&layer);
        layers.push(layer);
        Ok(())
    })?;
    Ok(Slices { source: source.to_string(), config: cfg.clone(), layers, stop })
}

/// Slices a surface of revolution as [`slice_revolution`] does, handing each layer to `each`
/// in order as it is made. An error from `each` stops the slicing.
pub fn slice_revolution_each(
    rev: Revolution,
    cfg: &SliceConfig,
    each: &mut dyn FnMut(Layer) -> Result<()>,
) -> Result<StopReason> {
    cfg.validate()?;
    let mut made = 0usize;
    let z_start = cfg.base_layers as f64 * cfg.base_h_mm;
    for k in 0..cfg.base_layers {
        let z = k as f64 * cfg.base_h_mm;
        let r_wall = rev.r(z_start.min(rev.height()));
        let mut segments = Vec::new();
        let mut m = 0;
        loop {
            let r = r_wall - m as f64 * cfg.base_pitch_mm;
            if r < 0.5 * cfg.base_pitch_mm {
                break;
            }
            segments.push(planar_circle(r, z, cfg.spacing_mm));
            m += 1;
        }
        each(Layer { segments, height_mm: z })?;
        made += 1;
    }
    let mut z = z_start;
    let mut i = 0usize;
    let stop = loop {
        if z > rev.height() + 1e-9 {
            break StopReason::ProfileEnd;
        }
        if made >= cfg.max_layers {
            break StopReason::MaxLayers;
        }
        each(Layer {
            segments: vec![revolution_circle(rev, z, cfg.spacing_mm)],
            height_mm: z_start + i as f64 * cfg.h_mm,
        })?;
        made += 1;
        z = advance(rev, z, cfg.h_mm);
        i += 1;
    };
    Ok(stop)
}

/// The height reached after an arc length `ds` along the profile from z.
pub fn advance(rev: Revolution, z: f64, ds: f64) -> f64 {
    let f = |z: f64| 1.0 / (1.0 + rev.dr(z).powi(2)).sqrt();
    let steps = 8;
    let h = ds / steps as f64;
    let mut z = z;
    for _ in 0..steps {
        let k1 = f(z);
        let k2 = f(z + 0.5 * h * k1);
        let k3 = f(z + 0.5 * h * k2);
        let k4 = f(z + h * k3);
        z += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
    }
    z
}

fn circle_count(r: f64, spacing: f64) -> usize {
    ((2.0 * PI * r / spacing).floor() as usize).max(3)
}

fn revolution_circle(rev: Revolution, z: f64, spacing: f64) -> Segment {
    let n = circle_count(rev.r(z), spacing);
    let mut s = Segment { closed: true, ..Default::default() };
    for j in 0..n {
        let theta = -2.0 * PI * j as f64 / n as f64;
        let (sin, cos) = theta.sin_cos();
        let p = rev.point(theta, z);
        let nn = rev.normal(theta, z);
        let t = v3(sin, -cos, 0.0);
        s.points.push(p);
        s.normals.push(nn);
        s.tangents.push(t);
        s.increments.push(t.cross(&nn).normalize());
    }
    s
}

fn planar_circle(r: f64, z: f64, spacing: f64) -> Segment {
    let n = circle_count(r, spacing);
    let mut s = Segment { closed: true, ..Default::default() };
    for j in 0..n {
        let theta = -2.0 * PI * j as f64 / n as f64;
        let (sin, cos) = theta.sin_cos();
        let nn = v3(cos, sin, 0.0);
        let t = v3(sin, -cos, 0.0);
        s.points.push(v3(r * cos, r * sin, z));
        s.normals.push(nn);
        s.tangents.push(t);
        s.increments.push(Vec3::z());
    }
    s
}
