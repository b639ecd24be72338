//! The virtual cell's world model: beads deposited along the wire tip's path relative to the
//! part (REFERENCE.md §7). While the arc burns, each step of the tip adds a bead element whose
//! height follows the fitted model `ln(dh) = a ln(v) + b` (v the relative travel speed; the
//! fits of the feed settings either side of the wire actually delivered, interpolated in
//! ln f) and whose width follows from volume conservation, `A = (π d²/4) f / v = 2/3 w h`
//! (parabolic bead). What makes the as-built part differ from the plan, as on a real cell:
//! - **interpass temperature**: the part's temperature rises with the arc energy and cools
//!   towards the ambient, more slowly as the wall grows (the heat leaves through the wall to
//!   the plate, a path that lengthens with every layer); a hotter part gives flatter, wider
//!   beads (`height_per_kelvin`);
//! - **contact-tip-to-work distance**: the arc's current falls as the wire's extension grows
//!   (the weld source's model, [`crate::sim::weld_source`]); a colder arc gives less heat and a
//!   taller, narrower bead of the same volume (`height_per_current`);
//! - **feed variation**: the drive rolls deliver less wire than the feeder's motor runs (a slip
//!   drawn per print) and the delivered feed fluctuates; volume follows the wire delivered;
//! - seeded variation: a smooth random factor on the height (correlation length
//!   `variation_length_mm`, standard deviation `height_sigma`).
//!
//! The random processes are functions of the print's progress, not of the simulation's
//! steps: the height variation advances on a fixed grid of arc-on path length
//! ([`VARIATION_GRID_MM`]), the feed's fluctuation on a fixed grid of arc time
//! ([`FEED_GRID_S`]), each from a random stream of its own. So one seed gives one realisation
//! however the steps fell: an arc that strikes a few milliseconds later (the host's timing
//! reaches the cell through its sockets) shifts the feed's fluctuation by those milliseconds
//! instead of drawing a different one, and two prints of a seed (the open and the closed loop
//! of `waam bench closed-loop`) meet the same disturbances along their paths (common random
//! numbers: their difference is the controller's, not the luck of the draw).
//!
//! The coefficients of all but the fit and the volume are *assumed* (no source gave them) and
//! live in [`DepositionModel`]. The as-built geometry is a list of bead elements in the part
//! frame; sensors query it (`height_near`) and the truth log records it with each layer's
//! interpass temperature, delivered feed and wire extension.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::vec3::Vec3;
use waam_schemas::config::Material;
use waam_schemas::units::ipm_to_mm_per_s;

/// Arc-on path length (mm) per step of the height variation's Ornstein-Uhlenbeck process
/// (a 150th of its 15 mm correlation length: a tenth of a bead element).
pub const VARIATION_GRID_MM: f64 = 0.1;
/// Arc time (s) per step of the delivered feed's fluctuation (a two-hundredth of its 2 s
/// correlation time; ten of the cell's 1 ms steps).
pub const FEED_GRID_S: f64 = 0.01;

/// Settings of the deposition model (all *assumed* except the material's).
#[derive(Debug, Clone, PartialEq)]
pub struct DepositionModel {
    /// Standard deviation of the multiplicative height variation.
    pub height_sigma: f64,
    /// Correlation length of that variation along the path (mm).
    pub variation_length_mm: f64,
    /// Relative height change per kelvin above ambient (negative: hotter is flatter).
    pub height_per_kelvin: f64,
    /// Temperature rise per kJ of arc energy (K/kJ) and the cooling time constant of the
    /// part on the bare plate (s).
    pub kelvin_per_kj: f64,
    pub cooling_time_s: f64,
    /// The cooling time grows with the wall's height H above the plate:
    /// `τ = cooling_time_s (1 + H / cooling_height_mm)`.
    pub cooling_height_mm: f64,
    /// Arc power (W) for the heat input: the weld source's mean V·I while arcing at the
    /// nominal wire extension (it scales with the current).
    pub arc_power_w: f64,
    /// The share of the feeder's wire the drive rolls really deliver is `1 + slip`, the
    /// slip drawn once per print uniformly within this range (drive-roll slip and liner drag).
    pub feed_slip: (f64, f64),
    /// Fluctuation of the delivered feed (relative standard deviation) and its correlation
    /// time (s).
    pub feed_sigma: f64,
    pub feed_correlation_s: f64,
    /// Elasticity of the bead height to the arc current at a fixed feed (`h ∝ I^e`).
    pub height_per_current: f64,
}

impl Default for DepositionModel {
    fn default() -> Self {
        DepositionModel {
            height_sigma: 0.03,
            variation_length_mm: 15.0,
            height_per_kelvin: -0.0004,
            kelvin_per_kj: 1.5,
            cooling_time_s: 120.0,
            cooling_height_mm: 100.0,
            arc_power_w: 1800.0,
            feed_slip: (-0.04, 0.0),
            feed_sigma: 0.015,
            feed_correlation_s: 2.0,
            height_per_current: -0.5,
        }
    }
}

