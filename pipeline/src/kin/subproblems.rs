//! The canonical geometric subproblems of inverse kinematics (Paden-Kahan, in the form of
//! Elias and Wen's IK-Geo). `rot(k, θ)` is the rotation by θ about the unit axis k.
//!
//! Each solver returns the exact solutions when they exist. Where the problem is degenerate
//! (infinitely many solutions: the vectors lie on the axis), it returns `Degenerate` and the
//! caller picks one (inverse kinematics holds the previous joint value there).

use nalgebra::{Matrix3, Rotation3, Unit};

use crate::vec3::Vec3;

/// Below this norm a vector's component perpendicular to an axis counts as zero.
const DEGENERATE: f64 = 1e-12;

/// The rotation by `angle` (rad) about the unit axis `k`.
#[inline]
pub fn rot(k: &Vec3, angle: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&Unit::new_unchecked(*k), angle).into_inner()
}

/// Solutions of a subproblem with up to two answers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Solutions {
    /// No exact solution; the value is the least-squares angle (for a caller that accepts
    /// an approximate answer within its own tolerance) and the residual of the equation.
    None {
        best: f64,
        residual: f64,
    },
    One(f64),
    Two(f64, f64),
    /// Any angle solves it.
    Degenerate,
}

/// Subproblem 1: θ with `rot(k, θ) p = q` (least squares when |p⊥| ≠ |q⊥|). `None` when
/// `p` lies on the axis (any θ works).
#[inline]
pub fn sp1(k: &Vec3, p: &Vec3, q: &Vec3) -> Option<f64> {
    let kp = k.cross(p);
    // p⊥ = p - (k·p)k; k × p = k × p⊥ and q·p⊥, q·(k × p) give the angle.
    let pp = p - k * k.dot(p);
    if pp.norm() < DEGENERATE {
        return None;
    }
    Some(kp.dot(q).atan2(pp.dot(q)))
}

/// Subproblem 3: θ with `|rot(k, θ) p - q| = d`.
#[inline]
pub fn sp3(k: &Vec3, p: &Vec3, q: &Vec3, d: f64) -> Solutions {
    let pp = p - k * k.dot(p);
    let qp = q - k * k.dot(q);
    let dk = k.dot(p) - k.dot(q);
    let np = pp.norm();
    let nq = qp.norm();
    if np < DEGENERATE || nq < DEGENERATE {
        return Solutions::Degenerate;
    }
    // |rot p - q|² = |p⊥|² + |q⊥|² + dk² - 2 (rot p⊥)·q⊥, and (rot p⊥)·q⊥ = |p⊥||q⊥| cos(θ - θ0).
    let theta0 = k.cross(&pp).dot(&qp).atan2(pp.dot(&qp));
    let c = (np * np + nq * nq + dk * dk - d * d) / (2.0 * np * nq);
    two_from_cos(theta0, c, 2.0 * np * nq)
}

/// Subproblem 4: θ with `hᵀ rot(k, θ) p = d`.
#[inline]
pub fn sp4(h: &Vec3, k: &Vec3, p: &Vec3, d: f64) -> Solutions {
    // rot p = (k·p)k + cos θ p⊥ + sin θ (k × p⊥).
    let kp = k.dot(p);
    let pp = p - k * kp;
    let a = h.dot(&pp);
    let b = h.dot(&k.cross(&pp));
    let r = a.hypot(b);
    if r < DEGENERATE {
        return Solutions::Degenerate;
    }
    let c = (d - kp * h.dot(k)) / r;
    two_from_cos(b.atan2(a), c, r)
}

/// θ = θ0 ± acos(c), with `scale` converting the cosine error into the equation's units.
#[inline]
fn two_from_cos(theta0: f64, c: f64, scale: f64) -> Solutions {
    if !(-1.0..=1.0).contains(&c) {
        let clamped = c.clamp(-1.0, 1.0);
        return Solutions::None {
            best: theta0 + clamped.acos(),
            residual: (c - clamped).abs() * scale,
        };
    }
    let half = c.acos();
    if half == 0.0 { Solutions::One(theta0) } else { Solutions::Two(theta0 + half, theta0 - half) }
}

/// Subproblem 2: (θ1, θ2) with `rot(k1, θ1) rot(k2, θ2) p = q` (|p| = |q|). Up to two
/// solution pairs; `Degenerate` when `p` lies on `k2` (θ2 is free).
pub fn sp2(k1: &Vec3, k2: &Vec3, p: &Vec3, q: &Vec3) -> Result<Vec<(f64, f64)>, Solutions> {
    // k1ᵀ rot(k2, θ2) p = k1ᵀ q (rot(k1, ·) keeps the k1 component), then θ1 by subproblem 1.
    let theta2s = match sp4(k1, k2, p, k1.dot(q)) {
        Solutions::One(t) => vec![t],
        Solutions::Two(a, b) => vec![a, b],
        other => return Err(other),
    };
    let mut out = Vec::with_capacity(2);
    for t2 in theta2s {
        let v = rot(k2, t2) * p;
        match sp1(k1, &v, q) {
            Some(t1) => out.push((t1, t2)),
            // v on k1 means q on k1 too: θ1 is free, 0 is as good as any.
            None => out.push((0.0, t2)),
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::vec3::v3;

    fn unit(x: f64, y: f64, z: f64) -> Vec3 {
        v3(x, y, z).normalize()
    }

    #[test]
    fn sp1_recovers_the_angle() {
        let k = unit(0.3, -0.2, 0.9);
        let p = v3(1.0, 2.0, -0.5);
        for &t in &[-3.0, -1.0, 0.0, 0.4, 2.9] {
            let q = rot(&k, t) * p;
            assert!((sp1(&k, &p, &q).unwrap() - t).abs() < 1e-12);
        }
        assert_eq!(sp1(&k, &(k * 2.0), &v3(1.0, 0.0, 0.0)), None);
    }

    #[test]
    fn sp3_and_sp4_solutions_satisfy_their_equations() {
        let k = unit(0.1, 0.7, -0.2);
        let p = v3(0.5, -1.0, 2.0);
        let q = v3(-1.0, 0.3, 0.8);
        let d = (rot(&k, 1.1) * p - q).norm();
        let Solutions::Two(a, b) = sp3(&k, &p, &q, d) else { panic!("two solutions expected") };
        for t in [a, b] {
            assert!(((rot(&k, t) * p - q).norm() - d).abs() < 1e-12);
        }
        let h = unit(0.4, 0.4, 0.1);
        let d4 = h.dot(&(rot(&k, -0.7) * p));
        let Solutions::Two(a, b) = sp4(&h, &k, &p, d4) else { panic!("two solutions expected") };
        for t in [a, b] {
            assert!((h.dot(&(rot(&k, t) * p)) - d4).abs() < 1e-12);
        }
        assert!(matches!(sp4(&h, &k, &p, 100.0), Solutions::None { .. }));
    }

    #[test]
    fn sp2_solutions_satisfy_the_equation() {
        let k1 = v3(0.0, -1.0, 0.0);
        let k2 = v3(0.0, 0.0, -1.0);
        let p = unit(0.3, 0.2, 0.8);
        let q = rot(&k1, 0.6) * rot(&k2, -2.0) * p;
        let sols = sp2(&k1, &k2, &p, &q).unwrap();
        assert_eq!(sols.len(), 2);
        for (t1, t2) in sols {
            assert!((rot(&k1, t1) * rot(&k2, t2) * p - q).norm() < 1e-12);
        }
    }
}
