//! The evaluator against ground truth: registration of scans moved by known transforms, bead
//! metrics of synthetic walls with known widths and offsets, outliers and bad input.
#![allow(clippy::unwrap_used)]

use nalgebra::{Point3, Translation3, UnitQuaternion};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::Iso;
use waam_pipeline::metrology::{
    Cloud, IcpConfig, MetricsConfig, Surface, bead_metrics, register, sample_mesh,
};
use waam_pipeline::parts::{Blade, Part};
use waam_pipeline::vec3::Vec3;

/// The blade's CAD as 100k oriented samples.
fn blade_surface() -> Surface {
    Surface::new(sample_mesh(&Part::Blade.mesh(), 100_000, 1)).unwrap()
}

/// The largest displacement `a * p - p` over the CAD samples (mm): how far a registration
/// error moves the part.
fn worst_displacement(t: &Iso, surface: &Surface) -> f64 {
    surface
        .cloud
        .points
        .iter()
        .map(|p| (t.transform_point(&Point3::from(*p)).coords - p).norm())
        .fold(0.0, f64::max)
}

/// A known pose of up to 20 mm and 20°.
fn pose(rng: &mut SmallRng) -> Iso {
    let axis = Vec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    )
    .normalize();
    let angle = rng.random_range(5.0f64..20.0).to_radians();
    let dir = Vec3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    )
    .normalize();
    Iso::from_parts(
        Translation3::from(dir * rng.random_range(5.0..20.0)),
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle),
    )
}

/// Gaussian-ish noise (sum of three uniforms) of standard deviation `sigma`.
fn noise(rng: &mut SmallRng, sigma: f64) -> Vec3 {
    let mut g = || (0..3).map(|_| rng.random_range(-1.0..1.0)).sum::<f64>() * sigma;
    Vec3::new(g(), g(), g())
}

#[test]
fn icp_recovers_known_transforms_of_a_noisy_scan_within_0_05_mm_and_0_05_deg() {
    let cad = blade_surface();
    let mut rng = SmallRng::seed_from_u64(42);
    for trial in 0..4 {
        let truth = pose(&mut rng);
        // A scan of the part (its own samples, not the CAD's), moved and noisy (σ 0.05 mm).
        let scan = sample_mesh(&Part::Blade.mesh(), 100_000, 100 + trial);
        let scan = Cloud {
            points: scan
                .points
                .iter()
                .map(|p| truth.transform_point(&Point3::from(*p)).coords + noise(&mut rng, 0.05))
                .collect(),
            normals: vec![],
        };
        let reg = register(&scan, &cad, &IcpConfig::default()).unwrap();
        let residual = reg.cad_from_scan * truth;
        let (deg, worst) =
            (residual.rotation.angle().to_degrees(), worst_displacement(&residual, &cad));
        // The translation error at the part's centroid (where the rotation error adds none).
        let c = Point3::from(cad.cloud.points.iter().sum::<Vec3>() / cad.cloud.points.len() as f64);
        let mm = (residual.transform_point(&c) - c).norm();
        println!(
            "trial {trial}: truth {:.1} mm / {:.1}°, recovered to {mm:.4} mm at the centroid ({worst:.4} mm worst point) / {deg:.4}°, fitness {:.3}, inlier RMSE {:.3} mm, {} iterations, flip {}",
            truth.translation.vector.norm(),
            truth.rotation.angle().to_degrees(),
            reg.fitness,
            reg.inlier_rmse_mm,
            reg.iterations,
            reg.flip
        );
        assert!(mm < 0.05 && deg < 0.05, "trial {trial}: {mm} mm, {deg}°");
        assert!(worst < 0.1, "trial {trial}: worst point moved {worst} mm");
        assert!(reg.fitness > 0.99 && reg.inlier_rmse_mm < 0.1, "{reg:?}");
    }
}

