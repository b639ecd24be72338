//! A print on the virtual cell, in process: the whole chain from a part to a recorded run.
//!
//! slice → plan → program, then per layer: the INFORM job is recorded as uploaded
//! (`/controller/job`), parsed and run by the virtual controller ([`crate::sim::controller`])
//! on the simulation clock; its arc events drive the virtual weld source through the WeldCom
//! register map ([`crate::protocol::weldcom`], `/weld/command`); the world model deposits
//! the bead while the arc burns; the sensors sample the world at their rates (joints 250 Hz,
//! weld state 100 Hz, clamp current 1 kHz, audio 44.1 kHz, IR 30 FPS, motion capture 240 Hz);
//! after the last layer the scanner scans the as-built part. Everything goes into
//! `runs/<run_id>/session.mcap`, with layer and arc events, clock-sync rows and the
//! configuration.
//!
//! The devices and the drivers talk over real sockets: job upload over FTP, host control over
//! HSES (UDP), the joint feedback stream (UDP) and the weld source's Modbus TCP, on ephemeral
//! loopback ports ([`Ports::Ephemeral`]) or on the ports of `cell.toml` ([`Ports::Cell`]).
//! The cell and the drivers share one simulation clock (lockstep), so a run is reproducible
//! from its seed and runs many times faster than real time.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use nalgebra::{Point3, Translation3, UnitQuaternion};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::{CellKinematics, Iso};
use waam_pipeline::plan::stage::{PlanFile, plan_rows};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::from_plan::cell_groups;
use waam_pipeline::program::inform;
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate};
use waam_pipeline::slice::stage::slices_to_rows_of;
use waam_pipeline::slice::{SliceConfig, slice_source};
use waam_pipeline::vec3::Vec3;
use waam_schemas::Timestamp;
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{CloseReport, LogWriter, Publisher, WriterOptions};
use waam_schemas::rows::{
    AudioChunk, ClockSync, ControllerJob, ControllerStatus, CurrentSample, IrFrame, JointState,
    LaserProfile, LayerWaypoint, MocapFrame, PartPlacement, ProgramText, Row, RunConfig, RunEvent,
    RunEventKind, ScanFrame, SlicePoint, StageVersion, TruthBead, TruthLayer, TruthStickout,
    WeldCommand, WeldState,
};
use waam_schemas::run_id::RunId;

use crate::net::feedback::{FeedbackReceiver, FeedbackSender};
use crate::net::hses::{HsesClient, HsesServer, exchange};
use crate::net::modbus::ModbusWeldLink;
use crate::protocol::feedback::{Feedback, SequenceEvent, StatusFlags};
use crate::protocol::hses::{JobName, ReplyBody, Request, Switch};
use crate::sensors::{
    CellView, Clock, SensorSource, VirtualClamp, VirtualIrCamera, VirtualLaser, VirtualMicrophone,
    VirtualMocap,
};
use crate::sim::controller::{Axes, ControllerEvent, Interpreter};
use crate::sim::deposition::{Deposition, DepositionModel};
use crate::virtual_cell::feedback_datagram;
use crate::watch::{StreamWatch, WatchEvent};
use crate::{Error, Result};

/// The addresses the virtual devices listen on: FTP, HSES, the driver's feedback port, Modbus.
pub(crate) fn service_addresses(cell: &CellConfig, ports: Ports) -> Result<[SocketAddr; 4]> {
    let any = SocketAddr::from(([127, 0, 0, 1], 0));
    if ports == Ports::Ephemeral {
        return Ok([any; 4]);
    }
    let ip = |field: &str, address: &str| -> Result<std::net::IpAddr> {
        let ip = if address == "localhost" {
            std::net::IpAddr::from([127, 0, 0, 1])
        } else {
            address.parse().map_err(|_| {
                Error::Invalid(format!("cell.toml: {field} = {address:?} is not an IP address"))
            })?
        };
        if !ip.is_loopback() {
            return Err(Error::Invalid(format!(
                "cell.toml: {field} = {address:?} is not a loopback address: the virtual cell \
                 serves on this machine only, and a print against real devices needs the drivers \
                 on the wall clock, which is not built yet"
            )));
        }
        Ok(ip)
    };
    let c = &cell.devices.controller;
    let w = &cell.devices.weld_source;
    let cip = ip("devices.controller.address", &c.address)?;
    let wip = ip("devices.weld_source.address", &w.address)?;
    Ok([
        SocketAddr::new(cip, c.ftp_port),
        SocketAddr::new(cip, c.hses_port),
        SocketAddr::new(std::net::IpAddr::from([127, 0, 0, 1]), c.feedback_port),
        SocketAddr::new(wip, w.modbus_port),
    ])
}

/// What to print.
#[derive(Debug, Clone)]
pub struct PrintOptions {
    /// A test part name or a mesh file.
    pub part: String,
    pub material: String,
    pub runs_dir: PathBuf,
    /// Print at most this many layers.
    pub max_layers: Option<usize>,
    pub slice: SliceConfig,
    pub plan: PlanConfig,
    /// Seed of every random process of the virtual cell.
    pub seed: u64,
    /// Render IR frames (the costliest sensor).
    pub ir: bool,
    /// Pace the simulation at this multiple of real time (`None`: as fast as it goes).
    pub speed: Option<f64>,
    /// Injected faults (none by default).
    pub faults: Faults,
    /// Where the virtual devices listen and the drivers connect.
    pub ports: Ports,
    /// Set from outside (Ctrl-C): the print stops as an operator stop does: arc off, robot
    /// held, the log closed with everything recorded so far.
    pub stop: Option<Arc<AtomicBool>>,
    /// Closed loop (the default): the IR tracker picks each next layer's dense slice (needs
    /// `ir`). Open loop prints a fixed nominal increment while the tracker still runs and
    /// records what it would choose, for comparison.
    pub closed_loop: bool,
    /// The tracker's settings.
    pub track: waam_pipeline::track::TrackConfig,
}

/// Where the virtual devices listen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Ports {
    /// Ephemeral ports on 127.0.0.1 (tests: many prints at once).
    #[default]
    Ephemeral,
    /// The addresses and ports of `cell.toml` (`[devices.controller]`, `[devices.weld_source]`).
    Cell,
}

/// Faults the virtual cell injects, for tests and drills. Every one shows in `/run/event`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Loss and reordering of the joint-feedback datagrams.
    pub feedback: crate::net::feedback::UdpFaults,
    /// The controller stops sending feedback this many simulated seconds into the print.
    pub feedback_silence_after_s: Option<f64>,
    /// The weld source's Modbus server goes down at this simulated time (s) for this long (s):
    /// no replies, connections refused.
    pub modbus_outage_s: Option<(f64, f64)>,
    /// A servo fault: from this simulated time (s) the welding robot's joint 1 drifts from its
    /// commanded value at this rate (rad/s), as a failing drive or a collision would make it.
    pub welder_drift: Option<(f64, f64)>,
    /// Job uploads refused or cut off by the controller's FTP server.
    pub ftp: crate::net::ftp::FtpFaults,
    /// A sensor stops delivering: its topic (`/current/samples`, `/audio/chunk`, `/ir/frame`,
    /// `/mocap/markers`, `/laser/profile`), from this simulated time (s), for this long (s).
    pub sensor_stall: Option<(&'static str, f64, f64)>,
}

