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
pub const REFERENCE_CELL_TOML: &str = include_str!("../../config/cell.toml");

/// The reference material table, `config/materials.toml`, embedded at build time.
pub const REFERENCE_MATERIALS_TOML: &str = include_str!("../../config/materials.toml");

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

/// `[devices]`: one table per device of the cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DevicesConfig {
    /// The robot controller.
    pub controller: ControllerConfig,
    /// The weld power source.
    pub weld_source: WeldSourceConfig,
    /// The IR camera.
    pub ir_camera: IrCameraConfig,
    /// The process microphone.
    pub microphone: MicrophoneConfig,
    /// The weld-current clamp.
    pub current_clamp: CurrentClampConfig,
    /// The motion-capture system.
    pub mocap: MocapConfig,
    /// The laser line profiler.
    pub laser: LaserConfig,
    /// The post-print 3-D scanner.
    pub scanner: ScannerConfig,
    /// The sensor streams: each sensor's rows as an Arrow IPC stream over TCP.
    #[serde(default)]
    pub streams: StreamsConfig,
}

/// `[devices.streams]`: where each sensor's rows are served, one TCP port per sensor, each
/// carrying one Arrow IPC stream (the schema, then record batches of the sensor's topic
/// schema, as recorded). The virtual cell serves them; on a real cell a gateway beside each
/// sensor does (ARCHITECTURE.md, "Sensor streams").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamsConfig {
    pub address: String,
    pub current_port: u16,
    pub audio_port: u16,
    pub ir_port: u16,
    pub mocap_port: u16,
    pub laser_port: u16,
    /// The 3-D scanner: a connection asks for one scan of the part as it stands.
    pub scan_port: u16,
}

impl Default for StreamsConfig {
    fn default() -> Self {
        StreamsConfig {
            address: loopback(),
            current_port: 7101,
            audio_port: 7102,
            ir_port: 7103,
            mocap_port: 7104,
            laser_port: 7105,
            scan_port: 7106,
        }
    }
}

/// Robot controller families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ControllerKind {
    /// Yaskawa DX200: FTP job upload, HSES, MotoPlus joint feedback.
    #[serde(rename = "dx200")]
    Dx200,
}

/// `[devices.controller]`: the robot controller (REFERENCE.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Controller family.
    pub kind: ControllerKind,
    /// Host name or IP address.
    pub address: String,
    /// FTP port for job upload (21 on the real controller).
    pub ftp_port: u16,
    /// FTP user.
    pub ftp_user: String,
    /// FTP password (may be empty).
    pub ftp_password: String,
    /// HSES robot-command port (UDP).
    pub hses_port: u16,
    /// HSES file-transfer port (UDP).
    pub hses_file_port: u16,
    /// Joint-feedback stream port (UDP).
    pub feedback_port: u16,
    /// Joint-feedback datagram rate (Hz).
    pub feedback_rate_hz: f64,
    /// Where the controller streams the joint feedback: the recording PC (default loopback).
    #[serde(default = "loopback")]
    pub feedback_host: String,
    /// The general-purpose input (IN#, 1..=2048) that tells the controller the arc is
    /// established: `ARCON` holds the job at its line until it is on and `ARCOF` until it is
    /// off (the controller's arc-start and arc-end confirmation), so the torch leaves neither a
    /// bead's start before the arc burns nor its end while it still does. The host, as the
    /// weld source's master, drives it from the source's motion-release bit over HSES
    /// (IN#(8k+1)..IN#(8k+8) are network input byte 2701 + k). Absent: neither waits.
    #[serde(default)]
    pub arc_established_input: Option<u16>,
    /// How long `ARCON` waits for the arc (and `ARCOF` for its end) before the job stops with an
    /// arc-start (arc-end) alarm (s, *assumed*: no source gave the controller's detection time).
    #[serde(default = "default_arc_start_timeout_s")]
    pub arc_start_timeout_s: f64,
    /// How long the arc-established input may be off between a confirmed `ARCON` and its
    /// `ARCOF` before the job stops with an arc-shortage alarm (s, *assumed*): an arc lost
    /// mid-bead stops the robot instead of letting it travel on and leave a gap.
    #[serde(default = "default_arc_shortage_s")]
    pub arc_shortage_s: f64,
}

fn default_arc_start_timeout_s() -> f64 {
    1.5
}

fn default_arc_shortage_s() -> f64 {
    0.5
}

/// Weld power-source families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum WeldSourceKind {
    /// Fronius TPS/i with a WeldCom (RI FB/i) Modbus TCP interface.
    #[serde(rename = "fronius-tpsi")]
    FroniusTpsi,
}

/// `[devices.weld_source]`: the weld power source over Modbus TCP (REFERENCE.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeldSourceConfig {
    /// Power-source family.
    pub kind: WeldSourceKind,
    /// Host name or IP address.
    pub address: String,
    /// Modbus TCP port (502 on the real device).
    pub modbus_port: u16,
    /// Modbus unit identifier.
    pub unit_id: u8,
    /// Read-write cycle rate (Hz).
    pub cycle_hz: f64,
    /// First holding register of the write block (0xF000).
    pub write_base_register: u16,
    /// First holding register of the read block (0xF100).
    pub read_base_register: u16,
    /// Registers per block, written and read in one function-23 call.
    pub register_count: u16,
    /// The source's fieldbus watchdog (ms): with no write from its master for this long it
    /// puts the arc out by itself and reports a communication error.
    #[serde(default = "watchdog_default")]
    pub watchdog_ms: f64,
}

/// IR camera families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum IrCameraKind {
    /// FLIR A320: 320x240 16-bit radiometric counts over GigE.
    #[serde(rename = "flir-a320")]
    FlirA320,
}

