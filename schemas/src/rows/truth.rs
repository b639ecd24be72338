//! Ground truth of the virtual cell (`/truth/*`), written to `truth.mcap` beside the
//! session log, never into it: tests score the tracker and the evaluator against it; the
//! stages never see it.

use serde::{Deserialize, Serialize};

use crate::rows::serde_row;
use crate::topics;

/// `/truth/layer`: what the world model deposited in a layer.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TruthLayer {
    pub t_ns: i64,
    pub layer: u32,
    /// Length-weighted mean bead height and width (mm), and the bead's length (mm).
    pub mean_height_mm: f64,
    pub mean_width_mm: f64,
    pub length_mm: f64,
    /// Part temperature above ambient at the layer's end (K).
    pub excess_temperature_k: f64,
}
serde_row!(TruthLayer, topics::TRUTH_LAYER);

/// `/truth/stickout`: the true wire stick-out while the arc burns: from the contact tip to
/// the bead surface under the wire (mm).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TruthStickout {
    pub t_ns: i64,
    pub layer: u32,
    pub stickout_mm: f64,
}
serde_row!(TruthStickout, topics::TRUTH_STICKOUT);

/// `/truth/bead`: one as-built bead element (part frame, top surface), at the end of the run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TruthBead {
    pub t_ns: i64,
    pub layer: u32,
    pub start_mm: Vec<f64>,
    pub end_mm: Vec<f64>,
    pub height_mm: f64,
    pub width_mm: f64,
}
serde_row!(TruthBead, topics::TRUTH_BEAD);
