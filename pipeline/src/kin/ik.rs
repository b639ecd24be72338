//! Closed-form inverse kinematics of 6-dof arms with a spherical wrist and two parallel
//! shoulder axes (IK-Geo's "spherical two-parallel" family: the MA2010 and MA1440).
//!
//! Why our own and not the `ik-geo` crate: ik-geo 0.1 pulls nalgebra 0.32 (a second copy
//! beside our 0.35) and nlopt, a C library built with cmake, for its numerical solvers; the
//! closed-form case we need is ~100 lines of the same subproblems.
//!
//! With `h2 ∥ h3`, `P4 ∥ h4` and `P5 ∥ h6` (axes 4, 5, 6 meet at the wrist centre):
//! `p = P0 + R01 P1 + R02 P2 + R03 (P3 + P4) + R06 (P5 + P6)`. The wrist centre
//! `w = p - P0 - R06 (P5 + P6)` fixes q1 (subproblem 4: w's component along the rotated h2 is
//! constant), q3 (subproblem 3: the elbow distance) and q2 (subproblem 1); the wrist
//! rotation `R36 = rot(h4,q4) rot(h5,q5) rot(h6,q6)` gives q5 (subproblem 4), q4 and q6
//! (subproblem 1). That is up to 8 branches, and more where a joint's range exceeds 2π
//! (q6 of both arms: ±210°), which are added as the 2π-shifted copies within the limits.

use nalgebra::Matrix3;

use super::chain::{Chain, Iso};
use super::subproblems::{Solutions, rot, sp1, sp3, sp4};
use crate::error::{Error, Result};
use crate::vec3::{Vec3, v3};

/// Accepted residual of a "no exact solution" subproblem (mm for positions, cosine for the
/// wrist): targets on the boundary of the workspace still solve.
const TOLERANCE: f64 = 1e-9;
const PARALLEL: f64 = 1e-9;

/// A calibrated chain departs from the structure by a fraction of a degree and a few tenths
/// of a mm: up to these (sine of the angle between h2 and h3; wrist offsets in mm), the closed
/// form solves the nearest structured chain and Newton's method on the true chain finishes.
const NEAR_PARALLEL: f64 = 0.05;
const NEAR_WRIST_MM: f64 = 10.0;

/// Newton's method stops here (mm at the flange, rad of orientation).
const NEWTON_MM: f64 = 1e-9;
const NEWTON_RAD: f64 = 1e-12;
const NEWTON_STEPS: usize = 30;

/// A joint vector of a 6-dof arm (rad).
pub type Joints6 = [f64; 6];

/// The inverse kinematics of one arm (precomputed from its chain).
#[derive(Debug, Clone)]
pub struct ArmIk {
    h: [Vec3; 6],
    p0: Vec3,
    p1: Vec3,
    p2: Vec3,
    /// P3 + P4: joint 3 to the wrist centre.
    d3: Vec3,
    /// P5 + P6: the wrist centre to the flange.
    d6: Vec3,
    /// h2 · (P1 + P2 + d3).
    delta: f64,
    flange_rotation_t: Matrix3<f64>,
    lower: [f64; 6],
    upper: [f64; 6],
    /// The true chain when it is only near the structure (a calibrated one): every closed-form
    /// branch is refined on it.
    exact: Option<Box<Chain>>,
}

