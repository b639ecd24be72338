//! The tracker stage (REFERENCE.md §8), frame by frame and pure: IR frames in, `/track/frame`
//! and `/track/layer` rows out.
//!
//! - The torch: an edge map of the torch's bottom cut from a reference frame
//!   ([`TorchTemplate`]) is matched by normalised cross-correlation against the edge map of
//!   each frame, in a window around the last match (the whole frame when lost). The template's
//!   bottom centre is the contact tip. The edge map is Sobel magnitude over a threshold (the
//!   "Canny-like" map without thinning: the match needs the torch's outline, not one-pixel
//!   edges).
//! - The flame/pool: no flame in a frame whose maximum is below 1.2e4 counts; otherwise counts
//!   above max(1e4, 0.8 x the frame's maximum), 4-connected components of more than 10 px,
//!   the one with the highest mean.
//! - Wire stick-out: |pool - tip| in pixels (the pool at the glow's far edge from the torch:
//!   its top edge plus its width, both interpolated to a sub-pixel at the threshold crossing,
//!   which the bead hiding its lower part does not move), in mm through the pinhole model at the camera's
//!   aim distance, corrected for the wire's foreshortening (the wire hangs along gravity; the
//!   frame carries the camera's pose); smoothed as 0.2 new + 0.8 x the mean of the last 30.
//! - Per layer: the mean stick-out, a height estimate, and the next dense slice:
//!   `increment = nominal + k (target - measured)` in pixels (k = 2 slices per pixel), clamped
//!   to [0.5, 2] x nominal.
//!
//! Pixel work is hand-written (a 3x3 Sobel, a flood fill, a windowed NCC) rather than taken
//! from imageproc: it runs on a window of a few thousand pixels per frame at thousands of
//! frames per second, and imageproc's full-frame Canny and template matching would cost more
//! than the whole budget.

use nalgebra::{Quaternion, UnitQuaternion};
use waam_schemas::config::IrCameraConfig;
use waam_schemas::rows::{IrFrame, TrackFrame, TrackLayer};

use crate::vec3::Vec3;
use crate::{Error, Result};

fn bad(message: String) -> Error {
    Error::Stage { stage: "track", message }
}

/// The tracker's settings (REFERENCE.md §8 where it gives them).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackConfig {
    /// Pool threshold: max(`pool_floor_counts`, `pool_share_of_max` x the frame maximum).
    pub pool_floor_counts: f64,
    pub pool_share_of_max: f64,
    pub pool_min_area_px: u32,
    /// No flame in a frame whose maximum stays below this (REFERENCE §8's 1.2e4 counts): the
    /// warm wire and nozzle of a frame caught between arc-off and re-strike are not a pool.
    pub flame_min_counts: f64,
    /// Sobel magnitude (counts per pixel) above which a pixel is an edge.
    pub edge_threshold: f64,
    /// How far from the last match the torch is searched (px).
    pub search_radius_px: i32,
    /// Below this normalised cross-correlation the torch is not found.
    pub min_ncc: f64,
    /// Smoothing: the new sample's weight, and the history length it starts after.
    pub smoothing_new: f64,
    pub smoothing_history: usize,
    /// Adaptive layers: slices per pixel of stick-out error, the target (mm; unset, the
    /// cell's torch stick-out, `tools.torch.stickout_mm` of `cell.toml`, which a print
    /// records here; with neither, and until the calibration below sets one, no stick-out
    /// error is corrected), the clamp as multiples of the nominal increment.
    pub gain_slices_per_px: f64,
    pub target_stickout_mm: Option<f64>,
    /// When above 0, the target is the mean stick-out (px) over the first layer with at least
    /// this many measured frames instead (what an operator sets from a good reference layer:
    /// it cancels the image model's bias, a pixel or so here).
    pub calibrate_target_frames: usize,
    pub min_increment_share: f64,
    pub max_increment_share: f64,
    /// Adapt the next layer's travel speed from the flame intensity (REFERENCE.md §8, off
    /// unless asked): `v = base + gain (reference - flame)`, clamped to [min, max] (mm/s),
    /// `flame` the layer's mean pool-blob counts over its arc-on frames. The reference
    /// constants are the testbed's (its A320 read the flame near 19,000 counts); a camera
    /// whose flame saturates its counts reads full scale, and the speed goes to its floor.
    pub flame_speed: bool,
    pub flame_speed_base_mm_per_s: f64,
    pub flame_reference_counts: f64,
    pub flame_gain_mm_per_s_per_count: f64,
    pub flame_speed_min_mm_per_s: f64,
    pub flame_speed_max_mm_per_s: f64,
    /// Online refinement of the height model (REFERENCE.md §7: recursive least squares with
    /// a forgetting factor of 0.99): the share of the modelled layer height the layers
    /// really reach, estimated from the tracker's own height estimates with this forgetting
    /// factor, scales the nominal increment; 0 (the default) turns it off. Off because the
    /// estimates read the layers low by 0.02-0.06 mm on the virtual bell (the stick-out
    /// barely moves as the wall overbuilds), and refined on them the closed loop overbuilt:
    /// 0.12 mm RMS against 0.06 without (`waam bench closed-loop --parts bell --seeds 1`).
    pub refine_forgetting: f64,
}

impl Default for TrackConfig {
    fn default() -> Self {
        TrackConfig {
            pool_floor_counts: 1e4,
            pool_share_of_max: 0.8,
            pool_min_area_px: 10,
            flame_min_counts: 1.2e4,
            edge_threshold: 60.0,
            search_radius_px: 12,
            min_ncc: 0.5,
            smoothing_new: 0.2,
            smoothing_history: 30,
            gain_slices_per_px: 2.0,
            target_stickout_mm: None,
            calibrate_target_frames: 30,
            min_increment_share: 0.5,
            max_increment_share: 2.0,
            flame_speed: false,
            flame_speed_base_mm_per_s: 10.0,
            flame_reference_counts: 19000.0,
            flame_gain_mm_per_s_per_count: 0.05,
            flame_speed_min_mm_per_s: 7.0,
            flame_speed_max_mm_per_s: 15.0,
            refine_forgetting: 0.0,
        }
    }
}

impl TrackConfig {
    /// The travel speed the flame intensity `flame_counts` asks for (mm/s).
    pub fn flame_speed_mm_per_s(&self, flame_counts: f64) -> f64 {
        (self.flame_speed_base_mm_per_s
            + self.flame_gain_mm_per_s_per_count * (self.flame_reference_counts - flame_counts))
            .clamp(self.flame_speed_min_mm_per_s, self.flame_speed_max_mm_per_s)
    }
}