#[test]
fn five_percent_outliers_move_the_registration_by_less_than_0_05_mm() {
    let cad = blade_surface();
    let mut rng = SmallRng::seed_from_u64(7);
    let truth = pose(&mut rng);
    let clean: Vec<Vec3> = sample_mesh(&Part::Blade.mesh(), 50_000, 9)
        .points
        .iter()
        .map(|p| truth.transform_point(&Point3::from(*p)).coords + noise(&mut rng, 0.05))
        .collect();
    let (lo, hi) = clean
        .iter()
        .fold((Vec3::repeat(f64::MAX), Vec3::repeat(f64::MIN)), |(l, h), p| (l.inf(p), h.sup(p)));
    let mut dirty = clean.clone();
    for _ in 0..clean.len() / 19 {
        dirty.push(Vec3::new(
            rng.random_range(lo.x..hi.x),
            rng.random_range(lo.y..hi.y),
            rng.random_range(lo.z..hi.z),
        ));
    }
    let cfg = IcpConfig::default();
    let a = register(&Cloud { points: clean, normals: vec![] }, &cad, &cfg).unwrap();
    let b = register(&Cloud { points: dirty, normals: vec![] }, &cad, &cfg).unwrap();
    let moved = worst_displacement(&(a.cad_from_scan * b.cad_from_scan.inverse()), &cad);
    let err = worst_displacement(&(b.cad_from_scan * truth), &cad);
    println!(
        "outliers moved the registration by {moved:.4} mm (worst point); {err:.4} mm from the truth"
    );
    assert!(moved < 0.05 && err < 0.05, "{moved} mm, {err} mm");
    assert!(b.fitness < a.fitness, "outliers lower the fitness");
}

/// A blade wall: both skins at ±w(u, z)/2 about the centre surface displaced by `offset(u, z)`
/// along the normal, sampled on a grid.
fn wall(width: impl Fn(f64, f64) -> f64, offset: impl Fn(f64, f64) -> f64) -> Vec<Vec3> {
    let blade = Blade::default();
    let mut pts = Vec::new();
    let e = 1e-6;
    for i in 0..=400 {
        for j in 2..=138 {
            let (u, z) = (-0.98 + 1.96 * i as f64 / 400.0, j as f64 * 0.5);
            let p = blade.point(u, z);
            let n = (blade.point(u + e, z) - p).cross(&(blade.point(u, z + e) - p)).normalize();
            let c = p + n * offset(u, z);
            let w = width(u, z);
            pts.push(c + n * (w / 2.0));
            pts.push(c - n * (w / 2.0));
        }
    }
    pts
}

#[test]
fn bead_metrics_match_the_analytic_width_and_offset_within_5_percent() {
    let cad = blade_surface();
    let cfg = MetricsConfig::default();
    // A constant offset of 0.4 mm and a width of 5 mm ± 10% sinusoidally along the chord.
    let (w0, a, d) = (5.0, 0.1, 0.4);
    let pts = wall(|u, _| w0 * (1.0 + a * (u * 6.0 * std::f64::consts::PI).sin()), |_, _| d);
    let m = bead_metrics(&pts, &cad, &cfg).unwrap();
    let cv_truth = a / 2f64.sqrt();
    println!(
        "e_avg {:.4} mm (truth {d}), e_max {:.4} mm, mu(w) {:.4} mm (truth {w0}), sigma/mu {:.4} (truth {cv_truth:.4}), {} pairs, {} rejected",
        m.e_avg_mm,
        m.e_max_mm,
        m.width_mean_mm,
        m.width_cv,
        m.points.len(),
        m.rejected
    );
    assert!((m.e_avg_mm / d - 1.0).abs() < 0.05);
    assert!((m.e_max_mm / d - 1.0).abs() < 0.05);
    assert!((m.width_mean_mm / w0 - 1.0).abs() < 0.05);
    assert!((m.width_cv / cv_truth - 1.0).abs() < 0.05);
    // An offset bump: 1.5 mm at the middle of the chord, fading to 0.2 mm at the ends.
    let pts = wall(|_, _| w0, |u, _| 0.2 + 1.3 * (-u * u * 8.0).exp());
    let m = bead_metrics(&pts, &cad, &cfg).unwrap();
    // The mean of 0.2 + 1.3 exp(-8u²) over u in [-0.98, 0.98] (uniform grid in u; the chord
    // arc length is close to uniform in u for this camber), by quadrature.
    let n = 100_000;
    let mean = (0..n)
        .map(|k| {
            let u = -0.98 + 1.96 * (k as f64 + 0.5) / n as f64;
            0.2 + 1.3 * (-u * u * 8.0).exp()
        })
        .sum::<f64>()
        / n as f64;
    println!(
        "bump: e_avg {:.4} (truth ≈ {mean:.4}), e_max {:.4} (truth 1.5), sigma/mu {:.5}",
        m.e_avg_mm, m.e_max_mm, m.width_cv
    );
    assert!((m.e_max_mm / 1.5 - 1.0).abs() < 0.05);
    assert!((m.e_avg_mm / mean - 1.0).abs() < 0.05);
    assert!(m.width_cv < 0.01, "constant width: {}", m.width_cv);
}