/// `[devices.ir_camera]`: the radiometric IR camera (REFERENCE.md §1, §2, §8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IrCameraConfig {
    /// Camera family.
    pub kind: IrCameraKind,
    /// Image width (pixels).
    pub width_px: u32,
    /// Image height (pixels).
    pub height_px: u32,
    /// Frame rate (Hz).
    pub rate_hz: f64,
    /// Focal length along x (pixels).
    pub fx_px: f64,
    /// Focal length along y (pixels).
    pub fy_px: f64,
    /// Principal point x (pixels).
    pub cx_px: f64,
    /// Principal point y (pixels).
    pub cy_px: f64,
    /// Planck constant R of the radiometric calibration.
    pub planck_r: f64,
    /// Planck constant B of the radiometric calibration.
    pub planck_b: f64,
    /// Planck constant F of the radiometric calibration.
    pub planck_f: f64,
    /// Counts gain J1 of the radiometric calibration.
    pub j1: f64,
    /// Counts offset J0 of the radiometric calibration.
    pub j0: f64,
    /// Object emissivity, in (0, 1].
    pub emissivity: f64,
    /// Reflected apparent temperature (deg C).
    pub reflected_temp_c: f64,
    /// Atmosphere temperature (deg C).
    pub atmosphere_temp_c: f64,
    /// Atmospheric transmission, in (0, 1].
    pub transmission: f64,
    /// The hottest object temperature (deg C) the camera's measurement range is calibrated
    /// for. Pixels hotter than this, or at the counts' full scale (65535), are out of range:
    /// the tracker reports them as saturated and converts none of them to a temperature.
    /// Default 1200: FLIR's high-temperature range for the A320 (assumed: the testbed's
    /// configuration does not say which range it sets).
    #[serde(default = "default_calibrated_max_c")]
    pub calibrated_max_c: f64,
    /// Name of the robot carrying the camera.
    pub mount: String,
    /// Distance from the camera to the torch it watches (mm).
    pub aim_distance_mm: f64,
    /// Downward tilt of the line of sight (rad).
    pub aim_tilt_down_rad: f64,
}

fn default_calibrated_max_c() -> f64 {
    1200.0
}

/// `[devices.microphone]`: the process microphone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MicrophoneConfig {
    /// Sample rate (Hz); an integer, as audio sample clocks are.
    pub rate_hz: u32,
    /// Number of channels.
    pub channels: u16,
}

/// `[devices.current_clamp]`: the weld-current clamp and its acquisition unit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurrentClampConfig {
    /// Output sample rate after averaging (Hz).
    pub rate_hz: u32,
    /// Raw acquisition rate (Hz); a whole multiple of `rate_hz`.
    pub raw_rate_hz: u32,
}

impl CurrentClampConfig {
    /// How many raw samples are averaged into one output sample (100 in the reference cell).
    pub fn averaging_factor(&self) -> u32 {
        self.raw_rate_hz.checked_div(self.rate_hz).unwrap_or(0)
    }
}

/// `[devices.mocap]`: the motion-capture system (NatNet).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MocapConfig {
    /// Host name or IP address of the NatNet server.
    pub address: String,
    /// NatNet command port (UDP).
    pub command_port: u16,
    /// NatNet data port (UDP).
    pub data_port: u16,
    /// Frame rate (Hz).
    pub rate_hz: f64,
}

/// `[devices.laser]`: the laser line profiler.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserConfig {
    /// Profile rate (Hz).
    pub rate_hz: f64,
    /// Points per profile.
    pub points_per_profile: u32,
    /// Name of the robot carrying the profiler.
    pub mount: String,
}

/// `[devices.scanner]`: the post-print 3-D scanner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScannerConfig {
    /// Frame rate (Hz).
    pub rate_hz: f64,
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

