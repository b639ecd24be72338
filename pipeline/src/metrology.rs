//! The evaluate stage (REFERENCE.md §9): a scan registered to the part's CAD, then scored.
//!
//! - [`sample_mesh`]: a mesh to an area-weighted point cloud with normals (seeded).
//! - [`Surface`]: the CAD as dense samples with normals in a k-d tree; point-to-surface
//!   distance is point-to-plane at the nearest sample (exact for a plane, second order in the
//!   sample spacing on a curved surface).
//! - [`register`]: coarse alignment by principal axes (right-handed, the best of the four
//!   180° flips by truncated nearest-neighbour RMSE), then point-to-plane ICP with a robust
//!   (Tukey) kernel, stopped by Open3D's criteria (relative fitness and inlier-RMSE change
//!   below 1e-6, or the iteration limit) and reporting Open3D's fitness and inlier RMSE.
//! - [`bead_metrics`]: the scan split into the wall's left and right skins by the sign of the
//!   offset from the local CAD plane (10-NN fit), leaving out where the scan's own surface
//!   (12-NN plane) faces more than 60° from the wall's normal (the top bead's crest, the
//!   plate); width at a left point = its distance to the
//!   CAD plus that of the right point whose foot on the CAD is nearest its own, the bead centre
//!   halfway between the two; e_avg and e_max of the centre's distance from the CAD, mu(w),
//!   sigma(w), sigma/mu.
//!
//! Everything is deterministic: sampling is seeded, parallel loops map then reduce in order.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{
    Matrix3, Matrix6, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector6,
};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::kin::Iso;
use crate::mesh::Mesh;
use crate::vec3::Vec3;
use crate::{Error, Result};

fn bad(message: impl Into<String>) -> Error {
    Error::Stage { stage: "evaluate", message: message.into() }
}

/// Points with (optional, unit) normals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    pub points: Vec<Vec3>,
    pub normals: Vec<Vec3>,
}

impl Cloud {
    /// Checks the cloud can be evaluated: not empty, every coordinate finite. `what` names
    /// it in the error (`scan`, `CAD`).
    pub fn validate(&self, what: &str) -> Result<()> {
        if self.points.len() < 10 {
            return Err(bad(format!("{what}: {} points, at least 10 needed", self.points.len())));
        }
        if let Some(i) = self.points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(bad(format!(
                "{what}: point {i} has a non-finite coordinate {:?}",
                self.points[i]
            )));
        }
        Ok(())
    }

    pub fn transformed(&self, t: &Iso) -> Cloud {
        Cloud {
            points: self.points.iter().map(|p| t.transform_point(&(*p).into()).coords).collect(),
            normals: self.normals.iter().map(|n| t.rotation * n).collect(),
        }
    }
}

/// `n` points on `mesh`, area-weighted, each with its triangle's normal.
pub fn sample_mesh(mesh: &Mesh, n: usize, seed: u64) -> Cloud {
    let mut cum = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|k| mesh.vertices[k as usize]);
        total += (b - a).cross(&(c - a)).norm() * 0.5;
        cum.push(total);
    }
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut cloud = Cloud { points: Vec::with_capacity(n), normals: Vec::with_capacity(n) };
    if total <= 0.0 {
        return cloud;
    }
    for _ in 0..n {
        let x = rng.random_range(0.0..total);
        let i = cum.partition_point(|c| *c < x).min(cum.len() - 1);
        let [a, b, c] = mesh.triangles[i].map(|k| mesh.vertices[k as usize]);
        let (mut u, mut v): (f64, f64) = (rng.random(), rng.random());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        cloud.points.push(a + (b - a) * u + (c - a) * v);
        cloud.normals.push((b - a).cross(&(c - a)).try_normalize(0.0).unwrap_or_else(Vec3::z));
    }
    cloud
}

/// The CAD surface as dense oriented samples in a k-d tree.
#[derive(Debug)]
pub struct Surface {
    tree: ImmutableKdTree<f64, 3>,
    pub cloud: Cloud,
}

impl Surface {
    /// `cloud` needs a normal per point (consistently oriented: left is along them).
    pub fn new(cloud: Cloud) -> Result<Self> {
        cloud.validate("CAD")?;
        if cloud.normals.len() != cloud.points.len() {
            return Err(bad("CAD: every sample needs a normal"));
        }
        let pts: Vec<[f64; 3]> = cloud.points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = ImmutableKdTree::new_from_slice(&pts)
            .map_err(|e| bad(format!("CAD: cannot index the samples: {e}")))?;
        Ok(Surface { tree, cloud })
    }

    /// The nearest sample to `p` and the squared distance to it.
    pub fn nearest(&self, p: &Vec3) -> (usize, f64) {
        let n = self.tree.query(&[p.x, p.y, p.z]).nearest_one::<SquaredEuclidean<f64>>().execute();
        (n.item as usize, n.distance)
    }