#[test]
fn bad_scans_are_clear_errors() {
    let cad = blade_surface();
    let cfg = IcpConfig::default();
    let e = register(&Cloud::default(), &cad, &cfg).unwrap_err().to_string();
    assert!(e.contains("scan") && e.contains("0 points"), "{e}");
    let mut nan = sample_mesh(&Part::Blade.mesh(), 1000, 3);
    nan.points[17].y = f64::NAN;
    let e = register(&nan, &cad, &cfg).unwrap_err().to_string();
    assert!(e.contains("point 17") && e.contains("non-finite"), "{e}");
    // A scan of something else (a 400 mm plate): no overlap, whatever the alignment.
    let plate = Cloud {
        points: (0..100)
            .flat_map(|i| (0..100).map(move |j| Vec3::new(i as f64 * 4.0, j as f64 * 4.0, 0.0)))
            .collect(),
        normals: vec![],
    };
    let e = register(&plate, &cad, &cfg).unwrap_err().to_string();
    assert!(e.contains("no overlap"), "{e}");
    // One skin only: not a wall.
    let one: Vec<Vec3> = wall(|_, _| 5.0, |_, _| 0.0).into_iter().step_by(2).collect();
    let e = bead_metrics(&one, &cad, &MetricsConfig::default()).unwrap_err().to_string();
    assert!(e.contains("right") && e.contains("both"), "{e}");
}

/// A straight wall 5 mm wide with a flat side 6 mm high and an elliptical crest (semi-axes
/// 2.5 mm across, 0.8 mm up) on a CAD plane x = 0, sampled every `step` mm over its surface.
fn crested_wall(step: f64) -> (Surface, Vec<Vec3>) {
    let (a, b, side) = (2.5, 0.8, 6.0);
    let mut cad = Cloud::default();
    for i in 0..=400 {
        for j in 0..=40 {
            cad.points.push(Vec3::new(0.0, i as f64 * 0.25, j as f64 * 0.25));
            cad.normals.push(Vec3::x());
        }
    }
    // One face's cross-section from the base to the crest, by arc length.
    let mut section = Vec::new();
    let mut s = 0.0;
    while s < side {
        section.push((a, s));
        s += step;
    }
    let n = 20_000;
    let mut arc = 0.0;
    let mut next = s - side;
    for k in 0..n {
        let th = std::f64::consts::FRAC_PI_2 * (k as f64 + 0.5) / n as f64;
        arc += std::f64::consts::FRAC_PI_2 / n as f64
            * (a * a * th.sin().powi(2) + b * b * th.cos().powi(2)).sqrt();
        if arc >= next {
            section.push((a * th.cos(), side + b * th.sin()));
            next += step;
        }
    }
    let mut pts = Vec::new();
    let mut y = 10.0;
    while y < 90.0 {
        for (x, z) in &section {
            pts.push(Vec3::new(*x, y, *z));
            pts.push(Vec3::new(-*x, y, *z));
        }
        y += step;
    }
    (Surface::new(cad).unwrap(), pts)
}

