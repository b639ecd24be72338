//! Product-of-exponentials calibration (`calibrate::ph`): it recovers a known chain from
//! synthetic poses made by a forward kinematics written here from REFERENCE.md §2 (not the
//! crate's), shrugs off outliers, leaves a chain the closed-form IK still solves, and on the
//! testbed's real motion-capture data beats the nominal chain on held-out poses.
#![allow(clippy::unwrap_used, clippy::needless_range_loop)] // tests: a panic is the report; indices mirror the formulas

use std::path::PathBuf;

use nalgebra::{Matrix3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use waam_pipeline::calibrate::ph::{self, PosePair, Scope};
use waam_pipeline::kin::{ArmIk, Chain, Iso};
use waam_schemas::config::CellConfig;

type V = Vector3<f64>;

fn data(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/research").join(rel)
}

/// The MA2010 of REFERENCE.md §2: H = z, y, -y, -x, -y, -x; P as listed; the flange
/// orientation quaternion (0, 0.7071, 0, 0.7071).
fn reference_ma2010() -> (Vec<V>, Vec<V>, Matrix3<f64>) {
    let h = vec![V::z(), V::y(), -V::y(), -V::x(), -V::y(), -V::x()];
    let p = vec![
        V::zeros(),
        V::new(150.0, 0.0, 0.0),
        V::new(0.0, 0.0, 760.0),
        V::new(1082.0, 0.0, 200.0),
        V::zeros(),
        V::zeros(),
        V::new(100.0, 0.0, 0.0),
    ];
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let flange = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(0.0, s, 0.0, s))
        .to_rotation_matrix()
        .into_inner();
    (h, p, flange)
}

/// Forward kinematics by the product of exponentials, from the numbers alone.
fn poe(h: &[V], p: &[V], flange: &Matrix3<f64>, q: &[f64]) -> Iso {
    let mut r = Matrix3::identity();
    let mut t = p[0];
    for i in 0..6 {
        r *= Rotation3::from_axis_angle(&Unit::new_normalize(h[i]), q[i]).into_inner();
        t += r * p[i + 1];
    }
    Iso::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r * flange)),
    )
}

fn tilt(a: V, by: V) -> V {
    (a + by).normalize()
}

fn nominal_chain() -> Chain {
    let cell = CellConfig::reference();
    Chain::from_config("r1", &cell.robots["r1"]).unwrap()
}

/// A "true" robot off the nominal one by calibration-sized amounts, its poses seen through a
/// mocap frame and a tool body, with noise and 3% gross outliers.
fn synthetic(seed: u64, n: usize) -> (Vec<PosePair>, Vec<V>) {
    let (mut h, mut p, flange) = reference_ma2010();
    h[1] = tilt(h[1], V::new(0.002, 0.0, 0.003));
    h[2] = tilt(h[2], V::new(-0.003, 0.0, 0.002));
    h[3] = tilt(h[3], V::new(0.0, 0.002, -0.002));
    h[4] = tilt(h[4], V::new(0.001, 0.0, 0.003));
    p[2] += V::new(0.8, -0.4, 1.1);
    p[3] += V::new(-1.2, 0.5, 0.6);
    p[4] += V::new(0.3, 0.2, -0.2);
    let base = Iso::from_parts(
        Translation3::new(1200.0, -300.0, 250.0),
        UnitQuaternion::from_euler_angles(0.02, -0.01, 1.3),
    );
    let tool = Iso::from_parts(
        Translation3::new(-40.0, 15.0, 430.0),
        UnitQuaternion::from_euler_angles(0.4, -0.3, 0.2),
    );
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
    let pairs = (0..n)
        .map(|i| {
            let q: Vec<f64> = [1.2, 0.9, 0.9, 1.5, 1.2, 2.0]
                .iter()
                .map(|range| rng.random_range(-1.0..1.0) * range)
                .collect();
            let mut measured = base * poe(&h, &p, &flange, &q) * tool;
            let noise = V::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            measured.translation.vector += noise * 0.02;
            measured.rotation = UnitQuaternion::from_scaled_axis(noise * 1e-4) * measured.rotation;
            if i % 33 == 7 {
                measured.translation.vector += V::new(4.0, -3.0, 5.0);
            }
            PosePair { q, measured }
        })
        .collect();
    (pairs, h)
}

