//! Calibration on synthetic motion-capture data with known poses: 0.2 mm marker noise and 5%
//! gross outliers must give the base poses within 0.1 mm and 0.01°, and the torch TCP.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use rand_distr_free::normal;
use waam_pipeline::calibrate::{Observation, calibrate, kabsch};
use waam_pipeline::kin::Chain;
use waam_pipeline::kin::chain::pose_iso;
use waam_schemas::config::CellConfig;

/// Box-Muller, so the test needs no distribution crate.
mod rand_distr_free {
    use rand::Rng;
    pub fn normal(rng: &mut impl Rng, sigma: f64) -> f64 {
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[test]
fn kabsch_recovers_an_exact_transform() {
    let mut rng = SmallRng::seed_from_u64(1);
    let t = nalgebra::Isometry3::from_parts(
        Translation3::new(10.0, -20.0, 5.0),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
    );
    let src: Vec<Vector3<f64>> = (0..20)
        .map(|_| {
            Vector3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
            )
        })
        .collect();
    let dst: Vec<Vector3<f64>> = src.iter().map(|p| (t * Point3::from(*p)).coords).collect();
    let fit = kabsch(&src, &dst, &[1.0; 20]).unwrap();
    assert!((fit.translation.vector - t.translation.vector).norm() < 1e-9);
    assert!(fit.rotation.angle_to(&t.rotation) < 1e-12);
}

#[test]
fn recovers_base_poses_and_the_torch_tcp_from_noisy_markers_with_outliers() {
    let mut cell = CellConfig::reference();
    // The truth: the bases moved a little from the configured values, and a different TCP.
    let truth: BTreeMap<&str, nalgebra::Isometry3<f64>> = [
        (
            "r2",
            pose_iso(&cell.robots["r2"].world_from_base)
                * nalgebra::Isometry3::from_parts(
                    Translation3::new(3.2, -1.7, 0.9),
                    UnitQuaternion::from_euler_angles(0.004, -0.002, 0.01),
                ),
        ),
        (
            "s1",
            pose_iso(&cell.robots["s1"].world_from_base)
                * nalgebra::Isometry3::from_parts(
                    Translation3::new(-2.5, 4.0, 1.2),
                    UnitQuaternion::from_euler_angles(-0.003, 0.005, 0.02),
                ),
        ),
    ]
    .into_iter()
    .collect();
    let tcp_truth = Vector3::new(-45.1, 0.4, 471.3);
    // An arbitrary mocap frame.
    let mocap_from_world = nalgebra::Isometry3::from_parts(
        Translation3::new(-1200.0, 800.0, 1500.0),
        UnitQuaternion::from_euler_angles(0.1, -0.05, 2.4),
    );
    let points: BTreeMap<&str, Vector3<f64>> = [
        ("r1", tcp_truth),
        ("r2", Vector3::new(80.0, 15.0, 40.0)),
        ("s1", Vector3::new(120.0, -60.0, 55.0)),
    ]
    .into_iter()
    .collect();
    let mut rng = SmallRng::seed_from_u64(42);
    let mut obs: BTreeMap<String, Vec<Observation>> = BTreeMap::new();
    let mut outliers = 0;
    let n = 600;
    for (name, point) in &points {
        let chain = Chain::from_config(name, &cell.robots[*name]).unwrap();
        let world_from_base =
            if *name == "r1" { pose_iso(&cell.robots["r1"].world_from_base) } else { truth[name] };
        for _ in 0..n {
            // Poses spread over a useful part of each range.
            let q: Vec<f64> = (0..chain.dof())
                .map(|i| {
                    let (lo, hi) = (chain.lower_rad[i].max(-2.0), chain.upper_rad[i].min(2.0));
                    rng.random_range(lo * 0.6..hi * 0.6)
                })
                .collect();
            let m =
                (mocap_from_world * world_from_base * chain.fk(&q) * Point3::from(*point)).coords;
            let mut noisy = m + Vector3::new(
                normal(&mut rng, 0.2),
                normal(&mut rng, 0.2),
                normal(&mut rng, 0.2),
            );
            if rng.random_range(0.0..1.0) < 0.05 {
                outliers += 1;
                noisy += Vector3::new(
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-40.0..40.0),
                    rng.random_range(5.0..40.0),
                );
            }
            obs.entry(name.to_string()).or_default().push(Observation { q, point_in_mocap: noisy });
        }
    }
    let cal = calibrate(&cell, &obs, "r1").unwrap();
    for s in cal.summary() {
        eprintln!("{s:?}");
    }
    for (name, t) in &truth {
        let got = cal.world_from_base[*name];
        let dp = (got.translation.vector - t.translation.vector).norm();
        let dr = got.rotation.angle_to(&t.rotation).to_degrees();
        eprintln!("{name}: base off by {dp:.4} mm, {dr:.5} deg");
        assert!(dp < 0.1, "{name}: base translation off by {dp} mm");
        assert!(dr < 0.01, "{name}: base rotation off by {dr} deg");
    }
    let tcp = cal.fits["r1"].point_in_flange;
    assert!((tcp - tcp_truth).norm() < 0.1, "TCP {tcp:?} vs {tcp_truth:?}");
    let rejected: usize = cal.fits.values().map(|f| f.outliers).sum();
    assert!(
        rejected >= outliers * 9 / 10 && rejected <= outliers + 3 * n / 100,
        "rejected {rejected} of {outliers} outliers"
    );
    // Writing back: the cell now holds the calibrated poses.
    cal.apply(&mut cell, true);
    let r2 = pose_iso(&cell.robots["r2"].world_from_base);
    assert!((r2.translation.vector - truth["r2"].translation.vector).norm() < 0.1);
    assert!(
        (Vector3::from(cell.tools["torch"].flange_from_tcp.translation_mm) - tcp_truth).norm()
            < 0.1
    );
}