/// The crest faces up: its points, paired across the wall at the crest's own narrower width,
/// pulled the mean width low (issue 16: walls read about 5% narrow). Split by the scan's own
/// surface orientation, the width is that of the side faces up to 60° of tilt, by quadrature.
#[test]
fn the_crest_is_not_a_skin_and_the_width_is_the_side_faces() {
    let (cad, pts) = crested_wall(0.25);
    let (a, b, side) = (2.5f64, 0.8f64, 6.0);
    // Truth: the face-area-weighted mean width where the face leans at most 60° from x.
    let (mut area, mut sum) = (side, 2.0 * a * side);
    let n = 100_000;
    for k in 0..n {
        let th = std::f64::consts::FRAC_PI_2 * (k as f64 + 0.5) / n as f64;
        if (a / b * th.tan()).atan() > 60f64.to_radians() {
            continue;
        }
        let ds = std::f64::consts::FRAC_PI_2 / n as f64
            * (a * a * th.sin().powi(2) + b * b * th.cos().powi(2)).sqrt();
        area += ds;
        sum += 2.0 * a * th.cos() * ds;
    }
    let truth = sum / area;
    let m = bead_metrics(&pts, &cad, &MetricsConfig::default()).unwrap();
    let all = MetricsConfig { max_skin_tilt_deg: 90.0, ..MetricsConfig::default() };
    let biased = bead_metrics(&pts, &cad, &all).unwrap();
    println!(
        "crested wall: mu(w) {:.4} mm (truth {truth:.4}), every point kept {:.4}; {} top points, e_avg {:.4}",
        m.width_mean_mm, biased.width_mean_mm, m.top_points, m.e_avg_mm
    );
    assert!((m.width_mean_mm / truth - 1.0).abs() < 0.005, "{} vs {truth}", m.width_mean_mm);
    assert!(biased.width_mean_mm < truth * 0.98, "{}", biased.width_mean_mm);
    assert!(m.top_points > 0 && m.e_avg_mm < 0.01, "{m:?}");
}

/// The crested wall standing on a plate 30 mm around it, the scan tilted and turned: the
/// plate is found (every plate point and no wall point), its normal is the wall's up, and a
/// scan without a plate, or a plate looked for along the wrong up, gives none.
#[test]
fn the_plate_is_found_under_the_wall_and_nowhere_else() {
    use waam_pipeline::metrology::{PlateConfig, find_plate};
    let (_, wall) = crested_wall(0.5);
    let mut pts = wall.clone();
    let mut rng = SmallRng::seed_from_u64(4);
    for i in 0..200 {
        for j in 0..120 {
            let (x, y) = (-30.0 + i as f64 * 0.5, -20.0 + j as f64 * 0.5 + 40.0);
            if x.abs() > 2.0 || !(10.0..90.0).contains(&y) {
                pts.push(Vec3::new(x, y, rng.random_range(-0.02..0.02)));
            }
        }
    }
    let plate_count = pts.len() - wall.len();
    let t = Iso::from_parts(
        Translation3::new(3.0, -2.0, 7.0),
        UnitQuaternion::from_euler_angles(0.2, -0.1, 2.5),
    );
    let moved: Vec<Vec3> =
        pts.iter().map(|p| t.transform_point(&Point3::from(*p)).coords).collect();
    let up = t.rotation * Vec3::z();
    let cfg = PlateConfig::default();
    let p = find_plate(&moved, &up, &cfg).expect("a plate");
    assert_eq!(&p.on_plate[wall.len()..], vec![true; plate_count].as_slice());
    // Of the wall, only its base row (z = 0, on the plate's plane) counts as plate.
    for (w, on) in wall.iter().zip(&p.on_plate) {
        assert_eq!(*on, w.z < 0.1, "{w:?}");
    }
    assert!(p.normal.dot(&up) > (0.05f64).to_radians().cos(), "{:?} vs {up:?}", p.normal);
    let moved_wall: Vec<Vec3> = moved[..wall.len()].to_vec();
    assert!(find_plate(&moved_wall, &up, &cfg).is_none(), "a wall alone has no plate");
    let sideways = t.rotation * Vec3::x();
    assert!(find_plate(&moved, &sideways, &cfg).is_none(), "no plate faces sideways");
}