impl Faults {
    /// Whether `topic`'s sensor is stalled at simulated time `t_s`.
    fn stalled(&self, topic: &str, t_s: f64) -> bool {
        self.sensor_stall
            .is_some_and(|(s, from, len)| s == topic && t_s >= from && t_s < from + len)
    }
}

/// How far the torch may leave the planned path while welding before the interlock stops
/// the arc and holds the robot (mm, *assumed*; DESIGN.md §4 "a configured tolerance").
pub const PATH_DEVIATION_LIMIT_MM: f64 = 2.0;

/// How long the weld state may stay unknown while the arc should burn before the interlock
/// holds the robot (issue 5: 200 ms).
pub const WELD_UNKNOWN_LIMIT_S: f64 = 0.2;

/// Tries per job upload before the print stops with a fault.
pub const UPLOAD_ATTEMPTS: u32 = 3;

/// How long the joint feedback may stay silent before the interlock stops the arc and holds
/// the robot (DESIGN.md §4).
pub const FEEDBACK_SILENCE_LIMIT_S: f64 = 0.1;

impl Default for PrintOptions {
    fn default() -> Self {
        PrintOptions {
            part: "blade".into(),
            material: "ER4043".into(),
            runs_dir: PathBuf::from("runs"),
            max_layers: None,
            slice: SliceConfig::default(),
            plan: PlanConfig::default(),
            seed: 1,
            ir: true,
            speed: None,
            faults: Faults::default(),
            ports: Ports::default(),
            stop: None,
            closed_loop: true,
            track: waam_pipeline::track::TrackConfig::default(),
        }
    }
}

/// Progress of a print, for a progress bar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrintProgress {
    pub layer: usize,
    pub layers: usize,
    pub sim_time_s: f64,
}

/// What was printed.
#[derive(Debug, Clone)]
pub struct PrintReport {
    pub run_id: RunId,
    pub path: PathBuf,
    pub log: CloseReport,
    pub layers: usize,
    pub sim_time_s: f64,
    pub arc_time_s: f64,
    pub wall_time_s: f64,
    /// Rows each virtual device reports having sent, by topic.
    pub sent: Vec<(&'static str, u64)>,
    /// True mean bead height per layer (mm), from the world model.
    pub true_layer_heights_mm: Vec<f64>,
    /// CPU time of the log writer thread and of the whole process (s), where the OS tells
    /// (Linux `/proc`).
    pub recorder_cpu_s: Option<f64>,
    pub process_cpu_s: Option<f64>,
    /// Why the print stopped early (the interlock), if it did.
    pub interrupted: Option<String>,
    /// Feedback datagrams the controller sent and the injector dropped; what the driver saw.
    pub feedback_sent: u64,
    pub feedback_dropped: u64,
    pub feedback_stats: crate::protocol::feedback::SequenceStats,
    /// The largest distance of the fed-back torch from the planned path while welding (mm).
    pub worst_deviation_mm: f64,
}

/// CPU seconds (user + system) from a `/proc/.../stat` line.
fn stat_cpu_seconds(stat: &str) -> Option<f64> {
    // Fields after the parenthesised command start at field 3; utime is 14, stime 15.
    let rest = stat.get(stat.rfind(')')? + 2..)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on the Linux kernels this runs on.
    Some(ticks / 100.0)
}

/// CPU seconds of this process's thread named `name`, if any.
fn thread_cpu_seconds(name: &str) -> Option<f64> {
    let tasks = std::fs::read_dir("/proc/self/task").ok()?;
    for t in tasks.flatten() {
        let comm = std::fs::read_to_string(t.path().join("comm")).unwrap_or_default();
        if comm.trim_end() == name {
            return stat_cpu_seconds(&std::fs::read_to_string(t.path().join("stat")).ok()?);
        }
    }
    None
}

fn process_cpu_seconds() -> Option<f64> {
    stat_cpu_seconds(&std::fs::read_to_string("/proc/self/stat").ok()?)
}

/// Rows of one topic collected into messages of `batch` rows.
struct Batch<R: Row> {
    publisher: Publisher<R>,
    rows: Vec<R>,
    batch: usize,
    /// Newest rows held back from each message, so late arrivals still find their place.
    keep: usize,
    sent: u64,
}

impl Batch<JointState> {
    /// A row that arrived out of order: into its place among the pending rows, or as a
    /// message of its own when its batch has gone.
    fn push_late(&mut self, row: JointState) -> Result<()> {
        match self.rows.first() {
            Some(first) if row.t_ns >= first.t_ns => {
                let i = self.rows.partition_point(|r| r.t_ns <= row.t_ns);
                self.rows.insert(i, row);
                Ok(())
            }
            _ => {
                let t = row.t_ns;
                self.publisher.publish_blocking(&[row], t)?;
                self.sent += 1;
                Ok(())
            }
        }
    }
}

impl<R: Row> Batch<R> {
    fn new(log: &LogWriter, batch: usize) -> Result<Self> {
        Ok(Batch {
            publisher: log.publisher::<R>()?,
            rows: Vec::with_capacity(batch),
            batch,
            keep: 0,
            sent: 0,
        })
    }

    /// Holds the newest `keep` rows back from every message (a reorder window).
    fn with_reorder_window(mut self, keep: usize) -> Self {
        self.keep = keep;
        self
    }

