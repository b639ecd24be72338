//! Rows written by the planning stages (`/plan/*`). Plan events have no device time: their
//! `t_ns` is 0 and the message log time is the layer index, so messages read back in layer
//! order and `waam log cat --from/--to` selects layers.

use serde::{Deserialize, Serialize};

use crate::rows::serde_row;
use crate::topics;

/// `/plan/slices`: one point of a dense non-planar layer, in the part frame (mm). A message
/// holds one layer; its points are ordered by segment, then along the path.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SlicePoint {
    pub t_ns: i64,
    /// Layer index from 0 (layer 0 lies on the plate).
    pub layer: u32,
    /// Segment within the layer, from 0 (a layer splits where the surface has holes).
    pub segment: u32,
    /// Point index along the segment, from 0.
    pub index: u32,
    /// The segment is a closed loop: its last point connects back to its first.
    pub closed: bool,
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    /// Outward unit surface normal.
    pub nx: f64,
    pub ny: f64,
    pub nz: f64,
    /// Unit path tangent (direction of travel).
    pub tx: f64,
    pub ty: f64,
    pub tz: f64,
    /// Unit increment direction a = t x n: where the next layer lies.
    pub ax: f64,
    pub ay: f64,
    pub az: f64,
    /// Distance from layer 0 along the increment directions: layer index x h (mm).
    pub height_mm: f64,
}
serde_row!(SlicePoint, topics::PLAN_SLICES);