fn validate_devices(
    c: &Checker<'_>,
    devices: &DevicesConfig,
    robots: &BTreeMap<String, RobotConfig>,
) -> Result<()> {
    let controller = &devices.controller;
    c.non_empty("devices.controller.address", &controller.address)?;
    c.nonzero("devices.controller.ftp_port", controller.ftp_port)?;
    c.non_empty("devices.controller.ftp_user", &controller.ftp_user)?;
    c.nonzero("devices.controller.hses_port", controller.hses_port)?;
    c.nonzero("devices.controller.hses_file_port", controller.hses_file_port)?;
    c.nonzero("devices.controller.feedback_port", controller.feedback_port)?;
    c.positive("devices.controller.feedback_rate_hz", controller.feedback_rate_hz)?;

    c.non_empty("devices.controller.feedback_host", &controller.feedback_host)?;
    if let Some(n) = controller.arc_established_input
        && !(1..=2048).contains(&n)
    {
        return Err(c.error(
            "devices.controller.arc_established_input",
            format!("expected a general-purpose input in 1..=2048, found {n}"),
        ));
    }
    c.positive("devices.controller.arc_start_timeout_s", controller.arc_start_timeout_s)?;
    c.positive("devices.controller.arc_shortage_s", controller.arc_shortage_s)?;
    let streams = &devices.streams;
    c.non_empty("devices.streams.address", &streams.address)?;
    for (name, port) in [
        ("current_port", streams.current_port),
        ("audio_port", streams.audio_port),
        ("ir_port", streams.ir_port),
        ("mocap_port", streams.mocap_port),
        ("laser_port", streams.laser_port),
        ("scan_port", streams.scan_port),
    ] {
        c.nonzero(&format!("devices.streams.{name}"), port)?;
    }

    let weld = &devices.weld_source;
    c.positive("devices.weld_source.watchdog_ms", weld.watchdog_ms)?;
    c.non_empty("devices.weld_source.address", &weld.address)?;
    c.nonzero("devices.weld_source.modbus_port", weld.modbus_port)?;
    c.positive("devices.weld_source.cycle_hz", weld.cycle_hz)?;
    if !(1..=MAX_MODBUS_RW_REGISTERS).contains(&weld.register_count) {
        return Err(c.error(
            "devices.weld_source.register_count",
            format!(
                "expected 1..={MAX_MODBUS_RW_REGISTERS} registers (one Modbus function-23 call), found {}",
                weld.register_count
            ),
        ));
    }
    for (name, base) in [
        ("write_base_register", weld.write_base_register),
        ("read_base_register", weld.read_base_register),
    ] {
        if u32::from(base) + u32::from(weld.register_count) > 0x1_0000 {
            return Err(c.error(
                format!("devices.weld_source.{name}"),
                format!(
                    "expected a block of {} registers inside 0..=0xFFFF, found a start at {base:#06X}",
                    weld.register_count
                ),
            ));
        }
    }

    let ir = &devices.ir_camera;
    c.nonzero("devices.ir_camera.width_px", ir.width_px)?;
    c.nonzero("devices.ir_camera.height_px", ir.height_px)?;
    c.positive("devices.ir_camera.rate_hz", ir.rate_hz)?;
    c.positive("devices.ir_camera.fx_px", ir.fx_px)?;
    c.positive("devices.ir_camera.fy_px", ir.fy_px)?;
    c.finite("devices.ir_camera.cx_px", ir.cx_px)?;
    c.finite("devices.ir_camera.cy_px", ir.cy_px)?;
    c.positive("devices.ir_camera.planck_r", ir.planck_r)?;
    c.positive("devices.ir_camera.planck_b", ir.planck_b)?;
    c.positive("devices.ir_camera.planck_f", ir.planck_f)?;
    c.positive("devices.ir_camera.j1", ir.j1)?;
    c.finite("devices.ir_camera.j0", ir.j0)?;
    c.fraction("devices.ir_camera.emissivity", ir.emissivity)?;
    c.finite("devices.ir_camera.reflected_temp_c", ir.reflected_temp_c)?;
    c.finite("devices.ir_camera.atmosphere_temp_c", ir.atmosphere_temp_c)?;
    c.positive("devices.ir_camera.calibrated_max_c", ir.calibrated_max_c)?;
    c.fraction("devices.ir_camera.transmission", ir.transmission)?;
    c.mount("devices.ir_camera.mount", &ir.mount, robots)?;
    c.positive("devices.ir_camera.aim_distance_mm", ir.aim_distance_mm)?;
    c.finite("devices.ir_camera.aim_tilt_down_rad", ir.aim_tilt_down_rad)?;

    c.nonzero("devices.microphone.rate_hz", devices.microphone.rate_hz)?;
    c.nonzero("devices.microphone.channels", devices.microphone.channels)?;

    let clamp = &devices.current_clamp;
    c.nonzero("devices.current_clamp.rate_hz", clamp.rate_hz)?;
    c.nonzero("devices.current_clamp.raw_rate_hz", clamp.raw_rate_hz)?;
    if !clamp.raw_rate_hz.is_multiple_of(clamp.rate_hz) {
        return Err(c.error(
            "devices.current_clamp.raw_rate_hz",
            format!(
                "expected a whole multiple of rate_hz = {} (raw samples are averaged in blocks), found {}",
                clamp.rate_hz, clamp.raw_rate_hz
            ),
        ));
    }

    let mocap = &devices.mocap;
    c.non_empty("devices.mocap.address", &mocap.address)?;
    c.nonzero("devices.mocap.command_port", mocap.command_port)?;
    c.nonzero("devices.mocap.data_port", mocap.data_port)?;
    c.positive("devices.mocap.rate_hz", mocap.rate_hz)?;

    let laser = &devices.laser;
    c.positive("devices.laser.rate_hz", laser.rate_hz)?;
    c.nonzero("devices.laser.points_per_profile", laser.points_per_profile)?;
    c.mount("devices.laser.mount", &laser.mount, robots)?;

    c.positive("devices.scanner.rate_hz", devices.scanner.rate_hz)
}

// -------------------------------------------------------------------------------------------
// Materials
// -------------------------------------------------------------------------------------------

/// The wire materials by name (`materials.toml`: `[materials.ER4043]`, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialTable {
    /// Materials by wire name (`"ER4043"`, `"ER70S-6"`, `"ER316L"`).
    pub materials: BTreeMap<String, Material>,
}

/// One wire material and its nominal deposition settings (REFERENCE.md §6, §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Wire diameter (mm).
    pub diameter_mm: f64,
    /// Shielding gas, free text (`"75% Ar / 25% CO2"`).
    pub shield_gas: String,
    /// Nominal travel speed (mm/s).
    pub travel_speed_mm_per_s: f64,
    /// Nominal wire-feed rate (inches per minute).
    pub feed_ipm: f64,
    /// Mean layer height at the nominal settings (mm).
    pub mean_layer_height_mm: f64,
    /// Offset of this material's feed-rate jobs on the weld source: see [`Material::job_number`].
    pub job_offset: u32,
    /// Fitted layer-height models, one per feed setting; may be empty.
    #[serde(default)]
    pub height_model: Vec<HeightModelFit>,
}

/// One fit of the layer-height model `ln(dh) = a ln(v) + b` (v in mm/s, dh in mm) at one
/// wire-feed setting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeightModelFit {
    /// The feed setting the fit was made at (ipm).
    pub feed_ipm: f64,
    /// Slope of ln(dh) over ln(v).
    pub a: f64,
    /// Intercept of ln(dh).
    pub b: f64,
}

impl HeightModelFit {
    /// The modelled layer height (mm) at a travel speed (mm/s): `exp(a ln(v) + b)`.
    pub fn layer_height_mm(&self, travel_speed_mm_per_s: f64) -> f64 {
        (self.a * travel_speed_mm_per_s.ln() + self.b).exp()
    }
}

impl Material {
    /// The height-model fit whose feed setting is nearest `feed_ipm` (the lower one on a
    /// tie); `None` when the material has no fits.
    pub fn height_fit(&self, feed_ipm: f64) -> Option<&HeightModelFit> {
        self.height_model
            .iter()
            .min_by(|x, y| (x.feed_ipm - feed_ipm).abs().total_cmp(&(y.feed_ipm - feed_ipm).abs()))
    }

    /// The weld-source job for a feed rate ([`crate::weld_job`]: feed-rate jobs exist in
    /// 10 ipm steps, so `round(feed_ipm / 10) + job_offset`, e.g. ER70S-6 at 100 ipm: 10 + 300
    /// = 310); `None` for a feed that is not a finite number of at least 0 ipm.
    pub fn job_for_feed(&self, feed_ipm: f64) -> Option<WeldJob> {
        WeldJob::for_feed(self.job_offset, feed_ipm)
    }

    /// The wire feed (ipm) a weld-source job of this material sets; `None` for a job below
    /// its offset.
    pub fn feed_for_job(&self, job: WeldJob) -> Option<f64> {
        job.feed_ipm(self.job_offset)
    }