/// Radiometric counts to temperature (°C) with emissivity `emissivity`, inverting
/// `counts = J1 (τ (ε S(T) + (1 - ε) S(T_refl)) + (1 - τ) S(T_atm)) + J0`, `S(T) = R / (e^(B/T) - F)`.
pub fn counts_to_celsius(counts: f64, emissivity: f64, cam: &IrCameraConfig) -> f64 {
    let planck = |t_k: f64| cam.planck_r / ((cam.planck_b / t_k).exp() - cam.planck_f);
    let s = (counts - cam.j0) / cam.j1;
    let atm = planck(cam.atmosphere_temp_c + 273.15);
    let refl = planck(cam.reflected_temp_c + 273.15);
    let obj = (s - (1.0 - cam.transmission) * atm) / cam.transmission;
    let st = (obj - (1.0 - emissivity) * refl) / emissivity;
    if st <= 0.0 {
        return f64::NAN;
    }
    cam.planck_b / (cam.planck_r / st + cam.planck_f).ln() - 273.15
}

/// Temperature (°C) to radiometric counts with emissivity `emissivity`: the forward model
/// [`counts_to_celsius`] inverts.
pub fn celsius_to_counts(t_c: f64, emissivity: f64, cam: &IrCameraConfig) -> f64 {
    let planck = |t_k: f64| cam.planck_r / ((cam.planck_b / t_k).exp() - cam.planck_f);
    let refl = planck(cam.reflected_temp_c + 273.15);
    let atm = planck(cam.atmosphere_temp_c + 273.15);
    let obj = emissivity * planck(t_c + 273.15) + (1.0 - emissivity) * refl;
    cam.j1 * (cam.transmission * obj + (1.0 - cam.transmission) * atm) + cam.j0
}

/// The counts' full scale: a pixel there has saturated the camera's sensor.
pub const FULL_SCALE_COUNTS: u16 = u16::MAX;

/// The first count outside the camera's calibrated range: the top of its range or the
/// counts' full scale, whichever comes first.
pub fn saturation_counts(cam: &IrCameraConfig) -> f64 {
    celsius_to_counts(cam.calibrated_max_c, cam.emissivity, cam).min(f64::from(FULL_SCALE_COUNTS))
}

/// A binary edge map (1 = edge) of `counts` over the window `[u0, u1) x [v0, v1)`: Sobel
/// magnitude above `thr` (pixels outside the frame repeat the border).
fn edges(counts: &[u16], width: usize, win: (usize, usize, usize, usize), thr: f64) -> Vec<f32> {
    let (u0, v0, u1, v1) = win;
    let (w, h) = (u1 - u0, v1 - v0);
    let height = counts.len() / width;
    let thr2 = (thr * thr * 16.0) as i64;
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let v = v0 + y;
        let rows = [v.saturating_sub(1), v, (v + 1).min(height - 1)]
            .map(|r| &counts[r * width..(r + 1) * width]);
        for x in 0..w {
            let u = u0 + x;
            let (um, up) = (u.saturating_sub(1), (u + 1).min(width - 1));
            let p = |r: usize, c: usize| i64::from(rows[r][c]);
            let gx = p(0, up) + 2 * p(1, up) + p(2, up) - p(0, um) - 2 * p(1, um) - p(2, um);
            let gy = p(2, um) + 2 * p(2, u) + p(2, up) - p(0, um) - 2 * p(0, u) - p(0, up);
            if gx * gx + gy * gy > thr2 {
                out[y * w + x] = 1.0;
            }
        }
    }
    out
}

/// The torch's bottom as an edge template, and where the contact tip lies in it.
#[derive(Debug, Clone, PartialEq)]
pub struct TorchTemplate {
    pub width: usize,
    pub height: usize,
    /// Zero-mean, unit-norm edge map (row-major).
    weights: Vec<f32>,
    /// Its edge pixels (row-major indices), their share m of the template and |e - m|.
    edge_offsets: Vec<usize>,
    edge_share: f32,
    edge_norm: f32,
    /// The contact tip (the torch's bottom centre) in template pixels.
    pub tip: (f64, f64),
    /// Where the tip was in the reference frame (px): the first search goes there.
    pub reference_tip: (f64, f64),
}

impl TorchTemplate {
    /// Half-width and height above the tip of the template window (px).
    const HALF_W: usize = 24;
    const ABOVE: usize = 40;
    const BELOW: usize = 6;

    /// Cuts the template from `frame`: the torch is the largest 4-connected region warmer
    /// than the background by 80 to 1,500 counts (a nozzle, not the wire, the pool or fresh
    /// bead); its lowest rows' centre is the contact tip.
    pub fn from_frame(frame: &IrFrame, cfg: &TrackConfig) -> Result<Self> {
        let (w, h) = check_frame(frame)?;
        let mut sorted: Vec<u16> = frame.counts.clone();
        let mid = sorted.len() / 2;
        let background = f64::from(*sorted.select_nth_unstable(mid).1);
        let mask: Vec<bool> = frame
            .counts
            .iter()
            .map(|c| {
                let d = f64::from(*c) - background;
                d > 80.0 && d < 1500.0
            })
            .collect();
        let comps = components(&mask, w, h);
        let Some(torch) = comps.iter().max_by_key(|c| c.len()) else {
            return Err(bad(format!(
                "frame {}: no torch-like region to cut a template from",
                frame.seq
            )));
        };
        if torch.len() < 50 {
            return Err(bad(format!(
                "frame {}: the largest warm region has {} px, too small for the torch",
                frame.seq,
                torch.len()
            )));
        }
        let bottom = torch.iter().map(|i| i / w).max().unwrap_or(0);
        let low: Vec<usize> =
            torch.iter().filter(|i| *i / w + 2 >= bottom).map(|i| i % w).collect();
        let tip_u = low.iter().sum::<usize>() as f64 / low.len() as f64 + 0.5;
        let tip_v = bottom as f64 + 1.0;
        let u0 = (tip_u as usize).saturating_sub(Self::HALF_W);
        let v0 = (tip_v as usize).saturating_sub(Self::ABOVE);
        let u1 = (u0 + 2 * Self::HALF_W).min(w);
        let v1 = (tip_v as usize + Self::BELOW).min(h);
        let e = edges(&frame.counts, w, (u0, v0, u1, v1), cfg.edge_threshold);
        let weights = normalise(&e).ok_or_else(|| {
            bad(format!(
                "frame {}: the torch region has no edges (threshold {})",
                frame.seq, cfg.edge_threshold
            ))
        })?;
        Ok(TorchTemplate::with_weights(
            u1 - u0,
            v1 - v0,
            weights,
            (tip_u - u0 as f64, tip_v - v0 as f64),
            (tip_u, tip_v),
        ))
    }

    /// A template from an image of the torch (a research tool's template, `.npy`): its
    /// values, row-major, `width` wide, mapped linearly onto `span_counts` of camera counts
    /// (the image's units are its own), and its edges taken as a frame's are. The contact
    /// tip is the image's bottom centre, the convention of the research tracker; the first
    /// search goes to `reference_tip` (px of the camera's frame).
    pub fn from_image(
        values: &[f64],
        width: usize,
        span_counts: f64,
        reference_tip: (f64, f64),
        cfg: &TrackConfig,
        name: &str,
    ) -> Result<Self> {
        let height = values.len() / width.max(1);
        if width < 3 || height < 3 || width * height != values.len() {
            return Err(bad(format!(
                "{name}: a torch image must be at least 3 x 3 px, found {} values {width} wide",
                values.len()
            )));
        }
        let counts = image_counts(values, span_counts);
        let e = edges(&counts, width, (0, 0, width, height), cfg.edge_threshold);
        let weights = normalise(&e).ok_or_else(|| {
            bad(format!("{name}: the image has no edges (threshold {})", cfg.edge_threshold))
        })?;
        Ok(TorchTemplate::with_weights(
            width,
            height,
            weights,
            (width as f64 / 2.0, height as f64),
            reference_tip,
        ))
    }