/// One deposited bead element: a straight piece of bead in the part frame. `start` and
/// `end` are on its top surface: the bead lies on the previous layer's top (or the plate)
/// and rises by its height towards the wire tip, wherever the tip actually is, so a torch
/// held too high leaves a longer stick-out, as on the real cell. Consecutive steps merge
/// into elements of up to [`ELEMENT_MM`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bead {
    pub layer: u32,
    pub start: Vec3,
    pub end: Vec3,
    /// Length-weighted mean height and width of the merged steps (mm).
    pub height_mm: f64,
    pub width_mm: f64,
    /// When the element was last extended: the arc was there then (simulation seconds).
    pub t_s: f64,
    /// The build direction there (unit, part frame): from the layer below to the crest.
    pub up: Vec3,
}

/// What a layer was laid under (the truth log's per-layer drift sources).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LayerStats {
    pub layer: u32,
    /// The part's temperature above ambient as the layer started (K).
    pub interpass_excess_k: f64,
    /// Bead length laid (mm), and the length-weighted sums of the delivered feed's share
    /// of the commanded and of the current's share of its nominal.
    pub length_mm: f64,
    pub feed_share_sum: f64,
    pub current_share_sum: f64,
}

impl LayerStats {
    /// Mean delivered feed over commanded.
    pub fn feed_share(&self) -> f64 {
        if self.length_mm > 0.0 { self.feed_share_sum / self.length_mm } else { 1.0 }
    }
    /// Mean arc current over nominal.
    pub fn current_share(&self) -> f64 {
        if self.length_mm > 0.0 { self.current_share_sum / self.length_mm } else { 1.0 }
    }
}

/// One exact step of an Ornstein-Uhlenbeck process of standard deviation `sigma` over `theta`
/// correlation lengths (uniform noise of unit variance).
fn ou_step(x: f64, theta: f64, sigma: f64, rng: &mut SmallRng) -> f64 {
    let noise: f64 = rng.random_range(-1.0..1.0) * 3f64.sqrt();
    x * (-theta).exp() + sigma * (1.0 - (-2.0 * theta).exp()).sqrt() * noise
}

/// Length of the bead elements the as-built geometry is kept in (mm).
pub const ELEMENT_MM: f64 = 1.0;

/// Below this travel speed the torch dwells (mm/s, *assumed*: far below any travel speed of
/// REFERENCE.md §7, 7-15 mm/s): the wire it melts there swells the bead under it (the end's
/// crater while `ARCOF` waits for the arc to go out) or, before a layer has a bead, its first
/// element (the start while `ARCON` waits for the arc), at the bead's own proportions. The
/// height model's speed law would make a near-standing step a spike.
pub const DWELL_SPEED_MM_S: f64 = 0.5;

/// The part as built so far.
#[derive(Debug, Clone)]
pub struct Deposition {
    model: DepositionModel,
    /// Wire cross-section (mm²).
    wire_area_mm2: f64,
    /// Height-model fits (feed ipm, a, b), by feed.
    fits: Vec<(f64, f64, f64)>,
    /// The streams of the height variation and of the feed's fluctuation.
    height_rng: SmallRng,
    feed_rng: SmallRng,
    /// Arc-on path (mm) and arc time (s) since each process's last grid step.
    path_since_mm: f64,
    arc_since_s: f64,
    /// The smooth random factor (an Ornstein-Uhlenbeck process along the path).
    variation: f64,
    /// This print's drive-roll slip and the delivered feed's fluctuation (Ornstein-Uhlenbeck
    /// in time).
    pub feed_slip: f64,
    feed_fluctuation: f64,
    /// The arc current as a share of its nominal (the weld source's, at the wire extension
    /// of the moment), set by whoever steps the source.
    pub current_scale: f64,
    /// The wall's top above the plate so far (mm).
    pub wall_height_mm: f64,
    /// Per layer: the part's temperature above ambient when its first bead was laid (K),
    /// and the length-weighted sums of the delivered feed share and the current share.
    pub layer_stats: Vec<LayerStats>,
    /// Part temperature above ambient (K).
    pub excess_temperature_k: f64,
    pub beads: Vec<Bead>,
    /// Total deposited volume (mm³).
    pub volume_mm3: f64,
    /// The plate surface (part-frame z) under layer 0.
    plate_z_mm: f64,
    /// Where each layer's elements start in `beads` (layers are printed in order).
    layer_start: Vec<(u32, usize)>,
    /// Element of the previous layer found last (the search starts there).
    hint: usize,
    /// Wire melted while the torch dwelt at a bead's start, not yet laid into an element
    /// (mm³), and the bead's first element once it is there.
    dwell_mm3: f64,
    dwell_first: Option<usize>,
}