    /// [`Self::job_for_feed`] as a number: negative or NaN feeds count as 0 ipm, a job past
    /// `u32::MAX` as `u32::MAX`.
    pub fn job_number(&self, feed_ipm: f64) -> u32 {
        let feed = if feed_ipm.is_nan() { 0.0 } else { feed_ipm.max(0.0) };
        self.job_for_feed(feed).map_or(u32::MAX, |j| j.0)
    }
}

impl MaterialTable {
    /// The embedded reference materials (`config/materials.toml`).
    pub fn reference() -> Self {
        Self::from_toml_str(REFERENCE_MATERIALS_TOML, REFERENCE_MATERIALS_SOURCE)
            .expect("embedded reference materials.toml parses and validates (unit-tested)")
    }

    /// Parses and validates a material table; `source_name` prefixes every error.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self> {
        let table: Self = parse_toml(text, source_name)?;
        table.validate(source_name)?;
        Ok(table)
    }

    /// Reads, parses and validates a material table file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = read_text(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The table as TOML (what a run records in `/run/config`).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self)
            .expect("a MaterialTable always serializes: string keys, no unit values")
    }

    /// The material called `name` (exact match); the error lists the known names.
    pub fn get(&self, name: &str) -> Result<&Material> {
        self.materials.get(name).ok_or_else(|| Error::Config {
            source_name: "material table".to_owned(),
            field: format!("materials.{name}"),
            message: format!(
                "unknown material `{name}`; known materials: {}",
                self.names().collect::<Vec<_>>().join(", ")
            ),
        })
    }

    /// The material names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.materials.keys().map(String::as_str)
    }

    /// Checks value ranges serde cannot express; errors are prefixed with `source_name`.
    pub fn validate(&self, source_name: &str) -> Result<()> {
        let c = Checker { source_name };
        if self.materials.is_empty() {
            return Err(c.error("materials", "expected at least one material, found none"));
        }
        for (name, material) in &self.materials {
            let field = format!("materials.{name}");
            c.positive(&format!("{field}.diameter_mm"), material.diameter_mm)?;
            c.non_empty(&format!("{field}.shield_gas"), &material.shield_gas)?;
            c.positive(&format!("{field}.travel_speed_mm_per_s"), material.travel_speed_mm_per_s)?;
            c.positive(&format!("{field}.feed_ipm"), material.feed_ipm)?;
            c.positive(&format!("{field}.mean_layer_height_mm"), material.mean_layer_height_mm)?;
            let job = material.job_number(material.feed_ipm);
            if job > MAX_FRONIUS_JOB {
                return Err(c.error(
                    format!("{field}.job_offset"),
                    format!(
                        "expected the job for the nominal feed ({} ipm) within 0..={MAX_FRONIUS_JOB}, found job {job}",
                        material.feed_ipm
                    ),
                ));
            }
            for (i, fit) in material.height_model.iter().enumerate() {
                let row = format!("{field}.height_model[{i}]");
                c.positive(&format!("{row}.feed_ipm"), fit.feed_ipm)?;
                c.finite(&format!("{row}.a"), fit.a)?;
                c.finite(&format!("{row}.b"), fit.b)?;
                if let Some(j) =
                    material.height_model[..i].iter().position(|f| f.feed_ipm == fit.feed_ipm)
                {
                    return Err(c.error(
                        format!("{row}.feed_ipm"),
                        format!(
                            "expected one fit per feed setting, found {} ipm again (first in height_model[{j}])",
                            fit.feed_ipm
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

// -------------------------------------------------------------------------------------------
// Parsing and checking helpers
// -------------------------------------------------------------------------------------------

/// Fixed-length arrays that refuse extra elements: serde's own `[T; N]` impl stops after N
/// elements and the toml deserializer does not complain about the rest, so
/// `h = [[0, 0, 1, 0, 0], ...]` would silently become `[0, 0, 1]`.
mod exact {
    use serde::de::{Deserialize, Deserializer, Error as _};

    struct Exact<T, const N: usize>([T; N]);

    impl<'de, T: Deserialize<'de>, const N: usize> Deserialize<'de> for Exact<T, N> {
        fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
            let values = Vec::<T>::deserialize(deserializer)?;
            let len = values.len();
            <[T; N]>::try_from(values).map(Exact).map_err(|_| {
                D::Error::custom(format!("invalid length {len}, expected an array of length {N}"))
            })
        }
    }

    pub(super) fn array<'de, D, T, const N: usize>(deserializer: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        Exact::<T, N>::deserialize(deserializer).map(|exact| exact.0)
    }

    pub(super) fn vec_of_arrays<'de, D, T, const N: usize>(
        deserializer: D,
    ) -> Result<Vec<[T; N]>, D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        let rows = Vec::<Exact<T, N>>::deserialize(deserializer)?;
        Ok(rows.into_iter().map(|exact| exact.0).collect())
    }

    pub(super) fn option_array<'de, D, T, const N: usize>(
        deserializer: D,
    ) -> Result<Option<[T; N]>, D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        Ok(Option::<Exact<T, N>>::deserialize(deserializer)?.map(|exact| exact.0))
    }

    pub(super) fn matrix<'de, D, T, const R: usize, const C: usize>(
        deserializer: D,
    ) -> Result<[[T; C]; R], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        let rows = Exact::<Exact<T, C>, R>::deserialize(deserializer)?;
        Ok(rows.0.map(|row| row.0))
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}

fn parse_toml<T: DeserializeOwned>(text: &str, source_name: &str) -> Result<T> {
    toml::from_str(text).map_err(|e| toml_error(text, source_name, &e))
}

/// A TOML syntax or shape error as an [`Error::Config`]: the field is the key path at the
/// error's position (best effort), the message starts with the line and column.
fn toml_error(text: &str, source_name: &str, e: &toml::de::Error) -> Error {
    let message = e.message().trim_end();
    let (field, message) = match e.span() {
        Some(span) => {
            let (line, column) = line_column(text, span.start);
            (key_path_at(text, span.start), format!("line {line}, column {column}: {message}"))
        }
        None => (String::new(), message.to_owned()),
    };
    Error::Config { source_name: source_name.to_owned(), field, message }
}

/// 1-based line and column (in characters) of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset.min(text.len())).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

