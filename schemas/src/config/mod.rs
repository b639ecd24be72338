//! Typed configuration: the cell (`cell.toml`) and the wire materials (`materials.toml`).
//!
//! Both files are plain serde structs with units in the key names (`rate_hz`, `p_mm`,
//! `velocity_limits_rad_per_s`). Unknown keys are errors, so a typo never falls back to a
//! default silently. Parsing always validates: a [`CellConfig`] or [`MaterialTable`] obtained
//! through [`CellConfig::from_toml_str`] / [`CellConfig::load`] (and the `MaterialTable`
//! equivalents) is internally consistent (array lengths match the joint count, axes and
//! quaternions are unit length, ports and rates are nonzero, mounts name existing robots).
//!
//! Errors name the source, the field path and what was expected:
//! `cell.toml: robots.r1.h[2]: expected a unit vector, found length 0.98`.
//!
//! The reference cell (the Rensselaer testbed, REFERENCE.md) and its materials are embedded
//! in the binary, so the virtual cell runs without any file on disk:
//!
//! ```
//! use waam_schemas::config::{CellConfig, MaterialTable};
//!
//! let cell = CellConfig::reference();
//! assert_eq!(cell.robots["r1"].dof, 6);
//! assert_eq!(cell.robots["r1"].p_mm.len(), 7);
//!
//! let materials = MaterialTable::reference();
//! let steel = materials.get("ER70S-6")?;
//! assert_eq!(steel.job_number(100.0), 310);
//! # Ok::<(), waam_schemas::Error>(())
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::weld_job::WeldJob;
use crate::{Error, Result};

/// The reference cell configuration, `config/cell.toml`, embedded at build time.
pub const REFERENCE_CELL_TOML: &str = include_str!("../../../config/cell.toml");

/// The reference material table, `config/materials.toml`, embedded at build time.
pub const REFERENCE_MATERIALS_TOML: &str = include_str!("../../../config/materials.toml");

/// Source name used in errors about the embedded reference cell.
const REFERENCE_CELL_SOURCE: &str = "config/cell.toml (embedded)";
/// Source name used in errors about the embedded reference materials.
const REFERENCE_MATERIALS_SOURCE: &str = "config/materials.toml (embedded)";

/// Joint axes must have unit length within this (they are exact in every data sheet).
const UNIT_AXIS_TOLERANCE: f64 = 1e-6;
/// Quaternions must have unit norm within this: the published ones are rounded to 4
/// digits (0.7071), which is 1e-5 off.
const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;
/// Rotation matrices must be orthonormal within this (the published torch matrix is rounded
/// to 3 digits: its rows have squared norm 0.99995).
const ROTATION_TOLERANCE: f64 = 1e-3;
/// The highest tool file number on a DX200 (tool files 0..=63).
const MAX_DX200_TOOL_NUMBER: u8 = 63;
/// The most holding registers one Modbus read-write-multiple call (function 23) may write.
const MAX_MODBUS_RW_REGISTERS: u16 = 121;
/// The highest Fronius job number (REFERENCE.md §6: jobs 0..1000).
const MAX_FRONIUS_JOB: u32 = 1000;

// -------------------------------------------------------------------------------------------
// The cell
// -------------------------------------------------------------------------------------------

/// A robot cell: robots, tools, devices and log settings (`cell.toml`).
///
/// The world frame is the base frame of the welding robot in the reference cell; every
/// robot's base pose is given in it ([`RobotConfig::world_from_base`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    /// `[cell]`: identification.
    pub cell: CellInfo,
    /// `[robots.<name>]`: arms and positioners by name (`r1`, `r2`, `s1` in the reference cell).
    pub robots: BTreeMap<String, RobotConfig>,
    /// `[tools.<name>]`: tool centre points on robot flanges (`torch`, `plate`).
    #[serde(default)]
    pub tools: BTreeMap<String, ToolConfig>,
    /// `[devices.*]`: controller, weld source and sensors.
    pub devices: DevicesConfig,
    /// `[log]`: event-log writer settings; the whole table and each key are optional.
    #[serde(default)]
    pub log: LogConfig,
    /// `[faults]`: faults the virtual cell injects (fault drills and tests); real devices
    /// ignore it. Absent: none.
    #[serde(default, skip_serializing_if = "FaultsConfig::is_none")]
    pub faults: FaultsConfig,
}