impl Deposition {
    /// A fresh part for `material` printed at `feed_ipm`; `seed` fixes the variation;
    /// `plate_z_mm` is the plate surface in the part frame.
    pub fn new(
        model: DepositionModel,
        material: &Material,
        feed_ipm: f64,
        seed: u64,
        plate_z_mm: f64,
    ) -> Self {
        let mut fits: Vec<(f64, f64, f64)> =
            material.height_model.iter().map(|f| (f.feed_ipm, f.a, f.b)).collect();
        fits.sort_by(|x, y| x.0.total_cmp(&y.0));
        if fits.is_empty() {
            // Without a fit: the material's mean height at its nominal speed, slope -0.5.
            fits.push((
                feed_ipm,
                -0.5,
                material.mean_layer_height_mm.ln() + 0.5 * material.travel_speed_mm_per_s.ln(),
            ));
        }
        let mut rng = SmallRng::seed_from_u64(seed);
        let (lo, hi) = model.feed_slip;
        let feed_slip = if hi > lo { rng.random_range(lo..hi) } else { lo };
        // The processes' own streams, from the seed (the constants only tell them apart).
        let height_rng = SmallRng::seed_from_u64(seed ^ 0x6865_6967_6874);
        let feed_rng = SmallRng::seed_from_u64(seed ^ 0x6665_6564);
        Deposition {
            model,
            wire_area_mm2: std::f64::consts::PI * material.diameter_mm * material.diameter_mm / 4.0,
            fits,
            height_rng,
            feed_rng,
            path_since_mm: 0.0,
            arc_since_s: 0.0,
            variation: 0.0,
            feed_slip,
            feed_fluctuation: 0.0,
            current_scale: 1.0,
            wall_height_mm: 0.0,
            layer_stats: Vec::new(),
            excess_temperature_k: 0.0,
            beads: Vec::new(),
            volume_mm3: 0.0,
            plate_z_mm,
            layer_start: Vec::new(),
            hint: 0,
            dwell_mm3: 0.0,
            dwell_first: None,
        }
    }

    /// The fitted height at relative speed `v` and delivered feed `feed_ipm` (mm): ln(dh)
    /// of the fits either side of the feed, interpolated linearly in ln f (the nearest
    /// fit's outside their range).
    pub fn fitted_height_mm(&self, v_mm_per_s: f64, feed_ipm: f64) -> f64 {
        let ln_h = |f: &(f64, f64, f64)| f.1 * v_mm_per_s.ln() + f.2;
        let i = self.fits.partition_point(|f| f.0 < feed_ipm);
        let ln = match (i.checked_sub(1).map(|k| &self.fits[k]), self.fits.get(i)) {
            (Some(a), Some(b)) if b.0 > a.0 && feed_ipm > 0.0 => {
                let u = (feed_ipm.ln() - a.0.ln()) / (b.0.ln() - a.0.ln());
                ln_h(a) + u * (ln_h(b) - ln_h(a))
            }
            (Some(a), _) => ln_h(a),
            (None, Some(b)) => ln_h(b),
            (None, None) => 0.0,
        };
        ln.exp()
    }

    /// The model's nominal bead at relative speed `v` and delivered feed `feed_ipm`
    /// (height, width), mm: the fit, and the width that conserves the wire's volume.
    pub fn nominal_bead(&self, v_mm_per_s: f64, feed_ipm: f64) -> (f64, f64) {
        let h = self.fitted_height_mm(v_mm_per_s, feed_ipm);
        let area = self.wire_area_mm2 * ipm_to_mm_per_s(feed_ipm) / v_mm_per_s;
        (h, 1.5 * area / h)
    }

    /// Advances the part's temperature by `dt_s` (arc on or off) and, with the arc on, the
    /// delivered feed's fluctuation.
    pub fn cool(&mut self, dt_s: f64, arc_on: bool) {
        let heat = if arc_on {
            self.model.arc_power_w * self.current_scale * dt_s / 1000.0 * self.model.kelvin_per_kj
        } else {
            0.0
        };
        let tau = self.model.cooling_time_s
            * (1.0 + self.wall_height_mm / self.model.cooling_height_mm.max(1e-9));
        self.excess_temperature_k = self.excess_temperature_k * (-dt_s / tau).exp() + heat;
        if arc_on && self.model.feed_correlation_s > 0.0 {
            self.arc_since_s += dt_s;
            let theta = FEED_GRID_S / self.model.feed_correlation_s;
            while self.arc_since_s >= FEED_GRID_S {
                self.arc_since_s -= FEED_GRID_S;
                self.feed_fluctuation = ou_step(
                    self.feed_fluctuation,
                    theta,
                    self.model.feed_sigma,
                    &mut self.feed_rng,
                );
            }
        }
    }

    /// The share of the commanded feed the wire really arrives at, now.
    pub fn feed_share(&self) -> f64 {
        (1.0 + self.feed_slip + self.feed_fluctuation).max(0.5)
    }

