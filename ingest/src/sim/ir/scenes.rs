//! Scenes for the renderer's tests and its benchmark (`cargo bench -p waam-ingest --bench
//! ir`): not used by the virtual cell.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::Iso;
use waam_pipeline::vec3::Vec3;

use super::{IrScene, ScenePose};
use crate::sim::deposition::Bead;

/// A cup-like wall: `layers` rings of radius 40 mm, 1.6 mm apart, laid as 1 mm elements
/// at 8 mm/s (each ring about 31 s), the last laid element at `t_end_s`. Widths wander
/// smoothly around 5 mm, as the deposition's do. A scene for the renderer's tests and its
/// benchmark (`cargo bench -p waam-ingest --bench ir`).
pub fn ring_wall(layers: u32, t_end_s: f64) -> Vec<Bead> {
    let mut rng = SmallRng::seed_from_u64(11);
    let n = (2.0 * std::f64::consts::PI * 40.0).round() as usize;
    let dt = 1.0 / 8.0;
    let total = layers as usize * n;
    let mut w: f64 = 5.0;
    let mut beads = Vec::with_capacity(total);
    for l in 0..layers {
        let z = 1.6 * (l as f64 + 1.0);
        let at = |k: usize| {
            let a = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            Vec3::new(40.0 * a.cos(), 40.0 * a.sin(), z)
        };
        for k in 0..n {
            w = (w + rng.random_range(-0.03..0.03)).clamp(4.5, 5.5);
            let i = beads.len();
            beads.push(Bead {
                layer: l,
                start: at(k),
                end: at(k + 1),
                height_mm: 1.6,
                width_mm: w,
                t_s: t_end_s - (total - 1 - i) as f64 * dt,
                up: Vec3::z(),
            });
        }
    }
    beads
}

/// The camera `distance_mm` from the axis of a [`ring_wall`], level with `z_mm` and looking
/// at it along +x, the torch's tip at the last element with the arc on.
pub fn wall_view(beads: &[Bead], t_s: f64, z_mm: f64, distance_mm: f64) -> IrScene<'_> {
    // Camera z = world x, camera x = world -y, camera y = world -z (image down = world down).
    let r = nalgebra::Matrix3::from_columns(&[-Vec3::y(), -Vec3::z(), Vec3::x()]);
    let rotation = nalgebra::UnitQuaternion::from_rotation_matrix(
        &nalgebra::Rotation3::from_matrix_unchecked(r),
    );
    let pose = ScenePose {
        world_from_camera: Iso::from_parts(
            nalgebra::Translation3::new(-distance_mm, 0.0, z_mm),
            rotation,
        ),
        world_from_part: Iso::identity(),
        tip: beads.last().map_or(Vec3::zeros(), |b| b.end),
        wire_axis: Vec3::z(),
        stickout_mm: 15.0,
        arc_on: true,
        t_s,
        excess_temperature_k: 80.0,
    };
    IrScene { pose, beads }
}