    /// The `k` nearest samples to `p`.
    pub fn nearest_k(&self, p: &Vec3, k: usize) -> Vec<usize> {
        let k = NonZero::new(k.max(1)).unwrap_or(NonZero::<usize>::MIN);
        self.tree
            .query(&[p.x, p.y, p.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|n| n.item as usize)
            .collect()
    }

    /// The local plane of the `k` samples nearest `p` (centroid, normal oriented like theirs).
    pub fn local_plane(&self, p: &Vec3, k: usize) -> (Vec3, Vec3) {
        let idx = self.nearest_k(p, k);
        let pts: Vec<Vec3> = idx.iter().map(|&i| self.cloud.points[i]).collect();
        let (c, n) = plane_fit(&pts);
        let orient: Vec3 = idx.iter().map(|&i| self.cloud.normals[i]).sum();
        match n {
            Some(n) if n.dot(&orient) < 0.0 => (c, -n),
            Some(n) => (c, n),
            None => (c, self.cloud.normals[idx[0]]),
        }
    }
}

/// The least-squares plane of `pts`: centroid and unit normal (unoriented; none when the
/// points do not span a plane's worth of directions).
fn plane_fit(pts: &[Vec3]) -> (Vec3, Option<Vec3>) {
    let c = pts.iter().sum::<Vec3>() / pts.len().max(1) as f64;
    let mut m = Matrix3::zeros();
    for q in pts {
        let d = q - c;
        m += d * d.transpose();
    }
    let eig = SymmetricEigen::new(m);
    let imin =
        (0..3).min_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b])).unwrap_or(0);
    let n: Vec3 = eig.eigenvectors.column(imin).into_owned();
    (c, if pts.len() < 3 { None } else { n.try_normalize(0.0) })
}

/// The unit normal of the scan's surface at every point of `pts`, from the plane of its `k`
/// nearest neighbours in the scan (unoriented; none where they span no plane).
pub fn scan_normals(pts: &[Vec3], k: usize) -> Result<Vec<Option<Vec3>>> {
    if pts.is_empty() {
        return Ok(Vec::new());
    }
    let flat: Vec<[f64; 3]> = pts.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&flat)
        .map_err(|e| bad(format!("scan: cannot index the points: {e}")))?;
    let k = NonZero::new(k.max(3)).unwrap_or(NonZero::<usize>::MIN);
    Ok(pts
        .par_iter()
        .map(|p| {
            let near: Vec<Vec3> = tree
                .query(&[p.x, p.y, p.z])
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .execute()
                .into_iter()
                .map(|n| pts[n.item as usize])
                .collect();
            plane_fit(&near).1
        })
        .collect())
}

/// ICP settings (Open3D's names and defaults where it has them).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IcpConfig {
    /// Correspondences farther than this are not used (mm).
    pub max_correspondence_mm: f64,
    pub max_iterations: usize,
    /// Stop when fitness and inlier RMSE change by less than these, relatively.
    pub relative_fitness: f64,
    pub relative_rmse: f64,
    /// Tukey's constant in robust standard deviations; the scale is 1.4826 MAD of the
    /// residuals, floored at `min_kernel_mm` (noise-free scans would otherwise reject all).
    pub tukey_k: f64,
    pub min_kernel_mm: f64,
    /// Points of the scan used by ICP and by the coarse alignment's flip test (REFERENCE.md
    /// §9: about 10k for ICP).
    pub icp_points: usize,
    /// ICP goes on while its last step turned or moved the scan more than these.
    pub min_step_rad: f64,
    pub min_step_mm: f64,
    /// The scan is of a wall whose CAD is its mid-surface: both skins stand off the CAD by
    /// half the wall's thickness (estimated as the median distance each iteration), and each
    /// is pulled to its own offset surface. Without this a thick wall's skins can lie on the
    /// mid-surface more cheaply in a wrong pose than straddle it in the right one.
    pub two_skins: bool,
    /// A point whose offset from its nearest CAD sample along the surface (across the
    /// sample's normal) is longer than this (mm) lies beyond the CAD's edge (its base, the
    /// printed top): it is pulled back over the edge, point to point, besides the pull along
    /// the normal. Well above the spacing of the CAD's samples. Without it a wall of a few
    /// layers, whose CAD is nearly parallel to the build direction, slides along it unchecked
    /// (the demo's blade slid 5.3 mm below its base and lost 40% of its points). 0.3 mm:
    /// above the CAD samples' spacing (about 0.13 mm on the blade), and with 1 mm the blade's
    /// scan sat 1.18 mm / 1.47 deg off its true pose (0.69 mm / 1.07 deg at 0.3 mm).
    pub edge_mm: f64,
    /// The weight of that pull against the pull along the normal. Small, so that the few
    /// outliers that happen to lie beyond an edge do not bias the directions the normals
    /// observe; along a direction only the edges observe it is all there is, and its step
    /// there does not depend on the weight.
    pub edge_weight: f64,
    /// The weight of a point past a *lateral* edge: one whose offset along the surface is
    /// nearly square to the CAD's build axis (its z; at most `lateral_edge_max_up` of the
    /// offset along it), the end of an open wall. A curved open wall (the blade) slides
    /// along itself, turning about its centre of curvature, with almost no cost to its
    /// faces (their width varies along it by more than the curvature's change), so its ends
    /// are what observe that direction, and they must be heard over the faces.
    ///
    /// With `two_skins`, such a point is of the wall's end face: the CAD's edge offset by half
    /// the thickness, as the faces are the mid-surface's offsets (a bead's end as round as its
    /// side), and its residual is its distance from the edge less the half, from both sides:
    /// an end short of its place pushes as an overlong one pulls, and the two ends centre the
    /// scan between them. The blade's scan (3 layers, end faces in it) registered 0.12-0.15 mm
    /// / 0.14-0.17 deg off its true pose (0.08-0.11 / 0.10-0.12 before the end's crater was
    /// laid: an end face is then not all as round as the wall is thick); with a one-sided
    /// pull of the points past the edge instead (free within `edge_mm` of it) 0.40-0.43 mm /
    /// 0.38-0.41 deg without end faces and
    /// 0.98 mm / 0.89 deg with them (their sides pass the edge by less than `edge_mm` and one
    /// end's pull wins). Without `two_skins` (a sheet's scan), a point past any edge is
    /// pulled back over it by its excess with this weight, robustly
    /// (`lateral_edge_kernel_mm`).
    ///
    /// 10 in [`IcpConfig::wall`] (the evaluator's, whose CAD samples lie 0.1 mm apart); the
    /// default keeps `edge_weight`: with sparse samples (a whole blade in 100k, 0.2 mm apart
    /// and gaps past 0.3 mm) points inside the surface pass for beyond an edge, and at 10 a
    /// noisy scan of it registered 0.15 mm off. Closed walls have no lateral edges; the top
    /// and base edges keep `edge_weight` (the plate datum holds the height, and a flaring
    /// wall's printed top is not the CAD's crop: every edge at 10 moved the funnel's e_avg
    /// from 0.21 to 0.31 mm against a true 0.21).
    pub lateral_edge_weight: f64,
    pub lateral_edge_max_up: f64,
    /// Tukey's kernel on a lateral edge's excess (mm past `edge_mm`): farther, no pull.
    pub lateral_edge_kernel_mm: f64,
    /// Starting poses (the coarse alignment's, the guesses) are screened by ICP on this many
    /// points and at most `screen_iterations`; only the best is refined on `icp_points`.
    /// Ten full ICP runs of a whole cup's scan took 2 min 52 s; one took a tenth of it.
    pub screen_points: usize,
    pub screen_iterations: usize,
}