impl ArmIk {
    /// Checks the chain's structure and precomputes the solver.
    pub fn new(chain: &Chain) -> Result<Self> {
        let bad = |why: String| Error::config(format!("robots.{}", chain.name), why);
        if chain.dof() != 6 {
            return Err(bad(format!("closed-form IK needs 6 joints, found {}", chain.dof())));
        }
        let mut h: [Vec3; 6] = std::array::from_fn(|i| chain.h[i]);
        let mut p = chain.p.clone();
        let structured = h[1].cross(&h[2]).norm() <= PARALLEL
            && p[4].cross(&h[3]).norm() <= PARALLEL * p[4].norm().max(1.0)
            && p[5].cross(&h[5]).norm() <= PARALLEL * p[5].norm().max(1.0);
        let mut exact = None;
        if !structured {
            if h[1].cross(&h[2]).norm() > NEAR_PARALLEL {
                return Err(bad("closed-form IK needs joints 2 and 3 parallel".into()));
            }
            if p[4].cross(&h[3]).norm() > NEAR_WRIST_MM || p[5].cross(&h[5]).norm() > NEAR_WRIST_MM
            {
                return Err(bad(
                    "closed-form IK needs a spherical wrist (P4 along h4, P5 along h6)".into(),
                ));
            }
            // The nearest structured chain: h3 along h2, the wrist offsets along their axes.
            h[2] = h[1] * h[1].dot(&h[2]).signum();
            p[4] = h[3] * h[3].dot(&p[4]);
            p[5] = h[5] * h[5].dot(&p[5]);
            exact = Some(Box::new(chain.clone()));
        }
        let d3 = p[3] + p[4];
        Ok(ArmIk {
            h,
            p0: p[0],
            p1: p[1],
            p2: p[2],
            d3,
            d6: p[5] + p[6],
            delta: h[1].dot(&(p[1] + p[2] + d3)),
            flange_rotation_t: chain.flange_rotation.transpose(),
            lower: std::array::from_fn(|i| chain.lower_rad[i]),
            upper: std::array::from_fn(|i| chain.upper_rad[i]),
            exact,
        })
    }

    /// Whether solutions are refined on a chain near the structure (a calibrated one).
    pub fn refines(&self) -> bool {
        self.exact.is_some()
    }

    /// A closed-form branch `q`, refined on the true chain when it is not the structured one
    /// (`None`: Newton's method did not converge there).
    fn refined(&self, base_from_flange: &Iso, q: Joints6) -> Option<Joints6> {
        let Some(chain) = &self.exact else { return Some(q) };
        let mut q = q;
        for _ in 0..NEWTON_STEPS {
            let f = chain.fk(&q);
            let dp = base_from_flange.translation.vector - f.translation.vector;
            let dw = (base_from_flange.rotation * f.rotation.inverse()).scaled_axis();
            if dp.norm() <= NEWTON_MM && dw.norm() <= NEWTON_RAD {
                return Some(q);
            }
            let j = chain.jacobian(&q, &Vec3::zeros());
            let e = nalgebra::DVector::from_column_slice(&[dw.x, dw.y, dw.z, dp.x, dp.y, dp.z]);
            let step = j.lu().solve(&e)?;
            for (qi, d) in q.iter_mut().zip(step.iter()) {
                *qi += d;
            }
        }
        let f = chain.fk(&q);
        let close = (base_from_flange.translation.vector - f.translation.vector).norm() <= 1e-6
            && (base_from_flange.rotation * f.rotation.inverse()).angle() <= 1e-9;
        close.then_some(q)
    }