    fn with_weights(
        width: usize,
        height: usize,
        weights: Vec<f32>,
        tip: (f64, f64),
        reference_tip: (f64, f64),
    ) -> Self {
        let edge_offsets: Vec<usize> = (0..weights.len()).filter(|i| weights[*i] > 0.0).collect();
        let n = weights.len().max(1) as f32;
        let k = edge_offsets.len() as f32;
        let m = k / n;
        let edge_norm = (k * (1.0 - m).powi(2) + (n - k) * m * m).sqrt().max(1e-6);
        TorchTemplate {
            width,
            height,
            weights,
            edge_offsets,
            edge_share: m,
            edge_norm,
            tip,
            reference_tip,
        }
    }

    /// Bytes for storage (a log attachment): a small header and the weights.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = b"waam-torch-template 1\n".to_vec();
        for v in [
            self.width as f64,
            self.height as f64,
            self.tip.0,
            self.tip.1,
            self.reference_tip.0,
            self.reference_tip.1,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for w in &self.weights {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out
    }

    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self> {
        let head = b"waam-torch-template 1\n";
        let body = bytes
            .strip_prefix(head.as_slice())
            .ok_or_else(|| bad(format!("{name}: not a torch template (bad header)")))?;
        if body.len() < 48 {
            return Err(bad(format!("{name}: truncated torch template")));
        }
        let f = |k: usize| f64::from_le_bytes(body[k * 8..k * 8 + 8].try_into().unwrap_or([0; 8]));
        let (width, height) = (f(0) as usize, f(1) as usize);
        let rest = &body[48..];
        if width == 0 || height == 0 || rest.len() != width * height * 4 {
            return Err(bad(format!(
                "{name}: template of {width}x{height} with {} weight bytes",
                rest.len()
            )));
        }
        let weights =
            rest.chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4]))).collect();
        Ok(TorchTemplate::with_weights(width, height, weights, (f(2), f(3)), (f(4), f(5))))
    }
}

/// Zero mean, unit norm; `None` for a flat map.
/// An image's values as camera counts: its range onto `span_counts` above 1,000 counts.
pub fn image_counts(values: &[f64], span_counts: f64) -> Vec<u16> {
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let k = if hi > lo { span_counts / (hi - lo) } else { 0.0 };
    values.iter().map(|v| (1000.0 + (v - lo) * k).round().clamp(0.0, 65535.0) as u16).collect()
}

fn normalise(v: &[f32]) -> Option<Vec<f32>> {
    let mean = v.iter().sum::<f32>() / v.len() as f32;
    let out: Vec<f32> = v.iter().map(|x| x - mean).collect();
    let norm = out.iter().map(|x| x * x).sum::<f32>().sqrt();
    (norm > 1e-6).then(|| out.iter().map(|x| x / norm).collect())
}

/// 4-connected components of `mask` (pixel indices of each).
fn components(mask: &[bool], w: usize, h: usize) -> Vec<Vec<usize>> {
    let mut seen = vec![false; mask.len()];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        let mut comp = Vec::new();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            comp.push(i);
            let (u, v) = (i % w, i / w);
            let mut visit = |j: usize| {
                if mask[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if u > 0 {
                visit(i - 1);
            }
            if u + 1 < w {
                visit(i + 1);
            }
            if v > 0 {
                visit(i - w);
            }
            if v + 1 < h {
                visit(i + w);
            }
        }
        out.push(comp);
    }
    out
}

fn check_frame(frame: &IrFrame) -> Result<(usize, usize)> {
    let (w, h) = (usize::from(frame.width), usize::from(frame.height));
    if w < 16 || h < 16 || frame.counts.len() != w * h {
        return Err(bad(format!(
            "frame {}: {} counts for a {w}x{h} frame (expected {})",
            frame.seq,
            frame.counts.len(),
            w * h
        )));
    }
    if frame.format != "counts_u16" {
        return Err(bad(format!(
            "frame {}: format {:?}, expected \"counts_u16\"",
            frame.seq, frame.format
        )));
    }
    Ok((w, h))
}

/// The pool: (centroid u, v, area, mean counts, the blob's far edge from the torch). The
/// far edge is the blob's top edge plus its width: the glow is round, and its width and top
/// survive the bead hiding its lower part, which moves the centroid.
/// The flame/pool blob of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pool {
    /// Centroid (px).
    u: f64,
    v: f64,
    area: u32,
    mean_counts: f64,
    /// The glow's far edge below the torch (v, px).
    far_v: f64,
    /// Pixels at or above the saturation counts given.
    saturated: u32,
}

fn pool(frame: &IrFrame, w: usize, h: usize, cfg: &TrackConfig, saturation: f64) -> Option<Pool> {
    let max = f64::from(*frame.counts.iter().max()?);
    if max < cfg.flame_min_counts {
        return None;
    }
    let thr = (cfg.pool_share_of_max * max).max(cfg.pool_floor_counts);
    let mask: Vec<bool> = frame.counts.iter().map(|c| f64::from(*c) >= thr).collect();
    components(&mask, w, h)
        .into_iter()
        .filter(|c| c.len() as u32 > cfg.pool_min_area_px)
        .map(|c| {
            let n = c.len() as f64;
            let mean = c.iter().map(|i| f64::from(frame.counts[*i])).sum::<f64>() / n;
            let u = c.iter().map(|i| (i % w) as f64 + 0.5).sum::<f64>() / n;
            let v = c.iter().map(|i| (i / w) as f64 + 0.5).sum::<f64>() / n;
            let saturated =
                c.iter().filter(|i| f64::from(frame.counts[**i]) >= saturation).count() as u32;
            let far_v = glow_far_edge(frame, w, &c, thr);
            Pool { u, v, area: c.len() as u32, mean_counts: mean, far_v, saturated }
        })
        .max_by(|a, b| a.mean_counts.total_cmp(&b.mean_counts))
}