impl IcpConfig {
    /// For scans of printed walls against their mid-surface CAD.
    pub fn wall() -> Self {
        IcpConfig { two_skins: true, lateral_edge_weight: 10.0, ..IcpConfig::default() }
    }
}

impl Default for IcpConfig {
    fn default() -> Self {
        IcpConfig {
            max_correspondence_mm: 5.0,
            max_iterations: 60,
            relative_fitness: 1e-6,
            relative_rmse: 1e-6,
            tukey_k: 4.685,
            min_kernel_mm: 0.3,
            icp_points: 10_000,
            min_step_rad: 1e-6,
            min_step_mm: 1e-4,
            two_skins: false,
            edge_mm: 0.3,
            edge_weight: 0.01,
            lateral_edge_weight: 0.01,
            lateral_edge_max_up: 0.5,
            lateral_edge_kernel_mm: 1.0,
            screen_points: 5_000,
            screen_iterations: 30,
        }
    }
}

/// The scan placed on the CAD.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    pub cad_from_scan: Iso,
    /// Of the coarse alignment: which of the four flips won (0 = none).
    pub flip: usize,
    pub coarse_rmse_mm: f64,
    /// Share of scan points with a correspondence within `max_correspondence_mm`.
    pub fitness: f64,
    /// RMSE of the point-to-plane residuals of those points (mm).
    pub inlier_rmse_mm: f64,
    pub iterations: usize,
}

/// A right-handed frame of principal axes (largest variance first) and the centroid.
fn principal_frame(pts: &[Vec3]) -> (Vec3, Matrix3<f64>) {
    let c = pts.iter().sum::<Vec3>() / pts.len() as f64;
    let mut m = Matrix3::zeros();
    for p in pts {
        let d = p - c;
        m += d * d.transpose();
    }
    let eig = SymmetricEigen::new(m / pts.len() as f64);
    let mut order = [0usize, 1, 2];
    order.sort_by(|a, b| eig.eigenvalues[*b].total_cmp(&eig.eigenvalues[*a]));
    let e1: Vec3 = eig.eigenvectors.column(order[0]).into_owned();
    let e2: Vec3 = eig.eigenvectors.column(order[1]).into_owned();
    let e3 = e1.cross(&e2);
    (c, Matrix3::from_columns(&[e1, e2, e3]))
}

/// Every `len / n`-th point (deterministic subsample).
fn subsample(pts: &[Vec3], n: usize) -> Vec<Vec3> {
    let step = (pts.len() / n.max(1)).max(1);
    pts.iter().step_by(step).copied().collect()
}

/// Root mean square nearest-sample distance of `pts` placed by `t`, each distance capped at
/// `cap` (a partial overlap does not dominate).
fn truncated_rmse(surface: &Surface, pts: &[Vec3], t: &Iso, cap: f64) -> f64 {
    let sum: f64 = pts
        .par_iter()
        .map(|p| surface.nearest(&t.transform_point(&(*p).into()).coords).1.min(cap * cap))
        .collect::<Vec<_>>()
        .iter()
        .sum();
    (sum / pts.len().max(1) as f64).sqrt()
}