    /// Every joint vector within the limits that puts the flange at `base_from_flange`;
    /// `hint` supplies the values of joints left free by a singularity (q1 with the wrist on
    /// the base axis, q4 with the wrist straight).
    pub fn solve(&self, base_from_flange: &Iso, hint: &Joints6, out: &mut Vec<Joints6>) {
        out.clear();
        let r06 =
            base_from_flange.rotation.to_rotation_matrix().into_inner() * self.flange_rotation_t;
        let p = base_from_flange.translation.vector;
        let h = &self.h;
        let w = p - self.p0 - r06 * self.d6;

        // -q1: h2ᵀ rot(h1, -q1) w = δ.
        let (q1s, n1) = match sp4(&h[1], &h[0], &w, self.delta) {
            Solutions::Degenerate => ([-hint[0], 0.0], 1),
            s => angles(s, TOLERANCE),
        };
        for &minus_q1 in &q1s[..n1] {
            let q1 = -minus_q1;
            let r01 = rot(&h[0], q1);
            let u = r01.transpose() * w - self.p1;
            // |P2 + rot(h3, q3) d3| = |u|.
            let (q3s, n3) = match sp3(&h[2], &self.d3, &(-self.p2), u.norm()) {
                Solutions::Degenerate => ([hint[2], 0.0], 1),
                s => angles(s, TOLERANCE),
            };
            for &q3 in &q3s[..n3] {
                let v = self.p2 + rot(&h[2], q3) * self.d3;
                let Some(q2) = sp1(&h[1], &v, &u) else { continue };
                let r03 = r01 * rot(&h[1], q2) * rot(&h[2], q3);
                let r36 = r03.transpose() * r06;
                let target6 = r36 * h[5];
                // q5: h4ᵀ rot(h5, q5) h6 = h4ᵀ R36 h6.
                let (q5s, n5) = match sp4(&h[3], &h[4], &h[5], h[3].dot(&target6)) {
                    Solutions::Degenerate => ([hint[4], 0.0], 1),
                    s => angles(s, TOLERANCE),
                };
                for &q5 in &q5s[..n5] {
                    let r5 = rot(&h[4], q5);
                    let q4 = sp1(&h[3], &(r5 * h[5]), &target6).unwrap_or(hint[3]);
                    let m = (rot(&h[3], q4) * r5).transpose() * r36;
                    let x = any_perpendicular(&h[5]);
                    let Some(q6) = sp1(&h[5], &x, &(m * x)) else { continue };
                    if let Some(q) = self.refined(base_from_flange, [q1, q2, q3, q4, q5, q6]) {
                        self.push_in_limits(q, out);
                    }
                }
            }
        }
    }

    /// The solution nearest `previous` (largest joint step smallest), if any is reachable.
    pub fn nearest(
        &self,
        base_from_flange: &Iso,
        previous: &Joints6,
        scratch: &mut Vec<Joints6>,
    ) -> Option<Joints6> {
        self.solve(base_from_flange, previous, scratch);
        scratch
            .iter()
            .copied()
            .min_by(|a, b| distance(a, previous).total_cmp(&distance(b, previous)))
    }

    /// Adds `q` with each joint wrapped by multiples of 2π into its limits (every copy that
    /// fits, for joints whose range exceeds 2π).
    fn push_in_limits(&self, q: Joints6, out: &mut Vec<Joints6>) {
        let tau = std::f64::consts::TAU;
        let mut options: [[f64; 3]; 6] = [[f64::NAN; 3]; 6];
        let mut counts = [0usize; 6];
        for i in 0..6 {
            // Normalise into (-π, π], then try -2π, 0, +2π.
            let base = q[i] - tau * (q[i] / tau).round();
            for k in [-1.0, 0.0, 1.0] {
                let v = base + k * tau;
                if v >= self.lower[i] && v <= self.upper[i] && counts[i] < 3 {
                    options[i][counts[i]] = v;
                    counts[i] += 1;
                }
            }
            if counts[i] == 0 {
                return;
            }
        }
        let mut idx = [0usize; 6];
        loop {
            out.push(std::array::from_fn(|i| options[i][idx[i]]));
            let mut j = 0;
            loop {
                idx[j] += 1;
                if idx[j] < counts[j] {
                    break;
                }
                idx[j] = 0;
                j += 1;
                if j == 6 {
                    return;
                }
            }
        }
    }
}

/// The largest joint difference (rad).
pub fn distance(a: &Joints6, b: &Joints6) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The angles of a subproblem's solutions (up to two, without allocating).
#[inline]
fn angles(s: Solutions, tolerance: f64) -> ([f64; 2], usize) {
    match s {
        Solutions::One(t) => ([t, 0.0], 1),
        Solutions::Two(a, b) => ([a, b], 2),
        Solutions::None { best, residual } if residual <= tolerance => ([best, 0.0], 1),
        Solutions::None { .. } | Solutions::Degenerate => ([0.0; 2], 0),
    }
}

fn any_perpendicular(k: &Vec3) -> Vec3 {
    let trial = if k.x.abs() < 0.9 { v3(1.0, 0.0, 0.0) } else { v3(0.0, 1.0, 0.0) };
    (trial - k * k.dot(&trial)).normalize()
}
