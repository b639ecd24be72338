//! A serial chain in product-of-exponentials form (REFERENCE.md §2): joint axes `h` (unit
//! vectors in the base frame at the zero pose) and link vectors `P0..Pn`. Forward kinematics
//! is `R_0n = rot(h1, q1) ... rot(hn, qn)`, `p = P0 + R_01 P1 + ... + R_0n Pn`; the flange's
//! orientation is `R_0n · R_flange`.

use nalgebra::{DMatrix, Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion};
use waam_schemas::config::{Pose, RobotConfig, Transform};

use super::subproblems::rot;
use crate::error::{Error, Result};
use crate::vec3::{Vec3, v3};

/// A rigid transform `a_from_b` (mm).
pub type Iso = Isometry3<f64>;

/// One robot arm or positioner of the cell.
#[derive(Debug, Clone)]
pub struct Chain {
    /// Name in `cell.toml` (`r1`, `r2`, `s1`).
    pub name: String,
    pub h: Vec<Vec3>,
    pub p: Vec<Vec3>,
    pub lower_rad: Vec<f64>,
    pub upper_rad: Vec<f64>,
    pub velocity_rad_per_s: Vec<f64>,
    pub pulses_per_deg: Vec<f64>,
    /// Orientation of the flange relative to the last joint frame.
    pub flange_rotation: Matrix3<f64>,
    pub world_from_base: Iso,
}

/// The frames of a chain at one joint vector: what FK and the Jacobian share.
#[derive(Debug, Clone)]
pub struct Frames {
    /// `axis[i]`: joint i's axis in the base frame.
    pub axis: Vec<Vec3>,
    /// `origin[i]`: a point on joint i's axis in the base frame.
    pub origin: Vec<Vec3>,
    pub base_from_flange: Iso,
}

impl Chain {
    /// Builds the chain of `[robots.<name>]` (validated by the config loader).
    pub fn from_config(name: &str, config: &RobotConfig) -> Result<Self> {
        let n = config.dof;
        let field = |f: &str| format!("robots.{name}.{f}");
        if config.h.len() != n || config.p_mm.len() != n + 1 {
            return Err(Error::config(
                field("h"),
                format!(
                    "{} axes and {} link vectors for dof {n}",
                    config.h.len(),
                    config.p_mm.len()
                ),
            ));
        }
        let h: Vec<Vec3> = config.h.iter().map(|a| v3(a[0], a[1], a[2])).collect();
        for (i, axis) in h.iter().enumerate() {
            if (axis.norm() - 1.0).abs() > 1e-6 {
                return Err(Error::config(
                    field("h"),
                    format!("axis {} is not a unit vector: {axis:?}", i + 1),
                ));
            }
        }
        let flange_rotation = match config.flange_rotation_wxyz {
            Some(q) => quat_matrix(q),
            None => Matrix3::identity(),
        };
        Ok(Chain {
            name: name.to_string(),
            h: h.iter().map(|a| a.normalize()).collect(),
            p: config.p_mm.iter().map(|a| v3(a[0], a[1], a[2])).collect(),
            lower_rad: config.lower_limits_rad.clone(),
            upper_rad: config.upper_limits_rad.clone(),
            velocity_rad_per_s: config.velocity_limits_rad_per_s.clone(),
            pulses_per_deg: config.pulses_per_deg.clone(),
            flange_rotation,
            world_from_base: pose_iso(&config.world_from_base),
        })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.h.len()
    }

    /// The flange pose in the base frame.
    pub fn fk(&self, q: &[f64]) -> Iso {
        let mut r = Matrix3::identity();
        let mut p = self.p[0];
        for ((h, qi), link) in self.h.iter().zip(q).zip(&self.p[1..]) {
            r *= rot(h, *qi);
            p += r * link;
        }
        iso(&(r * self.flange_rotation), &p)
    }

    /// Joint axes, points on them and the flange pose.
    pub fn frames(&self, q: &[f64]) -> Frames {
        let n = self.dof();
        let mut r = Matrix3::identity();
        let mut p = self.p[0];
        let mut axis = Vec::with_capacity(n);
        let mut origin = Vec::with_capacity(n);
        for ((h, qi), link) in self.h.iter().zip(q).zip(&self.p[1..]) {
            axis.push(r * h);
            origin.push(p);
            r *= rot(h, *qi);
            p += r * link;
        }
        Frames { axis, origin, base_from_flange: iso(&(r * self.flange_rotation), &p) }
    }

