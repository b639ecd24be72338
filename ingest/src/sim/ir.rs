//! The virtual FLIR A320: 320x240 radiometric counts rendered from the camera's pose and
//! intrinsics (REFERENCE.md §2, §8).
//!
//! The scene, in the world frame: the deposited beads, each at a temperature that decays
//! from the melt with the time since the arc passed (plus the part's heat build-up); the
//! flame blob at the weld pool while the arc burns; the wire between the pool and the contact
//! tip (its length is the true stick-out); the torch nozzle as a cooler cylinder that hides
//! what lies behind it. Temperatures become counts through the camera's radiometric
//! calibration: `S(T) = R / (exp(B / T) - F)`, the measured signal
//! `τ (ε S(T) + (1 - ε) S(T_refl)) + (1 - τ) S(T_atm)` and `counts = J1 S + J0`, clamped to
//! 16 bits, with seeded noise. Temperatures and the flame's size are *assumed* and live in
//! [`IrScene`]'s documented constants.

pub mod scenes;

use nalgebra::Point3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::Iso;
use waam_pipeline::vec3::Vec3;
use waam_schemas::config::IrCameraConfig;

use super::deposition::{Bead, segment_distance};

/// Melt temperature the bead starts from and its cooling time constant (*assumed*, aluminium).
const BEAD_HOT_K: f64 = 930.0;
const BEAD_COOLING_S: f64 = 6.0;
/// The flame: its apparent temperature and radius (*assumed*).
const FLAME_K: f64 = 3200.0;
const FLAME_RADIUS_MM: f64 = 3.0;
/// The flame's size flickers frame to frame, uniformly within this share of its radius
/// (*assumed*): CMT cycles between short circuit and arcing at 70-130 Hz, far faster than
/// the camera's 30 Hz, so each frame catches the arc at a random phase. It stands on the
/// pool whatever its size.
const FLAME_FLICKER: f64 = 0.2;
/// Wire and nozzle temperatures (*assumed*), nozzle radius and length (mm).
const WIRE_K: f64 = 700.0;
const WIRE_RADIUS_MM: f64 = 0.6;
const NOZZLE_K: f64 = 330.0;
const NOZZLE_RADIUS_MM: f64 = 11.0;
const NOZZLE_LENGTH_MM: f64 = 120.0;
/// Counts noise (standard deviation, counts).
const NOISE_COUNTS: f64 = 6.0;
/// Elements older than this render at the part's temperature: what is left of their melt
/// heat is below exp(-10) of it (under 0.03 K), under a tenth of a count at this camera's
/// 1-3 counts per K (aluminium's emissivity of 0.13). They no longer change, so they are kept
/// merged in [`ColdPart`].
const COLD_AGE_S: f64 = 10.0 * BEAD_COOLING_S;
/// Chained cold elements merge into one capsule while every joint lies within this of the
/// capsule's axis (mm), their widths within [`MERGE_WIDTH_MM`] of each other, and the
/// capsule no longer than [`MERGE_LENGTH_MM`]. At the camera's 300-500 mm a pixel spans
/// 0.4-0.7 mm, so these move an edge by well under a pixel.
const MERGE_SAGITTA_MM: f64 = 0.15;
const MERGE_WIDTH_MM: f64 = 0.1;
const MERGE_LENGTH_MM: f64 = 20.0;
/// Consecutive capsules culled against the image together, and ordered nearest first by
/// their group's nearest point.
const GROUP_CAPSULES: usize = 8;

/// What the camera sees at one instant: the poses (world frame) and the part's elements.
#[derive(Debug, Clone)]
pub struct IrScene<'a> {
    pub pose: ScenePose,
    pub beads: &'a [Bead],
}

/// The camera, the part and the torch at one instant (world frame), and the time.
#[derive(Debug, Clone, Copy)]
pub struct ScenePose {
    pub world_from_camera: Iso,
    pub world_from_part: Iso,
    /// The wire tip (the weld pool when the arc burns).
    pub tip: Vec3,
    /// Unit vector from the tip up the wire to the contact tip (minus the tool z axis).
    pub wire_axis: Vec3,
    pub stickout_mm: f64,
    pub arc_on: bool,
    /// Simulation time (s), for the beads' cooling.
    pub t_s: f64,
    /// The part's temperature above ambient (K).
    pub excess_temperature_k: f64,
}

/// The renderer with its noise source.
#[derive(Debug)]
pub struct IrCamera {
    cfg: IrCameraConfig,
    rng: SmallRng,
    width: usize,
    height: usize,
    /// The nearest surface's depth and index per pixel, and the surfaces (reused frame to
    /// frame).
    depth: Vec<f32>,
    surface: Vec<u32>,
    surfaces: Vec<(f64, f64)>,
    /// [`Frame::tiles`], reused.
    tiles: Vec<(u16, f32)>,
    /// The cold groups in view, nearest first (reused).
    order: Vec<(f64, usize)>,
    /// Counts noise drawn once from the seed ([`NOISE_TABLE`] values); each frame reads it
    /// from a random offset, so a pixel's noise is new every frame.
    noise: Vec<f32>,
    /// The background's counts plus each noise value, rounded.
    background: Vec<u16>,
    /// Every element drawn as discs (the reference), without [`ColdPart`].
    all_discs: bool,
    cull_hidden: bool,
    /// Capsules skipped as hidden in the last frame.
    skipped: usize,
    cold: ColdPart,
}

/// Noise values drawn at the start (at least a frame's pixels, so none repeats in a frame).
const NOISE_TABLE: usize = 1 << 17;

