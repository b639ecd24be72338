//! Kinematics against independent ground truth: hand-computed zero poses, finite
//! differences, the published closed form of the positioner alignment, and FK(IK(T)) = T on
//! every branch of random reachable poses.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng, rngs::SmallRng};
use waam_pipeline::kin::{Arm, CellKinematics, Chain, Joints6};
use waam_schemas::config::CellConfig;

fn cell() -> CellKinematics {
    CellKinematics::from_config(&CellConfig::reference()).expect("reference cell builds")
}

fn random_q(chain: &Chain, rng: &mut SmallRng) -> Joints6 {
    std::array::from_fn(|i| rng.random_range(chain.lower_rad[i]..chain.upper_rad[i]))
}

fn pose_error(a: &waam_pipeline::kin::Iso, b: &waam_pipeline::kin::Iso) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dp, dr)
}

#[test]
fn zero_pose_matches_the_configured_links() {
    let c = cell();
    // MA2010: P1 + P2 + P3 + P6 = (150 + 1082 + 100, 0, 760 + 200), flange quaternion (0, .7071, 0, .7071).
    let f = c.welder.chain.fk(&[0.0; 6]);
    assert!((f.translation.vector - Vector3::new(1332.0, 0.0, 960.0)).norm() < 1e-12);
    // The quaternion (0, 1/√2, 0, 1/√2) swaps x and z and flips y.
    let r = f.rotation.to_rotation_matrix();
    assert!((r * Vector3::x() - Vector3::z()).norm() < 1e-4);
    assert!((r * Vector3::y() + Vector3::y()).norm() < 1e-4);
    // MA1440: (155 + 640 + 100, 0, 614 + 200).
    let m = c.monitor.as_ref().expect("reference cell has a monitoring robot");
    let f = m.chain.fk(&[0.0; 6]);
    assert!((f.translation.vector - Vector3::new(895.0, 0.0, 814.0)).norm() < 1e-12);
    // D500B: P0 + P1 = (0, 0, 530); the plate 50 mm higher.
    let f = c.positioner.chain.fk(&[0.0, 0.0]);
    assert!((f.translation.vector - Vector3::new(0.0, 0.0, 530.0)).norm() < 1e-12);
    // The plate at the zero pose: the base (REFERENCE.md §2's calibrated D500B pose) plus
    // 580 mm along the base's z, the matrix's third column.
    let plate = c.positioner.world_from_plate(&[0.0, 0.0]);
    let base_z = Vector3::new(0.001072, 0.253251, 0.967400);
    let want: Vector3<f64> = Vector3::new(1651.831, -908.336, -807.234) + base_z * 580.0;
    assert!((plate.translation.vector - want).norm() < 0.01, "{}", plate.translation.vector);
    // Joint 1 of the MA2010 turns about base z: +90° takes the flange from +x to +y.
    let f = c.welder.chain.fk(&[std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert!((f.translation.vector - Vector3::new(0.0, 1332.0, 960.0)).norm() < 1e-9);
    // Joint 2 (h = +y) by +90° swings the 760 mm upper arm from +z towards +x.
    let f = c.welder.chain.fk(&[0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]);
    // P2 = (0,0,760) -> (760,0,0); P3 + P6 = (1182, 0, 200) -> (200, 0, -1182).
    assert!(
        (f.translation.vector - Vector3::new(150.0 + 760.0 + 200.0, 0.0, -1182.0)).norm() < 1e-9
    );
}

#[test]
fn jacobian_matches_finite_differences() {
    let c = cell();
    let mut rng = SmallRng::seed_from_u64(7);
    let tool = Vector3::new(-44.37, 0.0, 485.0);
    for arm in [&c.welder, c.monitor.as_ref().expect("monitor")] {
        for _ in 0..20 {
            let q = random_q(&arm.chain, &mut rng);
            let j = arm.chain.jacobian(&q, &tool);
            let eps = 1e-6;
            for i in 0..6 {
                let mut qp = q;
                let mut qm = q;
                qp[i] += eps;
                qm[i] -= eps;
                let (fp, fm) = (arm.chain.fk(&qp), arm.chain.fk(&qm));
                let v = ((fp * Point3::from(tool)) - (fm * Point3::from(tool))) / (2.0 * eps);
                let w = (fp.rotation * fm.rotation.inverse()).scaled_axis() / (2.0 * eps);
                for r in 0..3 {
                    assert!(
                        (j[(r, i)] - w[r]).abs() < 1e-6,
                        "angular J[{r},{i}] {} vs {}",
                        j[(r, i)],
                        w[r]
                    );
                    assert!(
                        (j[(r + 3, i)] - v[r]).abs() < 1e-4 * (1.0 + v[r].abs()),
                        "linear J[{r},{i}]"
                    );
                }
            }
        }
    }
    // The positioner too (2 columns).
    let p = &c.positioner.chain;
    let q = [0.4, -1.1];
    let j = p.jacobian(&q, &Vector3::new(10.0, 20.0, 50.0));
    let eps = 1e-6;
    for i in 0..2 {
        let mut qp = q;
        let mut qm = q;
        qp[i] += eps;
        qm[i] -= eps;
        let pt = Point3::new(10.0, 20.0, 50.0);
        let v = (p.fk(&qp) * pt - p.fk(&qm) * pt) / (2.0 * eps);
        for r in 0..3 {
            assert!((j[(r + 3, i)] - v[r]).abs() < 1e-4);
        }
    }
}

fn check_every_branch(arm: &Arm, seed: u64, poses: usize) -> (usize, f64, f64) {
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut sols = Vec::new();
    let (mut total, mut worst_p, mut worst_r) = (0, 0.0f64, 0.0f64);
    for _ in 0..poses {
        let q = random_q(&arm.chain, &mut rng);
        let target = arm.chain.fk(&q);
        arm.ik.solve(&target, &[0.0; 6], &mut sols);
        assert!(!sols.is_empty(), "no IK solution for a reachable pose (q = {q:?})");
        // The generating joints are among the solutions.
        let found = sols.iter().any(|s| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-7));
        assert!(found, "q = {q:?} not among the {} branches {sols:?}", sols.len());
        for s in &sols {
            assert!(arm.chain.limit_violation(s).is_none(), "branch outside limits: {s:?}");
            let (dp, dr) = pose_error(&arm.chain.fk(s), &target);
            worst_p = worst_p.max(dp);
            worst_r = worst_r.max(dr);
            assert!(dp < 1e-9, "FK(IK(T)) position error {dp:e} mm on branch {s:?}");
            assert!(dr < 1e-9, "FK(IK(T)) rotation error {dr:e} rad on branch {s:?}");
        }
        total += sols.len();
    }
    (total, worst_p, worst_r)
}

#[test]
fn fk_of_every_ik_branch_reproduces_the_pose() {
    let c = cell();
    let (n1, p1, r1) = check_every_branch(&c.welder, 1, 2000);
    let (n2, p2, r2) = check_every_branch(c.monitor.as_ref().expect("monitor"), 2, 2000);
    eprintln!(
        "MA2010: {n1} branches, worst {p1:e} mm {r1:e} rad; MA1440: {n2} branches, worst {p2:e} mm {r2:e} rad"
    );
    // Random poses have several branches on average (up to 8, more with q6's ±210°).
    assert!(n1 > 2 * 2000 && n2 > 2 * 2000);
}

#[test]
fn nearest_branch_follows_the_previous_joints() {
    let c = cell();
    let arm = &c.welder;
    let mut scratch = Vec::new();
    let mut rng = SmallRng::seed_from_u64(3);
    for _ in 0..200 {
        let q = random_q(&arm.chain, &mut rng);
        // A small step from q: the nearest branch is the one that continues q.
        let mut q2 = q;
        for v in &mut q2 {
            *v += rng.random_range(-0.01..0.01);
        }
        if arm.chain.limit_violation(&q2).is_some() {
            continue;
        }
        let near = arm.ik.nearest(&arm.chain.fk(&q2), &q, &mut scratch).expect("reachable");
        assert!(near.iter().zip(&q2).all(|(a, b)| (a - b).abs() < 1e-6), "{near:?} vs {q2:?}");
    }
}

#[test]
fn pulses_round_trip_within_half_a_pulse() {
    let c = cell();
    let chain = &c.welder.chain;
    let q = [0.1, -0.5, 0.7, 1.2, -0.3, 3.0];
    let pulses = chain.to_pulses(&q);
    // Independent: q1 = 0.1 rad = 5.7296 deg x 1341.380023 = 7685.5 -> 7685 or 7686.
    assert_eq!(pulses[0], (0.1f64.to_degrees() * 1341.380023).round() as i64);
    let back = chain.from_pulses(&pulses);
    for i in 0..6 {
        let half_pulse = (0.5 / chain.pulses_per_deg[i]).to_radians();
        assert!((back[i] - q[i]).abs() <= half_pulse + 1e-15);
    }
}

#[test]
fn positioner_alignment_matches_the_published_closed_form() {
    // REFERENCE.md §4, for the D500B with an identity base rotation: q1 = atan2(|a_xy|, a_z),
    // q2 = atan2(a_y, a_x), and the second solution (-q1, q2 + π). The reference cell's base
    // is tilted (the testbed's calibration): level it for the published form.
    let mut config = CellConfig::reference();
    config.robots.get_mut("s1").unwrap().world_from_base.rotation_wxyz = [1.0, 0.0, 0.0, 0.0];
    let c = CellKinematics::from_config(&config).unwrap();
    let mut rng = SmallRng::seed_from_u64(11);
    for _ in 0..500 {
        let a: Vector3<f64> = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.05..1.0),
        )
        .normalize();
        let q1 = a.x.hypot(a.y).atan2(a.z);
        let q2 = a.y.atan2(a.x);
        let sols = c.positioner.align(&a).expect("not singular");
        let wrap = |x: f64| {
            (x + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        };
        let matches = |s: &[f64; 2], t1: f64, t2: f64| {
            (s[0] - t1).abs() < 1e-9 && wrap(s[1] - t2).abs() < 1e-9
        };
        assert!(sols.iter().any(|s| matches(s, q1, q2)), "{sols:?} vs ({q1}, {q2})");
        assert!(sols.iter().any(|s| matches(s, -q1, q2 + std::f64::consts::PI)));
        for s in &sols {
            let up = c.positioner.world_direction(s, &a);
            assert!((up - Vector3::z()).norm() < 1e-9);
        }
    }
    // On the turntable axis the turntable angle is free.
    assert!(c.positioner.align(&Vector3::z()).is_none());
    // With the testbed's tilted base every solution still turns the direction onto world +z,
    // and the plate normal needs the base's 14.67 deg of tilt back, at any turntable angle.
    let tilted = cell();
    let mut aligned = 0;
    for _ in 0..300 {
        let a: Vector3<f64> = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(0.05..1.0),
        )
        .normalize();
        if let Some(sols) = tilted.positioner.align(&a) {
            aligned += 1;
            for s in &sols {
                let up = tilted.positioner.world_direction(s, &a);
                assert!((up - Vector3::z()).norm() < 1e-9, "{s:?}: {up}");
            }
        }
    }
    assert!(aligned > 290, "{aligned}");
    let q1 = tilted.positioner.best_tilt(&Vector3::z(), 0.7);
    assert!((q1.abs().to_degrees() - 14.67).abs() < 0.01, "{}", q1.to_degrees());
    // Not exactly: the calibrated base also rolls 0.003 deg about the tilt axis's normal
    // (R[2][1] = -0.000047), which the tilt cannot take back.
    let up = tilted.positioner.world_direction(&[q1, 0.7], &Vector3::z());
    assert!((up - Vector3::z()).norm() < 1e-4, "{up}");
    assert!(tilted.positioner.axis_angle(&Vector3::z()) < 1e-12);
}