/// The glow's far edge below the torch (v, px) to a sub-pixel: a circle fitted (Kasa's
/// algebraic fit) to the blob's visible upper boundary, its centre plus its radius. The
/// boundary points are the threshold crossings, interpolated linearly between the last pixel
/// inside and the first outside: down each column from above, and across each row from the
/// top to the widest row (below it the bead in front hides the glow). Whole-pixel edges (0.7
/// mm of wire here) would hide the 0.05 mm-per-layer drifts the adaptive layers must correct,
/// since the camera follows the torch and the image barely moves. With too few points for a
/// fit, or a fit whose diameter is not the blob's width (not round): the top row plus the
/// width.
fn glow_far_edge(frame: &IrFrame, w: usize, comp: &[usize], thr: f64) -> f64 {
    let at = |x: usize, y: usize| f64::from(frame.counts[y * w + x]);
    // How far from an inside value `a` towards an outside value `b` the threshold lies.
    let cross = |a: f64, b: f64| if a > b { ((a - thr) / (a - b)).clamp(0.0, 1.0) } else { 0.0 };
    let mut points: Vec<(f64, f64)> = Vec::new();
    let mut rows: std::collections::BTreeMap<usize, (usize, usize)> = Default::default();
    for &i in comp {
        let (x, y) = (i % w, i / w);
        let e = rows.entry(y).or_insert((x, x));
        *e = (e.0.min(x), e.1.max(x));
        if y > 0 && at(x, y - 1) < thr {
            points.push((x as f64 + 0.5, y as f64 + 0.5 - cross(at(x, y), at(x, y - 1))));
        }
    }
    let Some((&top, _)) = rows.first_key_value() else { return 0.0 };
    let sides: Vec<(usize, f64, f64)> = rows
        .iter()
        .map(|(&y, &(x0, x1))| {
            let left =
                if x0 == 0 { 0.0 } else { x0 as f64 + 0.5 - cross(at(x0, y), at(x0 - 1, y)) };
            let right = if x1 + 1 >= w {
                w as f64
            } else {
                x1 as f64 + 0.5 + cross(at(x1, y), at(x1 + 1, y))
            };
            (y, left, right)
        })
        .collect();
    let widest = sides.iter().map(|s| s.2 - s.1).fold(0.0, f64::max);
    let centre_row = sides.iter().find(|s| s.2 - s.1 >= widest - 1e-9).map_or(top, |s| s.0);
    for &(y, left, right) in sides.iter().take_while(|s| s.0 <= centre_row) {
        points.push((left, y as f64 + 0.5));
        points.push((right, y as f64 + 0.5));
    }
    let fallback = top as f64 + widest;
    if points.len() < 6 {
        return fallback;
    }
    // x^2 + y^2 + D x + E y + F = 0 in least squares, about the points' mean for conditioning.
    let n = points.len() as f64;
    let (mx, my) = points.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for &(x, y) in &points {
        let (x, y) = (x - mx, y - my);
        let row = nalgebra::Vector3::new(x, y, 1.0);
        ata += row * row.transpose();
        atb -= row * (x * x + y * y);
    }
    match ata.lu().solve(&atb) {
        Some(s) => {
            let (cx, cy) = (-s[0] / 2.0, -s[1] / 2.0);
            let r2 = cx * cx + cy * cy - s[2];
            if r2 > 0.0 && (2.0 * r2.sqrt() - widest).abs() < 0.25 * widest {
                my + cy + r2.sqrt()
            } else {
                fallback
            }
        }
        None => fallback,
    }
}

/// The tracker's state through a print.
#[derive(Debug, Clone)]
pub struct Tracker {
    pub cfg: TrackConfig,
    cam: IrCameraConfig,
    template: TorchTemplate,
    last_tip: Option<(f64, f64)>,
    history: Vec<f64>,
    // This layer's sums.
    frames: u32,
    torch_found: u32,
    pool_found: u32,
    stick_px: Vec<f64>,
    stick_mm: Vec<f64>,
    pool_temp_c: Vec<f64>,
    pool_saturated_frames: u32,
    /// The layer's pool-blob mean counts, summed, and how many frames.
    flame_sum: f64,
    flame_frames: u32,
    /// [`saturation_counts`] of the camera.
    saturation: f64,
    /// The nominal increment unrounded (slices), when the plan gives it: the layers follow
    /// it on average, the rounding's remainder carried to the next layer's choice.
    pub nominal_exact: Option<f64>,
    /// What the last choice's rounding left (slices, within ±0.5), and the slice of the
    /// last layer closed.
    carry_slices: f64,
    last_slice: Option<u32>,
    /// The height model's speed exponent and the nominal's speed (mm/s), when known: the
    /// nominal follows a speed the flame adaptation sets.
    pub speed_model: Option<(f64, f64)>,
    /// The speed the layer in progress was asked to run at (mm/s), if set by this tracker.
    layer_speed: Option<f64>,
    /// The refinement: forgetting-factor sums of (estimated / modelled height) and weights.
    refine_sum: f64,
    refine_weight: f64,
    last_layer_stick_mm: Option<f64>,
    /// The first measured stick-outs (px, mm) while the target is being calibrated, and the
    /// calibrated target.
    calibration: Vec<(f64, f64)>,
    target: Option<(f64, f64)>,
    since_full_search: u32,
}

impl Tracker {
    pub fn new(cfg: TrackConfig, cam: IrCameraConfig, template: TorchTemplate) -> Self {
        let saturation = saturation_counts(&cam);
        Tracker {
            cfg,
            cam,
            template,
            last_tip: None,
            history: Vec::new(),
            frames: 0,
            torch_found: 0,
            pool_found: 0,
            stick_px: Vec::new(),
            stick_mm: Vec::new(),
            pool_temp_c: Vec::new(),
            pool_saturated_frames: 0,
            flame_sum: 0.0,
            flame_frames: 0,
            saturation,
            nominal_exact: None,
            carry_slices: 0.0,
            last_slice: None,
            speed_model: None,
            layer_speed: None,
            refine_sum: 0.0,
            refine_weight: 0.0,
            last_layer_stick_mm: None,
            calibration: Vec::new(),
            target: None,
            since_full_search: 0,
        }
    }