/// `[faults]`: what the virtual cell injects. Times are seconds of cell time from the cell's
/// start; every fault shows in the session log of a print that meets it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultsConfig {
    /// Probability that a joint-feedback datagram is dropped.
    pub feedback_loss: f64,
    /// Probability that a datagram is held back and sent after the next one.
    pub feedback_reorder: f64,
    /// Seed of the loss and reordering draws.
    pub feedback_seed: u64,
    /// The controller stops sending feedback this long after the cell starts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback_silence_after_s: Option<f64>,
    /// The weld source's Modbus server goes down at `[from_s, for_s]`: no replies,
    /// connections refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modbus_outage_s: Option<[f64; 2]>,
    /// The arc goes out at this cell time (s), as a wire stub or a gas fault puts it out, and
    /// strikes again only on a new weld start; the weld source reports no error (the robot
    /// controller's arc-shortage check is what sees it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arc_loss_at_s: Option<f64>,
    /// The wire sticks in the pool as the arc of this weld (1: the first; 0: never) goes out, as it does
    /// when the burn-back fails: the weld source latches its wire-stuck error with the arc
    /// already off, and strikes no arc until an error reset (the operator has cut the wire).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wire_stick_at_weld_end: Option<u32>,
    /// The weld source's Modbus server goes down as the arc of this weld (1: the first; 0:
    /// never) goes out on the master's weld stop, and stays down: a fieldbus cable pulled
    /// between two beads.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub modbus_down_after_weld_end: Option<u32>,
    /// A servo fault: from `[from_s, rate_rad_per_s]` the welding robot's joint 1 drifts from
    /// its commanded value, as a failing drive or a collision would make it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub welder_drift: Option<[f64; 2]>,
    /// The first this many job uploads are refused (550).
    pub ftp_refuse: u32,
    /// The next this many uploads are cut off half-way (426).
    pub ftp_cut: u32,
    /// A sensor stops delivering for a while.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_stall: Option<SensorStall>,
    /// A sensor's stream is cut mid-message (a pulled cable): nothing more from it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_cut: Option<SensorCut>,
    /// A sensor stamps its rows on a clock of its own, set apart from the cell's and running
    /// fast or slow, as a free-running device clock does.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_clock: Option<SensorClock>,
}

impl FaultsConfig {
    /// No fault at all (the table is left out of a written cell.toml).
    pub fn is_none(&self) -> bool {
        *self == FaultsConfig::default()
    }

    /// Whether `topic`'s sensor is stalled at cell time `t_s`.
    pub fn stalled(&self, topic: &str, t_s: f64) -> bool {
        self.sensor_stall
            .as_ref()
            .is_some_and(|s| s.topic == topic && t_s >= s.from_s && t_s < s.from_s + s.for_s)
    }

    /// Whether `topic`'s stream has been cut by cell time `t_s`.
    pub fn cut(&self, topic: &str, t_s: f64) -> bool {
        self.sensor_cut.as_ref().is_some_and(|c| c.topic == topic && t_s >= c.at_s)
    }

    /// Whether the weld source's Modbus server is down at cell time `t_s`.
    pub fn modbus_down(&self, t_s: f64) -> bool {
        self.modbus_outage_s.is_some_and(|[a, d]| t_s >= a && t_s < a + d)
    }
}

/// `[faults.sensor_cut]`: the stream of a sensor (by topic, as for a stall) is cut at `at_s`
/// in the middle of a message, and delivers nothing more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorCut {
    pub topic: String,
    pub at_s: f64,
}

/// `[faults.sensor_clock]`: the clock a sensor (by topic, as for a stall) stamps its rows
/// with reads `offset_s` more than the cell's at the cell's start and runs `ppm` parts per
/// million fast (negative: slow). Crystal clocks are off by tens of ppm; within ±1000 ppm
/// the recorder follows it (`/clock/sync` reports the drift).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorClock {
    pub topic: String,
    pub offset_s: f64,
    pub ppm: f64,
}