/// A two-layer ring wall on its plate, as a short cup's scan is: the wall's sides 1.2 mm tall
/// under a round top as wide as the wall (most of its points), the plate inside and around
/// it, all noise-free and evenly spaced, so that the ring itself pulls no way but round (its
/// height is unobserved: the CAD's top edge lies above the scan's). From a start 1.8 mm above
/// the plate's plane (where the screening of a two-layer cup's starts had left one), ICP with
/// the plate as its datum puts the ring on the plate, upright and on its axis: the datum pulls
/// a plate that is off its plane as a whole. It had rejected each of the plate's points as
/// beyond the kernel (this test stayed 1.8 mm up), and in about half of the demo's two-layer
/// cups the ring, whose tilt about its mid-height its sides barely observe, then turned over
/// on the plate's plane. The turn about the ring's axis is free and not checked.
#[test]
fn a_short_ring_wall_is_held_upright_on_its_plate_from_a_start_off_it() {
    use std::f64::consts::TAU;
    use waam_pipeline::metrology::{Datum, icp};
    let (r, half, side, top) = (30.0, 2.4, 1.2, 1.2 + 2.4);
    // The CAD: the ring's mid-surface, up to 8 mm (a taller part's, printed to 3.6 mm): its
    // top edge lies above the scan's, so the ring's height is the plate's to hold.
    let mut cad = Cloud { points: vec![], normals: vec![] };
    for i in 0..1900 {
        let a = TAU * i as f64 / 1900.0;
        let n = Vec3::new(a.cos(), a.sin(), 0.0);
        for k in 0..=80 {
            cad.points.push(n * r + Vec3::z() * (k as f64 * 0.1));
            cad.normals.push(n);
        }
    }
    let surface = Surface::new(cad).unwrap();
    // The scan in the CAD's frame: both skins and the round top, and the plate.
    let mut wall = Vec::new();
    for i in 0..1200 {
        let a = TAU * i as f64 / 1200.0;
        let n = Vec3::new(a.cos(), a.sin(), 0.0);
        for k in 0..4 {
            let z = 0.15 + k as f64 * 0.35;
            wall.push(n * (r + half) + Vec3::z() * z);
            wall.push(n * (r - half) + Vec3::z() * z);
        }
        for k in 1..12 {
            let phi = std::f64::consts::PI * k as f64 / 12.0;
            let p = n * (r + half * phi.cos()) + Vec3::z() * (side + half * phi.sin());
            wall.push(p);
        }
    }
    let mut plate = Vec::new();
    for i in -70..=70 {
        for j in -70..=70 {
            let p = Vec3::new(i as f64 * 0.8, j as f64 * 0.8, 0.0);
            let rho = p.xy().norm();
            if (rho - r).abs() > half + 0.3 && rho < r + 25.0 {
                plate.push(p);
            }
        }
    }
    assert!(top + 1.8 < 8.0);
    // The scanner's frame, and the start: off the plate's plane and tilted.
    let truth = Iso::from_parts(
        Translation3::new(-120.0, 35.0, 260.0),
        UnitQuaternion::from_euler_angles(2.0, -0.4, 0.9),
    );
    let to_scan = |v: &[Vec3]| -> Vec<Vec3> {
        v.iter().map(|p| truth.inverse_transform_point(&Point3::from(*p)).coords).collect()
    };
    let datum = Datum { points: to_scan(&plate), normal: Vec3::z(), offset: 0.0 };
    let starts = [
        Iso::translation(0.0, 0.0, 1.8),
        Iso::from_parts(
            Translation3::new(0.3, -0.2, 1.8),
            UnitQuaternion::from_euler_angles(0.1f64.to_radians(), 0.0, 0.0),
        ),
    ];
    for off in starts {
        let reg = icp(&to_scan(&wall), &surface, off * truth, &IcpConfig::wall(), Some(&datum));
        let error = reg.cad_from_scan * truth.inverse();
        let tilt = (error.rotation * Vec3::z()).angle(&Vec3::z()).to_degrees();
        let shift = error.translation.vector;
        println!(
            "short ring from {:?}: tilt {tilt:.4} deg, shift ({:.4}, {:.4}, {:.4}) mm, {} iterations, fitness {:.3}",
            off.translation.vector.as_slice(),
            shift.x,
            shift.y,
            shift.z,
            reg.iterations,
            reg.fitness
        );
        assert!(tilt < 0.05, "tilted by {tilt} deg");
        assert!(shift.norm() < 0.05, "moved by {shift:?} mm");
    }
}

/// An evaluation never overwrites a file, and says so before it reads the run (a whole part's
/// evaluation takes a while): the error names the file, which is left as it was.
#[test]
fn an_evaluation_into_an_existing_file_is_refused_before_any_work() {
    use waam_pipeline::evaluate::{EvaluationRecord, evaluate_run};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("e.mcap");
    std::fs::write(&out, b"someone's evaluation").unwrap();
    let record = EvaluationRecord { part: None, config: Default::default() };
    let e = evaluate_run(&dir.path().join("no-such-run.mcap"), &record, &out).unwrap_err();
    let e = e.to_string();
    assert!(e.contains("e.mcap") && e.contains("already exists"), "{e}");
    assert!(!e.contains("no-such-run"), "{e}");
    assert_eq!(std::fs::read(&out).unwrap(), b"someone's evaluation");
}