/// The `keep` of `poses` that put `scan` nearest the CAD (truncated RMSE of the subsample
/// the coarse alignment uses, no ICP), best first; ties keep their order.
pub fn nearest_poses(
    scan: &[Vec3],
    surface: &Surface,
    poses: &[Iso],
    cfg: &IcpConfig,
    keep: usize,
) -> Vec<Iso> {
    let test = subsample(scan, cfg.icp_points.min(2_000));
    let cap = 4.0 * cfg.max_correspondence_mm;
    let mut scored: Vec<(f64, usize)> = poses
        .iter()
        .enumerate()
        .map(|(i, t)| (truncated_rmse(surface, &test, t, cap), i))
        .collect();
    scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    scored.iter().take(keep).map(|(_, i)| poses[*i]).collect()
}

/// Coarse alignment: principal axes of both, the best of the four flips.
pub fn coarse_align(scan: &[Vec3], surface: &Surface, cfg: &IcpConfig) -> (Iso, usize, f64) {
    let (cs, rs) = principal_frame(scan);
    let (cc, rc) = principal_frame(&surface.cloud.points);
    let test = subsample(scan, cfg.icp_points.min(5_000));
    let flips = [
        Matrix3::identity(),
        Matrix3::from_diagonal(&Vec3::new(-1.0, -1.0, 1.0)),
        Matrix3::from_diagonal(&Vec3::new(-1.0, 1.0, -1.0)),
        Matrix3::from_diagonal(&Vec3::new(1.0, -1.0, -1.0)),
    ];
    let cap = 4.0 * cfg.max_correspondence_mm;
    flips
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let r = rc * f * rs.transpose();
            let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
            let t = Iso::from_parts(Translation3::from(cc - rot * cs), rot);
            let e = truncated_rmse(surface, &test, &t, cap);
            (t, k, e)
        })
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .unwrap_or((Iso::identity(), 0, f64::INFINITY))
}

/// A point placed, its residual along its CAD sample's normal, and that normal.
type Correspondence = (Vec3, f64, Vec3);

/// A plane the part stands on (the build plate), seen in the scan: its points (scan frame)
/// and where it is on the CAD, `normal · x = offset` (CAD frame, the normal towards the part).
#[derive(Debug, Clone, PartialEq)]
pub struct Datum {
    pub points: Vec<Vec3>,
    pub normal: Vec3,
    pub offset: f64,
}