impl SensorClock {
    /// The stamp of this clock at `t_ns` of the cell's clock, whose start is `t0_ns`.
    pub fn stamp(&self, t0_ns: i64, t_ns: i64) -> i64 {
        let since = (t_ns - t0_ns) as f64;
        t_ns + (self.offset_s * 1e9 + since * self.ppm * 1e-6).round() as i64
    }
}

/// `[faults.sensor_stall]`: a sensor (by topic: `/current/samples`, `/audio/chunk`,
/// `/ir/frame`, `/mocap/markers`, `/laser/profile`) delivers nothing from `from_s` for `for_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorStall {
    pub topic: String,
    pub from_s: f64,
    pub for_s: f64,
}

/// `[cell]`: identification of the cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellInfo {
    /// A short name, recorded in every run (`"rpi-waam-testbed"`).
    pub name: String,
    /// The drivers may connect to addresses off this machine. Without it, any device
    /// address that is not loopback is an error: a real cell is opted into on purpose.
    #[serde(default)]
    pub allow_remote: bool,
    /// The cell's clock as a multiple of real time: 1 for real hardware (the default); the
    /// virtual cell's `waam sim --speed`. The drivers' timeouts and rates run on this clock.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub clock_speed: f64,
}

fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

fn loopback() -> String {
    "127.0.0.1".into()
}

fn watchdog_default() -> f64 {
    100.0
}

/// One robot arm or positioner in product-of-exponentials form.
///
/// With `n = dof`: `h` holds the `n` joint axes (unit vectors in the base frame at the zero
/// pose), `p_mm` the `n + 1` link vectors `P0` (base to joint 1) .. `Pn` (last joint to the
/// flange), and every per-joint array has `n` entries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Manufacturer's model (`"MA2010-A0"`).
    pub model: String,
    /// Controller motion group (`"R1"`, `"R2"`, `"S1"`); unique within the cell.
    pub group: String,
    /// Number of joints.
    pub dof: usize,
    /// Joint axes, unit vectors in the base frame at the zero pose (`dof` entries).
    #[serde(deserialize_with = "exact::vec_of_arrays")]
    pub h: Vec<[f64; 3]>,
    /// Link vectors P0..Pn in mm (`dof + 1` entries).
    #[serde(deserialize_with = "exact::vec_of_arrays")]
    pub p_mm: Vec<[f64; 3]>,
    /// Lower joint limits (rad).
    pub lower_limits_rad: Vec<f64>,
    /// Upper joint limits (rad), each above the lower limit.
    pub upper_limits_rad: Vec<f64>,
    /// Joint speed limits (rad/s), each positive.
    pub velocity_limits_rad_per_s: Vec<f64>,
    /// Encoder pulses per joint degree; controller pulses = round(deg x this).
    pub pulses_per_deg: Vec<f64>,
    /// Flange orientation at the zero pose relative to the base, (w, x, y, z); identity if absent.
    #[serde(
        default,
        deserialize_with = "exact::option_array",
        skip_serializing_if = "Option::is_none"
    )]
    pub flange_rotation_wxyz: Option<[f64; 4]>,
    /// Controller tool file used in generated programs (INFORM `///TOOL`); none for positioners.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_number: Option<u8>,
    /// The robot's base frame in the world frame.
    pub world_from_base: Pose,
}

