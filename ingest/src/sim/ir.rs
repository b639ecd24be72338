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

use nalgebra::Point3;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::Iso;
use waam_pipeline::vec3::Vec3;
use waam_schemas::config::IrCameraConfig;

use super::deposition::Bead;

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

/// What the camera sees at one instant (world frame).
#[derive(Debug, Clone)]
pub struct IrScene<'a> {
    pub world_from_camera: Iso,
    pub world_from_part: Iso,
    /// The wire tip (the weld pool when the arc burns).
    pub tip: Vec3,
    /// Unit vector from the tip up the wire to the contact tip (minus the tool z axis).
    pub wire_axis: Vec3,
    pub stickout_mm: f64,
    pub arc_on: bool,
    pub beads: &'a [Bead],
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
    /// The nearest surface's temperature, emissivity and depth per pixel (reused frame to
    /// frame).
    temp: Vec<f64>,
    emis: Vec<f64>,
    depth: Vec<f64>,
    /// Counts noise drawn once from the seed ([`NOISE_TABLE`] values); each frame reads it
    /// from a random offset, so a pixel's noise is new every frame.
    noise: Vec<f32>,
    /// The background's counts plus each noise value, rounded.
    background: Vec<u16>,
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
            temp: Vec::new(),
            emis: Vec::new(),
            depth: Vec::new(),
            noise: Vec::new(),
            background: Vec::new(),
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

    /// Renders one frame, row-major counts.
    pub fn render(&mut self, scene: &IrScene<'_>) -> Vec<u16> {
        let (w, h) = (self.width, self.height);
        let ambient_k = self.cfg.atmosphere_temp_c + 273.15;
        let background = self.counts(ambient_k, 0.9);
        let (mut temp, mut emis, mut depth) = (
            std::mem::take(&mut self.temp),
            std::mem::take(&mut self.emis),
            std::mem::take(&mut self.depth),
        );
        // A pixel's temperature and emissivity are read only where its depth is finite, and
        // are written with it. The depth is infinite everywhere between frames (each frame
        // puts back the rows it drew on).
        temp.resize(w * h, 0.0);
        emis.resize(w * h, 0.9);
        depth.resize(w * h, f64::INFINITY);
        // The rows drawn on.
        let mut rows = (h, 0usize);
        let camera_from_world = scene.world_from_camera.inverse();
        let (fx, fy, cx, cy) = (self.cfg.fx_px, self.cfg.fy_px, self.cfg.cx_px, self.cfg.cy_px);
        // Splat a disc of `radius_mm` at world point `p`: keep the nearest surface per pixel.
        let splat = |p: Vec3,
                     radius_mm: f64,
                     t_k: f64,
                     e: f64,
                     temp: &mut [f64],
                     emis: &mut [f64],
                     depth: &mut [f64],
                     rows: &mut (usize, usize)| {
            let q = camera_from_world * Point3::from(p);
            if q.z <= 1.0 {
                return;
            }
            let (u, v) = (fx * q.x / q.z + cx, fy * q.y / q.z + cy);
            let r = (fx * radius_mm / q.z).max(0.5);
            let (u0, u1) = ((u - r).floor().max(0.0) as usize, (u + r).ceil().min(w as f64 - 1.0));
            let (v0, v1) = ((v - r).floor().max(0.0) as usize, (v + r).ceil().min(h as f64 - 1.0));
            if u1 < 0.0 || v1 < 0.0 || u0 as f64 > u1 || v0 as f64 > v1 {
                return;
            }
            *rows = (rows.0.min(v0), rows.1.max(v1 as usize + 1));
            for y in v0..=(v1 as usize) {
                for x in u0..=(u1 as usize) {
                    let (dx, dy) = (x as f64 + 0.5 - u, y as f64 + 0.5 - v);
                    if dx * dx + dy * dy <= r * r {
                        let i = y * w + x;
                        // Each splat is a sphere seen as a disc: its front lies a radius
                        // nearer than its centre (the flame on the pool is not hidden by
                        // the bead it burns on).
                        let front = q.z - radius_mm;
                        if front < depth[i] {
                            depth[i] = front;
                            temp[i] = t_k;
                            emis[i] = e;
                        }
                    }
                }
            }
        };
        let part_k = ambient_k + scene.excess_temperature_k;
        let mut chain_end: Option<Vec3> = None;
        for b in scene.beads {
            // Elements chain end to start: the start was drawn as the previous one's end.
            let first = usize::from(chain_end != Some(b.start));
            chain_end = Some(b.end);
            let age = (scene.t_s - b.t_s).max(0.0);
            let t_k = part_k + (BEAD_HOT_K - part_k).max(0.0) * (-age / BEAD_COOLING_S).exp();
            let (a, e) = (
                scene.world_from_part * Point3::from(b.start),
                scene.world_from_part * Point3::from(b.end),
            );
            if !may_show(&camera_from_world, a, e, b.width_mm / 2.0, (fx, fy, cx, cy), (w, h)) {
                continue;
            }
            // Discs of the bead's half-width every quarter width: a continuous band at least
            // 0.97 of the bead wide, at a cost that does not grow with a finer deposit step.
            let step = (b.width_mm / 4.0).max(0.5);
            let n = ((e - a).norm() / step).ceil().max(1.0) as usize;
            for k in (1 - first)..=n {
                let p = a.coords + (e.coords - a.coords) * (k as f64 / n as f64);
                splat(
                    p,
                    b.width_mm / 2.0,
                    t_k,
                    self.cfg.emissivity,
                    &mut temp,
                    &mut emis,
                    &mut depth,
                    &mut rows,
                );
            }
        }
        // The torch: wire from the pool to the contact tip, then the nozzle.
        let contact = scene.tip + scene.wire_axis * scene.stickout_mm;
        let n = (scene.stickout_mm / 0.5).ceil().max(1.0) as usize;
        for k in 0..=n {
            let p = scene.tip + (contact - scene.tip) * (k as f64 / n as f64);
            splat(p, WIRE_RADIUS_MM, WIRE_K, 0.3, &mut temp, &mut emis, &mut depth, &mut rows);
        }
        let n = (NOZZLE_LENGTH_MM / 2.0) as usize;
        for k in 0..=n {
            // The nozzle's rim is at the contact tip: its discs start a radius above it.
            let p = contact + scene.wire_axis * (NOZZLE_RADIUS_MM + k as f64 * 2.0);
            splat(p, NOZZLE_RADIUS_MM, NOZZLE_K, 0.6, &mut temp, &mut emis, &mut depth, &mut rows);
        }
        if scene.arc_on {
            // The arc's glow stands on the pool, between it and the wire: its centre a
            // radius above the pool, so the bead it melts does not hide it.
            let r = FLAME_RADIUS_MM * (1.0 + FLAME_FLICKER * self.rng.random_range(-1.0..1.0));
            let flame = scene.tip + scene.wire_axis * r;
            splat(flame, r, FLAME_K, 1.0, &mut temp, &mut emis, &mut depth, &mut rows);
        }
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
        // Neighbouring pixels mostly see the same surface: its counts are computed once.
        let mut last: Option<(f64, f64, f64)> = None;
        let drawn = rows.0 * w..rows.1.max(rows.0) * w;
        let pixels = depth[drawn.clone()]
            .iter()
            .zip(&temp[drawn.clone()])
            .zip(&emis[drawn.clone()])
            .zip(out[drawn.clone()].iter_mut())
            .zip(drawn.clone());
        for ((((d, &t), &e), o), i) in pixels {
            if !d.is_finite() {
                continue;
            }
            let c = match last {
                Some((lt, le, c)) if lt == t && le == e => c,
                _ => {
                    let c = self.counts_with(t, e, refl, atm);
                    last = Some((t, e, c));
                    c
                }
            };
            *o = to_counts(c + self.noise[(offset + i) % table] as f64);
        }
        depth[drawn].fill(f64::INFINITY);
        (self.temp, self.emis, self.depth) = (temp, emis, depth);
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

/// Whether any disc of radius `r_mm` centred on the segment `a`-`e` (world) may touch the
/// image (false only when none can: a conservative bound, so skipping changes no pixel).
/// The segment and its discs lie in the sphere around its middle of radius `R` = half its
/// length + `r_mm`; a point of it, `d` from the middle at depth `z` >= `z_m - R`, projects
/// within `f R (1 + |x_m / z_m|) / (z_m - R)` of the middle's projection.
fn may_show(
    camera_from_world: &Iso,
    a: Point3<f64>,
    e: Point3<f64>,
    r_mm: f64,
    (fx, fy, cx, cy): (f64, f64, f64, f64),
    (w, h): (usize, usize),
) -> bool {
    let m = camera_from_world * Point3::from((a.coords + e.coords) * 0.5);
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
            let shows = may_show(&camera_from_world, a, e, r_mm, k, (w, h));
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
        let scene = IrScene {
            world_from_camera: scene_camera(),
            world_from_part: Iso::identity(),
            tip: Vec3::zeros(),
            wire_axis: Vec3::z(),
            stickout_mm: 15.0,
            arc_on: true,
            beads: &beads,
            t_s: 10.0,
            excess_temperature_k: 0.0,
        };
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
        let img = cam.render(&IrScene { arc_on: false, ..scene.clone() });
        let hot = img.iter().copied().max().unwrap();
        assert!(hot < 65535 && (hot as f64) > ambient + 500.0, "{hot}");
    }
}
