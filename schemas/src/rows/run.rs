//! Run-level rows: configuration, events (including gaps), clock synchronisation.

use serde::{Deserialize, Serialize};

use crate::rows::serde_row;
use crate::topics;

/// The version of one stage (or component) that took part in a run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StageVersion {
    pub name: String,
    pub version: String,
    /// Hash of the stage's configuration (empty for components without one).
    pub config_hash: String,
}

/// `/run/config`: everything needed to interpret and replay a run, recorded once.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunConfig {
    pub t_ns: i64,
    pub run_id: String,
    /// The cell configuration in force, as TOML text.
    pub cell_toml: String,
    /// The material table in force, as TOML text.
    pub materials_toml: String,
    /// The part: a test-part name or the mesh file name (the mesh itself is an attachment).
    pub part: String,
    /// The wire in use, e.g. `ER4043`.
    pub material: String,
    pub waam_version: String,
    pub stages: Vec<StageVersion>,
}
serde_row!(RunConfig, topics::RUN_CONFIG);

/// What a `/run/event` row reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum RunEventKind {
    #[default]
    Start,
    Stop,
    LayerStart,
    LayerEnd,
    ArcOn,
    ArcOff,
    Fault,
    /// Data was lost: `topic`, `dropped` and the gap's time range say what.
    Gap,
    Note,
}

impl RunEventKind {
    /// Every kind, for tests and help texts.
    pub const ALL: [RunEventKind; 9] = [
        RunEventKind::Start,
        RunEventKind::Stop,
        RunEventKind::LayerStart,
        RunEventKind::LayerEnd,
        RunEventKind::ArcOn,
        RunEventKind::ArcOff,
        RunEventKind::Fault,
        RunEventKind::Gap,
        RunEventKind::Note,
    ];

    /// The name stored in the log.
    pub fn as_str(self) -> &'static str {
        match self {
            RunEventKind::Start => "start",
            RunEventKind::Stop => "stop",
            RunEventKind::LayerStart => "layer_start",
            RunEventKind::LayerEnd => "layer_end",
            RunEventKind::ArcOn => "arc_on",
            RunEventKind::ArcOff => "arc_off",
            RunEventKind::Fault => "fault",
            RunEventKind::Gap => "gap",
            RunEventKind::Note => "note",
        }
    }
}

impl From<RunEventKind> for String {
    fn from(k: RunEventKind) -> String {
        k.as_str().to_string()
    }
}

impl TryFrom<String> for RunEventKind {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        RunEventKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| format!("unknown run event kind {s:?}"))
    }
}

/// `/run/event`: a sparse event of the run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunEvent {
    pub t_ns: i64,
    pub kind: RunEventKind,
    /// Who reported it: `recorder`, `log_writer`, `controller`, `operator`, a stage name.
    pub source: String,
    /// Layer index, for layer and arc events.
    pub layer: Option<i32>,
    /// For gaps: the topic that lost data.
    pub topic: Option<String>,
    /// For gaps: how many messages were lost.
    pub dropped_messages: Option<u64>,
    /// For gaps: log time of the first and last lost message.
    pub gap_start_ns: Option<i64>,
    pub gap_end_ns: Option<i64>,
    pub message: String,
}
serde_row!(
    RunEvent,
    topics::RUN_EVENT,
    samples = [RunEvent {
        layer: Some(0),
        topic: Some(String::new()),
        dropped_messages: Some(0),
        gap_start_ns: Some(0),
        gap_end_ns: Some(0),
        ..RunEvent::default()
    }]
);

/// `/clock/sync`: how a device clock domain maps onto the host clock at `t_ns`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ClockSync {
    pub t_ns: i64,
    /// Device name, e.g. `controller`, `weld_source`.
    pub device: String,
    /// The clock and how it was mapped: `host`, `controller` or `sim`
    /// ([`crate::ClockDomain`]), or a method (`controller clock (ms)`, `arc edges against
    /// welding`, `not aligned: ...` for an imported stream whose time is unknown).
    pub domain: String,
    /// The map at `t_ns`: host_ns = device_ns + offset_ns for device times near it. A
    /// recorder that follows a drifting clock writes a row a second as the offset moves.
    pub offset_ns: i64,
    /// How fast the device clock runs against the host's, parts per million (positive:
    /// fast, its offset falling); 0 where it is not measured.
    pub drift_ppm: f64,
    /// Estimated error of the mapping (half the round trip, for a ping-based estimate);
    /// -1 when the stream could not be aligned at all.
    pub error_ns: i64,
}
serde_row!(ClockSync, topics::CLOCK_SYNC);
