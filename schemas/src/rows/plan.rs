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

/// `/plan/placement`: the part's pose on the positioner plate (one row per plan).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PartPlacement {
    pub t_ns: i64,
    /// The part (a test-part name or a mesh file name).
    pub part: String,
    /// `plate_from_part`: translation (mm) and rotation (w, x, y, z).
    pub plate_from_part_translation_mm: Vec<f64>,
    pub plate_from_part_rotation_wxyz: Vec<f64>,
    /// Centre of the layer-0 footprint in the part frame (x, y; z = its lowest point), mm.
    pub footprint_centre_mm: Vec<f64>,
}
serde_row!(PartPlacement, topics::PLAN_PLACEMENT);

/// What a planned waypoint is for (`LayerWaypoint::kind`, stored by its name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum WaypointKind {
    /// Joint move across to above the next segment (arc off).
    #[default]
    Traverse,
    /// Linear move down from the hop height (arc off).
    Descend,
    /// Along the lead-in (arc off, at the travel speed).
    LeadIn,
    /// The first point of a weld, reached with the arc off: the arc is struck on arrival.
    WeldStart,
    /// Along the weld (arc on).
    Weld,
    /// Along the lead-out (arc off).
    LeadOut,
    /// Linear move up to the hop height (arc off).
    Retract,
}

impl WaypointKind {
    /// Every kind.
    pub const ALL: [WaypointKind; 7] = [
        WaypointKind::Traverse,
        WaypointKind::Descend,
        WaypointKind::LeadIn,
        WaypointKind::WeldStart,
        WaypointKind::Weld,
        WaypointKind::LeadOut,
        WaypointKind::Retract,
    ];

    /// The name stored in the log.
    pub fn as_str(self) -> &'static str {
        match self {
            WaypointKind::Traverse => "traverse",
            WaypointKind::Descend => "descend",
            WaypointKind::LeadIn => "lead_in",
            WaypointKind::WeldStart => "weld_start",
            WaypointKind::Weld => "weld",
            WaypointKind::LeadOut => "lead_out",
            WaypointKind::Retract => "retract",
        }
    }

    /// The kind of a stored name.
    pub fn parse(s: &str) -> Option<Self> {
        WaypointKind::ALL.into_iter().find(|k| k.as_str() == s)
    }

    /// Is the arc burning while moving to this waypoint?
    pub fn arc_on(self) -> bool {
        matches!(self, WaypointKind::Weld)
    }

    /// A weld's points: its start (reached with the arc off, struck there) and the rest.
    pub fn is_weld(self) -> bool {
        matches!(self, WaypointKind::Weld | WaypointKind::WeldStart)
    }
}

impl std::fmt::Display for WaypointKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl From<WaypointKind> for String {
    fn from(k: WaypointKind) -> String {
        k.as_str().to_string()
    }
}

impl TryFrom<String> for WaypointKind {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        WaypointKind::parse(&s).ok_or_else(|| format!("unknown waypoint kind {s:?}"))
    }
}

/// `/plan/layer_motion`: one waypoint of a printed layer (a message per layer). Joint
/// vectors in rad; the welding robot, the positioner and (when planned) the monitoring robot.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LayerWaypoint {
    pub t_ns: i64,
    /// Printed layer from 0.
    pub layer: u32,
    /// The dense slice (`/plan/slices` layer) it prints.
    pub slice_layer: u32,
    /// Height of that slice along the increments (mm).
    pub height_mm: f64,
    pub segment: u32,
    pub index: u32,
    pub kind: WaypointKind,
    /// Inside the positioner's singular zone (increment not exactly vertical).
    pub singular: bool,
    /// Wire-tip target and increment direction in the part frame.
    pub tip_mm: Vec<f64>,
    pub increment: Vec<f64>,
    pub welder_q_rad: Vec<f64>,
    pub positioner_q_rad: Vec<f64>,
    /// Empty when the monitoring robot is not planned.
    pub monitor_q_rad: Vec<f64>,
    /// The torch (wire tip) pose in the world: translation (mm), rotation (w, x, y, z).
    pub world_from_tip_translation_mm: Vec<f64>,
    pub world_from_tip_rotation_wxyz: Vec<f64>,
    /// The move from the previous waypoint: duration (s), the welding robot's TCP speed
    /// (mm/s), and joint speeds in % of the limits.
    pub duration_s: f64,
    pub welder_speed_mm_per_s: f64,
    pub welder_percent: f64,
    pub positioner_percent: f64,
    pub monitor_percent: f64,
    /// Relative travel speed, wire feed and weld-source job of the layer.
    pub travel_speed_mm_per_s: f64,
    pub feed_ipm: f64,
    pub weld_job: u32,
}
// From a sample: `kind` is stored by its name, which the type tracer cannot make up.
serde_row!(
    LayerWaypoint,
    topics::PLAN_LAYER_MOTION,
    samples = [LayerWaypoint {
        tip_mm: vec![0.0],
        increment: vec![0.0],
        welder_q_rad: vec![0.0],
        positioner_q_rad: vec![0.0],
        monitor_q_rad: vec![0.0],
        world_from_tip_translation_mm: vec![0.0],
        world_from_tip_rotation_wxyz: vec![0.0],
        ..LayerWaypoint::default()
    }]
);

/// `/plan/program`: one generated robot program (a job file).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ProgramText {
    pub t_ns: i64,
    /// The printed layer it runs (u32::MAX for a program that is not one layer's, e.g. a master job).
    pub layer: u32,
    /// `inform`, `rapid` or `fanuc`.
    pub dialect: String,
    /// Job, module or program name as the controller sees it.
    pub name: String,
    /// File name the program is written to (`BLADE_L0003.JBI`).
    pub file_name: String,
    pub text: String,
    /// Lower-case hex SHA-256 of `text`.
    pub sha256: String,
    pub lines: u32,
}
serde_row!(ProgramText, topics::PLAN_PROGRAM);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rows::Row;

    /// Every kind is stored by its name and read back; a log holding a name no kind has is
    /// an error naming it, not a default.
    #[test]
    fn waypoint_kinds_are_stored_by_name_and_an_unknown_name_is_an_error() {
        let rows: Vec<LayerWaypoint> = WaypointKind::ALL
            .into_iter()
            .map(|kind| LayerWaypoint { kind, tip_mm: vec![1.0], ..LayerWaypoint::default() })
            .collect();
        let batch = LayerWaypoint::to_batch(&rows).unwrap();
        let names = batch
            .column_by_name("kind")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow_array::StringArray>()
            .unwrap();
        let stored: Vec<&str> = names.iter().map(|n| n.unwrap()).collect();
        assert_eq!(
            stored,
            ["traverse", "descend", "lead_in", "weld_start", "weld", "lead_out", "retract"]
        );
        assert_eq!(LayerWaypoint::from_batch(&batch).unwrap(), rows);
        let e = WaypointKind::try_from("travel".to_string()).unwrap_err();
        assert!(e.contains("\"travel\""), "{e}");
    }
}