/// Point-to-plane ICP of `scan` onto `surface` from `init`; with a `datum`, its points are
/// pulled onto its plane as well (they fix the tilt and the height a short wall leaves
/// loose).
pub fn icp(
    scan: &[Vec3],
    surface: &Surface,
    init: Iso,
    cfg: &IcpConfig,
    datum: Option<&Datum>,
) -> Registration {
    let pts = subsample(scan, cfg.icp_points);
    let datum_pts = datum.map(|d| subsample(&d.points, cfg.icp_points / 4)).unwrap_or_default();
    let mut t = init;
    let (mut fitness, mut rmse) = (0.0f64, f64::INFINITY);
    let max_sq = cfg.max_correspondence_mm * cfg.max_correspondence_mm;
    let mut iterations = 0;
    let mut last_step_small = false;
    let mut last_good = t;
    for it in 0..cfg.max_iterations {
        iterations = it + 1;
        // Correspondences: (point placed, residual along the sample normal, that normal), and
        // the offset along the surface of those beyond the CAD's edge.
        let corr: Vec<Option<(Correspondence, Option<Vec3>)>> = pts
            .par_iter()
            .map(|p| {
                let q = t.transform_point(&(*p).into()).coords;
                let (i, d2) = surface.nearest(&q);
                (d2 <= max_sq).then(|| {
                    let n = surface.cloud.normals[i];
                    let d = q - surface.cloud.points[i];
                    let along = d - n * d.dot(&n);
                    let beyond = (along.norm() > cfg.edge_mm).then_some(along);
                    ((q, d.dot(&n), n), beyond)
                })
            })
            .collect();
        let used: Vec<(&Correspondence, Option<Vec3>)> =
            corr.iter().flatten().map(|(c, b)| (c, *b)).collect();
        let beyond: Vec<Option<Vec3>> = used.iter().map(|u| u.1).collect();
        let used: Vec<&Correspondence> = used.iter().map(|u| u.0).collect();
        if used.len() < 6 {
            // Lost the part: back to the last pose that had it.
            t = last_good;
            break;
        }
        last_good = t;
        // Two skins: each residual is measured from its own side's offset surface.
        let half = if cfg.two_skins {
            // Of the skins' points over the CAD only: a point past its edge is of the wall's
            // top, its foot or an end face, whose distance along the edge's normal is not
            // the skin's offset (a short wall's top, a large share of its scan, pulled the
            // median down and the scan off the right pose).
            let mut a: Vec<f64> = used
                .iter()
                .zip(&beyond)
                .filter(|(_, b)| b.is_none())
                .map(|(c, _)| c.1.abs())
                .collect();
            if a.len() < used.len() / 4 {
                a = used.iter().map(|c| c.1.abs()).collect();
            }
            median(&mut a)
        } else {
            0.0
        };
        // The residual along the sample's normal before the skins' offset (an end face's).
        let raw: Vec<f64> = used.iter().map(|c| c.1).collect();
        let used: Vec<(Vec3, f64, Vec3)> =
            used.iter().map(|(q, r, n)| (*q, r - r.signum() * half, *n)).collect();
        let new_fitness = used.len() as f64 / pts.len() as f64;
        let new_rmse = (used.iter().map(|c| c.1 * c.1).sum::<f64>() / used.len() as f64).sqrt();
        if it > 0
            && last_step_small
            && (new_fitness - fitness).abs() <= cfg.relative_fitness * fitness.max(1e-12)
            && (new_rmse - rmse).abs() <= cfg.relative_rmse * rmse.max(1e-12)
        {
            (fitness, rmse) = (new_fitness, new_rmse);
            break;
        }
        (fitness, rmse) = (new_fitness, new_rmse);
        if std::env::var_os("WAAM_DEBUG_ICP").is_some() {
            let lateral = beyond
                .iter()
                .flatten()
                .filter(|a| (*a / a.norm()).z.abs() <= cfg.lateral_edge_max_up)
                .count();
            eprintln!(
                "icp it {it} two_skins {} used {} fitness {fitness:.3} rmse {rmse:.3} half {half:.3} beyond {} lateral {lateral}",
                cfg.two_skins,
                used.len(),
                beyond.iter().flatten().count()
            );
        }
        // The robust scale of the residuals.
        let mut r: Vec<f64> = used.iter().map(|c| c.1).collect();
        let med = median(&mut r);
        let mut dev: Vec<f64> = r.iter().map(|x| (x - med).abs()).collect();
        let sigma = 1.4826 * median(&mut dev);
        let c = (cfg.tukey_k * sigma).max(cfg.min_kernel_mm);
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for (((q, r, n), beyond), raw) in used.iter().zip(&beyond).zip(&raw) {
            // Past a lateral edge of a two-skinned wall: a point of the wall's end face, the
            // CAD's edge offset by half the thickness as the faces are (a bead's end as round
            // as its side), so its residual is its distance from the edge less the half: held
            // from both sides, the scan's ends centre on the CAD's.
            if cfg.two_skins
                && let Some(along) = beyond
                && (along / along.norm()).z.abs() <= cfg.lateral_edge_max_up
            {
                let d = along + n * *raw;
                let dist = d.norm();
                let e = d / dist;
                let res = dist - half;
                let u = res / c;
                if u.abs() < 1.0 {
                    let we = (1.0 - u * u).powi(2) * cfg.lateral_edge_weight;
                    let j =
                        Vector6::new(q.cross(&e).x, q.cross(&e).y, q.cross(&e).z, e.x, e.y, e.z);
                    h += j * j.transpose() * we;
                    g += j * (we * res);
                }
                continue;
            }
            let u = r / c;
            if u.abs() >= 1.0 {
                continue;
            }
            let w = (1.0 - u * u).powi(2);
            let j = Vector6::new(q.cross(n).x, q.cross(n).y, q.cross(n).z, n.x, n.y, n.z);
            h += j * j.transpose() * w;
            g += j * (w * r);
            // An inlier beyond the edge (on the skin's surface extended past it: a scan that
            // slid) is pulled back over the edge by the excess, with the weight of its inlier
            // residual (an outlier there has none) times the edge weight.
            if let Some(along) = beyond {
                let len = along.norm();
                let m = along / len;
                let lateral = m.z.abs() <= cfg.lateral_edge_max_up;
                // Over a lateral edge, robustly: a point far past the end is not the scan's
                // own end slid over it but something else (spatter, a clamp, an outlier).
                let excess = (len - cfg.edge_mm) / cfg.lateral_edge_kernel_mm;
                let we = if lateral {
                    w * cfg.lateral_edge_weight * (1.0 - excess * excess).max(0.0).powi(2)
                } else {
                    w * cfg.edge_weight
                };
                let j = Vector6::new(q.cross(&m).x, q.cross(&m).y, q.cross(&m).z, m.x, m.y, m.z);
                h += j * j.transpose() * we;
                g += j * (we * (len - cfg.edge_mm));
            }
        }
        // The datum's points onto its plane, with a robust scale of their own.
        if let Some(d) = datum {
            let res: Vec<(Vec3, f64)> = datum_pts
                .iter()
                .map(|p| {
                    let q = t.transform_point(&(*p).into()).coords;
                    (q, d.normal.dot(&q) - d.offset)
                })
                .filter(|(_, r)| r.abs() <= cfg.max_correspondence_mm)
                .collect();
            let mut r: Vec<f64> = res.iter().map(|c| c.1).collect();
            let med = median(&mut r);
            if std::env::var_os("WAAM_DEBUG_ICP").is_some() {
                eprintln!(
                    "icp it {it}: datum {} of {} points within reach, median {med:.3}",
                    res.len(),
                    datum_pts.len()
                );
            }
            let mut dev: Vec<f64> = r.iter().map(|x| (x - med).abs()).collect();
            let c = (cfg.tukey_k * 1.4826 * median(&mut dev)).max(cfg.min_kernel_mm);
            let n = d.normal;
            for (q, r) in res {
                // The plate's own points are those near its consensus (the median), wherever
                // that lies: a plate off its plane by more than the kernel as a whole is pulled
                // onto it, not rejected point by point (which left a short wall's tilt and
                // height to its edges, and a two-layer cup turned over on the plate's plane).
                let u = (r - med) / c;
                if u.abs() < 1.0 {
                    let w = (1.0 - u * u).powi(2);
                    let j =
                        Vector6::new(q.cross(&n).x, q.cross(&n).y, q.cross(&n).z, n.x, n.y, n.z);
                    h += j * j.transpose() * w;
                    g += j * (w * r);
                }
            }
        }
        // Marquardt damping: a direction the scan cannot observe (rotation about the axis of
        // a surface of revolution, sliding along a cylinder) gets no step instead of a wild one.
        for k in 0..6 {
            h[(k, k)] *= 1.0 + 1e-3;
            h[(k, k)] += 1e-9;
        }
        if std::env::var_os("WAAM_DEBUG_ICP").is_some() {
            let e = h.symmetric_eigen();
            let mut idx: Vec<usize> = (0..6).collect();
            idx.sort_by(|a, b| e.eigenvalues[*a].total_cmp(&e.eigenvalues[*b]));
            let v = e.eigenvectors.column(idx[0]);
            eprintln!(
                "icp it {it}: eigen {:?}; weakest ({:.3} {:.3} {:.3} | {:.3} {:.3} {:.3}); g {:?}",
                idx.iter().map(|&i| format!("{:.3e}", e.eigenvalues[i])).collect::<Vec<_>>(),
                v[0],
                v[1],
                v[2],
                v[3],
                v[4],
                v[5],
                g.iter().map(|x| format!("{x:.3e}")).collect::<Vec<_>>()
            );
        }
        let Some(x) = h.cholesky().map(|ch| ch.solve(&(-g))) else { break };
        // A trust region: at most 3° and half the correspondence distance per step (a
        // weakly constrained scan, a thin strip of a few layers, would otherwise leap away).
        let (mut omega, mut shift) = (Vec3::new(x[0], x[1], x[2]), Vec3::new(x[3], x[4], x[5]));
        let scale = (omega.norm() / 3f64.to_radians())
            .max(shift.norm() / (0.5 * cfg.max_correspondence_mm))
            .max(1.0);
        omega /= scale;
        shift /= scale;
        let step =
            Iso::from_parts(Translation3::from(shift), UnitQuaternion::from_scaled_axis(omega));
        t = step * t;
        // Open3D stops on the fitness and RMSE changes alone; on a noisy scan the RMSE is the
        // noise's long before the pose has settled, so the last step must be small too.
        last_step_small = omega.norm() < cfg.min_step_rad && shift.norm() < cfg.min_step_mm;
    }
    Registration {
        cad_from_scan: t,
        flip: 0,
        coarse_rmse_mm: f64::NAN,
        fitness,
        inlier_rmse_mm: rmse,
        iterations,
    }
}