impl IrCamera {
    pub fn new(cfg: &IrCameraConfig, seed: u64) -> Self {
        IrCamera {
            cfg: cfg.clone(),
            rng: SmallRng::seed_from_u64(seed),
            width: cfg.width_px as usize,
            height: cfg.height_px as usize,
            depth: Vec::new(),
            surface: Vec::new(),
            surfaces: Vec::new(),
            tiles: Vec::new(),
            order: Vec::new(),
            noise: Vec::new(),
            background: Vec::new(),
            all_discs: false,
            cull_hidden: true,
            skipped: 0,
            cold: ColdPart::default(),
        }
    }

    fn planck(&self, t_k: f64) -> f64 {
        self.cfg.planck_r / ((self.cfg.planck_b / t_k.max(1.0)).exp() - self.cfg.planck_f)
    }

    /// Counts of an object at `t_k` with emissivity `emissivity`.
    pub fn counts(&self, t_k: f64, emissivity: f64) -> f64 {
        let c = &self.cfg;
        let refl = self.planck(c.reflected_temp_c + 273.15);
        let atm = self.planck(c.atmosphere_temp_c + 273.15);
        self.counts_with(t_k, emissivity, refl, atm)
    }

    /// [`IrCamera::counts`] with the reflected and atmospheric signals given.
    fn counts_with(&self, t_k: f64, emissivity: f64, refl: f64, atm: f64) -> f64 {
        let c = &self.cfg;
        let s = c.transmission * (emissivity * self.planck(t_k) + (1.0 - emissivity) * refl)
            + (1.0 - c.transmission) * atm;
        c.j1 * s + c.j0
    }

    /// Draws every element, the wire and the nozzle as discs, as [`IrCamera::render`] did
    /// before the cold part was cached and capsules drawn: the reference the faster path is
    /// checked and benchmarked against.
    pub fn all_discs(mut self) -> Self {
        self.all_discs = true;
        self
    }