    /// Best NCC of the template with its tip within `radius` of `around`, testing every
    /// `step`-th position. The template is binary (edge or not), so against a zero-mean unit
    /// template `sum(t x) = (sum over its edge pixels of x - m sum x) / |e - m|`: a sum over
    /// its few hundred edge pixels plus box sums from an integral image.
    fn match_torch(
        &self,
        frame: &IrFrame,
        w: usize,
        h: usize,
        around: (f64, f64),
        radius: i32,
        step: usize,
    ) -> (f64, f64, f64) {
        let t = &self.template;
        let (cu, cv) = (around.0 - t.tip.0, around.1 - t.tip.1);
        let u_lo = (cu as i32 - radius).max(0) as usize;
        let v_lo = (cv as i32 - radius).max(0) as usize;
        let u_hi = ((cu as i32 + radius).max(0) as usize).min(w.saturating_sub(t.width));
        let v_hi = ((cv as i32 + radius).max(0) as usize).min(h.saturating_sub(t.height));
        if u_lo > u_hi || v_lo > v_hi {
            return (0.0, 0.0, f64::NEG_INFINITY);
        }
        let win = (u_lo, v_lo, u_hi + t.width, v_hi + t.height);
        let (ww, wh) = (win.2 - win.0, win.3 - win.1);
        let e = edges(&frame.counts, w, win, self.cfg.edge_threshold);
        // Integral image, (ww + 1) x (wh + 1).
        let mut integral = vec![0u32; (ww + 1) * (wh + 1)];
        for y in 0..wh {
            let mut row = 0u32;
            for x in 0..ww {
                row += e[y * ww + x] as u32;
                integral[(y + 1) * (ww + 1) + x + 1] = integral[y * (ww + 1) + x + 1] + row;
            }
        }
        let boxsum = |x: usize, y: usize| {
            let (x1, y1) = (x + t.width, y + t.height);
            (integral[y1 * (ww + 1) + x1] + integral[y * (ww + 1) + x]
                - integral[y * (ww + 1) + x1]
                - integral[y1 * (ww + 1) + x]) as f32
        };
        let n = (t.width * t.height) as f32;
        let (m, norm) = (t.edge_share, t.edge_norm);
        // The template's edge pixels as offsets into the window's rows (the same sums, in
        // the same order, without a division per pixel and position).
        let offsets: Vec<usize> =
            t.edge_offsets.iter().map(|&k| k / t.width * ww + k % t.width).collect();
        let mut best = (0.0, 0.0, f64::NEG_INFINITY);
        for oy in (0..=(v_hi - v_lo)).step_by(step.max(1)) {
            for ox in (0..=(u_hi - u_lo)).step_by(step.max(1)) {
                let sum = boxsum(ox, oy);
                let var = sum - sum * sum / n;
                if var <= 1e-6 {
                    continue;
                }
                let base = oy * ww + ox;
                let on: f32 = offsets.iter().map(|&k| e[base + k]).sum();
                let ncc = f64::from((on - m * sum) / norm / var.sqrt());
                if ncc > best.2 {
                    best = ((u_lo + ox) as f64 + t.tip.0, (v_lo + oy) as f64 + t.tip.1, ncc);
                }
            }
        }
        best
    }

    /// Pixels per mm of wire at the camera's aim distance, for a camera at `rotation`
    /// (world from camera) looking at a wire along world -z.
    fn px_per_mm(&self, frame: &IrFrame) -> f64 {
        let q = &frame.world_from_camera_rotation_wxyz;
        let axis = if q.len() == 4 {
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])) * Vec3::z()
        } else {
            Vec3::x()
        };
        let foreshortening = (1.0 - axis.z * axis.z).max(0.0).sqrt().max(0.1);
        0.5 * (self.cam.fx_px + self.cam.fy_px) / self.cam.aim_distance_mm * foreshortening
    }

    /// Tracks one frame of `layer`; `arc_on` says whether the arc burns (no pool otherwise).
    pub fn frame(&mut self, frame: &IrFrame, layer: u32, arc_on: bool) -> TrackFrame {
        let mut row =
            TrackFrame { t_ns: frame.t_ns, frame_seq: frame.seq, layer, ..Default::default() };
        let (w, h) = match check_frame(frame) {
            Ok(x) => x,
            Err(e) => {
                row.problem = Some(e.to_string());
                return row;
            }
        };
        if arc_on {
            self.frames += 1;
        }
        let around = self.last_tip.unwrap_or(self.template.reference_tip);
        let mut m = self.match_torch(frame, w, h, around, self.cfg.search_radius_px, 1);
        self.since_full_search += 1;
        if m.2 < self.cfg.min_ncc && (arc_on || self.since_full_search >= 5) {
            // Lost: the whole frame at every third position, then around the best (every
            // frame while welding, every fifth while the arc is off).
            self.since_full_search = 0;
            let coarse =
                self.match_torch(frame, w, h, (w as f64 / 2.0, h as f64 / 2.0), w.max(h) as i32, 3);
            if coarse.2.is_finite() {
                m = self.match_torch(frame, w, h, (coarse.0, coarse.1), 3, 1);
            }
        }
        if m.2 >= self.cfg.min_ncc {
            row.torch_found = true;
            (row.torch_u_px, row.torch_v_px, row.torch_ncc) = m;
            self.last_tip = Some((m.0, m.1));
            if arc_on {
                self.torch_found += 1;
            }
        } else {
            row.torch_ncc = m.2.max(0.0);
        }
        let mut far_v = 0.0;
        if arc_on && let Some(p) = pool(frame, w, h, &self.cfg, self.saturation) {
            far_v = p.far_v;
            row.pool_found = true;
            (row.pool_u_px, row.pool_v_px, row.pool_area_px, row.pool_mean_counts) =
                (p.u, p.v, p.area, p.mean_counts);
            row.pool_saturated_px = p.saturated;
            self.pool_found += 1;
            self.flame_sum += p.mean_counts;
            self.flame_frames += 1;
            // A mean over saturated pixels is no temperature (the arc's flame saturated the
            // 16-bit counts and read 11,552 deg C): only pools inside the range count.
            if p.saturated == 0 {
                let t = counts_to_celsius(p.mean_counts, self.cam.emissivity, &self.cam);
                row.pool_temperature_c = Some(t);
                self.pool_temp_c.push(t);
            } else {
                self.pool_saturated_frames += 1;
            }
        }
        if row.torch_found && row.pool_found {
            // The glow stands on the pool: the wire ends at the blob's far edge below the
            // torch (its top row plus its width).
            row.stickout_px = ((row.pool_u_px - row.torch_u_px).powi(2)
                + (far_v - row.torch_v_px).powi(2))
            .sqrt();
            row.stickout_mm = row.stickout_px / self.px_per_mm(frame);
            let n = self.cfg.smoothing_history;
            row.stickout_smoothed_mm = if self.history.len() < n {
                (self.history.iter().sum::<f64>() + row.stickout_mm)
                    / (self.history.len() + 1) as f64
            } else {
                let mean = self.history.iter().sum::<f64>() / self.history.len() as f64;
                self.cfg.smoothing_new * row.stickout_mm + (1.0 - self.cfg.smoothing_new) * mean
            };
            self.history.push(row.stickout_mm);
            if self.history.len() > n {
                self.history.remove(0);
            }
            self.stick_px.push(row.stickout_px);
            self.stick_mm.push(row.stickout_mm);
            if self.cfg.calibrate_target_frames > 0 && self.target.is_none() {
                self.calibration.push((row.stickout_px, row.stickout_mm));
            }
        }
        row
    }

    /// Closes `layer` (printed at dense slice `slice`, nominal increment `nominal` slices,
    /// planned height increment `planned_mm`): its estimate and the next slice.
    pub fn end_layer(
        &mut self,
        t_ns: i64,
        layer: u32,
        slice: u32,
        nominal: u32,
        planned_mm: f64,
        px_per_mm: f64,
    ) -> TrackLayer {
        let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
        let stick_mm = mean(&self.stick_mm);
        let stick_px = mean(&self.stick_px);
        // A longer stick-out than the last layer's: this layer came out lower than planned.
        // Calibrated: the first layer with enough measured frames sets the target (its mean).
        if self.target.is_none()
            && self.cfg.calibrate_target_frames > 0
            && self.calibration.len() >= self.cfg.calibrate_target_frames
        {
            let k = self.calibration.len() as f64;
            let px = self.calibration.iter().map(|c| c.0).sum::<f64>() / k;
            let mm = self.calibration.iter().map(|c| c.1).sum::<f64>() / k;
            self.target = Some((px, mm));
        }
        let target =
            self.target.or_else(|| self.cfg.target_stickout_mm.map(|mm| (mm * px_per_mm, mm)));
        let height = match (stick_mm, self.last_layer_stick_mm, target) {
            (Some(s), Some(prev), _) => planned_mm - (s - prev),
            (Some(s), None, Some((_, target_mm))) => planned_mm - (s - target_mm),
            _ => planned_mm,
        };
        // The nominal (slices) at a speed: the plan's, unrounded when it gives it, through
        // the height model's speed exponent.
        let base =
            self.nominal_exact.filter(|n| n.is_finite() && *n > 0.0).unwrap_or(f64::from(nominal));
        let nominal_at = |v: Option<f64>| match (v, self.speed_model) {
            (Some(v), Some((a, v0))) if v > 0.0 && v0 > 0.0 => base * (v / v0).powf(a),
            _ => base,
        };
        // The refinement: this layer's estimate against the model's height for it (the
        // first layer's estimate is its plan by construction, so it says nothing).
        let step_mm =
            planned_mm / f64::from(slice.saturating_sub(self.last_slice.unwrap_or(0)).max(1));
        let lambda = self.cfg.refine_forgetting;
        if lambda > 0.0 && self.last_layer_stick_mm.is_some() && stick_mm.is_some() {
            let model_mm = nominal_at(self.layer_speed) * step_mm;
            if model_mm > 0.0 && height.is_finite() {
                self.refine_sum = lambda * self.refine_sum + height / model_mm;
                self.refine_weight = lambda * self.refine_weight + 1.0;
            }
        }
        let share = if self.refine_weight > 0.0 {
            (self.refine_sum / self.refine_weight).clamp(0.5, 2.0)
        } else {
            1.0
        };
        let next_speed = (self.cfg.flame_speed && self.flame_frames > 0)
            .then(|| self.cfg.flame_speed_mm_per_s(self.flame_sum / f64::from(self.flame_frames)));
        let nominal_f = nominal_at(next_speed.or(self.layer_speed)) * share;
        // The increment: the nominal corrected by the stick-out error, plus what the last
        // layer's rounding left over (so that a nominal of 16.27 slices gives 16s and 17s
        // averaging 16.27, as the planner's own schedule does, not 16s drifting 0.027 mm a
        // layer, and a correction under half a slice is not lost).
        let raw = nominal_f
            + stick_px
                .zip(target)
                .map_or(0.0, |(px, (target_px, _))| self.cfg.gain_slices_per_px * (target_px - px))
            + self.carry_slices;
        let want = raw
            .clamp(
                self.cfg.min_increment_share * nominal_f,
                self.cfg.max_increment_share * nominal_f,
            )
            .max(1.0);
        let inc = want.round().max(1.0) as u32;
        self.carry_slices = (want - f64::from(inc)).clamp(-0.5, 0.5);
        self.last_slice = Some(slice);
        if next_speed.is_some() {
            self.layer_speed = next_speed;
        }
        let row = TrackLayer {
            t_ns,
            layer,
            frames: self.frames,
            torch_found: self.torch_found,
            pool_found: self.pool_found,
            mean_stickout_mm: stick_mm.unwrap_or(f64::NAN),
            height_estimate_mm: height,
            mean_pool_temperature_c: mean(&self.pool_temp_c),
            pool_saturated_frames: self.pool_saturated_frames,
            next_slice: slice + inc,
            increment_slices: inc,
            nominal_increment_slices: nominal,
            next_speed_mm_per_s: next_speed,
        };
        if stick_mm.is_some() {
            self.last_layer_stick_mm = stick_mm;
        }
        self.frames = 0;
        self.torch_found = 0;
        self.pool_found = 0;
        self.stick_px.clear();
        self.stick_mm.clear();
        self.pool_temp_c.clear();
        self.pool_saturated_frames = 0;
        self.flame_sum = 0.0;
        self.flame_frames = 0;
        row
    }

    /// Pixels per mm of wire in `frame` (for [`Tracker::end_layer`]).
    pub fn scale_of(&self, frame: &IrFrame) -> f64 {
        self.px_per_mm(frame)
    }
}