/// Coarse alignment then ICP. Fails with a clear message when the scan does not overlap the
/// CAD (fewer than a tenth of its points within the correspondence distance).
pub fn register(scan: &Cloud, surface: &Surface, cfg: &IcpConfig) -> Result<Registration> {
    register_from(scan, surface, cfg, &[], None)
}

/// [`register`], also trying ICP from each of `guesses` (a recorded scanner pose, a plan's
/// placement); the result with the highest fitness (then the lowest inlier RMSE) wins.
pub fn register_from(
    scan: &Cloud,
    surface: &Surface,
    cfg: &IcpConfig,
    guesses: &[Iso],
    datum: Option<&Datum>,
) -> Result<Registration> {
    scan.validate("scan")?;
    let (init, flip, coarse) = coarse_align(&scan.points, surface, cfg);
    // Every start screened on a subsample; the best one refined on all the ICP points.
    let screen = IcpConfig {
        icp_points: cfg.screen_points.min(cfg.icp_points),
        max_iterations: cfg.screen_iterations.min(cfg.max_iterations),
        ..*cfg
    };
    let screening =
        !guesses.is_empty() && screen.icp_points < cfg.icp_points.min(scan.points.len());
    let run =
        |init: Iso| icp(&scan.points, surface, init, if screening { &screen } else { cfg }, datum);
    let mut best = run(init);
    best.flip = flip;
    best.coarse_rmse_mm = coarse;
    for g in guesses {
        let r = run(*g);
        if (r.fitness, -r.inlier_rmse_mm) > (best.fitness, -best.inlier_rmse_mm) {
            best = Registration { flip: 0, coarse_rmse_mm: f64::NAN, ..r };
        }
    }
    if screening {
        // From the screened pose: the same ICP as without screening, on every ICP point.
        let r = icp(&scan.points, surface, best.cad_from_scan, cfg, datum);
        best = Registration { flip: best.flip, coarse_rmse_mm: best.coarse_rmse_mm, ..r };
    }
    if best.fitness.is_nan() || best.fitness < 0.1 {
        return Err(bad(format!(
            "scan: no overlap with the CAD after alignment (fitness {:.3}: {:.1}% of the scan within {} mm of the part)",
            best.fitness,
            100.0 * best.fitness,
            cfg.max_correspondence_mm
        )));
    }
    Ok(best)
}