/// The dotted key path (`robots.r1.h`, `materials.ER4043.height_model[2].a`) in force at a
/// byte offset of a TOML document: the last table header before it plus the key of the last
/// `key = value` line. A line-based scan, good for error messages on configuration files
/// (one key per line, multi-line arrays allowed), not a TOML parser.
fn key_path_at(text: &str, offset: usize) -> String {
    let mut table = String::new();
    let mut key: Option<String> = None;
    let mut array_counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut line_start = 0;
    for line in text.split_inclusive('\n') {
        if line_start > offset {
            break;
        }
        line_start += line.len();
        let code = line.split_once('#').map_or(line, |(code, _)| code).trim();
        if let Some((name, is_array)) = table_header(code) {
            table = if is_array {
                let count = array_counts.entry(name.clone()).or_insert(0);
                *count += 1;
                format!("{name}[{}]", *count - 1)
            } else {
                name
            };
            key = None;
        } else if let Some((k, _)) = code.split_once('=') {
            let k = k.trim();
            let is_key = !k.is_empty()
                && k.chars().all(|ch| ch.is_ascii_alphanumeric() || "_-.\"' ".contains(ch));
            if is_key {
                key = Some(k.to_owned());
            }
        }
    }
    match key {
        Some(key) if table.is_empty() => key,
        Some(key) => format!("{table}.{key}"),
        None => table,
    }
}

/// `[a.b]` -> (`a.b`, false), `[[a.b]]` -> (`a.b`, true); `None` for anything else,
/// including the rows of a multi-line array (`[0.0, 1.0, 0.0],`).
fn table_header(code: &str) -> Option<(String, bool)> {
    let (inner, is_array) = match code.strip_prefix("[[") {
        Some(rest) => (rest.strip_suffix("]]")?, true),
        None => (code.strip_prefix('[')?.strip_suffix(']')?, false),
    };
    let inner = inner.trim();
    let first = inner.chars().next()?;
    let starts_like_key = first.is_ascii_alphabetic() || matches!(first, '_' | '"' | '\'');
    if !starts_like_key || inner.contains(',') {
        return None;
    }
    Some((inner.split('.').map(str::trim).collect::<Vec<_>>().join("."), is_array))
}

/// Rounds to 6 decimals for messages (`0.98`, not `0.9800000000000001`).
fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// Builds [`Error::Config`] values for one source.
struct Checker<'a> {
    source_name: &'a str,
}