    fn push(&mut self, row: R) -> Result<()> {
        self.rows.push(row);
        if self.keep > 0 && self.rows.len() >= self.batch + self.keep {
            let rest = self.rows.split_off(self.batch);
            let t = self.rows.last().map_or(0, |r| r.t_ns());
            self.publisher.publish_blocking(&self.rows, t)?;
            self.sent += self.rows.len() as u64;
            self.rows = rest;
        } else if self.keep == 0 && self.rows.len() >= self.batch {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        if let Some(last) = self.rows.last() {
            let t = last.t_ns();
            self.publisher.publish_blocking(&self.rows, t)?;
            self.sent += self.rows.len() as u64;
            self.rows.clear();
        }
        Ok(())
    }
}

fn now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

pub fn print(
    opts: &PrintOptions,
    cell: &CellConfig,
    materials: &MaterialTable,
    progress: &mut dyn FnMut(PrintProgress),
) -> Result<PrintReport> {
    let wall0 = Instant::now();
    let material = materials.get(&opts.material)?;
    // The stages, exactly as `waam slice | plan | program` run them.
    let (slices, mesh) =
        slice_source(&opts.part, waam_pipeline::mesh::Units::Mm, &opts.slice, false, &mut |_| {})?;
    let plan_cfg =
        PlanConfig { max_layers: opts.max_layers.or(opts.plan.max_layers), ..opts.plan.clone() };
    // Every layer a fixed nominal increment of dense slices (open loop; the closed loop
    // starts from the same first layer and then follows the tracker).
    let slice_step_mm = match (slices.layers.first(), slices.layers.get(1)) {
        (Some(a), Some(b)) => (b.height_mm - a.height_mm).max(1e-6),
        _ => 0.1,
    };
    let dh = waam_pipeline::plan::layer_height_mm(material, &plan_cfg);
    let nominal_increment = (dh / slice_step_mm).round().max(1.0) as u32;
    // As many layers as the plan's own picks, starting from its first.
    let plan_picks = waam_pipeline::plan::pick_layers(&slices.layers, dh, plan_cfg.max_layers);
    let fixed: Vec<usize> = plan_picks
        .first()
        .map(|f| {
            (0..plan_picks.len())
                .map(|k| f + k * nominal_increment as usize)
                .take_while(|s| *s < slices.layers.len())
                .collect()
        })
        .unwrap_or_default();
    let plan_cfg = PlanConfig { slices: Some(fixed), ..plan_cfg };
    let motion = plan(&slices.layers, cell, material, &plan_cfg)?;
    let rows = plan_rows(&motion);
    let t0 = now_ns();
    let run_id = RunId::new(
        Timestamp(t0),
        &slices.source,
        &opts.material,
        (t0 as u32) ^ std::process::id(),
    )?;
    let stages = vec![
        StageVersion {
            name: "slice".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            config_hash: slices.config.hash(),
        },
        StageVersion {
            name: "plan".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            config_hash: motion.config_hash.clone(),
        },
    ];
    let run = RunConfig {
        t_ns: t0,
        run_id: run_id.to_string(),
        cell_toml: cell.to_toml_string(),
        materials_toml: materials.to_toml_string(),
        part: slices.source.clone(),
        material: opts.material.clone(),
        waam_version: env!("CARGO_PKG_VERSION").into(),
        stages,
    };
    let t = motion.placement.plate_from_part.translation.vector;
    let q = motion.placement.plate_from_part.rotation.quaternion();
    let placement = PartPlacement {
        t_ns: t0,
        part: slices.source.clone(),
        plate_from_part_translation_mm: vec![t.x, t.y, t.z],
        plate_from_part_rotation_wxyz: vec![q.w, q.i, q.j, q.k],
        footprint_centre_mm: motion.placement.footprint_centre_mm.as_slice().to_vec(),
    };
    let program_options = ProgramOptions {
        dialect: Dialect::Inform,
        date: waam_schemas::time::utc_date_time(Timestamp(t0)),
        ..Default::default()
    };
    let plan_file =
        PlanFile { run: run.clone(), placement: placement.clone(), layers: rows.clone() };
    let jobs = generate(&plan_file, &program_options)?;
    let closed_loop = opts.closed_loop && opts.ir;
    // The dense slices printed: the plan's fixed increments, or the tracker's choices.
    let mut picks: Vec<usize> = motion.layers.iter().map(|l| l.slice_layer as usize).collect();

    // The virtual devices' services and the drivers' ends, before anything is written: a
    // busy port or a wrong address leaves no half-made run behind.
    let [ftp_bind, hses_bind, feedback_bind, modbus_bind] = service_addresses(cell, opts.ports)?;
    // The joint feedback goes over UDP on loopback, from the virtual controller to the driver.
    let mut feedback_rx = FeedbackReceiver::bind(feedback_bind)?;
    let mut feedback_tx = FeedbackSender::new(feedback_rx.local_addr()?, opts.faults.feedback)?;
    // The controller's FTP server for job upload, on loopback.
    let ftp = crate::net::ftp::FtpJobServer::start_on(
        ftp_bind,
        &cell.devices.controller.ftp_user,
        &cell.devices.controller.ftp_password,
        opts.faults.ftp,
    )?;
    // Host control over HSES on loopback, from the driver to the virtual controller.
    let mut hses_server = HsesServer::bind(hses_bind)?;
    let mut hses_client = HsesClient::connect(hses_server.local_addr()?)?;
    // The weld source behind its Modbus TCP server on loopback; the driver cycles at 100 Hz.
    let mut weld = ModbusWeldLink::start_on(modbus_bind, opts.seed ^ 0x5eed)?;
    let dir = opts.runs_dir.join(run_id.as_str());
    std::fs::create_dir_all(&dir).map_err(|e| Error::Io { path: dir.clone(), source: e })?;
    let log = LogWriter::create(dir.join("session.mcap"), WriterOptions::from(&cell.log))?;
    // Ground truth goes beside the session log, never into it.
    let truth = LogWriter::create(dir.join("truth.mcap"), WriterOptions::from(&cell.log))?;
    let mut truth_stickout = Batch::<TruthStickout>::new(&truth, 25)?;
    let truth_layer = truth.publisher::<TruthLayer>()?;
    log.attach("cell.toml", "application/toml", run.cell_toml.clone().into_bytes(), t0)?;
    log.attach("materials.toml", "application/toml", run.materials_toml.clone().into_bytes(), t0)?;
    let stl = mesh
        .encode(waam_pipeline::mesh::Format::StlBinary)
        .map_err(|e| Error::Io { path: dir.join("session.mcap"), source: e })?;
    log.attach("part.stl", "model/stl", stl, t0)?;
    log.publisher::<RunConfig>()?.publish_blocking(std::slice::from_ref(&run), t0)?;
    log.publisher::<PartPlacement>()?.publish_blocking(std::slice::from_ref(&placement), t0)?;
    // The plan the print follows, so the run replays from its own log: dense slices (the
    // tracker picks layers from them) and the coordinated waypoints.
    {
        let slices_pub = log.publisher::<SlicePoint>()?;
        for rows in slices_to_rows_of(&slices.layers) {
            slices_pub.publish_blocking(&rows, t0)?;
        }
    }
    // Programs and waypoints as each layer is planned (all at once in open loop).
    let program_pub = log.publisher::<ProgramText>()?;
    let motion_pub = log.publisher::<LayerWaypoint>()?;
    let mut track_frames = Batch::<waam_schemas::rows::TrackFrame>::new(&log, 30)?;
    let track_layer_pub = log.publisher::<waam_schemas::rows::TrackLayer>()?;
    let mut next_slice: Option<usize> = None;
    // The tracker stage, fed the same events and frames a replay reads from the log; what it
    // needs besides them is recorded as `track.json`.
    let track_inputs = waam_pipeline::track::TrackInputs {
        config: opts.track.clone(),
        camera: cell.devices.ir_camera.clone(),
        nominal_increment_slices: nominal_increment,
        slice_heights_mm: slices.layers.iter().map(|l| l.height_mm).collect(),
    };
    log.attach(
        "track.json",
        "application/json",
        serde_json::to_vec_pretty(&track_inputs).unwrap_or_default(),
        t0,
    )?;
    let stage = std::cell::RefCell::new(
        opts.ir.then(|| waam_pipeline::track::TrackStage::new(track_inputs)),
    );
    let event = |t: i64, kind: RunEventKind, layer: Option<i32>, source: &str, message: String| {
        if let Some(st) = stage.borrow_mut().as_mut() {
            st.event(kind, t, layer);
        }
        log.event_blocking(RunEvent {
            t_ns: t,
            kind,
            source: source.into(),
            layer,
            message,
            ..Default::default()
        })
    };
    event(
        t0,
        RunEventKind::Start,
        None,
        "recorder",
        format!("virtual print: {} in {}, {} layers", slices.source, opts.material, rows.len()),
    )?;

    let kin = CellKinematics::from_config(cell)?;
    let groups = cell_groups(cell, true)?;
    let world_from_part =
        |q: &[f64; 2]| kin.positioner.world_from_plate(q) * motion.placement.plate_from_part;
    let mut rng = SmallRng::seed_from_u64(opts.seed);
    let ppd =
        |name: &str| cell.robots.get(name).map(|r| r.pulses_per_deg.clone()).unwrap_or_default();
    let (ppd_r1, ppd_r2, ppd_s1) = (
        ppd(&kin.welder.chain.name),
        kin.monitor.as_ref().map(|m| ppd(&m.chain.name)).unwrap_or_default(),
        ppd(&kin.positioner.chain.name),
    );
    let mut last_rx_ns = 0.0f64;
    let mut interrupted: Option<String> = None;
    let mut weld_unknown_since: Option<f64> = None;
    let mut worst_deviation_mm = 0.0f64;
    let mut late_in_layer = 0u64;
    // The recorder's watch on each sensor stream (a sensor that stops is a fault and a gap).
    const CURRENT: usize = 0;
    const AUDIO: usize = 1;
    const IR: usize = 2;
    const MOCAP: usize = 3;
    const LASER: usize = 4;
    let d = &cell.devices;
    let mut watches = [
        StreamWatch::new("/current/samples", d.current_clamp.rate_hz as f64, 0.0),
        StreamWatch::new("/audio/chunk", VirtualMicrophone::CHUNK_HZ, 0.0),
        StreamWatch::new("/ir/frame", d.ir_camera.rate_hz, 0.0),
        StreamWatch::new("/mocap/markers", d.mocap.rate_hz, 0.0),
        StreamWatch::new("/laser/profile", d.laser.rate_hz, 0.0),
    ];
    let mut watched: Vec<WatchEvent> = Vec::new();
    let stop_requested = || opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst));
    let mut layers_done = 0usize;
    let mut c_progress = Clock::new(4.0);
    let mut world = Deposition::new(
        DepositionModel::default(),
        material,
        motion.feed_ipm,
        opts.seed ^ 0xbead,
        motion.placement.footprint_centre_mm.z,
    );
    // The sensor sources (DESIGN.md §4), each on its own clock and noise.
    let mut clamp = VirtualClamp::new(cell, opts.seed ^ 0xc1a);
    let mut mic = VirtualMicrophone::new(cell, opts.seed ^ 0xa0d);
    let mut mocap_src = VirtualMocap::new(cell, kin.clone(), opts.seed ^ 0x3c);
    let mut ir_src = opts.ir.then(|| VirtualIrCamera::new(cell, kin.clone(), opts.seed ^ 0x1e));
    let mut laser_src =
        VirtualLaser::new(cell, motion.placement.footprint_centre_mm.z, opts.seed ^ 0x1a5e);
    let stickout = cell.tools.get("torch").and_then(|t| t.stickout_mm).unwrap_or(0.0);