    /// Renders one frame, row-major counts.
    pub fn render(&mut self, scene: &IrScene<'_>) -> Vec<u16> {
        let pose = &scene.pose;
        let (w, h) = (self.width, self.height);
        let ambient_k = self.cfg.atmosphere_temp_c + 273.15;
        let background = self.counts(ambient_k, 0.9);
        let mut f = Frame {
            depth: std::mem::take(&mut self.depth),
            surface: std::mem::take(&mut self.surface),
            surfaces: std::mem::take(&mut self.surfaces),
            tiles: std::mem::take(&mut self.tiles),
            cull_hidden: self.cull_hidden,
            skipped: 0,
            rows: (h, 0),
            camera_from_world: pose.world_from_camera.inverse(),
            k: (self.cfg.fx_px, self.cfg.fy_px, self.cfg.cx_px, self.cfg.cy_px),
            size: (w, h),
        };
        // Between frames every depth is infinite and every pixel shows no surface (each
        // frame puts back the rows it drew on).
        f.depth.resize(w * h, f32::INFINITY);
        f.surface.resize(w * h, NO_SURFACE);
        f.surfaces.clear();
        f.tiles.clear();
        f.tiles.resize(w.div_ceil(TILE) * h.div_ceil(TILE), (0, 0.0));
        let part_k = ambient_k + pose.excess_temperature_k;
        let emissivity = self.cfg.emissivity;
        let camera_from_part = f.camera_from_world * pose.world_from_part;
        // The cold part: capsules cached in the part frame, culled a group at a time.
        let first_hot = if self.all_discs {
            0
        } else {
            self.cold.extend(scene.beads, pose.t_s - COLD_AGE_S);
            let id = f.surface_of(part_k, emissivity);
            // Chained capsules share their ends: each is moved into the camera frame once.
            let mut last: Option<(Vec3, Point3<f64>)> = None;
            let mut draw = |f: &mut Frame, c: &Capsule| {
                let qa = match last {
                    Some((p, q)) if p == c.a => q,
                    _ => camera_from_part * Point3::from(c.a),
                };
                let qe = camera_from_part * Point3::from(c.e);
                last = Some((c.e, qe));
                f.capsule(qa, qe, c.radius_mm, id);
            };
            // Nearest groups first, so that what they hide is skipped.
            let mut order = std::mem::take(&mut self.order);
            order.clear();
            for (k, g) in self.cold.groups.iter().enumerate() {
                let c = camera_from_part * Point3::from(g.centre);
                if may_show(c, c, g.radius_mm, f.k, (w, h)) {
                    order.push((c.z - g.radius_mm, k));
                }
            }
            order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            for &(_, k) in &order {
                let g = &self.cold.groups[k];
                self.cold.capsules[g.range.clone()].iter().for_each(|c| draw(&mut f, c));
            }
            self.order = order;
            if let Some(c) = self.cold.open_capsule() {
                draw(&mut f, &c);
            }
            self.cold.beads
        };
        // The hot elements, each end moved into the camera frame once: elements chain end to
        // start.
        let mut chain_end: Option<(Vec3, Point3<f64>)> = None;
        for b in &scene.beads[first_hot..] {
            let (first, qa) = match chain_end {
                Some((p, q)) if p == b.start => (0, q),
                _ => (1, camera_from_part * Point3::from(b.start)),
            };
            let qe = camera_from_part * Point3::from(b.end);
            chain_end = Some((b.end, qe));
            if !may_show(qa, qe, b.width_mm / 2.0, f.k, (w, h)) {
                continue;
            }
            let age = (pose.t_s - b.t_s).max(0.0);
            let t_k = part_k + (BEAD_HOT_K - part_k).max(0.0) * (-age / BEAD_COOLING_S).exp();
            let id = f.surface_of(t_k, emissivity);
            if !self.all_discs {
                f.capsule(qa, qe, b.width_mm / 2.0, id);
                continue;
            }
            // The reference draws in the world frame, as before the camera-frame path.
            let (a, e) = (
                pose.world_from_part * Point3::from(b.start),
                pose.world_from_part * Point3::from(b.end),
            );
            // Discs of the bead's half-width every quarter width: a continuous band at least
            // 0.97 of the bead wide, at a cost that does not grow with a finer deposit step.
            let step = (b.width_mm / 4.0).max(0.5);
            let n = ((e - a).norm() / step).ceil().max(1.0) as usize;
            for k in (1 - first)..=n {
                let p = a.coords + (e.coords - a.coords) * (k as f64 / n as f64);
                f.disc(p, b.width_mm / 2.0, id);
            }
        }
        // The torch: wire from the pool to the contact tip, then the nozzle (its rim at the
        // contact tip: its spheres start a radius above it).
        let contact = pose.tip + pose.wire_axis * pose.stickout_mm;
        let nozzle = (
            contact + pose.wire_axis * NOZZLE_RADIUS_MM,
            contact + pose.wire_axis * (NOZZLE_RADIUS_MM + NOZZLE_LENGTH_MM),
        );
        let (wire, nozzle_id) = (f.surface_of(WIRE_K, 0.3), f.surface_of(NOZZLE_K, 0.6));
        if self.all_discs {
            let n = (pose.stickout_mm / 0.5).ceil().max(1.0) as usize;
            for k in 0..=n {
                f.disc(
                    pose.tip + (contact - pose.tip) * (k as f64 / n as f64),
                    WIRE_RADIUS_MM,
                    wire,
                );
            }
            let n = (NOZZLE_LENGTH_MM / 2.0) as usize;
            for k in 0..=n {
                let p = nozzle.0 + pose.wire_axis * (k as f64 * 2.0);
                f.disc(p, NOZZLE_RADIUS_MM, nozzle_id);
            }
        } else {
            let q = |p: Vec3| f.camera_from_world * Point3::from(p);
            let (tip, contact, nozzle) = (q(pose.tip), q(contact), (q(nozzle.0), q(nozzle.1)));
            f.capsule(tip, contact, WIRE_RADIUS_MM, wire);
            f.capsule(nozzle.0, nozzle.1, NOZZLE_RADIUS_MM, nozzle_id);
        }
        if pose.arc_on {
            // The arc's glow stands on the pool, between it and the wire: its centre a
            // radius above the pool, so the bead it melts does not hide it.
            let r = FLAME_RADIUS_MM * (1.0 + FLAME_FLICKER * self.rng.random_range(-1.0..1.0));
            let flame = pose.tip + pose.wire_axis * r;
            let id = f.surface_of(FLAME_K, 1.0);
            f.disc(flame, r, id);
        }
        let Frame { mut depth, mut surface, surfaces, tiles, rows, skipped, .. } = f;
        (self.tiles, self.skipped) = (tiles, skipped);
        if self.noise.is_empty() {
            self.draw_noise(background);
        }
        let c = &self.cfg;
        let refl = self.planck(c.reflected_temp_c + 273.15);
        let atm = self.planck(c.atmosphere_temp_c + 273.15);
        let table = self.noise.len();
        let offset = self.rng.random_range(0..table);
        // The background everywhere, then the surfaces over it.
        let n = w * h;
        let mut out = Vec::with_capacity(n);
        let head = (table - offset).min(n);
        out.extend_from_slice(&self.background[offset..offset + head]);
        out.extend_from_slice(&self.background[..n - head]);
        // Each surface's counts, computed once.
        let counts: Vec<f64> =
            surfaces.iter().map(|&(t, e)| self.counts_with(t, e, refl, atm)).collect();
        let drawn = rows.0 * w..rows.1.max(rows.0) * w;
        // The noise table read from `offset`, wrapping (the frame is no longer than it).
        let noise = self.noise[offset..].iter().chain(&self.noise[..offset]).skip(drawn.start);
        let pixels = surface[drawn.clone()].iter().zip(&mut out[drawn.clone()]).zip(noise);
        for ((&id, o), &noise) in pixels {
            if id != NO_SURFACE {
                *o = to_counts(counts[id as usize] + noise as f64);
            }
        }
        depth[drawn.clone()].fill(f32::INFINITY);
        surface[drawn].fill(NO_SURFACE);
        (self.depth, self.surface, self.surfaces) = (depth, surface, surfaces);
        out
    }

    /// Triangular noise of standard deviation [`NOISE_COUNTS`] (the sum of two uniforms on
    /// (-1, 1)), and the background's counts with it.
    fn draw_noise(&mut self, background: f64) {
        let rng = &mut self.rng;
        let len = NOISE_TABLE.max(self.width * self.height);
        self.noise = (0..len)
            .map(|_| {
                let u = rng.random_range(-1.0..1.0) + rng.random_range(-1.0..1.0);
                (u * NOISE_COUNTS * 1.2247) as f32
            })
            .collect();
        self.background = self.noise.iter().map(|&n| to_counts(background + n as f64)).collect();
    }
}

/// The side of an occlusion tile (pixels).
const TILE: usize = 8;

/// A pixel that shows no surface (the background).
const NO_SURFACE: u32 = u32::MAX;