impl Checker<'_> {
    fn error(&self, field: impl Into<String>, message: impl Into<String>) -> Error {
        Error::Config {
            source_name: self.source_name.to_owned(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn count(&self, field: &str, found: usize, expected: usize, what: &str) -> Result<()> {
        if found == expected {
            Ok(())
        } else {
            Err(self.error(field, format!("expected {expected} entries ({what}), found {found}")))
        }
    }

    fn finite(&self, field: &str, value: f64) -> Result<()> {
        if value.is_finite() {
            Ok(())
        } else {
            Err(self.error(field, format!("expected a finite number, found {value}")))
        }
    }

    fn finite_all(&self, field: &str, values: &[f64]) -> Result<()> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(self.error(field, format!("expected finite numbers, found {values:?}")))
        }
    }

    fn positive(&self, field: &str, value: f64) -> Result<()> {
        if value.is_finite() && value > 0.0 {
            Ok(())
        } else {
            Err(self.error(field, format!("expected a positive number, found {value}")))
        }
    }

    fn non_negative(&self, field: &str, value: f64) -> Result<()> {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err(self.error(field, format!("expected zero or a positive number, found {value}")))
        }
    }

    /// A value in (0, 1] (emissivity, transmission).
    fn fraction(&self, field: &str, value: f64) -> Result<()> {
        if value > 0.0 && value <= 1.0 {
            Ok(())
        } else {
            Err(self.error(field, format!("expected a value in (0, 1], found {value}")))
        }
    }

    fn nonzero<T>(&self, field: &str, value: T) -> Result<()>
    where
        T: Copy + PartialEq + Default + std::fmt::Display,
    {
        if value == T::default() {
            Err(self.error(field, format!("expected a nonzero value, found {value}")))
        } else {
            Ok(())
        }
    }

    fn non_empty(&self, field: &str, value: &str) -> Result<()> {
        if value.trim().is_empty() {
            Err(self.error(field, "expected a non-empty string, found an empty one"))
        } else {
            Ok(())
        }
    }

    /// `what` is "a unit vector" or "a unit quaternion".
    fn unit(&self, field: &str, v: &[f64], tolerance: f64, what: &str) -> Result<()> {
        let length = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (length - 1.0).abs() <= tolerance {
            Ok(())
        } else {
            Err(self.error(field, format!("expected {what}, found length {}", round6(length))))
        }
    }

    fn rotation_matrix(&self, field: &str, r: &[[f64; 3]; 3]) -> Result<()> {
        for (i, row) in r.iter().enumerate() {
            self.finite_all(&format!("{field}[{i}]"), row)?;
        }
        for i in 0..3 {
            for j in i..3 {
                let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let expected = if i == j { 1.0 } else { 0.0 };
                if (dot - expected).abs() > ROTATION_TOLERANCE {
                    return Err(self.error(
                        field,
                        format!(
                            "expected a rotation matrix (orthonormal rows), found rows {i} and {j} \
                             with dot product {} instead of {expected}",
                            round6(dot)
                        ),
                    ));
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if det > 0.0 {
            Ok(())
        } else {
            Err(self.error(
                field,
                format!(
                    "expected a rotation matrix (determinant +1), found determinant {}",
                    round6(det)
                ),
            ))
        }
    }

    fn pose(&self, field: &str, pose: &Pose) -> Result<()> {
        self.finite_all(&format!("{field}.translation_mm"), &pose.translation_mm)?;
        self.unit(
            &format!("{field}.rotation_wxyz"),
            &pose.rotation_wxyz,
            UNIT_QUATERNION_TOLERANCE,
            "a unit quaternion",
        )
    }

    fn mount(
        &self,
        field: &str,
        mount: &str,
        robots: &BTreeMap<String, RobotConfig>,
    ) -> Result<()> {
        if robots.contains_key(mount) {
            Ok(())
        } else {
            let known = robots.keys().map(String::as_str).collect::<Vec<_>>().join(", ");
            Err(self
                .error(field, format!("expected the name of a robot ({known}), found `{mount}`")))
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    /// The (source, field, message) of a `Error::Config`, or a panic naming what came instead.
    fn config_error<T: std::fmt::Debug>(result: Result<T>) -> (String, String, String) {
        match result {
            Err(Error::Config { source_name, field, message, .. }) => (source_name, field, message),
            Err(other) => panic!("expected Error::Config, got {other:?}"),
            Ok(value) => panic!("expected an error, parsed {value:?}"),
        }
    }

    /// The reference cell text with one exact substring replaced (which must be present).
    fn cell_with(old: &str, new: &str) -> String {
        assert!(REFERENCE_CELL_TOML.contains(old), "cell.toml no longer contains {old:?}");
        REFERENCE_CELL_TOML.replacen(old, new, 1)
    }

    fn materials_with(old: &str, new: &str) -> String {
        assert!(
            REFERENCE_MATERIALS_TOML.contains(old),
            "materials.toml no longer contains {old:?}"
        );
        REFERENCE_MATERIALS_TOML.replacen(old, new, 1)
    }

    const R1_H: &str = "h = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], \
                        [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]]";

    #[test]
    fn reference_cell_parses_and_validates() {
        let cell =
            CellConfig::from_toml_str(REFERENCE_CELL_TOML, "cell.toml").expect("reference cell");
        assert_eq!(cell, CellConfig::reference());
        assert_eq!(cell.cell.name, "rpi-waam-testbed");
        assert_eq!(cell.robots.keys().map(String::as_str).collect::<Vec<_>>(), ["r1", "r2", "s1"]);
    }

    #[test]
    fn reference_cell_matches_published_kinematics() {
        let cell = CellConfig::reference();
        let r1 = &cell.robots["r1"];
        assert_eq!(r1.model, "MA2010-A0");
        assert_eq!(r1.group, "R1");
        assert_eq!(r1.dof, 6);
        assert_eq!(r1.h[0], [0.0, 0.0, 1.0]);
        assert_eq!(r1.h[3], [-1.0, 0.0, 0.0]);
        assert_eq!(r1.p_mm[3], [1082.0, 0.0, 200.0]);
        assert_eq!(r1.p_mm[6], [100.0, 0.0, 0.0]);
        assert_eq!(r1.pulses_per_deg[0], 1341.380023);
        assert_eq!(r1.pulses_per_deg[4], 980.2392898);
        assert_eq!(r1.velocity_limits_rad_per_s[5], 10.647);
        assert_eq!(r1.lower_limits_rad[2], -1.50098);
        // 7071 / 10^4 rounds to the same f64 as the literal 0.7071 (which clippy would take
        // for a sloppy FRAC_1_SQRT_2).
        let c = 7071.0 / 10_000.0;
        assert_eq!(r1.flange_rotation_wxyz, Some([0.0, c, 0.0, c]));
        assert_eq!(r1.tool_number, Some(12));
        assert_eq!(r1.world_from_base, Pose::IDENTITY);

        let r2 = &cell.robots["r2"];
        assert_eq!(r2.model, "MA1440-A0");
        assert_eq!(r2.p_mm[2], [0.0, 0.0, 614.0]);
        assert_eq!(r2.p_mm[4], [640.0, 0.0, 0.0]);
        assert_eq!(r2.pulses_per_deg[3], 969.9555508);
        assert_eq!(r2.tool_number, Some(2));
        assert_eq!(r2.flange_rotation_wxyz, None);
        assert_eq!(r2.world_from_base.translation_mm, [2700.0, -340.0, 80.0]);
        assert_eq!(r2.world_from_base.rotation_wxyz, [0.0, 0.0, 0.0, 1.0]);

        let s1 = &cell.robots["s1"];
        assert_eq!(s1.model, "D500B");
        assert_eq!(s1.group, "S1");
        assert_eq!(s1.dof, 2);
        assert_eq!(s1.h, [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]);
        assert_eq!(s1.p_mm, [[0.0, 0.0, 380.0], [0.0, 0.0, 150.0], [0.0, 0.0, 0.0]]);
        assert_eq!(s1.pulses_per_deg, [1994.296925, 1376.711214]);
        assert_eq!(s1.velocity_limits_rad_per_s, [1.4, 2.8]);
        assert_eq!(s1.tool_number, None);
        assert_eq!(s1.world_from_base.translation_mm, [1651.831, -908.336, -807.234]);
    }

    #[test]
    fn reference_cell_matches_published_tools_and_devices() {
        let cell = CellConfig::reference();
        let torch = &cell.tools["torch"];
        assert_eq!(torch.mount, "r1");
        assert_eq!(torch.flange_from_tcp.translation_mm, [-44.37, 0.0, 470.0]);
        assert_eq!(
            torch.flange_from_tcp.rotation,
            [[-0.927, 0.0, -0.375], [0.0, -1.0, 0.0], [-0.375, 0.0, 0.927]]
        );
        assert_eq!(torch.stickout_mm, Some(15.0));
        let plate = &cell.tools["plate"];
        assert_eq!(plate.mount, "s1");
        assert_eq!(plate.flange_from_tcp.translation_mm, [0.0, 0.0, 50.0]);
        assert_eq!(plate.flange_from_tcp.rotation, Transform::IDENTITY.rotation);

        let d = &cell.devices;
        assert_eq!(d.controller.kind, ControllerKind::Dx200);
        assert_eq!(d.controller.address, "127.0.0.1");
        assert_eq!(d.controller.hses_port, 10040);
        assert_eq!(d.controller.hses_file_port, 10041);
        assert_eq!(d.controller.feedback_port, 11000);
        assert_eq!(d.controller.feedback_rate_hz, 250.0);
        assert_eq!(d.controller.ftp_user, "ftp");
        assert_eq!(d.weld_source.kind, WeldSourceKind::FroniusTpsi);
        assert_eq!(d.weld_source.write_base_register, 61440);
        assert_eq!(d.weld_source.read_base_register, 61696);
        assert_eq!(d.weld_source.register_count, 30);
        assert_eq!(d.weld_source.cycle_hz, 100.0);
        assert_eq!(d.ir_camera.kind, IrCameraKind::FlirA320);
        assert_eq!((d.ir_camera.width_px, d.ir_camera.height_px), (320, 240));
        assert_eq!(d.ir_camera.fx_px, 724.708);
        assert_eq!(d.ir_camera.fy_px, 722.781);
        assert_eq!(d.ir_camera.cx_px, 177.986);
        assert_eq!(d.ir_camera.cy_px, 137.794);
        assert_eq!(d.ir_camera.planck_r, 6396.61);
        assert_eq!(d.ir_camera.j0, 8400.29);
        assert_eq!(d.ir_camera.emissivity, 0.13);
        assert_eq!(d.ir_camera.mount, "r2");
        assert_eq!(d.microphone.rate_hz, 44100);
        assert_eq!(d.current_clamp.averaging_factor(), 100);
        assert_eq!(d.mocap.rate_hz, 240.0);
        assert_eq!(d.laser.rate_hz, 140.0);
        assert_eq!(d.laser.points_per_profile, 1024);
        assert_eq!(d.scanner.rate_hz, 7.0);
        assert_eq!(
            cell.log,
            LogConfig {
                chunk_flush_ms: 50,
                chunk_max_bytes: 4_194_304,
                channel_capacity: 4096,
                channel_max_bytes: 67_108_864,
                zstd_level: -5,
            }
        );
    }

    #[test]
    fn log_table_is_optional_and_defaults_match_design() {
        let start = REFERENCE_CELL_TOML.find("[log]").expect("cell.toml has a [log] table");
        let cell = CellConfig::from_toml_str(&REFERENCE_CELL_TOML[..start], "cell.toml")
            .expect("cell without [log]");
        assert_eq!(cell.log, LogConfig::default());
        assert_eq!(LogConfig::default().chunk_max_bytes, 4 * 1024 * 1024);

        let text = cell_with("chunk_max_bytes = 4194304\n", "");
        let cell = CellConfig::from_toml_str(&text, "cell.toml").expect("partial [log]");
        assert_eq!(cell.log.chunk_max_bytes, 4_194_304);
    }

    #[test]
    fn loads_the_file_on_disk() {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/cell.toml");
        assert_eq!(CellConfig::load(&path).expect("config/cell.toml"), CellConfig::reference());
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/materials.toml");
        assert_eq!(
            MaterialTable::load(&path).expect("config/materials.toml"),
            MaterialTable::reference()
        );
    }

    #[test]
    fn missing_file_is_an_io_error_naming_the_path() {
        let path = PathBuf::from("/nonexistent/waam/cell.toml");
        match CellConfig::load(&path) {
            Err(Error::Io { path: p, .. }) => assert_eq!(p, path),
            other => panic!("expected Error::Io, got {other:?}"),
        }
    }

    #[test]
    fn too_few_joint_axes_names_the_field() {
        let five = "h = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]";
        let (source, field, message) =
            config_error(CellConfig::from_toml_str(&cell_with(R1_H, five), "cell.toml"));
        assert_eq!(source, "cell.toml");
        assert_eq!(field, "robots.r1.h");
        assert!(message.contains("expected 6") && message.contains("found 5"), "{message}");
    }

    #[test]
    fn five_component_axis_names_the_field_and_line() {
        // serde's own [f64; 3] would take the first three and ignore the rest.
        let bad = R1_H.replacen("[0.0, 0.0, 1.0]", "[0.0, 0.0, 1.0, 0.0, 0.0]", 1);
        let text = cell_with(R1_H, &bad);
        let line = text[..text.find(&bad).expect("replaced")].matches('\n').count() + 1;
        let (_, field, message) = config_error(CellConfig::from_toml_str(&text, "cell.toml"));
        assert_eq!(field, "robots.r1.h");
        assert!(message.starts_with(&format!("line {line}, ")), "{message}");
        assert!(message.contains("invalid length 5, expected an array of length 3"), "{message}");
    }

    #[test]
    fn non_unit_axis_names_the_element() {
        let bad = R1_H.replacen("[0.0, -1.0, 0.0]", "[0.0, -0.98, 0.0]", 1);
        let (_, field, message) =
            config_error(CellConfig::from_toml_str(&cell_with(R1_H, &bad), "cell.toml"));
        assert_eq!(field, "robots.r1.h[2]");
        assert_eq!(message, "expected a unit vector, found length 0.98");
    }

    #[test]
    fn unknown_key_names_the_key() {
        let text =
            cell_with("model = \"MA2010-A0\"\n", "model = \"MA2010-A0\"\ncolour = \"orange\"\n");
        let (_, field, message) = config_error(CellConfig::from_toml_str(&text, "cell.toml"));
        assert_eq!(field, "robots.r1.colour");
        assert!(message.contains("unknown field `colour`"), "{message}");
    }

    #[test]
    fn unknown_device_kind_is_refused() {
        let text = cell_with("kind = \"dx200\"", "kind = \"yrc1000\"");
        let (_, field, message) = config_error(CellConfig::from_toml_str(&text, "cell.toml"));
        assert_eq!(field, "devices.controller.kind");
        assert!(message.contains("yrc1000"), "{message}");
    }

    #[test]
    fn other_invalid_values_name_their_fields() {
        let cases = [
            (
                "rotation_wxyz = [0.0, 0.0, 0.0, 1.0]",
                "rotation_wxyz = [0.0, 0.0, 0.0, 0.9]",
                "robots.r2.world_from_base.rotation_wxyz",
            ),
            (
                "velocity_limits_rad_per_s = [1.4, 2.8]",
                "velocity_limits_rad_per_s = [1.4, 0.0]",
                "robots.s1.velocity_limits_rad_per_s[1]",
            ),
            (
                "upper_limits_rad = [1.65806, 1267.75]",
                "upper_limits_rad = [-2.0, 1267.75]",
                "robots.s1.lower_limits_rad[0]",
            ),
            (
                "pulses_per_deg = [1994.296925, 1376.711214]",
                "pulses_per_deg = [1994.296925]",
                "robots.s1.pulses_per_deg",
            ),
            ("mount = \"r1\"", "mount = \"r9\"", "tools.torch.mount"),
            (
                "[0.0, -1.0, 0.0], [-0.375",
                "[0.0, -1.0, 0.5], [-0.375",
                "tools.torch.flange_from_tcp.rotation",
            ),
            ("hses_port = 10040", "hses_port = 0", "devices.controller.hses_port"),
            ("rate_hz = 30.0", "rate_hz = 0.0", "devices.ir_camera.rate_hz"),
            ("emissivity = 0.13", "emissivity = 1.3", "devices.ir_camera.emissivity"),
            ("raw_rate_hz = 100000", "raw_rate_hz = 100500", "devices.current_clamp.raw_rate_hz"),
            ("register_count = 30", "register_count = 200", "devices.weld_source.register_count"),
            ("group = \"R2\"", "group = \"R1\"", "robots.r2.group"),
        ];
        for (old, new, expected_field) in cases {
            let (_, field, message) =
                config_error(CellConfig::from_toml_str(&cell_with(old, new), "cell.toml"));
            assert_eq!(field, expected_field, "{old:?} -> {new:?}: {message}");
        }
    }

    #[test]
    fn cell_round_trips_through_toml() {
        let cell = CellConfig::reference();
        let text = cell.to_toml_string();
        let back = CellConfig::from_toml_str(&text, "round-trip").expect("serialized cell parses");
        assert_eq!(back, cell);
        let text = toml::to_string(&cell).expect("serializes");
        assert_eq!(CellConfig::from_toml_str(&text, "round-trip").expect("parses"), cell);
    }

    #[test]
    fn reference_materials_match_published_table() {
        let table = MaterialTable::from_toml_str(REFERENCE_MATERIALS_TOML, "materials.toml")
            .expect("materials");
        assert_eq!(table, MaterialTable::reference());
        assert_eq!(table.names().collect::<Vec<_>>(), ["ER316L", "ER4043", "ER70S-6"]);

        let al = table.get("ER4043").expect("ER4043");
        assert_eq!(al.diameter_mm, 1.2);
        assert_eq!(al.shield_gas, "100% Ar");
        assert_eq!(al.travel_speed_mm_per_s, 9.0);
        assert_eq!(al.feed_ipm, 110.0);
        assert_eq!(al.mean_layer_height_mm, 1.05);
        assert_eq!(al.height_model.len(), 4, "ER4043 has no 250 ipm fit");
        let fit = al.height_fit(100.0).expect("ER4043 has fits");
        assert_eq!((fit.feed_ipm, fit.a, fit.b), (100.0, -0.620, 1.849));
        assert_eq!(al.height_fit(250.0).expect("fits").feed_ipm, 200.0);
        assert_eq!(al.height_fit(130.0).expect("fits").feed_ipm, 140.0);
        assert_eq!(
            al.height_fit(120.0).expect("fits").feed_ipm,
            100.0,
            "ties go to the lower feed"
        );
        // exp(1.849) * 9^-0.620, computed independently: 1.626972.
        assert!((fit.layer_height_mm(9.0) - 1.626_972).abs() < 1e-5);
        assert_eq!(al.job_number(110.0), 211);

        let steel = table.get("ER70S-6").expect("ER70S-6");
        assert_eq!(steel.diameter_mm, 0.9);
        assert_eq!(steel.shield_gas, "75% Ar / 25% CO2");
        assert_eq!(steel.job_number(100.0), 310);
        assert_eq!(steel.height_model.len(), 5);
        let fit = steel.height_fit(250.0).expect("fits");
        assert_eq!((fit.feed_ipm, fit.a, fit.b), (250.0, -0.271, 1.032));

        let stainless = table.get("ER316L").expect("ER316L");
        assert_eq!(stainless.feed_ipm, 130.0);
        assert_eq!(stainless.mean_layer_height_mm, 1.2);
        assert_eq!(stainless.job_number(130.0), 413);
        let fit = stainless.height_fit(160.0).expect("fits");
        assert_eq!((fit.a, fit.b), (-0.319, 1.024));
    }

    #[test]
    fn unknown_material_lists_known_names() {
        let table = MaterialTable::reference();
        let (_, field, message) = config_error(table.get("ER5356"));
        assert_eq!(field, "materials.ER5356");
        assert!(message.contains("ER316L, ER4043, ER70S-6"), "{message}");
    }

    #[test]
    fn invalid_materials_name_their_fields() {
        let text = materials_with("diameter_mm = 1.2", "diameter_mm = -1.2");
        let (source, field, _) =
            config_error(MaterialTable::from_toml_str(&text, "materials.toml"));
        assert_eq!(
            (source.as_str(), field.as_str()),
            ("materials.toml", "materials.ER4043.diameter_mm")
        );

        let text = materials_with("a = -0.507\n", "a = -0.507\nc = 1.0\n");
        let (_, field, message) =
            config_error(MaterialTable::from_toml_str(&text, "materials.toml"));
        assert_eq!(field, "materials.ER4043.height_model[1].c");
        assert!(message.contains("unknown field `c`"), "{message}");

        let text = materials_with("feed_ipm = 140.0\na = -0.507", "feed_ipm = 100.0\na = -0.507");
        let (_, field, _) = config_error(MaterialTable::from_toml_str(&text, "materials.toml"));
        assert_eq!(field, "materials.ER4043.height_model[1].feed_ipm");

        let text = materials_with("job_offset = 400", "job_offset = 990");
        let (_, field, _) = config_error(MaterialTable::from_toml_str(&text, "materials.toml"));
        assert_eq!(field, "materials.ER316L.job_offset");
    }

    #[test]
    fn materials_round_trip_through_toml() {
        let table = MaterialTable::reference();
        let back =
            MaterialTable::from_toml_str(&table.to_toml_string(), "round-trip").expect("parses");
        assert_eq!(back, table);
    }

    #[test]
    fn key_path_scan_follows_headers_and_multiline_arrays() {
        let text = "top = 1\n[a.b]\nx = [\n  [1, 2],\n]\n[[c.d]]\ny = 1\n[[c.d]]\nz = 2\n";
        assert_eq!(key_path_at(text, 0), "top");
        let row = text.find("[1, 2]").expect("row");
        assert_eq!(key_path_at(text, row), "a.b.x");
        let z = text.find("z =").expect("z");
        assert_eq!(key_path_at(text, z), "c.d[1].z");
        assert_eq!(line_column(text, z), (9, 1));
    }
}
