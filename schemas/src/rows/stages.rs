//! Rows the analysis stages write: the tracker (`/track/*`, live during a print and on
//! replay) and the evaluator (`/metrology/*`). Their inputs are in the session log; these
//! rows can always be derived again from them (`waam replay`).

use serde::{Deserialize, Serialize};

use crate::rows::serde_row;
use crate::topics;

/// `/track/frame`: what the tracker found in one IR frame.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackFrame {
    /// The frame's time.
    pub t_ns: i64,
    pub frame_seq: u32,
    pub layer: u32,
    /// The torch template matched (normalised cross-correlation above the threshold).
    pub torch_found: bool,
    /// The contact tip (the torch's bottom centre) in the image (px) and the match score.
    pub torch_u_px: f64,
    pub torch_v_px: f64,
    pub torch_ncc: f64,
    /// The flame/pool blob: found, centroid (px), area (px) and mean counts.
    pub pool_found: bool,
    pub pool_u_px: f64,
    pub pool_v_px: f64,
    pub pool_area_px: u32,
    pub pool_mean_counts: f64,
    /// Pool pixels outside the camera's calibrated range (hotter than its top, or at the
    /// counts' full scale): the radiometry says nothing about them.
    pub pool_saturated_px: u32,
    /// The pool's mean temperature (°C, from the radiometric calibration), only when every
    /// pool pixel is inside the calibrated range.
    pub pool_temperature_c: Option<f64>,
    /// Wire stick-out: |pool - tip| in pixels, in mm through the camera model, smoothed (mm).
    pub stickout_px: f64,
    pub stickout_mm: f64,
    pub stickout_smoothed_mm: f64,
    /// Why nothing was measured (a bad frame), if so.
    pub problem: Option<String>,
}
serde_row!(TrackFrame, topics::TRACK_FRAME);

/// `/track/layer`: the tracker's estimate of a finished layer and its choice of the next.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrackLayer {
    pub t_ns: i64,
    pub layer: u32,
    /// Frames with the arc on, and those in which the torch and the pool were found.
    pub frames: u32,
    pub torch_found: u32,
    pub pool_found: u32,
    /// Mean measured stick-out over the layer (mm) and its height estimate (mm): nominal
    /// height corrected by the stick-out change since the previous layer.
    pub mean_stickout_mm: f64,
    pub height_estimate_mm: f64,
    /// Mean temperature of the pool blob (°C, from the radiometric calibration) over the
    /// frames whose pool was inside the camera's calibrated range; none if there were none.
    pub mean_pool_temperature_c: Option<f64>,
    /// Frames whose pool had pixels outside the calibrated range (no temperature taken).
    pub pool_saturated_frames: u32,
    /// The dense slice the next layer prints, the increment chosen (slices) and the nominal.
    pub next_slice: u32,
    pub increment_slices: u32,
    pub nominal_increment_slices: u32,
    /// The next layer's travel speed, when the tracker adapts it (mm/s).
    pub next_speed_mm_per_s: Option<f64>,
}
serde_row!(TrackLayer, topics::TRACK_LAYER);

/// `/metrology/summary`: the scan registered to the CAD and scored (REFERENCE.md §9).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MetrologySummary {
    pub t_ns: i64,
    pub part: String,
    pub scan_points: u64,
    pub cad_points: u64,
    /// The registration: `cad_from_scan` translation (mm) and rotation (w, x, y, z),
    /// Open3D's fitness and inlier RMSE (mm), ICP iterations.
    pub cad_from_scan_translation_mm: Vec<f64>,
    pub cad_from_scan_rotation_wxyz: Vec<f64>,
    pub fitness: f64,
    pub inlier_rmse_mm: f64,
    pub iterations: u32,
    /// Bead centre error from the CAD (mm) and width statistics.
    pub e_avg_mm: f64,
    pub e_max_mm: f64,
    pub width_mean_mm: f64,
    pub width_sigma_mm: f64,
    pub width_cv: f64,
    pub pairs: u64,
    pub rejected_points: u64,
    /// Scan points on the build plate (found as the plane the rest stands on; 0 for a scan
    /// without one): the datum of the registration's tilt and height, not scored.
    pub plate_points: u64,
    /// Why the scan could not be evaluated (then the numbers are 0), if so.
    pub problem: Option<String>,
}
serde_row!(MetrologySummary, topics::METROLOGY_SUMMARY);

/// `/metrology/point`: one matched pair of skin points: the bead centre in the CAD frame,
/// its distance from the CAD and the wall's width there (a message holds many).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MetrologyPoint {
    pub t_ns: i64,
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    /// Height of the bead centre above the part's base (the CAD's lowest point, where it
    /// stands on the plate): 0 up, whatever the CAD's own origin.
    pub height_mm: f64,
    pub error_mm: f64,
    pub width_mm: f64,
}
serde_row!(MetrologyPoint, topics::METROLOGY_POINT);
