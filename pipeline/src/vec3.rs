//! The vector type of the pipeline (nalgebra's, in mm unless named otherwise).

/// A point or direction in 3-D.
pub type Vec3 = nalgebra::Vector3<f64>;

/// Shorthand constructor.
pub fn v3(x: f64, y: f64, z: f64) -> Vec3 {
    Vec3::new(x, y, z)
}