/// What the tracker stage needs besides frames and events, recorded with the run
/// (`track.json` attachment) so a replay has exactly the live inputs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrackInputs {
    pub config: TrackConfig,
    pub camera: IrCameraConfig,
    /// The nominal increment (dense slices per printed layer) and the slices' heights (mm).
    pub nominal_increment_slices: u32,
    pub slice_heights_mm: Vec<f64>,
    /// The planner's layer height over the slice spacing, unrounded (a run recorded before
    /// it was kept has none: the rounded increment then).
    #[serde(default)]
    pub nominal_increment_exact: Option<f64>,
    /// The height model's slope `a` of ln(dh) over ln(v) and the speed the nominal is for
    /// (mm/s): the nominal at another speed v is `nominal (v / v0)^a`.
    #[serde(default)]
    pub height_speed_exponent: Option<f64>,
    #[serde(default)]
    pub nominal_speed_mm_per_s: Option<f64>,
}

/// The tracker stage over a run's streams: events (arc on/off, layer start) and frames in
/// time order, layer ends as they come. Live (`waam print`) and `waam replay` drive the same
/// code with the same inputs, so a replay on the same build is bit-identical.
#[derive(Debug, Clone)]
pub struct TrackStage {
    pub inputs: TrackInputs,
    tracker: Option<Tracker>,
    arcs: Vec<(i64, bool)>,
    layer_starts: Vec<(i64, u32)>,
    px_per_mm: f64,
}

impl TrackStage {
    /// The template is cut from the first frame this long after the first arc strikes.
    pub const TEMPLATE_AFTER_ARC_NS: i64 = 1_000_000_000;

    pub fn new(inputs: TrackInputs) -> Self {
        TrackStage {
            inputs,
            tracker: None,
            arcs: Vec::new(),
            layer_starts: Vec::new(),
            px_per_mm: 0.0,
        }
    }

    /// An event of `/run/event` (the ones the tracker uses: arc on/off, layer start).
    pub fn event(&mut self, kind: waam_schemas::rows::RunEventKind, t_ns: i64, layer: Option<i32>) {
        use waam_schemas::rows::RunEventKind as K;
        match kind {
            K::ArcOn => self.arcs.push((t_ns, true)),
            K::ArcOff => self.arcs.push((t_ns, false)),
            K::LayerStart => self.layer_starts.push((t_ns, layer.unwrap_or(0).max(0) as u32)),
            _ => {}
        }
    }