/// A rigid transform `a_from_b` as a translation and a unit quaternion.
///
/// The field holding it is named after its frames (`world_from_base`): a point `x_b` in
/// frame b is `R(q) x_b + t` in frame a.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Translation (mm): the origin of frame b expressed in frame a.
    #[serde(deserialize_with = "exact::array")]
    pub translation_mm: [f64; 3],
    /// Rotation as a unit quaternion (w, x, y, z).
    #[serde(deserialize_with = "exact::array")]
    pub rotation_wxyz: [f64; 4],
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Self =
        Self { translation_mm: [0.0; 3], rotation_wxyz: [1.0, 0.0, 0.0, 0.0] };
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// A rigid transform `a_from_b` as a rotation matrix (by rows) and a translation, the form
/// in which tool data is published.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Transform {
    /// Rotation matrix, `rotation[row][column]`; orthonormal with determinant +1.
    #[serde(deserialize_with = "exact::matrix")]
    pub rotation: [[f64; 3]; 3],
    /// Translation (mm): the origin of frame b expressed in frame a.
    #[serde(deserialize_with = "exact::array")]
    pub translation_mm: [f64; 3],
}

impl Transform {
    /// The identity transform.
    pub const IDENTITY: Self = Self {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation_mm: [0.0; 3],
    };
}

impl Default for Transform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// `[tools.<name>]`: a tool centre point on a robot's last frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolConfig {
    /// Name of the robot (a key of `[robots]`) the tool is mounted on.
    pub mount: String,
    /// The TCP frame in the robot's flange (last) frame.
    pub flange_from_tcp: Transform,
    /// Wire stick-out beyond the TCP along tool z (mm), for welding torches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stickout_mm: Option<f64>,
}

/// `[log]`: event-log writer settings (DESIGN.md §2). Every key is optional.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// Close (flush) the open chunk at least this often (ms). Default 50: with the
    /// recorder's batches of at most 40 ms, a killed recorder loses under 200 ms of any topic.
    pub chunk_flush_ms: u64,
    /// Close the open chunk once it holds this many bytes. Default 4 MiB.
    pub chunk_max_bytes: u64,
    /// Capacity of the writer's bounded channel (messages). Default 4096.
    pub channel_capacity: usize,
    /// Bytes the channel may hold at once; beyond it messages are dropped (and reported as a
    /// gap) rather than queued, so a stalled disk cannot grow memory. Default 64 MiB.
    pub channel_max_bytes: u64,
    /// Zstandard level of `zstd` chunks. Default -5 (a fast level: the writer thread must
    /// keep 100x real time of the reference cell on one core; `waam bench log` measures it).
    pub zstd_level: i32,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            chunk_flush_ms: 50,
            chunk_max_bytes: 4 * 1024 * 1024,
            channel_capacity: 4096,
            channel_max_bytes: 64 * 1024 * 1024,
            zstd_level: -5,
        }
    }
}

impl CellConfig {
    /// The embedded reference cell (`config/cell.toml`).
    pub fn reference() -> Self {
        Self::from_toml_str(REFERENCE_CELL_TOML, REFERENCE_CELL_SOURCE)
            .expect("embedded reference cell.toml parses and validates (unit-tested)")
    }

    /// Parses and validates a cell configuration; `source_name` (usually the file name)
    /// prefixes every error.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        let config: Self = parse_toml(text, source_name)?;
        config.validate(source_name)?;
        Ok(config)
    }

    /// Reads, parses and validates a cell configuration file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The configuration as TOML (what a run records in `/run/config`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self)
            .expect("a CellConfig always serializes: string keys, no top-level None or unit")
    }

    /// Checks the cross-field invariants serde cannot express; errors are prefixed with
    /// `source_name`.
    pub fn validate(&self, source_name: &str) -> Result<()> {
        let c = Checker { source_name };
        c.non_empty("cell.name", &self.cell.name)?;
        c.positive("cell.clock_speed", self.cell.clock_speed)?;
        if self.robots.is_empty() {
            return Err(c.error("robots", "expected at least one robot, found none"));
        }
        let mut groups = BTreeSet::new();
        for (name, robot) in &self.robots {
            validate_robot(&c, &format!("robots.{name}"), robot)?;
            if !groups.insert(robot.group.as_str()) {
                return Err(c.error(
                    format!("robots.{name}.group"),
                    format!(
                        "expected a motion group unique in the cell, found `{}` twice",
                        robot.group
                    ),
                ));
            }
        }
        for (name, tool) in &self.tools {
            let field = format!("tools.{name}");
            c.mount(&format!("{field}.mount"), &tool.mount, &self.robots)?;
            c.rotation_matrix(
                &format!("{field}.flange_from_tcp.rotation"),
                &tool.flange_from_tcp.rotation,
            )?;
            c.finite_all(
                &format!("{field}.flange_from_tcp.translation_mm"),
                &tool.flange_from_tcp.translation_mm,
            )?;
            if let Some(stickout_mm) = tool.stickout_mm {
                c.non_negative(&format!("{field}.stickout_mm"), stickout_mm)?;
            }
        }
        validate_devices(&c, &self.devices, &self.robots)?;
        c.nonzero("log.chunk_flush_ms", self.log.chunk_flush_ms)?;
        c.nonzero("log.chunk_max_bytes", self.log.chunk_max_bytes)?;
        c.nonzero("log.channel_capacity", self.log.channel_capacity)?;
        Ok(())
    }
}