/// One frame's buffers: the nearest surface's depth and index per pixel, each surface's
/// temperature (K) and emissivity, and the rows drawn on.
struct Frame {
    depth: Vec<f32>,
    surface: Vec<u32>,
    surfaces: Vec<(f64, f64)>,
    /// Per tile of [`TILE`] x [`TILE`] pixels, what capsules drew there: how many of its
    /// pixels they covered, and the farthest depth they wrote (an upper bound of the tile's
    /// depth once every pixel is covered). A capsule behind every tile it could touch is
    /// hidden and skipped.
    tiles: Vec<(u16, f32)>,
    /// Skip hidden capsules (off only to check that skipping changes no pixel), and how
    /// many were.
    cull_hidden: bool,
    skipped: usize,
    rows: (usize, usize),
    camera_from_world: Iso,
    /// fx, fy, cx, cy (pixels).
    k: (f64, f64, f64, f64),
    size: (usize, usize),
}

impl Frame {
    /// The index of a surface at `t_k` with emissivity `e` (the last one again if the same).
    fn surface_of(&mut self, t_k: f64, e: f64) -> u32 {
        if self.surfaces.last() != Some(&(t_k, e)) {
            self.surfaces.push((t_k, e));
        }
        (self.surfaces.len() - 1) as u32
    }

    /// Keeps surface `id` at pixel `i` (in tile `tile`) if `front` is nearer than what is
    /// there.
    #[inline]
    fn write(&mut self, i: usize, tile: usize, front: f32, id: u32) {
        let d = self.depth[i];
        if front < d {
            let t = &mut self.tiles[tile];
            t.0 += u16::from(d == f32::INFINITY);
            t.1 = t.1.max(front);
            self.depth[i] = front;
            self.surface[i] = id;
        }
    }

    /// The pixel rows `[v0, v1]` clipped to the image (None when outside), marked drawn.
    fn clip_rows(&mut self, v0: f64, v1: f64) -> Option<(usize, usize)> {
        let h = self.size.1 as i64;
        let (v0, v1) = (floor_i(v0).max(0), (-floor_i(-v1)).min(h - 1));
        if v1 < 0 || v0 > v1 {
            return None;
        }
        let (v0, v1) = (v0 as usize, v1 as usize);
        self.rows = (self.rows.0.min(v0), self.rows.1.max(v1 + 1));
        Some((v0, v1))
    }

    /// The pixels of row `y` whose centres lie in `[lo, hi]` (image x), clipped.
    #[inline]
    fn span(&self, lo: f64, hi: f64) -> std::ops::Range<usize> {
        let w = self.size.0 as i64;
        let x0 = (-floor_i(0.5 - lo)).clamp(0, w);
        let x1 = (floor_i(hi - 0.5) + 1).clamp(0, w);
        x0 as usize..(x1.max(x0)) as usize
    }

    /// A sphere of `radius_mm` at world point `p`, seen as a disc: its front lies a radius
    /// nearer than its centre (the flame on the pool is not hidden by the bead it burns on).
    fn disc(&mut self, p: Vec3, radius_mm: f64, id: u32) {
        let q = self.camera_from_world * Point3::from(p);
        if q.z <= 1.0 {
            return;
        }
        let (fx, fy, cx, cy) = self.k;
        let (u, v) = (fx * q.x / q.z + cx, fy * q.y / q.z + cy);
        let r = (fx * radius_mm / q.z).max(0.5);
        let Some((v0, v1)) = self.clip_rows(v - r, v + r) else { return };
        let (w, front) = (self.size.0, (q.z - radius_mm) as f32);
        for y in v0..=v1 {
            let dy = y as f64 + 0.5 - v;
            if dy.abs() > r {
                continue;
            }
            let s = (r * r - dy * dy).sqrt();
            let tile_row = y / TILE * w.div_ceil(TILE);
            for x in self.span(u - s, u + s) {
                self.write(y * w + x, tile_row + x / TILE, front, id);
            }
        }
    }