#[test]
fn a_known_chain_is_recovered_from_synthetic_poses_with_outliers() {
    let chain = nominal_chain();
    let (pairs, h_true) = synthetic(5, 800);
    let base0 = ph::initial_base(&chain, &pairs).unwrap();
    let (fit, report) = ph::calibrate_chain(&chain, "synthetic", &pairs, base0).unwrap();
    // The nominal chain with a fitted base and tool is mm off; the calibrated one is at the
    // noise (0.02 mm uniform per axis) on the held-out poses that are not outliers.
    assert!(report.nominal.mean_mm > 0.5, "{:?}", report.nominal);
    let clean_held_out: Vec<PosePair> = pairs
        .iter()
        .enumerate()
        .filter(|(i, _)| (i / ph::SPLIT_BLOCK) % 2 == 1 && i % 33 != 7)
        .map(|(_, p)| p.clone())
        .collect();
    let e = ph::errors(&chain, &fit, &clean_held_out);
    assert!(e.mean_mm < 0.05 && e.max_mm < 0.15, "{e:?}");
    assert!(e.mean_deg < 0.01, "{e:?}");
    assert!(fit.outliers >= 10, "{} outliers", fit.outliers);
    // The chain is known up to a rotation of the whole (with the base and the body), which
    // the data cannot see: compare what does not depend on it, the angles between axes.
    for i in 0..5 {
        let fitted = fit.h[i].angle(&fit.h[i + 1]).to_degrees();
        let truth = h_true[i].angle(&h_true[i + 1]).to_degrees();
        assert!(
            (fitted - truth).abs() < 0.01,
            "axes {} and {}: {fitted} vs {truth} deg",
            i + 1,
            i + 2
        );
    }
    // The chain still solves: the closed form on its structured neighbour, refined.
    let mut cal = chain.clone();
    cal.h = fit.h.clone();
    cal.p = fit.p.clone();
    let ik = ArmIk::new(&cal).unwrap();
    assert!(ik.refines());
    let q = [0.3, 0.4, -0.2, 0.5, -0.6, 0.7];
    let target = cal.fk(&q);
    let mut out = Vec::new();
    ik.solve(&target, &q, &mut out);
    assert!(!out.is_empty(), "no IK solution of the calibrated chain");
    for s in &out {
        let f = cal.fk(s);
        let d = (f.translation.vector - target.translation.vector).norm();
        assert!(d < 1e-6, "IK solution {s:?} is {d} mm off");
        assert!(f.rotation.angle_to(&target.rotation) < 1e-9);
    }
    assert!(out.iter().any(|s| waam_pipeline::kin::ik::distance(s, &q) < 1e-6), "{out:?}");
}

#[test]
fn base_and_tool_alone_fit_the_nominal_chain_exactly_on_its_own_poses() {
    // Poses of the nominal robot: the base-and-tool fit is exact (the chain is right).
    let chain = nominal_chain();
    let (h, p, flange) = reference_ma2010();
    let base = Iso::from_parts(
        Translation3::new(300.0, 800.0, -100.0),
        UnitQuaternion::from_euler_angles(-0.05, 0.03, -2.0),
    );
    let tool = Iso::from_parts(Translation3::new(10.0, -20.0, 400.0), UnitQuaternion::identity());
    let mut rng = rand::rngs::SmallRng::seed_from_u64(9);
    let pairs: Vec<PosePair> = (0..200)
        .map(|_| {
            let q: Vec<f64> = (0..6).map(|_| rng.random_range(-0.8..0.8)).collect();
            PosePair { measured: base * poe(&h, &p, &flange, &q) * tool, q }
        })
        .collect();
    let base0 = ph::initial_base(&chain, &pairs).unwrap();
    let fit = ph::fit(&chain, &pairs, Scope::BaseAndTool, base0).unwrap();
    let e = ph::errors(&chain, &fit, &pairs);
    assert!(e.max_mm < 1e-6 && e.max_deg < 1e-6, "{e:?}");
    let d = (fit.meas_from_base.translation.vector - base.translation.vector).norm();
    assert!(d < 1e-6, "base {d} mm off");
}

#[test]
fn on_the_testbeds_motion_capture_the_calibrated_chain_beats_the_nominal_one_held_out() {
    let chain = nominal_chain();
    let folder = data("kinematics/MA2010_0516");
    let pairs = ph::read_pairs(&folder, 6).unwrap();
    assert_eq!(pairs.len(), 1500);
    let base0 = ph::initial_base(&chain, &pairs).unwrap();
    let (fit, report) = ph::calibrate_chain(&chain, "MA2010_0516", &pairs, base0).unwrap();
    eprintln!("{report:?}, {} outliers", fit.outliers);
    assert_eq!(report.fit_poses + report.nominal.poses, 1500);
    // The shared README: the nominal chain with a fitted base and tool, about 0.3 mm mean.
    assert!((0.15..0.5).contains(&report.nominal.mean_mm), "{:?}", report.nominal);
    // The goal on held-out poses: below 0.15 mm.
    assert!(report.calibrated.mean_mm < 0.15, "{:?}", report.calibrated);
    assert!(report.calibrated.mean_mm < 0.75 * report.nominal.mean_mm);
    assert!(report.calibrated.max_mm < report.nominal.max_mm);
}

#[test]
fn a_damaged_calibration_file_is_named_with_its_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let src = data("kinematics/MA2010_0516");
    for f in ["robot_q_align.csv", "mocap_T_align.csv"] {
        std::fs::copy(src.join(f), dir.path().join(f)).unwrap();
    }
    let q = dir.path().join("robot_q_align.csv");
    let text = std::fs::read_to_string(&q).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut cells: Vec<String> = lines[2].split(',').map(str::to_owned).collect();
    cells[1] = "nan?".into();
    lines[2] = cells.join(",");
    std::fs::write(&q, lines.join("\n")).unwrap();
    let e = ph::read_pairs(dir.path(), 6).unwrap_err().to_string();
    assert!(e.contains("robot_q_align.csv") && e.contains('3') && e.contains("q2"), "{e}");
    // Rows that do not pair up.
    std::fs::copy(src.join("robot_q_align.csv"), &q).unwrap();
    let t = dir.path().join("mocap_T_align.csv");
    let text = std::fs::read_to_string(&t).unwrap();
    let short: Vec<&str> = text.lines().take(1000).collect();
    std::fs::write(&t, short.join("\n")).unwrap();
    let e = ph::read_pairs(dir.path(), 6).unwrap_err().to_string();
    assert!(e.contains("mocap_T_align.csv") && e.contains("1000"), "{e}");
}