fn validate_robot(c: &Checker<'_>, field: &str, robot: &RobotConfig) -> Result<()> {
    c.non_empty(&format!("{field}.model"), &robot.model)?;
    c.non_empty(&format!("{field}.group"), &robot.group)?;
    let dof = robot.dof;
    c.nonzero(&format!("{field}.dof"), dof)?;
    c.count(&format!("{field}.h"), robot.h.len(), dof, "one joint axis per joint (dof)")?;
    c.count(
        &format!("{field}.p_mm"),
        robot.p_mm.len(),
        dof + 1,
        "one link vector more than joints (dof + 1)",
    )?;
    for (name, values) in [
        ("lower_limits_rad", &robot.lower_limits_rad),
        ("upper_limits_rad", &robot.upper_limits_rad),
        ("velocity_limits_rad_per_s", &robot.velocity_limits_rad_per_s),
        ("pulses_per_deg", &robot.pulses_per_deg),
    ] {
        c.count(&format!("{field}.{name}"), values.len(), dof, "one value per joint (dof)")?;
    }
    for (i, axis) in robot.h.iter().enumerate() {
        c.unit(&format!("{field}.h[{i}]"), axis, UNIT_AXIS_TOLERANCE, "a unit vector")?;
    }
    for (i, link) in robot.p_mm.iter().enumerate() {
        c.finite_all(&format!("{field}.p_mm[{i}]"), link)?;
    }
    for (i, (&lower, &upper)) in
        robot.lower_limits_rad.iter().zip(&robot.upper_limits_rad).enumerate()
    {
        c.finite(&format!("{field}.lower_limits_rad[{i}]"), lower)?;
        c.finite(&format!("{field}.upper_limits_rad[{i}]"), upper)?;
        if lower >= upper {
            return Err(c.error(
                format!("{field}.lower_limits_rad[{i}]"),
                format!("expected a value below upper_limits_rad[{i}] = {upper}, found {lower}"),
            ));
        }
    }
    for (i, &velocity) in robot.velocity_limits_rad_per_s.iter().enumerate() {
        c.positive(&format!("{field}.velocity_limits_rad_per_s[{i}]"), velocity)?;
    }
    for (i, &pulses) in robot.pulses_per_deg.iter().enumerate() {
        c.positive(&format!("{field}.pulses_per_deg[{i}]"), pulses)?;
    }
    if let Some(q) = &robot.flange_rotation_wxyz {
        c.unit(
            &format!("{field}.flange_rotation_wxyz"),
            q,
            UNIT_QUATERNION_TOLERANCE,
            "a unit quaternion",
        )?;
    }
    if let Some(tool) = robot.tool_number
        && tool > MAX_DX200_TOOL_NUMBER
    {
        return Err(c.error(
            format!("{field}.tool_number"),
            format!("expected a tool file number in 0..={MAX_DX200_TOOL_NUMBER}, found {tool}"),
        ));
    }
    c.pose(&format!("{field}.world_from_base"), &robot.world_from_base)
}

mod check;
mod devices;
mod materials;
#[cfg(test)]
mod tests;

use check::{Checker, exact, parse_toml, read_text};
pub use devices::*;
pub use materials::*;