    /// The sphere of `radius_mm` swept from `qa` to `qb` (camera frame): the union of the
    /// discs [`Frame::disc`] draws along it, in one pass over its pixels, row by row. The
    /// depth at a pixel is that of the nearest point of the projected axis; the radius in
    /// pixels is the mean of the ends' (within 0.05 px of either: longer capsules are split).
    fn capsule(&mut self, qa: Point3<f64>, qb: Point3<f64>, radius_mm: f64, id: u32) {
        if qa.z <= 1.0 || qb.z <= 1.0 {
            // Reaching behind the camera: discs, each culled on its own.
            let world_from_camera = self.camera_from_world.inverse();
            let (a, b) = ((world_from_camera * qa).coords, (world_from_camera * qb).coords);
            let n = ((b - a).norm() / (radius_mm / 2.0).max(0.25)).ceil().max(1.0) as usize;
            for k in 0..=n {
                self.disc(a + (b - a) * (k as f64 / n as f64), radius_mm, id);
            }
            return;
        }
        let (fx, fy, cx, cy) = self.k;
        // The radius in pixels is drawn constant along a capsule: a long one seen in depth
        // (the nozzle) is drawn in pieces, so that it is off by at most 0.05 px anywhere.
        if 0.5 * fx * radius_mm * (1.0 / qa.z - 1.0 / qb.z).abs() > 0.1 {
            let m = Point3::from((qa.coords + qb.coords) * 0.5);
            self.capsule(qa, m, radius_mm, id);
            self.capsule(m, qb, radius_mm, id);
            return;
        }
        let (ua, va) = (fx * qa.x / qa.z + cx, fy * qa.y / qa.z + cy);
        let (du, dv) = (fx * qb.x / qb.z + cx - ua, fy * qb.y / qb.z + cy - va);
        let r = (0.5 * fx * radius_mm * (1.0 / qa.z + 1.0 / qb.z)).max(0.5);
        let (near, lo_v, hi_v) =
            ((qa.z.min(qb.z) - radius_mm) as f32, va.min(va + dv) - r, va.max(va + dv) + r);
        if self.cull_hidden
            && self.hidden((ua.min(ua + du) - r, ua.max(ua + du) + r), (lo_v, hi_v), near)
        {
            self.skipped += 1;
            return;
        }
        let Some((v0, v1)) = self.clip_rows(lo_v, hi_v) else {
            return;
        };
        let len = (du * du + dv * dv).sqrt();
        // The axis's unit direction and normal in the image; a point's place along it.
        let (ex, ey) = if len > 1e-9 { (du / len, dv / len) } else { (1.0, 0.0) };
        let inv_len = if len > 1e-9 { 1.0 / len } else { 0.0 };
        let (inv_ex, inv_ey) = (1.0 / ex, 1.0 / ey);
        let (z0, dz) = (qa.z - radius_mm, qb.z - qa.z);
        let w = self.size.0;
        for y in v0..=v1 {
            // Relative to the axis's start: the row's offset, and the x range it covers.
            let py = y as f64 + 0.5 - va;
            let tile_row = y / TILE * w.div_ceil(TILE);
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for (ox, oy) in [(0.0, 0.0), (du, dv)] {
                let d = py - oy;
                if d.abs() <= r {
                    let s = (r * r - d * d).sqrt();
                    (lo, hi) = (lo.min(ox - s), hi.max(ox + s));
                }
            }
            // The band between the ends: 0 <= along <= len and |across| <= r, each linear
            // in x along the row.
            let along = interval(ex, inv_ex, ey * py, 0.0, len);
            let across = interval(-ey, -inv_ey, ex * py, -r, r);
            let band = (along.0.max(across.0), along.1.min(across.1));
            if band.0 <= band.1 {
                (lo, hi) = (lo.min(band.0), hi.max(band.1));
            }
            if lo > hi {
                continue;
            }
            // The place along the axis, linear in x: t = x ta + tb (clamped to the ends).
            let (ta, tb) = (ex * inv_len, ((0.5 - ua) * ex + py * ey) * inv_len);
            let span = self.span(ua + lo, ua + hi);
            let row = y * w..(y + 1) * w;
            let (depth, surface) = (&mut self.depth[row.clone()], &mut self.surface[row]);
            let tiles = &mut self.tiles[tile_row..tile_row + w.div_ceil(TILE)];
            for x in span {
                let t = (x as f64 * ta + tb).clamp(0.0, 1.0);
                let front = (z0 + t * dz) as f32;
                let d = depth[x];
                if front < d {
                    let tile = &mut tiles[x / TILE];
                    tile.0 += u16::from(d == f32::INFINITY);
                    tile.1 = tile.1.max(front);
                    depth[x] = front;
                    surface[x] = id;
                }
            }
        }
    }

    /// Whether everything in the pixel box `u` x `v` lies behind what capsules drew there:
    /// every tile it touches is covered and all of it nearer than `near`.
    fn hidden(&self, u: (f64, f64), v: (f64, f64), near: f32) -> bool {
        let (w, h) = self.size;
        let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
        let tile = |x: f64, n: usize| (floor_i(x).max(0) as usize / TILE).min(n - 1);
        if u.1 < 0.0 || v.1 < 0.0 || u.0 >= w as f64 || v.0 >= h as f64 {
            return false;
        }
        for ty in tile(v.0, th)..=tile(v.1, th) {
            let rows = TILE.min(h - ty * TILE);
            for tx in tile(u.0, tw)..=tile(u.1, tw) {
                let (count, far) = self.tiles[ty * tw + tx];
                if usize::from(count) < rows * TILE.min(w - tx * TILE) || far >= near {
                    return false;
                }
            }
        }
        true
    }
}

/// `x.floor()` as an integer, without a call into libm (the baseline x86-64 has no SSE4.1
/// rounding instruction); saturates far outside any image.
#[inline]
fn floor_i(x: f64) -> i64 {
    let i = x as i64;
    i - i64::from((i as f64) > x)
}

/// The x where `lo <= a x + b <= hi` (empty as lo > hi); `inv_a` is `1 / a`.
#[inline]
fn interval(a: f64, inv_a: f64, b: f64, lo: f64, hi: f64) -> (f64, f64) {
    if a.abs() > 1e-12 {
        let (x0, x1) = ((lo - b) * inv_a, (hi - b) * inv_a);
        (x0.min(x1), x0.max(x1))
    } else if (lo..=hi).contains(&b) {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        (f64::INFINITY, f64::NEG_INFINITY)
    }
}

/// A cold stretch of bead in the part frame: the sphere of `radius_mm` swept from `a` to `e`.
#[derive(Debug, Clone)]
struct Capsule {
    a: Vec3,
    e: Vec3,
    radius_mm: f64,
}

/// Up to [`GROUP_CAPSULES`] consecutive capsules and a sphere (part frame) holding them.
#[derive(Debug, Clone)]
struct Group {
    centre: Vec3,
    radius_mm: f64,
    range: std::ops::Range<usize>,
}

/// The part's cold elements (older than [`COLD_AGE_S`]), merged into capsules as they cool.
/// Elements are appended in the order they are laid and only the newest is extended, so the
/// cold ones are a prefix of the scene's beads that never changes. The newest element is
/// never taken, however old: a later step may still extend it.
#[derive(Debug, Default)]
struct ColdPart {
    /// How many of the scene's elements (from the first) are in `capsules` or `open`.
    beads: usize,
    /// The first and the last element taken (start, end, time): a scene whose elements
    /// differ there is another part, and the cache starts over.
    first: Option<(Vec3, Vec3, f64)>,
    last: Option<(Vec3, Vec3, f64)>,
    capsules: Vec<Capsule>,
    groups: Vec<Group>,
    /// The chained run being merged: its joints, length-weighted width sum, length and the
    /// range of its widths.
    open: Vec<Vec3>,
    open_width_len: f64,
    open_len: f64,
    open_widths: (f64, f64),
}