/// How the build plate is found in a scan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlateConfig {
    /// Look for it at all.
    pub enabled: bool,
    /// Points this near the plane are on the plate (mm).
    pub tolerance_mm: f64,
    /// The plate faces at most this far from the build direction as the cell recorded it
    /// (degrees): a wall's own flat face, which may be as large, stands across it.
    pub max_tilt_deg: f64,
    /// The plate has at least this many points, and at most `max_below` (a share) of the rest
    /// lies under it: the part stands on it.
    pub min_points: usize,
    pub max_below: f64,
    /// RANSAC trials on a subsample of `sample_points` (seeded: deterministic).
    pub trials: usize,
    pub sample_points: usize,
}

impl Default for PlateConfig {
    fn default() -> Self {
        PlateConfig {
            enabled: true,
            tolerance_mm: 0.25,
            max_tilt_deg: 20.0,
            min_points: 1_000,
            max_below: 0.02,
            trials: 400,
            sample_points: 4_000,
        }
    }
}

/// The build plate in a scan: its plane (scan frame, `normal · x = offset`, the normal
/// towards the part) and which points lie on it.
#[derive(Debug, Clone, PartialEq)]
pub struct Plate {
    pub normal: Vec3,
    pub offset: f64,
    pub on_plate: Vec<bool>,
}

/// The plate of a scan whose build direction is about `up` (scan frame, unit): the largest
/// plane facing along it (RANSAC, then least squares on its points), if the rest stands on
/// it ([`PlateConfig`]).
pub fn find_plate(pts: &[Vec3], up: &Vec3, cfg: &PlateConfig) -> Option<Plate> {
    if !cfg.enabled || pts.len() < 3 {
        return None;
    }
    let min_cos = cfg.max_tilt_deg.to_radians().cos();
    let sample = subsample(pts, cfg.sample_points);
    let mut rng = SmallRng::seed_from_u64(0x0070_6c61_7465);
    let count = |n: &Vec3, d: f64| {
        sample.iter().filter(|p| (n.dot(p) - d).abs() <= cfg.tolerance_mm).count()
    };
    let mut best: Option<(usize, Vec3, f64)> = None;
    for _ in 0..cfg.trials {
        let [a, b, c] = [0; 3].map(|_| sample[rng.random_range(0..sample.len())]);
        let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-9) else { continue };
        let n = if n.dot(up) < 0.0 { -n } else { n };
        if n.dot(up) < min_cos {
            continue;
        }
        let k = count(&n, n.dot(&a));
        if best.is_none_or(|b| k > b.0) {
            best = Some((k, n, n.dot(&a)));
        }
    }
    let (_, mut n, mut d) = best?;
    // Least squares on the points near it, twice (the second on the refined plane).
    for _ in 0..2 {
        let near: Vec<Vec3> =
            pts.iter().filter(|p| (n.dot(p) - d).abs() <= cfg.tolerance_mm).copied().collect();
        let (c, m) = plane_fit(&near);
        let m = m?;
        n = if m.dot(up) < 0.0 { -m } else { m };
        d = n.dot(&c);
    }
    let on_plate: Vec<bool> =
        pts.iter().map(|p| (n.dot(p) - d).abs() <= cfg.tolerance_mm).collect();
    let on = on_plate.iter().filter(|x| **x).count();
    let rest = pts.len() - on;
    let below = pts.iter().zip(&on_plate).filter(|(p, on)| !**on && n.dot(p) < d).count();
    (n.dot(up) >= min_cos
        && on >= cfg.min_points
        && (below as f64) <= cfg.max_below * rest.max(1) as f64)
        .then_some(Plate { normal: n, offset: d, on_plate })
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// Settings of the bead metrics.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Samples of the local CAD plane fit.
    pub plane_neighbours: usize,
    /// Scan points farther than this from the CAD are not part of the wall (mm).
    pub max_offset_mm: f64,
    /// A right point matches a left one when their feet on the CAD are this close (mm).
    /// About half a scan's point spacing: at 1 mm a left point near the crest or a fold
    /// paired with a right one up to 1 mm away along the wall, where the width is another
    /// (the diamond read sigma/mu 11.7% against a true 8.6%; 8.8% at 0.3 mm).
    pub max_foot_gap_mm: f64,
    /// Scan neighbours of the scan's own surface normal at a point.
    pub scan_neighbours: usize,
    /// A scan point is on a skin (a side face of the wall) when the scan's surface there
    /// leans at most this far from the wall's normal (the CAD's); steeper is the wall's top
    /// (the last bead's crest) or the plate, which would pair across the wall at their own
    /// narrower width (degrees; 90 keeps all).
    pub max_skin_tilt_deg: f64,
    /// Points nearer the CAD than this share of the median distance are also taken as the
    /// top. 0 (the default) keeps all: the tilt is the test.
    pub skin_fraction: f64,
    /// A skin point whose foot on the CAD lies farther than this from every CAD sample is
    /// past the CAD's edge: an open wall's end face (seen side-on it passes for a skin, and
    /// pairs across the end at its narrowing width) or a wall above its CAD's crop. The CAD
    /// says nothing there: not measured (mm; above the CAD samples' spacing, as
    /// [`IcpConfig::edge_mm`]; 0 keeps all).
    pub edge_mm: f64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            plane_neighbours: 10,
            max_offset_mm: 5.0,
            max_foot_gap_mm: 0.3,
            scan_neighbours: 12,
            max_skin_tilt_deg: 60.0,
            skin_fraction: 0.0,
            edge_mm: 0.3,
        }
    }
}