    /// The geometric Jacobian of a point fixed to the last link, in the base frame: rows 0..3
    /// angular velocity, rows 3..6 the point's linear velocity (mm/s per rad/s); column i is
    /// joint i. `point_in_flange` is the point in the flange frame (zero for the flange).
    pub fn jacobian(&self, q: &[f64], point_in_flange: &Vec3) -> DMatrix<f64> {
        let f = self.frames(q);
        let tip = f.base_from_flange * nalgebra::Point3::from(*point_in_flange);
        let mut j = DMatrix::zeros(6, self.dof());
        for i in 0..self.dof() {
            let w = f.axis[i];
            let v = w.cross(&(tip.coords - f.origin[i]));
            for r in 0..3 {
                j[(r, i)] = w[r];
                j[(r + 3, i)] = v[r];
            }
        }
        j
    }

    /// The first joint outside its limits (index, value), if any.
    pub fn limit_violation(&self, q: &[f64]) -> Option<(usize, f64)> {
        q.iter()
            .enumerate()
            .find(|&(i, &v)| !(self.lower_rad[i]..=self.upper_rad[i]).contains(&v))
            .map(|(i, &v)| (i, v))
    }

    /// Controller encoder pulses: round(deg x pulses per degree).
    pub fn to_pulses(&self, q: &[f64]) -> Vec<i64> {
        q.iter()
            .zip(&self.pulses_per_deg)
            .map(|(r, ppd)| (r.to_degrees() * ppd).round() as i64)
            .collect()
    }

    /// Joint values (rad) of controller pulses.
    pub fn from_pulses(&self, pulses: &[i64]) -> Vec<f64> {
        pulses
            .iter()
            .zip(&self.pulses_per_deg)
            .map(|(&n, ppd)| (n as f64 / ppd).to_radians())
            .collect()
    }
}

/// An isometry from a rotation matrix (orthonormal) and a translation.
pub fn iso(r: &Matrix3<f64>, p: &Vec3) -> Iso {
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    Isometry3::from_parts(Translation3::from(*p), rot)
}

/// The rotation matrix of a (w, x, y, z) quaternion (normalised first).
pub fn quat_matrix(q: [f64; 4]) -> Matrix3<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
        .to_rotation_matrix()
        .into_inner()
}

/// A config pose as an isometry.
pub fn pose_iso(pose: &Pose) -> Iso {
    let t = pose.translation_mm;
    let q = pose.rotation_wxyz;
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
    )
}

/// An isometry as a config pose.
pub fn iso_pose(iso: &Iso) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose { translation_mm: [t.x, t.y, t.z], rotation_wxyz: [q.w, q.i, q.j, q.k] }
}

/// A config transform (rotation matrix by rows) as an isometry; the rotation is
/// re-orthonormalised (published tool data carries three decimals): [`rotation_of`].
pub fn transform_iso(t: &Transform) -> Iso {
    let r = Matrix3::from_fn(|i, j| t.rotation[i][j]);
    let rot = rotation_of(&r);
    Isometry3::from_parts(
        Translation3::new(t.translation_mm[0], t.translation_mm[1], t.translation_mm[2]),
        rot,
    )
}

/// The rotation nearest to `m` (exactly `m` when it is one), as a unit quaternion: the
/// orthogonal factor of its polar decomposition (by SVD, with the determinant kept +1),
/// converted in closed form. Not nalgebra's `UnitQuaternion::from_matrix`: that iterates from
/// the identity and never moves for a half turn, which read the testbed torch's rotation
/// (a half turn about an axis 11 degrees from z) as the identity.
pub fn rotation_of(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = m.svd(true, true);
    let r = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let mut d = Matrix3::identity();
            if (u * v_t).determinant() < 0.0 {
                d[(2, 2)] = -1.0;
            }
            u * d * v_t
        }
        _ => *m,
    };
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
}