    /// The elements of `layer`.
    pub fn layer_beads(&self, layer: u32) -> &[Bead] {
        let Some(i) = self.layer_start.iter().position(|(l, _)| *l == layer) else { return &[] };
        let start = self.layer_start[i].1;
        let end = self.layer_start.get(i + 1).map_or(self.beads.len(), |x| x.1);
        &self.beads[start..end]
    }

    /// Where a bead under the tip at `tip` rests: the nearest point of the previous layer's
    /// top surface, or the plate below the tip.
    pub fn base_under(&mut self, layer: u32, tip: &Vec3) -> Vec3 {
        let Some(prev_layer) = layer.checked_sub(1) else {
            return Vec3::new(tip.x, tip.y, self.plate_z_mm);
        };
        let Some(i) = self.layer_start.iter().position(|(l, _)| *l == prev_layer) else {
            return Vec3::new(tip.x, tip.y, self.plate_z_mm);
        };
        let start = self.layer_start[i].1;
        let end = self.layer_start.get(i + 1).map_or(self.beads.len(), |x| x.1);
        let prev = &self.beads[start..end];
        let n = prev.len();
        if n == 0 {
            return Vec3::new(tip.x, tip.y, self.plate_z_mm);
        }
        let nearest = |range: std::ops::Range<usize>| {
            range
                .map(|k| (k, segment_distance(&prev[k].start, &prev[k].end, tip)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
        };
        // Search near the last hit (the tip moves along the previous layer step by step);
        // the whole layer when the best lies on the window's edge.
        let (lo, hi) = (self.hint.min(n).saturating_sub(40), (self.hint + 40).min(n));
        let mut best = nearest(lo..hi).map_or(0, |b| b.0);
        if (best == lo && lo > 0) || (best + 1 == hi && hi < n) || hi <= lo {
            best = nearest(0..n).map_or(0, |b| b.0);
        }
        self.hint = best;
        closest_on_segment(&prev[best].start, &prev[best].end, tip)
    }

    /// Deposits the bead of the tip moving from `from` to `to` (part frame) in `dt_s` with
    /// the arc burning at a commanded `feed_ipm` (the wire delivered is [`Self::feed_share`]
    /// of it), at simulation time `t_s`. Returns the step's element.
    pub fn deposit(
        &mut self,
        layer: u32,
        from: Vec3,
        to: Vec3,
        dt_s: f64,
        feed_ipm: f64,
        t_s: f64,
    ) -> Option<Bead> {
        if self.layer_start.last().is_none_or(|(l, _)| *l != layer) {
            // A start's dwell whose bead never grew a second element: into its only one.
            self.lay_start_dwell();
            self.layer_start.push((layer, self.beads.len()));
            self.hint = 0;
            self.layer_stats.push(LayerStats {
                layer,
                interpass_excess_k: self.excess_temperature_k,
                ..LayerStats::default()
            });
        }
        if dt_s <= 0.0 {
            return None;
        }
        let d = (to - from).norm();
        let v = d / dt_s;
        let share = self.feed_share();
        let feed_ipm = feed_ipm * share;
        let feed_mm_per_s = ipm_to_mm_per_s(feed_ipm);
        if v < DWELL_SPEED_MM_S {
            let melted = self.wire_area_mm2 * feed_mm_per_s * dt_s;
            self.volume_mm3 += melted;
            // At the end of the layer's last element: its crater. Anywhere else the torch
            // stands at a bead's start: held for the bead's first element.
            let in_layer = self.layer_start.last().is_some_and(|(_, s)| self.beads.len() > *s);
            match self.beads.last() {
                Some(b) if in_layer && (b.end - to).norm() < 0.5 * b.width_mm.max(1.0) => {
                    let last = self.beads.len() - 1;
                    let short = (b.end - b.start).norm() < 0.2;
                    let at = if short && last > self.layer_start.last().map_or(0, |x| x.1) {
                        last - 1
                    } else {
                        last
                    };
                    self.swell(at, melted);
                }
                _ => self.dwell_mm3 += melted,
            }
            return None;
        }
        let (h0, _) = self.nominal_bead(v, feed_ipm);
        // The variation's steps over the grid points the path has passed.
        self.path_since_mm += d;
        let theta = VARIATION_GRID_MM / self.model.variation_length_mm;
        while self.path_since_mm >= VARIATION_GRID_MM {
            self.path_since_mm -= VARIATION_GRID_MM;
            self.variation =
                ou_step(self.variation, theta, self.model.height_sigma, &mut self.height_rng);
        }
        let factor = (1.0 + self.variation)
            * (1.0 + self.model.height_per_kelvin * self.excess_temperature_k).max(0.2)
            * self.current_scale.max(0.1).powf(self.model.height_per_current);
        let h = h0 * factor;
        let area = self.wire_area_mm2 * feed_mm_per_s / v;
        let w = 1.5 * area / h;
        self.volume_mm3 += area * d;
        let base = self.base_under(layer, &to);
        let up = (to - base).try_normalize(1e-9).unwrap_or_else(Vec3::z);
        let top = base + up * h;
        let in_layer = self.layer_start.last().is_some_and(|(_, s)| self.beads.len() > *s);
        let start = match self.beads.last() {
            Some(b) if in_layer && (b.end - top).norm() < 2.0 * d + 0.5 => b.end,
            _ => top - (to - from),
        };
        let step = Bead { layer, start, end: top, height_mm: h, width_mm: w, t_s, up };
        self.wall_height_mm = self.wall_height_mm.max(top.z - self.plate_z_mm);
        if let Some(st) = self.layer_stats.last_mut() {
            st.length_mm += d;
            st.feed_share_sum += share * d;
            st.current_share_sum += self.current_scale * d;
        }
        // Merge into the last element while it is shorter than an element.
        match self.beads.last_mut() {
            Some(last)
                if in_layer && last.end == start && (last.end - last.start).norm() < ELEMENT_MM =>
            {
                let (l0, l1) = ((last.end - last.start).norm(), (top - start).norm());
                if l0 + l1 > 0.0 {
                    last.height_mm = (last.height_mm * l0 + h * l1) / (l0 + l1);
                    last.width_mm = (last.width_mm * l0 + w * l1) / (l0 + l1);
                }
                last.end = top;
                last.t_s = t_s;
            }
            _ => {
                self.beads.push(step);
                // A dwell at the start goes into the bead's first element once it is whole.
                if self.dwell_mm3 > 0.0 {
                    match self.dwell_first {
                        None => self.dwell_first = Some(self.beads.len() - 1),
                        Some(_) => self.lay_start_dwell(),
                    }
                }
            }
        }
        Some(step)
    }

    /// Lays a start's dwell, held so far, into the bead's first element.
    fn lay_start_dwell(&mut self) {
        if let Some(at) = self.dwell_first.take() {
            let v = std::mem::take(&mut self.dwell_mm3);
            self.swell(at, v);
        }
    }

    /// Swells element `at` by `volume_mm3` at its proportions: its height and width grow by
    /// the square root of its cross-section's growth.
    fn swell(&mut self, at: usize, volume_mm3: f64) {
        let b = &mut self.beads[at];
        let area = b.width_mm * b.height_mm / 1.5;
        let l = (b.end - b.start).norm();
        if area > 0.0 && l > 0.0 {
            let s = (1.0 + volume_mm3 / (area * l)).sqrt();
            b.height_mm *= s;
            b.width_mm *= s;
        }
    }

    /// Mean bead height of a layer (mm), the truth the tracker estimates.
    pub fn layer_height_mm(&self, layer: u32) -> Option<f64> {
        let (mut sum, mut len) = (0.0, 0.0);
        for b in self.layer_beads(layer) {
            let l = (b.end - b.start).norm();
            sum += b.height_mm * l;
            len += l;
        }
        (len > 0.0).then(|| sum / len)
    }
}

fn closest_on_segment(a: &Vec3, b: &Vec3, p: &Vec3) -> Vec3 {
    let ab = b - a;
    let u = if ab.norm_squared() > 0.0 {
        ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    a + ab * u
}

pub(crate) fn segment_distance(a: &Vec3, b: &Vec3, p: &Vec3) -> f64 {
    (closest_on_segment(a, b, p) - p).norm()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use waam_schemas::config::MaterialTable;

    #[test]
    fn nominal_bead_follows_the_fit_and_conserves_volume() {
        let materials = MaterialTable::reference();
        let m = materials.get("ER4043").unwrap();
        let dep = Deposition::new(DepositionModel::default(), m, 110.0, 1, 0.0);
        // ER4043 at 110 ipm lies between the 100 and 140 ipm fits (REFERENCE.md §7):
        // ln dh = -0.620 ln v + 1.849 and -0.507 ln v + 1.643, interpolated in ln f.
        let (l100, l140) = (-0.620 * 9f64.ln() + 1.849, -0.507 * 9f64.ln() + 1.643);
        let u = (110f64 / 100.0).ln() / (140f64 / 100.0).ln();
        let expected_h = (l100 + u * (l140 - l100)).exp();
        let (h, w) = dep.nominal_bead(9.0, 110.0);
        assert!((h - expected_h).abs() < 1e-12, "{h} vs {expected_h}");
        // At a fit's own feed, that fit; outside the fits, the nearest.
        let h100 = dep.nominal_bead(9.0, 100.0).0;
        assert!((h100 - l100.exp()).abs() < 1e-12);
        assert!((dep.nominal_bead(9.0, 80.0).0 - h100).abs() < 1e-12);
        let h200 = (-0.578 * 9f64.ln() + 2.007).exp();
        assert!((dep.nominal_bead(9.0, 300.0).0 - h200).abs() < 1e-12);
        // Volume: (π 1.2²/4) · (110 · 25.4/60 mm/s) / 9 mm/s = 2/3 w h.
        let area = std::f64::consts::PI * 1.44 / 4.0 * (110.0 * 25.4 / 60.0) / 9.0;
        assert!((2.0 / 3.0 * w * h - area).abs() < 1e-12);
    }

    #[test]
    fn a_dwelling_torch_swells_the_bead_where_it_stands_by_the_wire_it_melts() {
        let materials = MaterialTable::reference();
        let m = materials.get("ER4043").unwrap();
        let model = DepositionModel {
            height_sigma: 0.0,
            feed_slip: (0.0, 0.0),
            ..DepositionModel::default()
        };
        let mut moving = Deposition::new(model.clone(), m, 110.0, 1, 0.0);
        let mut dwelling = moving.clone();
        let dt = 0.004;
        let at = |k: usize| Vec3::new(9.0 * dt * k as f64, 0.0, 0.0);
        // 50 ms standing at the start, 5 mm at 9 mm/s, 80 ms standing at the end.
        for _ in 0..13 {
            assert!(dwelling.deposit(0, at(0), at(0), dt, 110.0, 0.0).is_none());
        }
        let steps = (5.0 / (9.0 * dt)) as usize;
        for k in 0..steps {
            moving.deposit(0, at(k), at(k + 1), dt, 110.0, 0.0);
            dwelling.deposit(0, at(k), at(k + 1), dt, 110.0, 0.0);
        }
        for _ in 0..20 {
            dwelling.deposit(0, at(steps), at(steps), dt, 110.0, 0.0);
        }
        // The wire melted standing, by hand: pi 1.2²/4 mm² at 110 ipm (x 25.4/60 mm/s).
        let melt = |s: f64| std::f64::consts::PI * 1.44 / 4.0 * 110.0 * 25.4 / 60.0 * s;
        let extra = dwelling.volume_mm3 - moving.volume_mm3;
        assert!((extra - melt(0.052) - melt(0.080)).abs() < 1e-9, "{extra}");
        // Laid where the torch stood, at the bead's proportions: the first element holds
        // the start's, the last the end's; the others are untouched.
        let vol = |b: &Bead| b.width_mm * b.height_mm / 1.5 * (b.end - b.start).norm();
        let (a, b) = (moving.layer_beads(0), dwelling.layer_beads(0));
        assert_eq!(a.len(), b.len());
        let n = a.len();
        assert!((vol(&b[0]) - vol(&a[0]) - melt(0.052)).abs() < 1e-9);
        assert!((vol(&b[n - 1]) - vol(&a[n - 1]) - melt(0.080)).abs() < 1e-9);
        assert!((b[0].height_mm / b[0].width_mm - a[0].height_mm / a[0].width_mm).abs() < 1e-12);
        for k in 1..n - 1 {
            assert_eq!(a[k], b[k]);
        }
    }

    #[test]
    fn deposits_vary_smoothly_and_heat_flattens_them() {
        let materials = MaterialTable::reference();
        let m = materials.get("ER4043").unwrap();
        let mut cold = Deposition::new(
            DepositionModel { height_sigma: 0.0, ..DepositionModel::default() },
            m,
            110.0,
            1,
            0.0,
        );
        let mut hot = cold.clone();
        hot.excess_temperature_k = 300.0;
        let a = Vec3::zeros();
        let b = Vec3::new(0.036, 0.0, 0.0); // 9 mm/s for 4 ms
        let hc = cold.deposit(0, a, b, 0.004, 110.0, 0.0).unwrap().height_mm;
        let hh = hot.deposit(0, a, b, 0.004, 110.0, 0.0).unwrap().height_mm;
        assert!(hh < hc * 0.9, "hot {hh} vs cold {hc}");
        // Volume is conserved either way.
        assert!((cold.volume_mm3 - hot.volume_mm3).abs() < 1e-12);
        // With variation: the mean over a long bead stays near nominal, the spread near sigma.
        let mut dep = Deposition::new(DepositionModel::default(), m, 110.0, 7, 0.0);
        let mut hs = Vec::new();
        for k in 0..20000 {
            let from = Vec3::new(0.036 * k as f64, 0.0, 0.0);
            hs.push(
                dep.deposit(
                    0,
                    from,
                    from + Vec3::new(0.036, 0.0, 0.0),
                    0.004,
                    110.0,
                    0.004 * k as f64,
                )
                .unwrap()
                .height_mm,
            );
        }
        let (h0, _) = dep.nominal_bead(9.0, 110.0);
        let mean = hs.iter().sum::<f64>() / hs.len() as f64;
        let sd = (hs.iter().map(|h| (h / h0 - 1.0).powi(2)).sum::<f64>() / hs.len() as f64).sqrt();
        assert!((mean / h0 - 1.0).abs() < 0.02, "mean {mean} vs {h0}");
        assert!(sd > 0.015 && sd < 0.05, "relative spread {sd}");
        // Smooth: neighbouring elements 0.036 mm apart differ far less than the spread.
        let step = hs.windows(2).map(|w| (w[1] - w[0]).abs() / h0).fold(0.0, f64::max);
        assert!(step < 0.01, "{step}");
        // The geometry is kept in 1 mm elements: 720 mm of bead in about 720 of them.
        assert!((dep.beads.len() as f64 - 720.0).abs() < 30.0, "{} elements", dep.beads.len());
        // ... and the mean layer height is the length-weighted mean of the steps.
        let lh = dep.layer_height_mm(0).unwrap();
        assert!((lh - mean).abs() < 1e-3 * mean, "{lh} vs {mean}");
    }

    #[test]
    fn drift_sources_act_as_the_model_says() {
        let materials = MaterialTable::reference();
        let m = materials.get("ER4043").unwrap();
        let still = DepositionModel {
            height_sigma: 0.0,
            height_per_kelvin: 0.0,
            feed_slip: (0.0, 0.0),
            feed_sigma: 0.0,
            ..DepositionModel::default()
        };
        // Interpass: 100 K above ambient cools with τ = 120 s on the plate, and with
        // 120 (1 + 100/100) = 240 s on top of a 100 mm wall.
        let mut low = Deposition::new(still.clone(), m, 110.0, 1, 0.0);
        low.excess_temperature_k = 100.0;
        let mut tall = low.clone();
        tall.wall_height_mm = 100.0;
        for _ in 0..600 {
            low.cool(0.1, false);
            tall.cool(0.1, false);
        }
        assert!((low.excess_temperature_k - 100.0 * (-0.5f64).exp()).abs() < 1e-9);
        assert!((tall.excess_temperature_k - 100.0 * (-0.25f64).exp()).abs() < 1e-9);
        // The arc's heat follows its current: 1.8 kW x 0.9 for 1 s at 1.5 K/kJ.
        let mut cold = Deposition::new(still.clone(), m, 110.0, 1, 0.0);
        cold.current_scale = 0.9;
        cold.cool(1.0, true);
        assert!((cold.excess_temperature_k - 1.8 * 0.9 * 1.5).abs() < 1e-9);
        // A colder arc: the same volume in a taller bead, h ∝ I^-0.5.
        let (a, b) = (Vec3::zeros(), Vec3::new(0.036, 0.0, 0.0));
        let mut nominal = Deposition::new(still.clone(), m, 110.0, 1, 0.0);
        let mut colder = nominal.clone();
        colder.current_scale = 0.9;
        let hn = nominal.deposit(0, a, b, 0.004, 110.0, 0.0).unwrap().height_mm;
        let hc = colder.deposit(0, a, b, 0.004, 110.0, 0.0).unwrap().height_mm;
        assert!((hc / hn - 0.9f64.powf(-0.5)).abs() < 1e-9, "{hc} vs {hn}");
        assert!((nominal.volume_mm3 - colder.volume_mm3).abs() < 1e-12);
        // Slip: 3 % less wire delivered, 3 % less volume, the height of the fit at 106.7 ipm.
        let mut slipping = Deposition::new(
            DepositionModel { feed_slip: (-0.03, -0.03), ..still },
            m,
            110.0,
            1,
            0.0,
        );
        let hs = slipping.deposit(0, a, b, 0.004, 110.0, 0.0).unwrap().height_mm;
        assert!((slipping.volume_mm3 / nominal.volume_mm3 - 0.97).abs() < 1e-9);
        assert!((hs - slipping.fitted_height_mm(9.0, 110.0 * 0.97)).abs() < 1e-9);
        assert!(hs < hn);
        assert!((slipping.layer_stats[0].feed_share() - 0.97).abs() < 1e-9);
        // The slip of a print lies in the configured range and differs between seeds; the
        // delivered feed fluctuates around it by about feed_sigma.
        let slips: Vec<f64> = (0..50)
            .map(|seed| Deposition::new(DepositionModel::default(), m, 110.0, seed, 0.0).feed_slip)
            .collect();
        assert!(slips.iter().all(|s| (-0.04..0.0).contains(s)), "{slips:?}");
        assert!(slips.iter().any(|s| *s < -0.03) && slips.iter().any(|s| *s > -0.01));
        let mut fluct = Deposition::new(DepositionModel::default(), m, 110.0, 5, 0.0);
        let shares: Vec<f64> = (0..200_000)
            .map(|_| {
                fluct.cool(0.004, true);
                fluct.feed_share() - 1.0 - fluct.feed_slip
            })
            .collect();
        let sd = (shares.iter().map(|x| x * x).sum::<f64>() / shares.len() as f64).sqrt();
        assert!((sd / 0.015 - 1.0).abs() < 0.3, "feed fluctuation {sd}");
    }

    /// The cell's loop: each step cools (arc on) and deposits the tip's travel.
    fn run_bead(dep: &mut Deposition, steps: &[f64], dwell_s: f64) {
        // The arc burns `dwell_s` before the tip moves (a strike that came later or sooner).
        let mut t = 0.0;
        while t < dwell_s {
            dep.cool(0.001, true);
            dep.deposit(0, Vec3::zeros(), Vec3::zeros(), 0.001, 110.0, t);
            t += 0.001;
        }
        let mut x = 0.0;
        for dt in steps.iter().cycle() {
            if x >= 120.0 {
                break;
            }
            let (from, to) = (Vec3::new(x, 0.0, 0.0), Vec3::new(x + 9.0 * dt, 0.0, 0.0));
            dep.cool(*dt, true);
            dep.deposit(0, from, to, *dt, 110.0, t);
            x += 9.0 * dt;
            t += dt;
        }
    }

    #[test]
    fn a_seed_gives_one_realisation_however_the_steps_fall() {
        // The same 120 mm bead at 9 mm/s: in 1 ms steps, and in uneven steps after an arc that
        // struck 37 ms earlier. The height variation follows the path, the feed's fluctuation
        // the arc time, so the two beads are the same bead; another seed is another one.
        let materials = MaterialTable::reference();
        let m = materials.get("ER4043").unwrap();
        let layer = |seed: u64, steps: &[f64], dwell_s: f64| {
            let mut dep = Deposition::new(DepositionModel::default(), m, 110.0, seed, 0.0);
            run_bead(&mut dep, steps, dwell_s);
            (dep.layer_height_mm(0).unwrap(), dep.layer_stats[0].feed_share(), dep.beads.clone())
        };
        let uneven = [0.0006, 0.0014, 0.0011, 0.0009];
        let (h1, f1, b1) = layer(11, &[0.001], 0.0);
        let (h2, f2, _) = layer(11, &uneven, 0.0);
        // The later strike melts 37 ms more wire into the bead's start: the layer's mean
        // height differs by that, so it is compared element by element past the start.
        let (_, f4, b4) = layer(11, &uneven, 0.037);
        let (h3, f3, _) = layer(12, &[0.001], 0.0);
        println!("heights {h1} {h2} {h3} mm, feed shares {f1} {f2} {f4} {f3}");
        assert!((h1 - h2).abs() < 1e-4 * h1, "one seed: {h1} vs {h2} mm");
        assert!((f1 - f2).abs() < 1e-4 && (f1 - f4).abs() < 5e-4, "one seed: {f1} {f2} {f4}");
        assert!((h1 - h3).abs() > 10.0 * (h1 - h2).abs(), "seeds 11, 12: {h1} vs {h3} mm");
        assert!((f1 - f3).abs() > 5.0 * (f1 - f4).abs(), "seeds 11, 12: {f1} vs {f3}");
        let worst = b1
            .iter()
            .skip(3)
            .filter_map(|e| {
                let o = b4.iter().find(|o| (o.end.x - e.end.x).abs() < 0.3)?;
                Some((o.height_mm / e.height_mm - 1.0).abs())
            })
            .fold(0.0, f64::max);
        assert!(worst < 0.01, "elements differ by up to {:.2} %", 100.0 * worst);
    }

    #[test]
    fn beads_stack_on_the_layer_below_wherever_the_tip_is() {
        let materials = MaterialTable::reference();
        let m = materials.get("ER4043").unwrap();
        let model = DepositionModel {
            height_sigma: 0.0,
            height_per_kelvin: 0.0,
            feed_slip: (0.0, 0.0),
            ..DepositionModel::default()
        };
        let mut dep = Deposition::new(model, m, 110.0, 3, 0.0);
        let (h, _) = dep.nominal_bead(9.0, 110.0);
        let step = 0.036;
        for layer in 0..3u32 {
            // The tip runs 0.5 mm above where the layer's top will be, back and forth.
            let z = h * (layer as f64 + 1.0) + 0.5;
            for k in 0..1000 {
                let x = if layer % 2 == 0 { k as f64 * step } else { 36.0 - k as f64 * step };
                let dx = if layer % 2 == 0 { step } else { -step };
                dep.deposit(
                    layer,
                    Vec3::new(x, 0.0, z),
                    Vec3::new(x + dx, 0.0, z),
                    0.004,
                    110.0,
                    0.0,
                );
            }
            for b in dep.layer_beads(layer) {
                // Each layer's top is one bead height above the one below: the tip's 0.5 mm
                // excess is not deposited, it is stick-out.
                assert!(
                    (b.end.z - h * (layer as f64 + 1.0)).abs() < 1e-6,
                    "layer {layer}: top at {}",
                    b.end.z
                );
            }
        }
        assert_eq!(dep.layer_beads(1).len(), dep.layer_beads(0).len());
    }
}