/// One matched pair of skin points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeadPoint {
    /// The bead centre (halfway between the skins), in the CAD frame.
    pub centre: Vec3,
    /// Its distance from the CAD surface (mm).
    pub error_mm: f64,
    pub width_mm: f64,
}

/// The wall scored against the CAD.
#[derive(Debug, Clone, PartialEq)]
pub struct BeadMetrics {
    pub e_avg_mm: f64,
    pub e_max_mm: f64,
    pub width_mean_mm: f64,
    pub width_sigma_mm: f64,
    /// sigma(w) / mu(w).
    pub width_cv: f64,
    pub left_points: usize,
    pub right_points: usize,
    /// Points on the wall's top or the plate (facing more than `max_skin_tilt_deg` away from
    /// the wall's normal, or nearer the CAD than `skin_fraction` allows).
    pub top_points: usize,
    /// Scan points not used: too far from the CAD or past its edge, or a left point without
    /// a right match.
    pub rejected: usize,
    pub points: Vec<BeadPoint>,
}

/// Scores `scan` (already in the CAD frame) against `surface`.
pub fn bead_metrics(scan: &[Vec3], surface: &Surface, cfg: &MetricsConfig) -> Result<BeadMetrics> {
    // Offset of every point from its local CAD plane, and its foot on that plane. Where the
    // scan's own surface faces up (the last bead's crest) or is the plate, it is not a skin:
    // its points would pair across the wall at the crest's narrower width.
    let normals = scan_normals(scan, cfg.scan_neighbours)?;
    let min_cos = cfg.max_skin_tilt_deg.to_radians().cos();
    let offsets: Vec<Option<(f64, Vec3, bool)>> = scan
        .par_iter()
        .zip(&normals)
        .map(|(p, scan_n)| {
            let (c, n) = surface.local_plane(p, cfg.plane_neighbours);
            let d = (p - c).dot(&n);
            let faces_up = scan_n.is_some_and(|m| m.dot(&n).abs() < min_cos - 1e-12);
            let foot = p - n * d;
            let past_edge = cfg.edge_mm > 0.0 && surface.nearest(&foot).1 > cfg.edge_mm.powi(2);
            (d.abs() <= cfg.max_offset_mm && d.is_finite() && !past_edge)
                .then_some((d, foot, faces_up))
        })
        .collect();
    let mut abs: Vec<f64> = offsets.iter().flatten().map(|o| o.0.abs()).collect();
    let skin_min = cfg.skin_fraction * median(&mut abs);
    let (mut left, mut right) = (Vec::new(), Vec::new());
    let mut top = 0;
    for (p, o) in scan.iter().zip(&offsets) {
        match o {
            Some((d, _, up)) if *up || d.abs() < skin_min => top += 1,
            Some((d, foot, _)) if *d >= 0.0 => left.push((*p, *d, *foot)),
            Some((d, foot, _)) => right.push((*p, -*d, *foot)),
            None => {}
        }
    }
    if left.is_empty() || right.is_empty() {
        return Err(bad(format!(
            "scan: {} points on the left skin and {} on the right within {} mm of the CAD: a wall needs both",
            left.len(),
            right.len(),
            cfg.max_offset_mm
        )));
    }
    let feet: Vec<[f64; 3]> = right.iter().map(|r| [r.2.x, r.2.y, r.2.z]).collect();
    let tree: ImmutableKdTree<f64, 3> = ImmutableKdTree::new_from_slice(&feet)
        .map_err(|e| bad(format!("scan: cannot index the right skin: {e}")))?;
    let gap_sq = cfg.max_foot_gap_mm * cfg.max_foot_gap_mm;
    let points: Vec<Option<BeadPoint>> = left
        .par_iter()
        .map(|(p, d, foot)| {
            let m = tree
                .query(&[foot.x, foot.y, foot.z])
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute();
            (m.distance <= gap_sq).then(|| {
                let (q, dr, _) = right[m.item as usize];
                let centre = (p + q) / 2.0;
                let (c, n) = surface.local_plane(&centre, cfg.plane_neighbours);
                BeadPoint { centre, error_mm: (centre - c).dot(&n).abs(), width_mm: d + dr }
            })
        })
        .collect();
    let unmatched = points.iter().filter(|p| p.is_none()).count();
    let points: Vec<BeadPoint> = points.into_iter().flatten().collect();
    if points.is_empty() {
        return Err(bad("scan: no left skin point has a right one across the wall"));
    }
    let n = points.len() as f64;
    let e_avg = points.iter().map(|p| p.error_mm).sum::<f64>() / n;
    let e_max = points.iter().map(|p| p.error_mm).fold(0.0, f64::max);
    let mu = points.iter().map(|p| p.width_mm).sum::<f64>() / n;
    let var = points.iter().map(|p| (p.width_mm - mu).powi(2)).sum::<f64>() / n;
    Ok(BeadMetrics {
        e_avg_mm: e_avg,
        e_max_mm: e_max,
        width_mean_mm: mu,
        width_sigma_mm: var.sqrt(),
        width_cv: var.sqrt() / mu,
        left_points: left.len(),
        right_points: right.len(),
        top_points: top,
        rejected: scan.len() - left.len() - right.len() - top + unmatched,
        points,
    })
}