    /// One IR frame: the tracked row (none before the template exists) and notes for the log.
    pub fn frame(&mut self, f: &IrFrame) -> (Option<TrackFrame>, Option<String>) {
        let arc = self.arcs.iter().rfind(|a| a.0 <= f.t_ns).is_some_and(|a| a.1);
        let layer = self.layer_starts.iter().rfind(|l| l.0 <= f.t_ns).map_or(0, |l| l.1);
        let mut note = None;
        if self.tracker.is_none() {
            let first_arc = self.arcs.iter().find(|a| a.1).map(|a| a.0);
            if first_arc.is_some_and(|t| f.t_ns >= t + Self::TEMPLATE_AFTER_ARC_NS) {
                match TorchTemplate::from_frame(f, &self.inputs.config) {
                    Ok(t) => {
                        note = Some(format!(
                            "torch template cut from IR frame {} (tip at {:.1}, {:.1} px)",
                            f.seq, t.reference_tip.0, t.reference_tip.1
                        ));
                        let mut tr =
                            Tracker::new(self.inputs.config.clone(), self.inputs.camera.clone(), t);
                        tr.nominal_exact = self.inputs.nominal_increment_exact;
                        tr.speed_model = self
                            .inputs
                            .height_speed_exponent
                            .zip(self.inputs.nominal_speed_mm_per_s);
                        self.tracker = Some(tr);
                    }
                    Err(e) => note = Some(format!("no torch template yet: {e}")),
                }
            }
        }
        let row = self.tracker.as_mut().map(|tr| {
            self.px_per_mm = tr.scale_of(f);
            tr.frame(f, layer, arc)
        });
        (row, note)
    }