impl ColdPart {
    /// Takes in the elements of `beads` laid before `cold_before_s`.
    fn extend(&mut self, beads: &[Bead], cold_before_s: f64) {
        let key = |b: &Bead| (b.start, b.end, b.t_s);
        let same = self.beads <= beads.len()
            && (self.beads == 0
                || (self.first == Some(key(&beads[0]))
                    && self.last == Some(key(&beads[self.beads - 1]))));
        if !same {
            *self = ColdPart::default();
        }
        while self.beads + 1 < beads.len() && beads[self.beads].t_s < cold_before_s {
            let b = &beads[self.beads];
            self.add(b);
            if self.beads == 0 {
                self.first = Some(key(b));
            }
            self.last = Some(key(b));
            self.beads += 1;
        }
    }

    fn add(&mut self, b: &Bead) {
        let len = (b.end - b.start).norm();
        let w = b.width_mm;
        let joins = self.open.last() == Some(&b.start)
            && self.open_widths.1.max(w) - self.open_widths.0.min(w) <= MERGE_WIDTH_MM
            && self.open_len + len <= MERGE_LENGTH_MM
            && self.open[1..]
                .iter()
                .all(|p| segment_distance(&self.open[0], &b.end, p) <= MERGE_SAGITTA_MM);
        if !joins {
            self.close();
            self.open.push(b.start);
            self.open_widths = (w, w);
        }
        self.open.push(b.end);
        self.open_width_len += w * len;
        self.open_len += len;
        self.open_widths = (self.open_widths.0.min(w), self.open_widths.1.max(w));
    }

    /// The open run as a capsule.
    fn open_capsule(&self) -> Option<Capsule> {
        let (&a, &e) = (self.open.first()?, self.open.last()?);
        let width = if self.open_len > 0.0 {
            self.open_width_len / self.open_len
        } else {
            self.open_widths.1
        };
        (self.open.len() >= 2).then_some(Capsule { a, e, radius_mm: width / 2.0 })
    }

    /// Ends the open run: its capsule joins the last group, or starts one.
    fn close(&mut self) {
        if let Some(c) = self.open_capsule() {
            self.capsules.push(c);
            let n = self.capsules.len();
            match self.groups.last_mut() {
                Some(g) if g.range.len() < GROUP_CAPSULES => g.range.end = n,
                _ => self.groups.push(Group {
                    centre: Vec3::zeros(),
                    radius_mm: 0.0,
                    range: n - 1..n,
                }),
            }
            if let Some(g) = self.groups.last_mut() {
                let members = &self.capsules[g.range.clone()];
                let (mut lo, mut hi) =
                    (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
                for c in members {
                    lo = lo.inf(&c.a.inf(&c.e));
                    hi = hi.sup(&c.a.sup(&c.e));
                }
                g.centre = (lo + hi) / 2.0;
                g.radius_mm = members
                    .iter()
                    .map(|c| (c.a - g.centre).norm().max((c.e - g.centre).norm()) + c.radius_mm)
                    .fold(0.0, f64::max);
            }
        }
        self.open.clear();
        (self.open_width_len, self.open_len) = (0.0, 0.0);
    }
}

/// Whether any disc of radius `r_mm` centred on the segment `a`-`e` (camera frame) may touch the
/// image (false only when none can: a conservative bound, so skipping changes no pixel).
/// The segment and its discs lie in the sphere around its middle of radius `R` = half its
/// length + `r_mm`; a point of it, `d` from the middle at depth `z` >= `z_m - R`, projects
/// within `f R (1 + |x_m / z_m|) / (z_m - R)` of the middle's projection.
fn may_show(
    a: Point3<f64>,
    e: Point3<f64>,
    r_mm: f64,
    (fx, fy, cx, cy): (f64, f64, f64, f64),
    (w, h): (usize, usize),
) -> bool {
    let m = Point3::from((a.coords + e.coords) * 0.5);
    let big_r = (e - a).norm() * 0.5 + r_mm;
    if m.z + big_r <= 1.0 {
        return false;
    }
    let near = m.z - big_r;
    if near <= 1.0 {
        return true;
    }
    let (tx, ty) = (m.x / m.z, m.y / m.z);
    let (u, v) = (fx * tx + cx, fy * ty + cy);
    let ru = fx * big_r * (1.0 + tx.abs()) / near + 1.0;
    let rv = fy * big_r * (1.0 + ty.abs()) / near + 1.0;
    u + ru >= 0.0 && u - ru <= w as f64 && v + rv >= 0.0 && v - rv <= h as f64
}

/// Counts rounded and clamped to 16 bits.
fn to_counts(c: f64) -> u16 {
    // Non-negative after the clamp: adding a half and truncating rounds.
    (c.clamp(0.0, 65535.0) + 0.5).min(65535.0) as u16
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::scenes::{ring_wall, wall_view};
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};
    use waam_schemas::config::CellConfig;

    /// A camera 500 mm from the tip, looking along +x at it.
    fn scene_camera() -> Iso {
        // Camera z = world x, camera x = world -y, camera y = world -z (image down = world down).
        let r = Matrix3::from_columns(&[-Vec3::y(), -Vec3::z(), Vec3::x()]);
        Iso::from_parts(
            Translation3::new(-500.0, 0.0, 0.0),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        )
    }