    // A 10-datagram (40 ms) reorder window: late feedback still lands in time order.
    let mut joints = Batch::<JointState>::new(&log, 25)?.with_reorder_window(10);
    let mut weld_state = Batch::<WeldState>::new(&log, 10)?;
    let mut weld_cmd = Batch::<WeldCommand>::new(&log, 1)?;
    let mut current = Batch::<CurrentSample>::new(&log, 100)?;
    let mut audio = Batch::<AudioChunk>::new(&log, 1)?;
    let mut ir = Batch::<IrFrame>::new(&log, 1)?;
    let mut mocap = Batch::<MocapFrame>::new(&log, 24)?;
    let mut clock_sync = Batch::<ClockSync>::new(&log, 1)?;
    let mut controller_job = Batch::<ControllerJob>::new(&log, 1)?;
    let mut scan = Batch::<ScanFrame>::new(&log, 1)?;
    let mut laser_rows = Batch::<LaserProfile>::new(&log, 1)?;
    let mut status = Batch::<ControllerStatus>::new(&log, 1)?;
    let mut last_status: Option<(bool, bool, usize)> = None;
    let mut c_truth = Clock::new(cell.devices.controller.feedback_rate_hz);

    let (mut c_joint, mut c_weld, mut c_sync) = (
        Clock::new(cell.devices.controller.feedback_rate_hz),
        Clock::new(cell.devices.weld_source.cycle_hz),
        Clock::new(1.0),
    );
    let dt = 0.001; // the simulation's step (s)
    let mut sim_ns = 0.0f64;
    let mut axes = Axes {
        welder: plan_cfg.welder_home_rad,
        positioner: [0.0, 0.0],
        monitor: plan_cfg.monitor_home_rad,
    };
    let (mut arc_time, mut seq, mut true_heights) = (0.0, 0u32, Vec::new());
    let n_layers = rows.len();
    for li in 0..n_layers {
        // This layer's waypoints and jobs: in closed loop, planned now on the slice the
        // tracker chose (the plan of every layer so far, so its state carries over).
        let (layer_rows, layer_jobs) = match next_slice.filter(|_| closed_loop && li > 0) {
            Some(slice) if slice >= slices.layers.len() => {
                event(
                    t0 + sim_ns as i64,
                    RunEventKind::Note,
                    None,
                    "tracker",
                    format!(
                        "the next slice {slice} lies beyond the part ({} slices): done",
                        slices.layers.len()
                    ),
                )?;
                break;
            }
            Some(slice) => {
                picks.truncate(li);
                picks.push(slice);
                let cfg = PlanConfig { slices: Some(picks.clone()), ..plan_cfg.clone() };
                let m = plan(&slices.layers, cell, material, &cfg)?;
                let all = plan_rows(&m);
                let pf = PlanFile {
                    run: run.clone(),
                    placement: placement.clone(),
                    layers: all.clone(),
                };
                let layer_no = all[li][0].layer;
                let js: Vec<ProgramText> = generate(&pf, &program_options)?
                    .into_iter()
                    .filter(|j| j.layer == layer_no)
                    .collect();
                (all[li].clone(), js)
            }
            None => {
                let r = rows[li].clone();
                let js: Vec<ProgramText> =
                    jobs.iter().filter(|j| j.layer == r[0].layer).cloned().collect();
                (r, js)
            }
        };
        let layer_rows = &layer_rows;
        let t_plan = t0 + sim_ns as i64;
        motion_pub.publish_blocking(layer_rows, t_plan)?;
        for j in &layer_jobs {
            program_pub.publish_blocking(std::slice::from_ref(j), t_plan)?;
        }
        let layer = layer_rows[0].layer;
        let job_texts: Vec<_> = layer_jobs.iter().collect();
        let t_host = t0 + sim_ns as i64;
        for j in &job_texts {
            controller_job.push(ControllerJob {
                t_ns: t_host,
                controller: "dx200 (virtual)".into(),
                dialect: "inform".into(),
                job_name: j.name.clone(),
                program: j.text.clone(),
                sha256: j.sha256.clone(),
            })?;
        }
        // Upload over FTP (credentials from cell.toml), then the controller reads its job
        // store: it runs what arrived, not what was sent.
        let ctl = &cell.devices.controller;
        for j in &job_texts {
            let mut failures = Vec::new();
            let uploaded = crate::net::ftp::upload_reporting(
                ftp.addr,
                &ctl.ftp_user,
                &ctl.ftp_password,
                &j.name,
                &j.text,
                UPLOAD_ATTEMPTS,
                &mut |attempt, why| failures.push(format!("attempt {attempt}: {why}")),
            );
            for f in &failures {
                event(
                    t_host,
                    RunEventKind::Note,
                    Some(layer as i32),
                    "ftp driver",
                    format!("upload of {}.JBI failed, {f}", j.name),
                )?;
            }
            match uploaded {
                Ok(attempts) if attempts > 1 => event(
                    t_host,
                    RunEventKind::Note,
                    Some(layer as i32),
                    "ftp driver",
                    format!("{} uploaded after {attempts} attempts", j.name),
                )?,
                Ok(_) => {}
                Err(e) => {
                    let why = format!("layer {layer} not started: {e}");
                    event(
                        t_host,
                        RunEventKind::Fault,
                        Some(layer as i32),
                        "ftp driver",
                        why.clone(),
                    )?;
                    interrupted = Some(why);
                    break;
                }
            }
        }
        if interrupted.is_none() && stop_requested() {
            let why = format!("operator stop before layer {layer}");
            event(t_host, RunEventKind::Fault, Some(layer as i32), "operator", why.clone())?;
            interrupted = Some(why);
        }
        if interrupted.is_some() {
            break;
        }
        hses_server.jobs = ftp.jobs().into_iter().collect();
        let parsed = job_texts
            .iter()
            .map(|j| {
                let text = ftp.job(&j.name).ok_or_else(|| Error::Device {
                    device: "dx200".into(),
                    message: format!(
                        "job {} is not in the controller's job store after upload",
                        j.name
                    ),
                })?;
                inform::parse(&text).map_err(|e| Error::Device {
                    device: "dx200".into(),
                    message: format!("job {}: {e}", j.name),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let entry = job_texts.first().map(|j| j.name.clone()).unwrap_or_default();
        let program = inform::link(&parsed, &entry, &groups)
            .map_err(|e| Error::Device { device: "dx200".into(), message: e.to_string() })?;
        // Host control over HSES: servo on, select the job, start.
        let job = JobName::new(&entry)
            .map_err(|e| Error::Device { device: "dx200".into(), message: e.to_string() })?;
        for request in
            [Request::Servo(Switch::On), Request::SelectJob { job, line: 0 }, Request::StartJob]
        {
            let what = request.kind();
            let (reply, _) = exchange(&mut hses_client, &mut hses_server, request)?;
            if let ReplyBody::Failure(f) = reply {
                return Err(Error::Device {
                    device: "dx200".into(),
                    message: format!(
                        "{what} refused for job {entry}: added status 0x{:04X}",
                        f.added_status
                    ),
                });
            }
        }
        event(
            t_host,
            RunEventKind::Note,
            Some(layer as i32),
            "hses driver",
            format!("servo on, job {entry} selected and started over HSES"),
        )?;
        let mut controller = Interpreter::new(kin.clone(), program, axes)?;
        event(
            t_host,
            RunEventKind::LayerStart,
            Some(layer as i32),
            "controller",
            format!("job {entry}: layer {layer}, slice {}", layer_rows[0].slice_layer),
        )?;
        let mut arc = false;
        let mut last_tip: Option<Vec3> = None;
        let planned_path: Vec<Vec3> = layer_rows
            .iter()
            .filter(|w| w.kind == "weld" || w.kind == "weld_start")
            .filter(|w| w.tip_mm.len() == 3)
            .map(|w| Vec3::new(w.tip_mm[0], w.tip_mm[1], w.tip_mm[2]))
            .collect();
        let mut deviation: Option<f64> = None;
        let mut prev_tip_dir: Option<Vec3> = None;
        while !controller.finished() {
            // The controller interpolates at the simulation step (its feedback goes out at 250 Hz).
            let events = controller.advance(dt)?;
            sim_ns += dt * 1e9;
            let t_host = t0 + sim_ns as i64;
            while c_progress.due(sim_ns).is_some() {
                progress(PrintProgress { layer: li, layers: n_layers, sim_time_s: sim_ns * 1e-9 });
            }
            if let Some(speed) = opts.speed {
                let due = std::time::Duration::from_secs_f64(sim_ns * 1e-9 / speed);
                if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            for e in &events {
                match e {
                    ControllerEvent::ArcOn { job } | ControllerEvent::ArcSet { job } => {
                        let cmd = weld.command(true, *job as u16, t_host);
                        weld_cmd.push(cmd)?;
                        arc = true;
                        event(
                            t_host,
                            RunEventKind::ArcOn,
                            Some(layer as i32),
                            "controller",
                            format!("ARCON ASF#({job})"),
                        )?;
                    }
                    ControllerEvent::ArcOff => {
                        let cmd = weld.command(false, 0, t_host);
                        weld_cmd.push(cmd)?;
                        arc = false;
                        event(
                            t_host,
                            RunEventKind::ArcOff,
                            Some(layer as i32),
                            "controller",
                            "ARCOF".into(),
                        )?;
                    }
                    ControllerEvent::Finished => {}
                }
            }
            weld.step(dt);
            let mut a = *controller.axes();
            if let Some((from_s, rate)) = opts.faults.welder_drift
                && sim_ns * 1e-9 > from_s
            {
                a.welder[0] += rate * (sim_ns * 1e-9 - from_s);
            }
            let wfp = world_from_part(&a.positioner);
            let world_from_tip = kin.welder.world_from_tcp(&a.welder);
            let tip_world = world_from_tip.translation.vector;
            let tip_part = (wfp.inverse() * Point3::from(tip_world)).coords;
            let burning = arc && weld.arc_stable();
            let mut pool_below_tip_mm = 0.0;
            world.cool(dt, burning);
            if burning {
                arc_time += dt;
                if let Some(prev) = last_tip {
                    if let Some(d) = (tip_part - prev).try_normalize(1e-9) {
                        prev_tip_dir = Some(d);
                    }
                    world.deposit(layer, prev, tip_part, dt, motion.feed_ipm, sim_ns * 1e-9);
                }
                last_tip = Some(tip_part);
                // The true stick-out: nominal, plus how far the tip sits above the bead top
                // just laid under it (negative: the wire is in the bead).
                if let Some(b) = world.layer_beads(layer).last() {
                    let up = wfp.inverse().rotation * Vec3::z();
                    pool_below_tip_mm = (tip_part - b.end).dot(&up);
                    while c_truth.due(sim_ns).is_some() {
                        truth_stickout.push(TruthStickout {
                            t_ns: t_host,
                            layer,
                            stickout_mm: stickout + (tip_part - b.end).dot(&up),
                        })?;
                    }
                }
            } else {
                last_tip = None;
                // No stick-out without an arc: let the truth clock pass.
                while c_truth.due(sim_ns).is_some() {}
            }
            while let Some(t) = c_joint.due(sim_ns) {
                let silent = opts.faults.feedback_silence_after_s.is_some_and(|s| t * 1e-9 >= s);
                if !silent {
                    let f = feedback_datagram(
                        t,
                        &a,
                        controller.line(),
                        controller.step_count(),
                        (&ppd_r1, &ppd_r2, &ppd_s1),
                        StatusFlags(StatusFlags::RUNNING | StatusFlags::SERVO_ON),
                    );
                    feedback_tx.send(&f)?;
                }
            }
            // The driver: whatever has arrived, in arrival order.
            for (f, e) in feedback_rx.drain()? {
                last_rx_ns = sim_ns;
                seq += 1;
                let row = joint_row(t0, seq, &f);
                // The driver watches the torch against the plan while welding: the tip from
                // the fed-back joints, in the part frame, against the layer's planned path.
                if arc && row.r1_rad.len() == 6 && row.s1_rad.len() == 2 {
                    let tip_plate = kin.tip_in_plate(&row.r1_rad, &[row.s1_rad[0], row.s1_rad[1]]);
                    let tip = (motion.placement.plate_from_part.inverse()
                        * Point3::from(tip_plate))
                    .coords;
                    let d = polyline_distance(&planned_path, &tip);
                    worst_deviation_mm = worst_deviation_mm.max(d);
                    if d > PATH_DEVIATION_LIMIT_MM && deviation.is_none() {
                        deviation = Some(d);
                    }
                }
                match e {
                    SequenceEvent::Gap { missing, first_missing_ms, .. } => {
                        let first = t0 + i64::from(first_missing_ms) * 1_000_000;
                        log.event_blocking(RunEvent {
                            t_ns: first,
                            kind: RunEventKind::Gap,
                            source: "feedback driver".into(),
                            layer: Some(layer as i32),
                            topic: Some("/robot/joint_state".into()),
                            dropped_messages: Some(u64::from(missing)),
                            gap_start_ns: Some(first),
                            gap_end_ns: Some(first + i64::from(missing.saturating_sub(1)) * 4_000_000),
                            message: format!("{missing} feedback datagram(s) missing from controller clock {first_missing_ms} ms"),
                        })?;
                        joints.push(row)?;
                    }
                    SequenceEvent::Late { .. } => {
                        late_in_layer += 1;
                        joints.push_late(row)?;
                    }
                    SequenceEvent::Duplicate { .. } => {}
                    _ => joints.push(row)?,
                }
            }
            // The interlocks (DESIGN.md §4): joint feedback silent, or the weld state unknown
            // while welding, stop the arc and hold the robot.
            let off_path = deviation.map(|d| {
                (
                    "torch off the planned path",
                    format!("the torch left the planned path by {d:.2} mm (limit {PATH_DEVIATION_LIMIT_MM:.1} mm) while welding: arc off, robot held"),
                )
            });
            let mut trip = ((sim_ns - last_rx_ns) * 1e-9 > FEEDBACK_SILENCE_LIMIT_S).then(|| {
                (
                    "joint feedback silent",
                    format!(
                        "joint feedback silent for {:.0} ms (limit {:.0} ms): arc off, robot held",
                        (sim_ns - last_rx_ns) * 1e-6,
                        FEEDBACK_SILENCE_LIMIT_S * 1e3
                    ),
                )
            });
            let down = opts
                .faults
                .modbus_outage_s
                .is_some_and(|(a, d)| sim_ns * 1e-9 >= a && sim_ns * 1e-9 < a + d);
            weld.set_down(down);
            while let Some(t) = c_weld.due(sim_ns) {
                match weld.cycle(t0 + t as i64) {
                    Ok(row) => {
                        if let Some(since) = weld_unknown_since.take() {
                            let ms = (t - since) * 1e-6;
                            event(
                                t0 + t as i64,
                                RunEventKind::Note,
                                Some(layer as i32),
                                "weld driver",
                                format!(
                                    "weld source answering again after {ms:.0} ms ({} reconnection(s) so far)",
                                    weld.reconnects
                                ),
                            )?;
                        }
                        weld_state.push(row)?;
                    }
                    Err(e) => {
                        if weld_unknown_since.is_none() {
                            weld_unknown_since = Some(t);
                            event(
                                t0 + t as i64,
                                RunEventKind::Fault,
                                Some(layer as i32),
                                "weld driver",
                                format!("weld state unknown: {e}"),
                            )?;
                        }
                    }
                }
            }
            if let Some(since) = weld_unknown_since
                && arc
                && trip.is_none()
                && (sim_ns - since) * 1e-9 > WELD_UNKNOWN_LIMIT_S
            {
                trip = Some((
                    "weld state unknown",
                    format!(
                        "weld state unknown for {:.0} ms (limit {:.0} ms) while welding: arc stopped, robot held",
                        (sim_ns - since) * 1e-6,
                        WELD_UNKNOWN_LIMIT_S * 1e3
                    ),
                ));
            }
            if trip.is_none() {
                trip = off_path;
            }
            if trip.is_none() && stop_requested() {
                trip = Some((
                    "operator stop",
                    "operator stop (Ctrl-C): arc off, robot held, log closed".to_string(),
                ));
            }
            if let Some((cause, why)) = trip {
                if arc {
                    weld_cmd.push(weld.command(false, 0, t_host))?;
                    event(
                        t_host,
                        RunEventKind::ArcOff,
                        Some(layer as i32),
                        "interlock",
                        format!("arc off: {cause}"),
                    )?;
                }
                event(t_host, RunEventKind::Fault, Some(layer as i32), "interlock", why.clone())?;
                interrupted = Some(why);
                break;
            }
            // The sensors sample the cell as it is now.
            let view = CellView {
                sim_ns,
                t0_ns: t0,
                axes: &a,
                world_from_part: wfp,
                world_from_tip,
                tip_part,
                travel: last_tip.and(prev_tip_dir),
                burning,
                current_a: weld.current_a(),
                droplet_hz: weld.droplet_hz(),
                world: &world,
                layer,
                stickout_mm: stickout,
                pool_below_tip_mm,
            };
            pump(
                &mut clamp,
                &view,
                &opts.faults,
                &mut watches[CURRENT],
                &mut current,
                &mut watched,
            )?;
            pump(&mut mic, &view, &opts.faults, &mut watches[AUDIO], &mut audio, &mut watched)?;
            pump(
                &mut mocap_src,
                &view,
                &opts.faults,
                &mut watches[MOCAP],
                &mut mocap,
                &mut watched,
            )?;
            if let Some(cam) = ir_src.as_mut() {
                // The live tracker sees every frame (the template is cut one second into the
                // first arc).
                let mut tracked = Vec::new();
                let mut notes = Vec::new();
                pump_inspect(
                    cam,
                    &view,
                    &opts.faults,
                    &mut watches[IR],
                    &mut ir,
                    &mut watched,
                    &mut |f| {
                        if let Some(st) = stage.borrow_mut().as_mut() {
                            let (row, note) = st.frame(f);
                            tracked.extend(row);
                            notes.extend(note);
                        }
                    },
                )?;
                for n in notes {
                    event(t_host, RunEventKind::Note, Some(layer as i32), "tracker", n)?;
                }
                for r in tracked {
                    track_frames.push(r)?;
                }
            }
            pump(
                &mut laser_src,
                &view,
                &opts.faults,
                &mut watches[LASER],
                &mut laser_rows,
                &mut watched,
            )?;
            for (i, w) in watches.iter_mut().enumerate() {
                if i != IR || opts.ir {
                    watched.extend(w.check(sim_ns * 1e-9));
                }
            }
            for w in watched.drain(..) {
                log.event_blocking(watch_event(t0, layer, &w))?;
            }
            let now_status = (!controller.finished(), interrupted.is_none(), controller.line());
            if last_status != Some(now_status) {
                status.push(ControllerStatus {
                    t_ns: t_host,
                    controller: "dx200 (virtual)".into(),
                    running: now_status.0,
                    servo_on: true,
                    hold: interrupted.is_some(),
                    alarm: false,
                    alarm_code: None,
                    job_name: Some(entry.clone()),
                    job_line: now_status.2 as i32,
                    job_step: controller.step_count() as i32,
                })?;
                last_status = Some(now_status);
            }
            while let Some(t) = c_sync.due(sim_ns) {
                clock_sync.push(ClockSync {
                    t_ns: t0 + t as i64,
                    device: "virtual cell".into(),
                    domain: "sim".into(),
                    offset_ns: 0,
                    drift_ppm: 0.0,
                    error_ns: 0,
                })?;
            }
            if sim_ns > 1e9 * 3600.0 * 24.0 {
                return Err(Error::Device {
                    device: "dx200".into(),
                    message: format!("job {entry} did not finish within a day of simulated time"),
                });
            }
        }
        axes = *controller.axes();
        hses_server.running = false;
        {
            let beads = world.layer_beads(layer);
            let length: f64 = beads.iter().map(|b| (b.end - b.start).norm()).sum();
            let width = if length > 0.0 {
                beads.iter().map(|b| b.width_mm * (b.end - b.start).norm()).sum::<f64>() / length
            } else {
                0.0
            };
            truth_layer.publish_blocking(
                &[TruthLayer {
                    t_ns: t0 + sim_ns as i64,
                    layer,
                    mean_height_mm: world.layer_height_mm(layer).unwrap_or(0.0),
                    mean_width_mm: width,
                    length_mm: length,
                    excess_temperature_k: world.excess_temperature_k,
                }],
                t0 + sim_ns as i64,
            )?;
        }
        true_heights.push(world.layer_height_mm(layer).unwrap_or(0.0));
        if late_in_layer > 0 {
            event(
                t0 + sim_ns as i64,
                RunEventKind::Note,
                Some(layer as i32),
                "feedback driver",
                format!("{late_in_layer} feedback datagram(s) arrived out of order"),
            )?;
            late_in_layer = 0;
        }
        if interrupted.is_some() {
            break;
        }
        event(
            t0 + sim_ns as i64,
            RunEventKind::LayerEnd,
            Some(layer as i32),
            "controller",
            format!("layer {layer} done"),
        )?;
        layers_done += 1;
        let slice = picks.get(li).copied().unwrap_or(0);
        let previous = li.checked_sub(1).and_then(|p| picks.get(p)).copied();
        let decision = stage
            .borrow_mut()
            .as_mut()
            .and_then(|st| st.end_layer(t0 + sim_ns as i64, layer, slice, previous));
        if let Some(row) = decision {
            event(
                t0 + sim_ns as i64,
                RunEventKind::Note,
                Some(layer as i32),
                "tracker",
                format!(
                    "layer {layer}: stick-out {:.2} mm over {} frames, height estimate {:.2} mm; next slice {} (+{} slices, nominal {}){}",
                    row.mean_stickout_mm,
                    row.frames,
                    row.height_estimate_mm,
                    row.next_slice,
                    row.increment_slices,
                    row.nominal_increment_slices,
                    if closed_loop { "" } else { " (open loop: not used)" }
                ),
            )?;
            next_slice = Some(row.next_slice as usize);
            track_layer_pub.publish_blocking(std::slice::from_ref(&row), t0 + sim_ns as i64)?;
        }
        progress(PrintProgress { layer: li + 1, layers: n_layers, sim_time_s: sim_ns * 1e-9 });
    }
    // The post-print scan (not after an interlock stop).
    if interrupted.is_none() {
        // The scanner sees the as-built beads' top surfaces in its own frame (an unknown
        // offset from the plate frame at rest), with noise.
        let scanner_offset = Iso::from_parts(
            Translation3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-2.0..2.0),
            ),
            UnitQuaternion::from_euler_angles(
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.5..0.5),
            ),
        );
        // The scanner's pose as the cell knows it: where the part should be at rest. The
        // part really sits `scanner_offset` away from that; the evaluator must find it.
        let world_from_scanner = world_from_part(&[0.0, 0.0]);
        let points =
            crate::sim::scanner::scan(&world.beads, &scanner_offset.inverse(), 0.05, &mut rng);
        sim_ns += 1e9;
        let st = world_from_scanner.translation.vector;
        let sq = world_from_scanner.rotation.quaternion();
        for (i, chunk) in points.chunks(3 * 20_000).enumerate() {
            scan.push(ScanFrame {
                t_ns: t0 + sim_ns as i64 + i as i64 * 142_857_143,
                seq: i as u32,
                points_mm: chunk.to_vec(),
                triangles: vec![],
                world_from_scanner_translation_mm: vec![st.x, st.y, st.z],
                world_from_scanner_rotation_wxyz: vec![sq.w, sq.i, sq.j, sq.k],
            })?;
        }
    }
    for f in [
        joints.flush(),
        weld_state.flush(),
        current.flush(),
        audio.flush(),
        ir.flush(),
        mocap.flush(),
        clock_sync.flush(),
        weld_cmd.flush(),
        controller_job.flush(),
        scan.flush(),
        laser_rows.flush(),
        status.flush(),
        track_frames.flush(),
    ] {
        f?;
    }
    let sent = vec![
        ("/robot/joint_state", joints.sent),
        ("/weld/state", weld_state.sent),
        ("/weld/command", weld_cmd.sent),
        ("/current/samples", current.sent),
        ("/audio/chunk", audio.sent),
        ("/ir/frame", ir.sent),
        ("/mocap/markers", mocap.sent),
        ("/clock/sync", clock_sync.sent),
        ("/controller/job", controller_job.sent),
        ("/scan/frame", scan.sent),
        ("/laser/profile", laser_rows.sent),
        ("/controller/status", status.sent),
    ];
    // A sensor still silent at the end: its gap runs to the end of the run.
    for w in watches.iter_mut().filter(|w| w.is_silent()) {
        if let Some(e) = w.sample(sim_ns * 1e-9) {
            log.event_blocking(watch_event(t0, n_layers.saturating_sub(1) as u32, &e))?;
        }
    }
    let end = match &interrupted {
        None => "print complete".to_string(),
        Some(why) => format!("print stopped after {layers_done} of {n_layers} layer(s): {why}"),
    };
    event(t0 + sim_ns as i64, RunEventKind::Stop, None, "recorder", end)?;
    drop((
        joints,
        weld_state,
        weld_cmd,
        current,
        audio,
        ir,
        mocap,
        clock_sync,
        controller_job,
        scan,
        laser_rows,
        status,
    ));
    truth_stickout.flush()?;
    {
        let beads_pub = truth.publisher::<TruthBead>()?;
        let t_end = t0 + sim_ns as i64;
        for b in &world.beads {
            beads_pub.publish_blocking(
                &[TruthBead {
                    t_ns: t_end,
                    layer: b.layer,
                    start_mm: b.start.as_slice().to_vec(),
                    end_mm: b.end.as_slice().to_vec(),
                    height_mm: b.height_mm,
                    width_mm: b.width_mm,
                }],
                t_end,
            )?;
        }
    }
    drop((truth_stickout, truth_layer, program_pub, motion_pub, track_frames, track_layer_pub));
    truth.close()?;
    let cpu_before = (process_cpu_seconds(), thread_cpu_seconds("waam-log-writer"));
    let report = log.close()?;
    // The writer's last chunk and summary are written in close (on this thread's watch).
    let recorder_cpu_s = cpu_before.1.map(|w| {
        w + process_cpu_seconds().zip(cpu_before.0).map_or(0.0, |(a, b)| (a - b).max(0.0))
    });
    Ok(PrintReport {
        run_id,
        path: report.path.clone(),
        log: report,
        layers: layers_done,
        sim_time_s: sim_ns * 1e-9,
        arc_time_s: arc_time,
        wall_time_s: wall0.elapsed().as_secs_f64(),
        sent,
        true_layer_heights_mm: true_heights,
        recorder_cpu_s,
        process_cpu_s: process_cpu_seconds(),
        interrupted,
        feedback_sent: feedback_tx.offered - feedback_tx.dropped,
        feedback_dropped: feedback_tx.dropped,
        feedback_stats: feedback_rx.tracker.stats(),
        worst_deviation_mm,
    })
}

/// Records what `source` has due: the rows into their batch, each seen by the stream's watch.
fn pump<S: SensorSource>(
    source: &mut S,
    view: &CellView<'_>,
    faults: &Faults,
    watch: &mut StreamWatch,
    batch: &mut Batch<S::Row>,
    watched: &mut Vec<WatchEvent>,
) -> Result<()> {
    pump_inspect(source, view, faults, watch, batch, watched, &mut |_| {})
}

/// [`pump`], showing each row to `inspect` (the live tracker) before it is recorded.
fn pump_inspect<S: SensorSource>(
    source: &mut S,
    view: &CellView<'_>,
    faults: &Faults,
    watch: &mut StreamWatch,
    batch: &mut Batch<S::Row>,
    watched: &mut Vec<WatchEvent>,
    inspect: &mut dyn FnMut(&S::Row),
) -> Result<()> {
    let topic = source.topic();
    let mut rows = Vec::new();
    source.poll(view, &|t_ns| !faults.stalled(topic, t_ns * 1e-9), &mut rows);
    for row in rows {
        watched.extend(watch.sample((row.t_ns() - view.t0_ns) as f64 * 1e-9));
        inspect(&row);
        batch.push(row)?;
    }
    Ok(())
}

/// The `/run/event` row of what the recorder's stream watch saw.
fn watch_event(t0: i64, layer: u32, w: &WatchEvent) -> RunEvent {
    let ns = |s: f64| t0 + (s * 1e9) as i64;
    match *w {
        WatchEvent::Silent { topic, last_s, silent_s } => RunEvent {
            t_ns: ns(last_s + silent_s),
            kind: RunEventKind::Fault,
            source: "recorder".into(),
            layer: Some(layer as i32),
            topic: Some(topic.into()),
            gap_start_ns: Some(ns(last_s)),
            message: format!(
                "{topic}: no samples for {:.0} ms, the sensor has stopped; the other streams go on",
                silent_s * 1e3
            ),
            ..Default::default()
        },
        WatchEvent::Resumed { topic, gap_start_s, resumed_s, missing } => RunEvent {
            t_ns: ns(resumed_s),
            kind: RunEventKind::Gap,
            source: "recorder".into(),
            layer: Some(layer as i32),
            topic: Some(topic.into()),
            dropped_messages: Some(missing),
            gap_start_ns: Some(ns(gap_start_s)),
            gap_end_ns: Some(ns(resumed_s)),
            message: format!(
                "{topic}: {missing} sample(s) missing over {:.0} ms",
                (resumed_s - gap_start_s) * 1e3
            ),
        },
    }
}

/// The `/robot/joint_state` row of a received datagram (joints from the 1e-4 degree copies).
fn joint_row(t0: i64, seq: u32, f: &Feedback) -> JointState {
    let rad =
        |v: &[i32]| -> Vec<f64> { v.iter().map(|d| (f64::from(*d) * 1e-4).to_radians()).collect() };
    JointState {
        t_ns: t0 + i64::from(f.clock_ms) * 1_000_000,
        seq,
        controller_clock_ms: i64::from(f.clock_ms),
        r1_rad: rad(&f.r1_deg_e4),
        r2_rad: rad(&f.r2_deg_e4),
        s1_rad: rad(&f.s1_deg_e4),
        status_flags: f.status.0,
        job_line: f.job_line,
        job_step: f.job_step,
    }
}

/// Distance from `p` to a polyline (infinite for an empty one).
fn polyline_distance(poly: &[Vec3], p: &Vec3) -> f64 {
    if poly.len() == 1 {
        return (poly[0] - p).norm();
    }
    poly.windows(2)
        .map(|w| crate::sim::deposition::segment_distance(&w[0], &w[1], p))
        .fold(f64::INFINITY, f64::min)
}
