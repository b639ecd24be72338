//! The place stage: the part's pose on the positioner plate.

use nalgebra::{Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::kin::Iso;
use crate::slice::Layer;
use crate::vec3::Vec3;

/// `[place]`: where the part sits on the plate. By default centred (the layer-0 footprint's
/// bounding-box centre on the turntable axis) with layer 0 on the plate surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlacementConfig {
    /// Centre the layer-0 footprint on the turntable axis.
    pub centre: bool,
    /// Extra offset of the part in the plate frame (mm), after centring.
    pub offset_mm: [f64; 3],
    /// Rotation of the part about the plate normal (rad), applied before the offset.
    pub yaw_rad: f64,
}

impl Default for PlacementConfig {
    fn default() -> Self {
        PlacementConfig { centre: true, offset_mm: [0.0; 3], yaw_rad: 0.0 }
    }
}

/// The part's pose on the plate and what it was derived from.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    pub plate_from_part: Iso,
    /// The layer-0 footprint's bounding-box centre (part frame, mm) and lowest z.
    pub footprint_centre_mm: Vec3,
}

/// Places the part described by its slices (layer 0 is the footprint on the plate).
pub fn place(layers: &[Layer], cfg: &PlacementConfig) -> Placement {
    let mut lo = Vec3::repeat(f64::INFINITY);
    let mut hi = Vec3::repeat(f64::NEG_INFINITY);
    if let Some(layer0) = layers.first() {
        for p in layer0.segments.iter().flat_map(|s| s.points.iter()) {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
    }
    if !lo.x.is_finite() {
        lo = Vec3::zeros();
        hi = Vec3::zeros();
    }
    let centre = Vec3::new((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0, lo.z);
    let shift = if cfg.centre { -centre } else { Vec3::new(0.0, 0.0, -lo.z) };
    let yaw = UnitQuaternion::from_axis_angle(&Vec3::z_axis(), cfg.yaw_rad);
    let offset = Vec3::from(cfg.offset_mm);
    // plate_from_part = T(offset) · Rz(yaw) · T(shift)
    let plate_from_part = Translation3::from(offset) * yaw * Translation3::from(shift);
    Placement { plate_from_part, footprint_centre_mm: centre }
}