    /// Two frames of the same scene compared: pixels that show the part in one and the
    /// background in the other, the first frame's edge pixels (part pixels beside the
    /// background), and over the pixels both show as part, the mean absolute difference of
    /// counts and the mean contrast against the background.
    fn differ(a: &[u16], b: &[u16], background: f64) -> (usize, usize, f64, f64) {
        let part = |c: u16| (c as f64 - background).abs() > 100.0;
        let silhouette = a.iter().zip(b).filter(|(x, y)| part(**x) != part(**y)).count();
        let (w, h) = (320, a.len() / 320);
        let edge = (0..a.len())
            .filter(|&i| {
                let (x, y) = (i % w, i / w);
                part(a[i])
                    && [
                        (x > 0, i.wrapping_sub(1)),
                        (x + 1 < w, i + 1),
                        (y > 0, i.wrapping_sub(w)),
                        (y + 1 < h, i + w),
                    ]
                    .iter()
                    .any(|&(inside, j)| inside && !part(a[j]))
            })
            .count();
        let (mut n, mut diff, mut contrast) = (0, 0.0, 0.0);
        for (&x, &y) in a.iter().zip(b) {
            if part(x) && part(y) {
                n += 1;
                diff += (x as f64 - y as f64).abs();
                contrast += x as f64 - background;
            }
        }
        (silhouette, edge, diff / n.max(1) as f64, contrast / n.max(1) as f64)
    }

    #[test]
    fn the_cached_cold_part_renders_as_every_element_drawn_as_discs() {
        // Brute force as the reference: the same camera seed, so the same noise and flame,
        // every element as discs. The cached path merges the cold elements into capsules:
        // only pixels at the silhouette of a merged stretch may differ, and the temperature
        // of every cold pixel is the same.
        let cfg = CellConfig::reference().devices.ir_camera;
        let beads = ring_wall(30, 1000.0);
        let scene = wall_view(&beads, 1000.0, 40.0, 350.0);
        let mut exact = IrCamera::new(&cfg, 3).all_discs();
        let mut cached = IrCamera::new(&cfg, 3);
        let background = exact.counts(293.15, 0.9);
        // Two frames: the second reuses what the first cached.
        for frame in 0..2 {
            let (a, b) = (exact.render(&scene), cached.render(&scene));
            // A merged capsule strays at most MERGE_SAGITTA_MM (0.3 px at 350 mm) from its
            // elements: a share of the edge pixels may turn, nothing inside.
            let (turned, edge, diff, contrast) = differ(&a, &b, background);
            eprintln!(
                "frame {frame}: {turned} of {edge} edge pixels turned, mean |diff| {diff:.1} of contrast {contrast:.1}"
            );
            assert!(edge > 1000, "the wall's outline: {edge} pixels");
            assert!(turned * 10 < edge, "frame {frame}: {turned} of {edge} edge pixels turned");
            assert!(diff < 0.01 * contrast, "frame {frame}: mean |diff| {diff} of {contrast}");
        }
        // The cold part is merged. On rings of 40 mm a chord of 6.9 mm strays 0.15 mm from the
        // arc, so runs of about 6 elements of 1 mm.
        let cold = &cached.cold;
        assert!(cold.beads > 20 * 251, "{} elements cold", cold.beads);
        assert!(cold.capsules.len() * 5 < cold.beads, "{} capsules", cold.capsules.len());
        // Every joint of a merged run lies on its capsule's axis, within the tolerance.
        let mut k = 0;
        for c in &cold.capsules {
            let mut p = beads[k].start;
            assert!((p - c.a).norm() < 1e-12, "capsule {k} starts at an element's start");
            while (p - c.e).norm() > 1e-12 {
                assert!(segment_distance(&c.a, &c.e, &p) <= MERGE_SAGITTA_MM + 1e-12);
                p = beads[k].end;
                k += 1;
            }
        }
    }