    /// The end of printed `layer` at `t_ns`, printed on dense slice `slice` after the
    /// previous layer's `previous_slice`: its decision (none before the template exists).
    pub fn end_layer(
        &mut self,
        t_ns: i64,
        layer: u32,
        slice: usize,
        previous_slice: Option<usize>,
    ) -> Option<TrackLayer> {
        let h = &self.inputs.slice_heights_mm;
        let at = |i: usize| h.get(i).copied().unwrap_or(0.0);
        let planned = previous_slice.map_or(at(slice), |p| at(slice) - at(p));
        let nominal = self.inputs.nominal_increment_slices;
        let scale = self.px_per_mm;
        self.tracker
            .as_mut()
            .map(|tr| tr.end_layer(t_ns, layer, slice as u32, nominal, planned, scale))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn frame(w: u16, h: u16, n: usize) -> IrFrame {
        IrFrame {
            t_ns: 0,
            seq: 7,
            width: w,
            height: h,
            format: "counts_u16".into(),
            counts: vec![9000; n],
            world_from_camera_translation_mm: vec![0.0; 3],
            world_from_camera_rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
        }
    }

    /// A synthetic frame: a warm nozzle bar ending at row 100, a saturated pool 20 px below.
    fn scene() -> IrFrame {
        let mut f = frame(320, 240, 320 * 240);
        for v in 0..100 {
            for u in 150..180 {
                f.counts[v * 320 + u] = 9300;
            }
        }
        for v in 118..124 {
            for u in 162..168 {
                f.counts[v * 320 + u] = 65535;
            }
        }
        f
    }

    #[test]
    fn a_frame_of_the_wrong_size_or_format_is_a_problem_not_a_panic() {
        let cfg = TrackConfig::default();
        let template = TorchTemplate::from_frame(&scene(), &cfg).unwrap();
        let cam = waam_schemas::config::CellConfig::reference().devices.ir_camera;
        let mut tr = Tracker::new(cfg.clone(), cam, template);
        let row = tr.frame(&frame(320, 240, 100), 0, true);
        let p = row.problem.unwrap();
        assert!(p.contains("frame 7") && p.contains("100 counts") && p.contains("76800"), "{p}");
        let mut odd = scene();
        odd.format = "temperature_f32".into();
        assert!(tr.frame(&odd, 0, true).problem.unwrap().contains("format"));
        assert!(TorchTemplate::from_frame(&frame(320, 240, 320 * 240), &cfg).is_err());
        assert!(
            TorchTemplate::from_bytes(b"nonsense", "t.bin")
                .unwrap_err()
                .to_string()
                .contains("t.bin")
        );
    }

    #[test]
    fn the_synthetic_torch_and_pool_are_found_where_they_are_drawn() {
        let cfg = TrackConfig::default();
        let template = TorchTemplate::from_frame(&scene(), &cfg).unwrap();
        // The tip: the bar's bottom centre.
        assert!(
            (template.reference_tip.0 - 165.0).abs() < 0.6
                && (template.reference_tip.1 - 100.0).abs() < 1e-9
        );
        let round = TorchTemplate::from_bytes(&template.to_bytes(), "t").unwrap();
        assert_eq!(round, template);
        let cam = waam_schemas::config::CellConfig::reference().devices.ir_camera;
        let mut tr = Tracker::new(cfg, cam, template);
        let row = tr.frame(&scene(), 0, true);
        assert!(row.torch_found && row.pool_found, "{row:?}");
        assert!((row.torch_u_px - 165.0).abs() < 0.6 && (row.torch_v_px - 100.0).abs() < 0.6);
        assert!((row.pool_u_px - 165.0).abs() < 1e-9 && (row.pool_v_px - 121.0).abs() < 1e-9);
        // From the tip (row 100) to the 6x6 blob's far edge (its top, row 118, plus 6).
        let want = 24.0;
        assert!((row.stickout_px - want).abs() < 0.6, "{}", row.stickout_px);
    }

    #[test]
    fn a_saturated_pool_is_reported_as_saturated_not_as_a_temperature() {
        let cfg = TrackConfig::default();
        let template = TorchTemplate::from_frame(&scene(), &cfg).unwrap();
        let cam = waam_schemas::config::CellConfig::reference().devices.ir_camera;
        // The counts of a pool at t_c, from the radiometric model written out here.
        let planck = |t: f64| cam.planck_r / ((cam.planck_b / (t + 273.15)).exp() - cam.planck_f);
        let counts_of = |t_c: f64| {
            let e = cam.emissivity;
            let s = cam.transmission * (e * planck(t_c) + (1.0 - e) * planck(cam.reflected_temp_c))
                + (1.0 - cam.transmission) * planck(cam.atmosphere_temp_c);
            (cam.j1 * s + cam.j0).round() as u16
        };
        let pool_at = |counts: &dyn Fn(usize) -> u16| {
            let mut f = scene();
            for v in 118..124 {
                for u in 162..168 {
                    f.counts[v * 320 + u] = counts(v * 320 + u);
                }
            }
            f
        };
        let mut tr = Tracker::new(cfg, cam.clone(), template);
        // 1100 deg C everywhere (inside the 1200 deg C range): a temperature, within the
        // rounding of the counts (one count is about 0.2 deg C here).
        let c = counts_of(1100.0);
        assert!(c > 12_000 && c < 65535, "{c} counts");
        let row = tr.frame(&pool_at(&|_| c), 0, true);
        assert!(row.pool_found && row.pool_saturated_px == 0, "{row:?}");
        let t = row.pool_temperature_c.unwrap();
        assert!((t - 1100.0).abs() < 0.5, "{t}");
        // The sensor at full scale in the pool's top two rows: the blob is those 12 pixels
        // (the threshold follows the frame's maximum), saturated, with no temperature.
        let row = tr.frame(&pool_at(&|i| if i / 320 < 120 { 65535 } else { c }), 0, true);
        assert_eq!((row.pool_saturated_px, row.pool_temperature_c), (12, None), "{row:?}");
        // Hotter than the calibrated range (1300 deg C, far below full scale): saturated too.
        let hot = counts_of(1300.0);
        assert!(hot < 20_000);
        let row = tr.frame(&pool_at(&|_| hot), 0, true);
        assert_eq!((row.pool_saturated_px, row.pool_temperature_c), (36, None), "{row:?}");
        // The layer: the in-range frame's temperature, two frames saturated.
        let layer = tr.end_layer(0, 0, 16, 16, 1.6, tr.scale_of(&scene()));
        assert_eq!(layer.pool_saturated_frames, 2);
        assert!((layer.mean_pool_temperature_c.unwrap() - 1100.0).abs() < 0.5, "{layer:?}");
        // A layer whose every pool saturated has no temperature.
        tr.frame(&scene(), 0, true);
        let layer = tr.end_layer(0, 1, 32, 16, 1.6, tr.scale_of(&scene()));
        assert_eq!((layer.pool_saturated_frames, layer.mean_pool_temperature_c), (1, None));
    }

    #[test]
    fn the_flame_speed_follows_the_reference_formula_only_when_asked() {
        // REFERENCE.md §8: v = 10 + 0.05 (19000 - flame), clamped to [7, 15] mm/s.
        let cfg = TrackConfig { flame_speed: true, ..TrackConfig::default() };
        for (flame, v) in
            [(19000.0, 10.0), (18960.0, 12.0), (19040.0, 8.0), (0.0, 15.0), (65535.0, 7.0)]
        {
            assert!((cfg.flame_speed_mm_per_s(flame) - v).abs() < 1e-9, "{flame}: {v}");
        }
        // A layer of pools at 19,030 and 19,050 counts (mean 19,040): 8 mm/s; off by default.
        let template = TorchTemplate::from_frame(&scene(), &cfg).unwrap();
        let cam = waam_schemas::config::CellConfig::reference().devices.ir_camera;
        let pool_of = |c: u16| {
            let mut f = scene();
            for v in 118..124 {
                for u in 162..168 {
                    f.counts[v * 320 + u] = c;
                }
            }
            f
        };
        for (flame, want) in [(true, Some(8.0)), (false, None)] {
            let c = TrackConfig { flame_speed: flame, ..TrackConfig::default() };
            let mut tr = Tracker::new(c, cam.clone(), template.clone());
            for counts in [19030, 19050] {
                assert!(tr.frame(&pool_of(counts), 0, true).pool_found);
            }
            let layer = tr.end_layer(0, 0, 16, 16, 1.6, tr.scale_of(&scene()));
            match want {
                Some(v) => assert!((layer.next_speed_mm_per_s.unwrap() - v).abs() < 1e-9),
                None => assert_eq!(layer.next_speed_mm_per_s, None),
            }
        }
    }

    #[test]
    fn an_unrounded_nominal_is_followed_on_average_and_small_corrections_add_up() {
        let cfg = TrackConfig::default();
        let template = TorchTemplate::from_frame(&scene(), &cfg).unwrap();
        let cam = waam_schemas::config::CellConfig::reference().devices.ir_camera;
        // No measurement: 100 layers at a nominal of 16.27 slices take 1627 of them, each 16
        // or 17, where the rounded nominal alone would take 1600.
        let mut tr = Tracker::new(cfg.clone(), cam.clone(), template.clone());
        tr.nominal_exact = Some(16.27);
        let (mut slice, mut incs) = (0u32, Vec::new());
        for layer in 0..100 {
            let row = tr.end_layer(0, layer, slice, 16, 1.6, tr.scale_of(&scene()));
            assert_eq!(row.next_slice, slice + row.increment_slices);
            incs.push(row.increment_slices);
            slice = row.next_slice;
        }
        assert!((i64::from(slice) - 1627).abs() <= 1, "{slice}");
        assert!(incs.iter().all(|i| *i == 16 || *i == 17), "{incs:?}");
        // Without it, the rounded nominal, as before.
        let mut tr = Tracker::new(cfg, cam, template);
        let row = tr.end_layer(0, 0, 0, 16, 1.6, tr.scale_of(&scene()));
        assert_eq!(row.increment_slices, 16);
    }

    #[test]
    fn the_glow_edge_follows_a_sub_pixel_move() {
        // A disc of radius 4 px drawn with its pixels' covered area (16x16 samples per pixel),
        // moved down in tenths of a pixel: the far edge (top + width = centre + radius) must
        // move with it, not in whole-pixel steps.
        let cfg = TrackConfig::default();
        let disc = |cv: f64| {
            let mut f = frame(320, 240, 320 * 240);
            let (cu, r) = (165.3, 4.0);
            for v in 110..135 {
                for u in 155..176 {
                    let mut inside = 0;
                    for k in 0..16 {
                        let (x, y) = (
                            u as f64 + (k % 4) as f64 / 4.0 + 0.125,
                            v as f64 + (k / 4) as f64 / 4.0 + 0.125,
                        );
                        inside += usize::from((x - cu).powi(2) + (y - cv).powi(2) <= r * r);
                    }
                    f.counts[v * 320 + u] = (9000.0 + inside as f64 / 256.0 * 51000.0) as u16;
                }
            }
            f
        };
        // The 0.8 x max threshold cuts inside the disc's rim: a constant bias, which the
        // calibrated target cancels.
        let far0 = pool(&disc(120.0), 320, 240, &cfg, 65535.0).unwrap().far_v;
        assert!((far0 - 124.0).abs() < 1.0, "{far0}");
        for step in 1..=10 {
            let d = 0.1 * f64::from(step);
            let far = pool(&disc(120.0 + d), 320, 240, &cfg, 65535.0).unwrap().far_v;
            assert!((far - far0 - d).abs() < 0.15, "moved {d}: far edge moved {}", far - far0);
        }
    }

    #[test]
    fn counts_and_temperature_invert_each_other() {
        let cam = waam_schemas::config::CellConfig::reference().devices.ir_camera;
        let planck = |t: f64| cam.planck_r / ((cam.planck_b / t).exp() - cam.planck_f);
        for t_c in [50.0, 300.0, 660.0, 1200.0] {
            let e = cam.emissivity;
            let s = cam.transmission
                * (e * planck(t_c + 273.15) + (1.0 - e) * planck(cam.reflected_temp_c + 273.15))
                + (1.0 - cam.transmission) * planck(cam.atmosphere_temp_c + 273.15);
            let counts = cam.j1 * s + cam.j0;
            assert!((counts_to_celsius(counts, e, &cam) - t_c).abs() < 1e-6);
            assert!((celsius_to_counts(t_c, e, &cam) - counts).abs() < 1e-6);
        }
    }
}