#[test]
fn every_configured_rotation_is_read_as_the_matrix_given() {
    use waam_pipeline::kin::chain::{rotation_of, transform_iso};
    // Each tool frame of the reference cell: the isometry's rotation reproduces the matrix
    // of cell.toml within its three published decimals, and maps the tool's z axis onto the
    // matrix's third column (for the torch: 22 degrees from the flange's z, a half turn
    // about an axis 11 degrees from z, which an iteration from the identity never leaves).
    let cfg = CellConfig::reference();
    for (name, tool) in &cfg.tools {
        let r = tool.flange_from_tcp.rotation;
        let iso = transform_iso(&tool.flange_from_tcp);
        let m = iso.rotation.to_rotation_matrix();
        for (i, row) in r.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!(
                    (m[(i, j)] - v).abs() < 1e-3,
                    "tools.{name}: R[{i}][{j}] {} vs {v}",
                    m[(i, j)]
                );
            }
        }
        let z = iso.rotation * Vector3::z();
        let col = Vector3::new(r[0][2], r[1][2], r[2][2]);
        assert!((z - col).norm() < 1e-3, "tools.{name}: z -> {z} vs {col}");
        let t = iso.translation.vector;
        assert_eq!([t.x, t.y, t.z], tool.flange_from_tcp.translation_mm, "tools.{name}");
    }
    let torch = transform_iso(&cfg.tools["torch"].flange_from_tcp);
    let tilt = (torch.rotation * Vector3::z()).angle(&Vector3::z()).to_degrees();
    assert!((tilt - 22.0).abs() < 0.1, "the torch's bend {tilt} deg");
    // Exact rotations round-trip to 1e-12: half turns about tilted axes, and small ones.
    let mut rng = SmallRng::seed_from_u64(11);
    for k in 0..200 {
        let axis = nalgebra::Unit::new_normalize(Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ));
        let angle = if k % 2 == 0 { std::f64::consts::PI } else { rng.random_range(-3.1..3.1) };
        let q = nalgebra::UnitQuaternion::from_axis_angle(&axis, angle);
        let back = rotation_of(q.to_rotation_matrix().matrix());
        assert!(back.angle_to(&q) < 1e-12, "{axis:?} {angle}: off by {}", back.angle_to(&q));
    }
}