    #[test]
    fn skipping_hidden_capsules_changes_no_pixel() {
        // The same scenes with and without the tile test, from many views of a wall: the
        // frames are equal to the bit, while the test skips a good share of the capsules.
        let cfg = CellConfig::reference().devices.ir_camera;
        let beads = ring_wall(40, 1500.0);
        let mut rng = SmallRng::seed_from_u64(9);
        let (mut skipped, mut drawn) = (0, 0);
        for _ in 0..12 {
            let mut scene = wall_view(&beads, 1500.0, rng.random_range(0.0..90.0), 450.0);
            // Turn the view about the wall's axis and tilt it down (as the planner aims it).
            let turn =
                nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, rng.random_range(-3.1..3.1));
            let tilt =
                nalgebra::UnitQuaternion::from_euler_angles(0.0, rng.random_range(0.0..0.6), 0.0);
            scene.pose.world_from_camera = Iso::from_parts(
                Translation3::from(turn * scene.pose.world_from_camera.translation.vector),
                turn * tilt * scene.pose.world_from_camera.rotation,
            );
            let mut culled = IrCamera::new(&cfg, 2);
            let mut all = IrCamera::new(&cfg, 2);
            all.cull_hidden = false;
            assert_eq!(culled.render(&scene), all.render(&scene));
            skipped += culled.skipped;
            drawn += culled.cold.capsules.len();
        }
        assert!(skipped * 20 > drawn, "{skipped} of {drawn} cold capsules skipped");
    }

    #[test]
    fn the_cache_grows_with_the_part_and_starts_over_on_another() {
        let cfg = CellConfig::reference().devices.ir_camera;
        let beads = ring_wall(12, 600.0);
        // Frame by frame as the part is laid: the cache taken in steps equals one built at
        // once from the whole part.
        let mut stepped = IrCamera::new(&cfg, 4);
        for upto in [800, 1700, 2500, beads.len()] {
            let t = beads[upto - 1].t_s;
            stepped.render(&wall_view(&beads[..upto], t, 10.0, 350.0));
        }
        let mut once = IrCamera::new(&cfg, 4);
        once.render(&wall_view(&beads, 600.0, 10.0, 350.0));
        assert_eq!(stepped.cold.beads, once.cold.beads);
        let ends = |c: &IrCamera| c.cold.capsules.iter().map(|c| (c.a, c.e)).collect::<Vec<_>>();
        assert_eq!(ends(&stepped), ends(&once));
        // Another part (a different first element) is not drawn from the old cache.
        let other: Vec<Bead> = ring_wall(12, 600.0)
            .into_iter()
            .map(|b| Bead { start: b.start * 0.5, end: b.end * 0.5, ..b })
            .collect();
        let mut exact = IrCamera::new(&cfg, 4).all_discs();
        exact.render(&wall_view(&beads, 600.0, 10.0, 350.0));
        let (a, b) = (
            exact.render(&wall_view(&other, 600.0, 10.0, 350.0)),
            once.render(&wall_view(&other, 600.0, 10.0, 350.0)),
        );
        let (turned, edge, diff, contrast) = differ(&a, &b, exact.counts(293.15, 0.9));
        eprintln!(
            "other: {turned} of {edge} edge pixels turned, mean |diff| {diff:.1} of contrast {contrast:.1}"
        );
        assert!(edge > 500 && turned * 10 < edge, "{turned} of {edge} edge pixels turned");
        assert!(diff < 0.01 * contrast, "mean |diff| {diff} of {contrast}");
    }

    #[test]
    fn a_bead_culled_from_the_frame_would_have_drawn_no_pixel() {
        // Brute force: every disc of a bead, projected as the renderer does, against the
        // cull. Beads all around the camera, many off the image or behind it.
        let c = CellConfig::reference().devices.ir_camera;
        let (w, h) = (c.width_px as usize, c.height_px as usize);
        let k = (c.fx_px, c.fy_px, c.cx_px, c.cy_px);
        let camera_from_world = scene_camera().inverse();
        let mut rng = SmallRng::seed_from_u64(5);
        let (mut culled, mut drawn) = (0, 0);
        for _ in 0..20_000 {
            let d = Vec3::new(
                rng.random_range(-30.0..30.0),
                rng.random_range(-30.0..30.0),
                rng.random_range(-30.0..30.0),
            );
            let a = Point3::new(
                rng.random_range(-900.0..900.0),
                rng.random_range(-400.0..400.0),
                rng.random_range(-300.0..300.0),
            );
            let e = a + d;
            let r_mm = rng.random_range(0.5..4.0);
            let touches = (0..=64).any(|i| {
                let q = camera_from_world * (a + (e - a) * (i as f64 / 64.0));
                if q.z <= 1.0 {
                    return false;
                }
                let (u, v) = (k.0 * q.x / q.z + k.2, k.1 * q.y / q.z + k.3);
                let r = (k.0 * r_mm / q.z).max(0.5);
                u + r >= 0.0 && u - r <= w as f64 - 1.0 && v + r >= 0.0 && v - r <= h as f64 - 1.0
            });
            let shows = may_show(camera_from_world * a, camera_from_world * e, r_mm, k, (w, h));
            assert!(shows || !touches, "{a} .. {e} ({r_mm} mm) culled but touches the image");
            culled += usize::from(!shows);
            drawn += usize::from(touches);
        }
        // The cull does work: most beads off the image are skipped.
        assert!(culled > 10_000 && drawn > 100, "{culled} culled, {drawn} drawn");
    }

    #[test]
    fn flame_at_the_tip_projects_to_the_principal_point_and_is_hottest() {
        let cell = CellConfig::reference();
        let mut cam = IrCamera::new(&cell.devices.ir_camera, 1);
        let beads = [Bead {
            layer: 0,
            start: Vec3::new(0.0, -20.0, -1.0),
            end: Vec3::new(0.0, -1.0, -1.0),
            height_mm: 1.0,
            width_mm: 5.0,
            t_s: 10.0,
            up: Vec3::z(),
        }];
        let pose = ScenePose {
            world_from_camera: scene_camera(),
            world_from_part: Iso::identity(),
            tip: Vec3::zeros(),
            wire_axis: Vec3::z(),
            stickout_mm: 15.0,
            arc_on: true,
            t_s: 10.0,
            excess_temperature_k: 0.0,
        };
        let scene = IrScene { pose, beads: &beads };
        let img = cam.render(&scene);
        assert_eq!(img.len(), 320 * 240);
        let (imax, &vmax) = img.iter().enumerate().max_by_key(|(_, v)| **v).unwrap();
        let (x, y) = ((imax % 320) as f64, (imax / 320) as f64);
        // The tip at (0,0,0) projects to (cx, cy) = (178.0, 137.8).
        assert!(
            (x - 178.0).abs() <= 4.0 && (y - 137.8).abs() <= 4.0,
            "hottest pixel at ({x}, {y})"
        );
        assert_eq!(vmax, 65535, "the flame saturates");
        // Background pixels read the ambient counts (about 8864 at 20 °C with these constants).
        let ambient = cam.counts(293.15, 0.9);
        assert!((img[0] as f64 - ambient).abs() < 40.0, "{} vs {ambient}", img[0]);
        // Without the arc the pool is no longer saturated; the fresh bead is still warm.
        let img = cam.render(&IrScene { pose: ScenePose { arc_on: false, ..pose }, ..scene });
        let hot = img.iter().copied().max().unwrap();
        assert!(hot < 65535 && (hot as f64) > ambient + 500.0, "{hot}");
    }
}
