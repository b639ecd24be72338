//! The virtual cell: every device of the cell behind its own socket, on the cell's clock
//! (`waam sim`, or threads inside `waam print` / `waam demo`).
//!
//! - **DX200**: the FTP job store, the HSES host-control server, the INFORM interpreter
//!   moving the 14 axes, and the 250 Hz joint-feedback stream to the recording PC. The job's
//!   `ARCON ASF#(n)` / `ARCOF` reach the host in the feedback datagram (status bit
//!   [`StatusFlags::ARC_COMMAND`] and the weld job in word 1): the host, the weld source's
//!   fieldbus master, turns them into the command block.
//! - **TPS/i**: the Modbus TCP server with the WeldCom map; the arc strikes when its master
//!   writes weld start, deposits at the wire feed of the job it decoded, and goes out by
//!   itself when the master falls silent past its watchdog.
//! - **The world**: the deposition model (beads in the plate frame, where the wire really
//!   is), part temperature.
//! - **Sensors**: clamp, microphone, motion capture, IR camera, laser profiler, each served as
//!   an Arrow IPC stream over TCP ([`crate::streams`]), and the 3-D scanner on request.
//!
//! The cell acts on what arrives over its sockets only, and writes its ground truth (the
//! beads, the true stick-out, and what each device received, stamped on the device's clock:
//! `/truth/device`) to its own `truth.mcap`, never to a session log.
//!
//! The clock: host monotonic time times the speed factor ([`CellClock`]). The cell steps its
//! world in 1 ms steps to keep up with it; when the host cannot keep up the cell falls
//! behind, and the largest lag is reported.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use nalgebra::{Point3, Translation3, UnitQuaternion};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::{CellKinematics, Iso};
use waam_pipeline::program::from_plan::cell_groups;
use waam_pipeline::program::inform;
use waam_pipeline::program::model::Group;
use waam_pipeline::vec3::Vec3;
use waam_schemas::config::{CellConfig, FaultsConfig, MaterialTable};
use waam_schemas::log::{LogWriter, Publisher, WriterOptions};
use waam_schemas::rows::{
    AudioChunk, CurrentSample, IrFrame, LaserProfile, MocapFrame, Row, ScanFrame, TruthBead,
    TruthDevice, TruthLayer, TruthScan, TruthStickout,
};

use crate::clock::CellClock;
use crate::net::feedback::{FeedbackSender, UdpFaults};
use crate::net::ftp::{FtpFaults, FtpJobServer};
use crate::net::hses::{
    ALARM_JOB_FAULT, Controller as HsesController, HostCommand, HsesServer, JobProblem,
};
use crate::net::modbus::TpsiServer;
use crate::sensors::{
    CellView, Clock, SensorSource, Stamped, VirtualClamp, VirtualIrCamera, VirtualLaser,
    VirtualMicrophone, VirtualMocap,
};
use crate::sim::controller::{ArcStartConfirmation, Axes, ControllerEvent, Interpreter, Io};
use crate::sim::deposition::{Deposition, DepositionModel};
use crate::sim::weld_source::ArcState;
use crate::streams::StreamServer;
use crate::{Error, Result};
use waam_codecs::feedback::{Feedback, StatusFlags};
use waam_codecs::hses::{self as hses_protocol, GroupKind as PositionKind, PositionGroup};

/// The simulation step (s of cell time).
pub const STEP_S: f64 = 0.001;

/// The host time the cell sleeps at least between its runs of steps: on a fast clock it
/// steps in bursts (20 steps at 20x), as waking for every 50 µs step would spend a core on
/// the scheduler. At most this late, everything a device sends is still far inside the
/// drivers' host floor (`interlocks::HOST_FLOOR_S`, 100 ms).
const HOST_TICK_S: f64 = 0.001;

/// How long a sensor stream holds a partial batch: cell time, and host time on a fast clock.
const STREAM_AGE_S: f64 = 0.02;
const STREAM_HOST_AGE_S: f64 = 0.005;

/// The cell time one burst of steps spans at `speed` (ms): what a device's own timer, such
/// as the weld source's watchdog, may fire late by, since a burst runs ahead of the host
/// clock that the timer also waits on.
pub fn burst_ms(speed: f64) -> f64 {
    HOST_TICK_S * 1e3 * speed.max(1.0)
}

/// How late (ms of cell time) a device's timer that waits on the host clock may fire at
/// `speed`, or a reaction that crosses the host may come beyond its nominal path: a burst of
/// steps, plus [`HOST_SCHEDULING_S`] of host time for a thread to be scheduled on a loaded
/// machine. Tests bound host-crossing delays with it; nothing in the product waits on it.
pub fn timer_slack_ms(speed: f64) -> f64 {
    burst_ms(speed) + HOST_SCHEDULING_S * 1e3 * speed.max(1.0)
}

/// The host time a thread may wait to be scheduled on a loaded 2-core machine (s): 5 ms
/// was too little (2007 and 2014 ms were seen for a 2000 ms watchdog at 10x under CI's load,
/// and a weld start reached the source 33.8 ms of cell time after its command at 5x, where the
/// nominal path is 25 ms). Stalls longer than this (a whole second was seen once) are not
/// covered by any timing bound: the interlocks' floor ([`crate::print::interlocks::HOST_FLOOR_S`])
/// is what the product itself tolerates.
pub const HOST_SCHEDULING_S: f64 = 0.02;

/// Where the virtual devices listen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Ports {
    /// Ephemeral ports on 127.0.0.1 (tests: many cells at once).
    #[default]
    Ephemeral,
    /// The addresses and ports of `cell.toml`.
    Cell,
}

/// What the virtual cell is started with.
#[derive(Debug, Clone)]
pub struct VirtualCellOptions {
    pub ports: Ports,
    /// Where the joint feedback goes (default: `feedback_host:feedback_port` of cell.toml).
    pub feedback_to: Option<SocketAddr>,
    /// Seed of every random process of the cell.
    pub seed: u64,
    /// Render IR frames (the costliest sensor).
    pub ir: bool,
    pub faults: FaultsConfig,
    /// The wires the weld source's jobs may feed (the deposition model's materials).
    pub materials: MaterialTable,
    /// Where the ground truth goes (it can also be set later, before the first job).
    pub truth: Option<PathBuf>,
}

impl Default for VirtualCellOptions {
    fn default() -> Self {
        VirtualCellOptions {
            ports: Ports::Ephemeral,
            feedback_to: None,
            seed: 1,
            ir: true,
            faults: FaultsConfig::default(),
            materials: MaterialTable::reference(),
            truth: None,
        }
    }
}

/// Where the virtual cell's services listen, and where its feedback goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct CellAddresses {
    pub ftp: SocketAddr,
    pub hses: SocketAddr,
    pub modbus: SocketAddr,
    /// The driver's feedback port the controller streams to.
    pub feedback_to: SocketAddr,
    pub current: SocketAddr,
    pub audio: SocketAddr,
    pub ir: SocketAddr,
    pub mocap: SocketAddr,
    pub laser: SocketAddr,
    pub scan: SocketAddr,
}

impl CellAddresses {
    /// Where each device serves, a line each, as `waam sim` prints it.
    pub fn describe(&self, cell: &CellConfig) -> String {
        let c = &cell.devices.controller;
        format!(
            "  dx200 FTP job upload   {} (user {:?})\n  dx200 HSES (UDP)       {}\n  dx200 joint feedback   -> {} (UDP, {} Hz)\n  TPS/i Modbus TCP       {}\n  sensor streams (Arrow IPC over TCP): clamp {}, microphone {}, IR {}, mocap {}, laser {}; scanner {}",
            self.ftp,
            c.ftp_user,
            self.hses,
            self.feedback_to,
            c.feedback_rate_hz,
            self.modbus,
            self.current,
            self.audio,
            self.ir,
            self.mocap,
            self.laser,
            self.scan
        )
    }

    /// `cell` with its device addresses and ports set to these (what the drivers of an
    /// embedded cell on ephemeral ports connect to).
    pub fn apply(&self, cell: &CellConfig) -> CellConfig {
        let mut c = cell.clone();
        let d = &mut c.devices;
        d.controller.address = self.ftp.ip().to_string();
        d.controller.ftp_port = self.ftp.port();
        d.controller.hses_port = self.hses.port();
        d.controller.feedback_host = self.feedback_to.ip().to_string();
        d.controller.feedback_port = self.feedback_to.port();
        d.weld_source.address = self.modbus.ip().to_string();
        d.weld_source.modbus_port = self.modbus.port();
        let s = &mut d.streams;
        s.address = self.current.ip().to_string();
        s.current_port = self.current.port();
        s.audio_port = self.audio.port();
        s.ir_port = self.ir.port();
        s.mocap_port = self.mocap.port();
        s.laser_port = self.laser.port();
        s.scan_port = self.scan.port();
        c
    }
}

/// An IP address of cell.toml: loopback, or any address with `cell.allow_remote`.
pub fn cell_ip(cell: &CellConfig, field: &str, address: &str) -> Result<std::net::IpAddr> {
    let ip = if address == "localhost" {
        std::net::IpAddr::from([127, 0, 0, 1])
    } else {
        address.parse().map_err(|_| {
            Error::Invalid(format!("cell.toml: {field} = {address:?} is not an IP address"))
        })?
    };
    if !ip.is_loopback() && !cell.cell.allow_remote {
        return Err(Error::Invalid(format!(
            "cell.toml: {field} = {address:?} is not a loopback address; a cell off this \
             machine must be allowed on purpose with `allow_remote = true` under [cell]"
        )));
    }
    Ok(ip)
}

/// Every device port of `cell` moved to one free on loopback now (UDP for HSES and the
/// feedback, TCP for the rest): for a `waam sim` beside a print in tests and benches.
pub fn use_free_ports(cell: &mut CellConfig) -> std::io::Result<()> {
    let tcp = || -> std::io::Result<u16> {
        Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
    };
    let udp = || -> std::io::Result<u16> {
        Ok(std::net::UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port())
    };
    let c = &mut cell.devices.controller;
    (c.ftp_port, c.hses_port, c.feedback_port) = (tcp()?, udp()?, udp()?);
    cell.devices.weld_source.modbus_port = tcp()?;
    let s = &mut cell.devices.streams;
    (s.current_port, s.audio_port, s.ir_port) = (tcp()?, tcp()?, tcp()?);
    (s.mocap_port, s.laser_port, s.scan_port) = (tcp()?, tcp()?, tcp()?);
    Ok(())
}

/// The addresses of cell.toml, checked ([`cell_ip`]).
pub fn config_addresses(cell: &CellConfig) -> Result<CellAddresses> {
    let c = &cell.devices.controller;
    let w = &cell.devices.weld_source;
    let s = &cell.devices.streams;
    let cip = cell_ip(cell, "devices.controller.address", &c.address)?;
    let fip = cell_ip(cell, "devices.controller.feedback_host", &c.feedback_host)?;
    let wip = cell_ip(cell, "devices.weld_source.address", &w.address)?;
    let sip = cell_ip(cell, "devices.streams.address", &s.address)?;
    Ok(CellAddresses {
        ftp: SocketAddr::new(cip, c.ftp_port),
        hses: SocketAddr::new(cip, c.hses_port),
        modbus: SocketAddr::new(wip, w.modbus_port),
        feedback_to: SocketAddr::new(fip, c.feedback_port),
        current: SocketAddr::new(sip, s.current_port),
        audio: SocketAddr::new(sip, s.audio_port),
        ir: SocketAddr::new(sip, s.ir_port),
        mocap: SocketAddr::new(sip, s.mocap_port),
        laser: SocketAddr::new(sip, s.laser_port),
        scan: SocketAddr::new(sip, s.scan_port),
    })
}

/// What the virtual cell did, for its console and for tests.
#[derive(Debug, Clone, PartialEq)]
pub enum CellEvent {
    Host(HostCommand),
    JobStarted {
        job: String,
        instructions: usize,
    },
    /// The job could not start: not in the store, does not parse or link, wrong groups.
    JobRefused {
        job: String,
        why: String,
    },
    /// The running job stopped on an error (an unreachable point, …) with an alarm.
    JobAlarm {
        job: String,
        why: String,
    },
    /// The job asks for the arc (`ARCON`/`ARCSET`) or ends it.
    Arc {
        on: bool,
        job: u32,
    },
    JobFinished {
        job: String,
        sim_time_s: f64,
    },
    /// The source struck or lost the arc.
    Burning(bool),
    Scanned {
        points: usize,
    },
}

/// What `waam sim` prints of the event.
impl std::fmt::Display for CellEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CellEvent::Host(c) => write!(f, "host: {c:?}"),
            CellEvent::JobStarted { job, instructions } => {
                write!(f, "job {job} started ({instructions} instructions)")
            }
            CellEvent::JobRefused { job, why } => write!(f, "job {job} refused: {why}"),
            CellEvent::JobAlarm { job, why } => write!(f, "job {job} stopped with an alarm: {why}"),
            CellEvent::Arc { on: true, job } => {
                write!(f, "the job asks for the arc, weld job {job}")
            }
            CellEvent::Arc { on: false, .. } => write!(f, "the job ends the arc"),
            CellEvent::JobFinished { job, .. } => write!(f, "job {job} finished"),
            CellEvent::Burning(true) => write!(f, "arc burning"),
            CellEvent::Burning(false) => write!(f, "arc out"),
            CellEvent::Scanned { points } => write!(f, "scanned the part: {points} points"),
        }
    }
}

/// What the virtual cell reports when it stops.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CellReport {
    pub sim_time_s: f64,
    pub feedback_sent: u64,
    pub feedback_dropped: u64,
    /// Rows each sensor stream wrote to its clients (all connections, ended ones).
    pub stream_rows: Vec<(&'static str, u64)>,
    /// Rows dropped for a client's full queue.
    pub stream_dropped: u64,
    /// Modbus calls that wrote the command block, and read-only calls.
    pub modbus_writes: u64,
    pub modbus_reads: u64,
    /// HSES requests that changed the controller (servo, hold, select, start).
    pub hses_commands: u64,
    /// Jobs uploaded (job-store changes).
    pub uploads: u64,
    /// The largest lag of the cell behind its clock (s of cell time).
    pub max_lag_s: f64,
    /// The longest single step in host time (s), and the cell time it ended at: a step
    /// that long is that long without feedback.
    pub longest_step: (f64, f64),
    /// Mean bead height per layer (mm), what the world model deposited.
    pub layer_heights_mm: Vec<f64>,
    pub arc_time_s: f64,
    pub truth: Option<PathBuf>,
}

/// The most a cell may fall behind its clock (s of cell time) and still be said to have kept
/// it: beyond it, rows the devices stamp and rows the recorder stamps on receipt (the weld
/// source's polled state) no longer line up.
pub const KEPT_UP_LAG_S: f64 = 1.0;

impl std::fmt::Display for CellReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "stopped after {:.1} s of cell time: {} feedback datagrams sent, {} Modbus writes and {} reads received, {} HSES commands; largest lag behind the clock {:.0} ms; longest step {:.1} ms of host time (at {:.3} s); truth in {}",
            self.sim_time_s,
            self.feedback_sent,
            self.modbus_writes,
            self.modbus_reads,
            self.hses_commands,
            self.max_lag_s * 1e3,
            self.longest_step.0 * 1e3,
            self.longest_step.1,
            self.truth.as_deref().map_or_else(|| "-".into(), |p| p.display().to_string())
        )
    }
}

impl CellReport {
    /// The cell never fell more than [`KEPT_UP_LAG_S`] behind its clock.
    pub fn kept_up(&self) -> bool {
        self.max_lag_s < KEPT_UP_LAG_S
    }
}

/// The truth log and its publishers.
struct Truth {
    log: LogWriter,
    stickout: Publisher<TruthStickout>,
    layer: Publisher<TruthLayer>,
    device: Publisher<TruthDevice>,
    path: PathBuf,
}

impl std::fmt::Debug for Truth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Truth").field("path", &self.path).finish()
    }
}

/// The sensor streams.
#[derive(Debug)]
struct Streams {
    current: StreamServer<CurrentSample>,
    audio: StreamServer<AudioChunk>,
    ir: StreamServer<IrFrame>,
    mocap: StreamServer<MocapFrame>,
    laser: StreamServer<LaserProfile>,
    scan: StreamServer<ScanFrame>,
}

/// The virtual sensors.
#[derive(Debug)]
struct Sensors {
    clamp: VirtualClamp,
    mic: VirtualMicrophone,
    mocap: VirtualMocap,
    ir: Option<VirtualIrCamera>,
    laser: VirtualLaser,
}

/// The running job.
#[derive(Debug)]
struct Job {
    name: String,
    interp: Interpreter,
    /// The layer this job deposits (set at its first arc).
    layer: Option<u32>,
}

/// The controller's job store as the interpreter sees it: the uploaded texts and their parses.
struct JobStore<'a> {
    ftp: &'a FtpJobServer,
    parsed: &'a mut std::collections::BTreeMap<String, (String, inform::ParsedJob)>,
}

impl JobStore<'_> {
    /// The interpreter of job `name`, with every other job in the store it may CALL (parsed
    /// again only when its text changed), or why it cannot run.
    fn prepare(
        &mut self,
        name: &str,
        groups: &[Group],
        kin: &CellKinematics,
        axes: Axes,
    ) -> std::result::Result<Interpreter, JobProblem> {
        let store = self.ftp.jobs();
        self.parsed.retain(|j, _| store.contains(j));
        let mut parsed = Vec::new();
        for j in store {
            let Some(text) = self.ftp.job(&j) else { continue };
            if let Some((t, p)) = self.parsed.get(&j)
                && *t == text
            {
                parsed.push(p.clone());
                continue;
            }
            match inform::parse(&text) {
                Ok(p) => {
                    parsed.push(p.clone());
                    self.parsed.insert(j, (text, p));
                }
                Err(e) if j == name => {
                    return Err(JobProblem {
                        line: e.line().unwrap_or(0) as u32,
                        message: format!("{j}.JBI: {e}"),
                    });
                }
                Err(_) => {
                    self.parsed.remove(&j);
                }
            }
        }
        let (program, lines) = inform::link_with_lines(&parsed, name, groups).map_err(|e| {
            JobProblem { line: e.line().unwrap_or(0) as u32, message: format!("{name}.JBI: {e}") }
        })?;
        Interpreter::new(kin.clone(), program, axes)
            .map(|it| it.with_source(lines))
            .map_err(|e| JobProblem { line: 0, message: format!("{name}.JBI: {e}") })
    }
}

/// The HSES server's view of the controller: its job store and its signals.
struct ControllerPort<'a> {
    jobs: JobStore<'a>,
    groups: &'a [Group],
    kin: &'a CellKinematics,
    axes: Axes,
    io: &'a mut Io,
    now_ns: i64,
    ppd: &'a [Vec<f64>; 3],
}

impl HsesController for ControllerPort<'_> {
    fn check_job(&mut self, job: &str) -> std::result::Result<(), JobProblem> {
        self.jobs.prepare(job, self.groups, self.kin, self.axes).map(|_| ())
    }

    fn read_io(&self, byte: u16) -> u8 {
        match byte {
            1..=512 => self.io.input_byte(8 * (byte - 1) + 1),
            1001..=1512 => self.io.output_byte(8 * (byte - 1001) + 1),
            _ => hses_protocol::first_input_of_network_byte(byte)
                .map_or(0, |first| self.io.input_byte(first)),
        }
    }

    fn write_io(&mut self, byte: u16, value: u8) {
        if let Some(first) = hses_protocol::first_input_of_network_byte(byte) {
            for b in 0..8 {
                self.io.set_input(first + b, value & (1 << b) != 0);
            }
        }
    }

    fn clock_text(&self) -> String {
        alarm_time(self.now_ns)
    }

    fn read_position(&self, group: PositionGroup) -> Option<[i32; 8]> {
        // R1 the welder, R2 the monitoring robot, S1 the positioner (as the feedback
        // datagram numbers them).
        let (q, ppd): (&[f64], &[f64]) = match (group.kind(), group.number()) {
            (PositionKind::Robot, 1) => (&self.axes.welder, &self.ppd[0]),
            (PositionKind::Robot, 2) if self.kin.monitor.is_some() => {
                (&self.axes.monitor, &self.ppd[1])
            }
            (PositionKind::Station, 1) => (&self.axes.positioner, &self.ppd[2]),
            _ => return None,
        };
        let mut out = [0; 8];
        for (o, (r, k)) in out.iter_mut().zip(q.iter().zip(ppd)) {
            *o = (r.to_degrees() * k).round() as i32;
        }
        Some(out)
    }
}

/// The scanner's true mount relative to the configured one (*assumed*: the residual of a
/// hand-eye calibration, up to 1 mm along each axis and 0.2 degrees about each), drawn from
/// the cell's seed.
fn mount_error(seed: u64) -> Iso {
    let mut rng = SmallRng::seed_from_u64(seed ^ 0x3d5c);
    let mut u = |r: f64| rng.random_range(-r..r);
    let t = Translation3::new(u(1.0), u(1.0), u(1.0));
    let a = 0.2_f64.to_radians();
    Iso::from_parts(t, UnitQuaternion::from_euler_angles(u(a), u(a), u(a)))
}

/// "YYYY/MM/DD HH:MM" (UTC) of Unix nanoseconds, as the alarm record writes the time.
fn alarm_time(unix_ns: i64) -> String {
    // YYYYMMDDTHHMMSSZ
    let c = waam_schemas::time::utc_compact(waam_schemas::time::Timestamp(unix_ns));
    format!("{}/{}/{} {}:{}", &c[0..4], &c[4..6], &c[6..8], &c[9..11], &c[11..13])
}

/// The virtual cell serving its protocols. See the module docs.
#[derive(Debug)]
pub struct VirtualCell {
    clock: CellClock,
    ftp: FtpJobServer,
    hses: HsesServer,
    tpsi: TpsiServer,
    feedback: FeedbackSender,
    streams: Streams,
    sensors: Sensors,
    addresses: CellAddresses,
    kin: CellKinematics,
    groups: Vec<Group>,
    /// The job store's jobs as last parsed, with the text they were parsed from: a start
    /// parses only what changed (a print's store grows by a job a layer, and parsing all of
    /// it at every start held the cell's step for ~100 ms of host time by layer 28).
    parsed_jobs: std::collections::BTreeMap<String, (String, inform::ParsedJob)>,
    ppd: [Vec<f64>; 3],
    feedback_rate_hz: f64,
    /// Whether `ARCON` waits for the arc-established input (`devices.controller`).
    arc_start: Option<ArcStartConfirmation>,
    stickout_mm: f64,
    /// The wire's extension beyond the nominal stick-out at the last step (mm).
    extension_mm: f64,
    faults: FaultsConfig,
    materials: MaterialTable,
    world: Deposition,
    material: Option<String>,
    axes: Axes,
    /// The controller's general-purpose signals (they outlive jobs).
    io: Io,
    job: Option<Job>,
    /// The weld job the running program asks for (`ARCON`), whatever a hold did.
    arc_request: Option<u32>,
    /// Whether the job moved at the last step (a job that moves again after a hold restarts
    /// its arc first).
    was_moving: bool,
    /// The next layer number (jobs that welded so far).
    next_layer: u32,
    last_layer: u32,
    last_tip: Option<Vec3>,
    travel: Option<Vec3>,
    burning: bool,
    sim_s: f64,
    next_feedback_s: f64,
    c_truth: Clock,
    truth: Option<Truth>,
    truth_pending: Vec<TruthDevice>,
    /// The true pose of every scan taken (written with the beads at the end).
    truth_scans: Vec<TruthScan>,
    /// The scan in progress, when its next frame is due, when it began (cell ns), the
    /// scanner's frame rate.
    scanning: Option<crate::sim::scanner::Scan>,
    next_scan_s: f64,
    scan_started_ns: i64,
    scan_rate_hz: f64,
    /// How the scanner truly sits on its robot relative to `tools.scanner` (the residual of
    /// a hand-eye calibration).
    scanner_mount_error: Iso,
    stickout_rows: Vec<TruthStickout>,
    /// Welds whose arc struck so far (the wire-stick fault counts them), and whether the
    /// source's wire was stuck at the last step.
    welds_struck: u32,
    wire_was_stuck: bool,
    /// Welds ended on the master's weld stop, and whether the fault that cuts the source's
    /// Modbus after one has acted.
    welds_ended: u32,
    modbus_cut: bool,
    rng: SmallRng,
    seed: u64,
    seen_changes: Option<u32>,
    report: CellReport,
}

impl VirtualCell {
    /// Binds every service of `cell` (its ports, or ephemeral ones) on `clock`.
    pub fn start(cell: &CellConfig, opts: VirtualCellOptions, clock: CellClock) -> Result<Self> {
        let configured = config_addresses(cell)?;
        let any = SocketAddr::from(([127, 0, 0, 1], 0));
        let bind = |a: SocketAddr| -> Result<SocketAddr> {
            if opts.ports == Ports::Ephemeral {
                return Ok(any);
            }
            if !a.ip().is_loopback() {
                return Err(Error::Invalid(format!(
                    "the virtual cell serves on this machine only; {a} is not a loopback address"
                )));
            }
            Ok(a)
        };
        let feedback_to = match (opts.feedback_to, opts.ports) {
            (Some(a), _) => a,
            (None, Ports::Cell) => configured.feedback_to,
            (None, Ports::Ephemeral) => {
                return Err(Error::Invalid(
                    "the virtual cell on ephemeral ports needs the address to stream feedback to"
                        .into(),
                ));
            }
        };
        let c = &cell.devices.controller;
        let f = &opts.faults;
        let ftp = FtpJobServer::start_on(
            bind(configured.ftp)?,
            &c.ftp_user,
            &c.ftp_password,
            FtpFaults { refuse: f.ftp_refuse, cut: f.ftp_cut },
        )?;
        let hses = HsesServer::bind(bind(configured.hses)?)?;
        let tpsi = TpsiServer::start_with(
            bind(configured.modbus)?,
            opts.seed ^ 0x5eed,
            watchdog_s(cell, clock.speed()),
            clock,
        )?;
        let feedback = FeedbackSender::new(
            feedback_to,
            UdpFaults { loss: f.feedback_loss, reorder: f.feedback_reorder, seed: f.feedback_seed },
        )?;
        // A partial batch goes out after 20 ms of cell time (so a client at speed 1 sees
        // rows within 20 ms), or 5 ms of host time on a fast clock: at 10x, 20 ms of cell
        // time would be 2 ms of host time, and a message every 2 ms on every stream costs
        // both processes more than the rows do. 5 ms is far inside the drivers' host floor.
        let age = STREAM_AGE_S.max(STREAM_HOST_AGE_S * clock.speed());
        let streams = Streams {
            current: StreamServer::bind(bind(configured.current)?, age)?,
            audio: StreamServer::bind(bind(configured.audio)?, age)?,
            ir: StreamServer::bind(bind(configured.ir)?, age)?,
            mocap: StreamServer::bind(bind(configured.mocap)?, age)?,
            laser: StreamServer::bind(bind(configured.laser)?, age)?,
            scan: StreamServer::bind(bind(configured.scan)?, age)?,
        };
        let kin = CellKinematics::from_config(cell)?;
        let groups = cell_groups(cell, true)?;
        let ppd = |name: &str| {
            cell.robots.get(name).map(|r| r.pulses_per_deg.clone()).unwrap_or_default()
        };
        let ppd = [
            ppd(&kin.welder.chain.name),
            kin.monitor.as_ref().map(|m| ppd(&m.chain.name)).unwrap_or_default(),
            ppd(&kin.positioner.chain.name),
        ];
        let addresses = CellAddresses {
            ftp: ftp.addr,
            hses: hses.local_addr()?,
            modbus: tpsi.addr,
            feedback_to,
            current: streams.current.addr,
            audio: streams.audio.addr,
            ir: streams.ir.addr,
            mocap: streams.mocap.addr,
            laser: streams.laser.addr,
            scan: streams.scan.addr,
        };
        let seed = opts.seed;
        let sensors = Sensors {
            clamp: VirtualClamp::new(cell, seed ^ 0xc1a),
            mic: VirtualMicrophone::new(cell, seed ^ 0xa0d),
            mocap: VirtualMocap::new(cell, kin.clone(), seed ^ 0x3c),
            ir: opts.ir.then(|| VirtualIrCamera::new(cell, kin.clone(), seed ^ 0x1e)),
            // The plate surface is z = 0 of the plate frame.
            laser: VirtualLaser::new(cell, 0.0, seed ^ 0x1a5e),
        };
        let default_material = opts
            .materials
            .materials
            .values()
            .next()
            .cloned()
            .ok_or_else(|| Error::Invalid("the material table is empty".into()))?;
        let world = Deposition::new(
            DepositionModel::default(),
            &default_material,
            default_material.feed_ipm,
            seed ^ 0xbead,
            0.0,
        );
        let home = waam_pipeline::plan::PlanConfig::default();
        let mut vc = VirtualCell {
            clock,
            ftp,
            hses,
            tpsi,
            feedback,
            streams,
            sensors,
            addresses,
            kin,
            groups,
            ppd,
            feedback_rate_hz: c.feedback_rate_hz,
            arc_start: c.arc_established_input.map(|input| ArcStartConfirmation {
                input,
                timeout_s: arc_start_timeout_s(cell, clock.speed()),
                shortage_s: c.arc_shortage_s,
            }),
            stickout_mm: cell.tools.get("torch").and_then(|t| t.stickout_mm).unwrap_or(0.0),
            extension_mm: 0.0,
            faults: opts.faults.clone(),
            materials: opts.materials.clone(),
            world,
            material: None,
            axes: Axes {
                welder: home.welder_home_rad,
                positioner: [0.0, 0.0],
                monitor: home.monitor_home_rad,
            },
            io: Io::default(),
            job: None,
            parsed_jobs: std::collections::BTreeMap::new(),
            arc_request: None,
            was_moving: false,
            next_layer: 0,
            last_layer: 0,
            last_tip: None,
            travel: None,
            burning: false,
            sim_s: 0.0,
            next_feedback_s: 0.0,
            c_truth: Clock::new(c.feedback_rate_hz),
            truth: None,
            truth_pending: Vec::new(),
            truth_scans: Vec::new(),
            scanning: None,
            next_scan_s: 0.0,
            scan_started_ns: 0,
            scan_rate_hz: cell.devices.scanner.rate_hz,
            scanner_mount_error: mount_error(seed),
            stickout_rows: Vec::new(),
            welds_struck: 0,
            wire_was_stuck: false,
            welds_ended: 0,
            modbus_cut: false,
            rng: SmallRng::seed_from_u64(seed ^ 0x5ca7),
            seed,
            seen_changes: None,
            report: CellReport::default(),
        };
        if let Some(p) = opts.truth {
            vc.set_truth(p, cell)?;
        }
        Ok(vc)
    }

    pub fn addresses(&self) -> CellAddresses {
        self.addresses
    }

    /// Simulated seconds since the start.
    pub fn sim_time_s(&self) -> f64 {
        self.sim_s
    }

    pub fn clock(&self) -> CellClock {
        self.clock
    }

    /// Where the ground truth goes from now on (`truth.mcap`, written as `.part` until the
    /// cell stops).
    pub fn set_truth(&mut self, path: PathBuf, cell: &CellConfig) -> Result<()> {
        let log = LogWriter::create(&path, WriterOptions::from(&cell.log))?;
        let truth = Truth {
            stickout: log.publisher()?,
            layer: log.publisher()?,
            device: log.publisher()?,
            log,
            path,
        };
        self.truth = Some(truth);
        let pending = std::mem::take(&mut self.truth_pending);
        self.note_all(pending)?;
        Ok(())
    }

    fn now_ns(&self) -> i64 {
        self.clock.origin_ns() + (self.sim_s * 1e9) as i64
    }

    fn note_all(&mut self, rows: Vec<TruthDevice>) -> Result<()> {
        if rows.is_empty() {
            return Ok(());
        }
        match &self.truth {
            Some(t) => {
                let at = rows.last().map_or(0, |r| r.t_ns);
                t.device.publish_blocking(&rows, at)?;
            }
            None => {
                // Kept until the truth log opens (bounded: the first connection's writes).
                if self.truth_pending.len() < 10_000 {
                    self.truth_pending.extend(rows);
                }
            }
        }
        Ok(())
    }

    /// What a device received, stamped on the cell's clock when it was received (the
    /// world's physics is stamped on simulation time; the two agree while the cell keeps up).
    fn note(&mut self, device: &str, command: &str, value: i64, detail: String) -> Result<()> {
        let row = TruthDevice {
            t_ns: self.clock.now_ns(),
            device: device.into(),
            command: command.into(),
            value,
            detail,
        };
        self.note_all(vec![row])
    }

    fn start_job(&mut self, name: &str) -> std::result::Result<usize, String> {
        let mut jobs = JobStore { ftp: &self.ftp, parsed: &mut self.parsed_jobs };
        let mut interp =
            jobs.prepare(name, &self.groups, &self.kin, self.axes).map_err(|p| p.message)?;
        if let Some(arc) = self.arc_start {
            interp = interp.with_arc_start_confirmation(arc);
        }
        let n = interp.instructions();
        self.job = Some(Job { name: name.to_string(), interp, layer: None });
        Ok(n)
    }

    /// Raises an alarm on the controller (readable over HSES), stamped on the cell's clock.
    fn raise_alarm(&mut self, code: u32, why: &str) -> Result<()> {
        // The job's source line where it is known, else the instruction's number.
        let line = self
            .job
            .as_ref()
            .map_or(0, |j| j.interp.source_line().map_or(j.interp.line(), |s| s.line) as u32);
        let time = alarm_time(self.clock.now_ns());
        // The alarm's own words first (the text is cut to 32 characters): the device's
        // "dx200: job X line N: " prefix is said by the line number.
        let bare = why.split_once(&format!("line {line}: ")).map_or(why, |(_, b)| b);
        let name = format!("L{line} {bare}");
        self.hses.raise(code, line, &time, &name);
        self.note("dx200 hses", "alarm", i64::from(code), why.to_string())
    }

    /// The job ends (finished, or servo off): its layer's truth, once. The job stays (its
    /// last line and step are still reported) until another starts.
    fn end_job(&mut self) -> Result<()> {
        let Some(layer) = self.job.as_mut().and_then(|j| j.layer.take()) else { return Ok(()) };
        let beads = self.world.layer_beads(layer);
        let length: f64 = beads.iter().map(|b| (b.end - b.start).norm()).sum();
        let width = if length > 0.0 {
            beads.iter().map(|b| b.width_mm * (b.end - b.start).norm()).sum::<f64>() / length
        } else {
            0.0
        };
        let h = self.world.layer_height_mm(layer).unwrap_or(0.0);
        self.report.layer_heights_mm.push(h);
        let stats = self.world.layer_stats.iter().rfind(|s| s.layer == layer).copied();
        let row = TruthLayer {
            t_ns: self.now_ns(),
            layer,
            mean_height_mm: h,
            mean_width_mm: width,
            length_mm: length,
            excess_temperature_k: self.world.excess_temperature_k,
            interpass_excess_k: stats.map_or(0.0, |s| s.interpass_excess_k),
            feed_share: stats.map_or(1.0, |s| s.feed_share()),
            current_share: stats.map_or(1.0, |s| s.current_share()),
        };
        self.flush_stickout()?;
        if let Some(t) = &self.truth {
            t.layer.publish_blocking(std::slice::from_ref(&row), row.t_ns)?;
        }
        Ok(())
    }

    fn flush_stickout(&mut self) -> Result<()> {
        if let (Some(t), Some(last)) = (&self.truth, self.stickout_rows.last()) {
            t.stickout.publish_blocking(&self.stickout_rows, last.t_ns)?;
        }
        self.stickout_rows.clear();
        Ok(())
    }

    /// The host's requests over HSES.
    fn host(&mut self, out: &mut Vec<CellEvent>) -> Result<()> {
        // The job store is listed again only when an upload changed it (not every step).
        let changes = self.ftp.changes();
        if self.seen_changes != Some(changes) {
            let jobs: Vec<String> = self.ftp.jobs();
            if self.seen_changes.is_some() {
                self.report.uploads += 1;
                self.note("dx200 ftp", "job_store", i64::from(changes), jobs.join(","))?;
            }
            self.hses.jobs = jobs.into_iter().collect();
            self.seen_changes = Some(changes);
        }
        let mut port = ControllerPort {
            jobs: JobStore { ftp: &self.ftp, parsed: &mut self.parsed_jobs },
            groups: &self.groups,
            kin: &self.kin,
            axes: self.axes,
            io: &mut self.io,
            now_ns: self.clock.now_ns(),
            ppd: &self.ppd,
        };
        let commands = self.hses.poll_with(&mut port)?;
        for cmd in commands {
            out.push(CellEvent::Host(cmd.clone()));
            self.report.hses_commands += 1;
            let (what, detail) = match &cmd {
                HostCommand::Servo(true) => ("servo_on", String::new()),
                HostCommand::Servo(false) => ("servo_off", String::new()),
                HostCommand::Hold(true) => ("hold_on", String::new()),
                HostCommand::Hold(false) => ("hold_off", String::new()),
                HostCommand::Select(j) => ("select", j.clone()),
                HostCommand::Start(j) => ("start", j.clone()),
                HostCommand::Refused { job, problem } => {
                    ("refused", format!("{job} line {}: {}", problem.line, problem.message))
                }
                HostCommand::ResetAlarms => ("alarm_reset", String::new()),
                HostCommand::WroteIo { byte, value } => {
                    ("write_io", format!("{byte}={value:#04x}"))
                }
            };
            self.note("dx200 hses", what, 0, detail)?;
            match cmd {
                HostCommand::Start(job) => {
                    let resume =
                        self.job.as_ref().is_some_and(|j| j.name == job && !j.interp.finished());
                    if !resume {
                        self.end_job()?;
                        self.arc_request = None;
                        match self.start_job(&job) {
                            Ok(n) => out.push(CellEvent::JobStarted { job, instructions: n }),
                            Err(why) => {
                                self.hses.running = false;
                                out.push(CellEvent::JobRefused { job, why });
                            }
                        }
                    }
                }
                HostCommand::Servo(false) => {
                    self.end_job()?;
                    self.job = None;
                    self.arc_request = None;
                    self.hses.running = false;
                }
                HostCommand::Refused { job, problem } => {
                    out.push(CellEvent::JobRefused { job, why: problem.message });
                }
                HostCommand::Hold(_)
                | HostCommand::Servo(true)
                | HostCommand::Select(_)
                | HostCommand::ResetAlarms
                | HostCommand::WroteIo { .. } => {}
            }
        }
        Ok(())
    }

    /// One simulation step of `dt_s`: host requests, the job, the weld source, the world,
    /// the feedback and the sensors.
    pub fn step(&mut self, dt_s: f64) -> Result<Vec<CellEvent>> {
        let mut out = Vec::new();
        self.host(&mut out)?;
        let moving = self.hses.running && !self.hses.hold && self.hses.servo_on;
        if moving
            && !self.was_moving
            && let Some(job) = self.job.as_mut()
        {
            job.interp.resume();
        }
        self.was_moving = moving;
        let mut io_events = Vec::new();
        let mut fault = None;
        // How long the arms moved this step (the rest they stood).
        let mut moving_s = 0.0;
        if moving && let Some(job) = self.job.as_mut() {
            let events = match job.interp.advance(dt_s, &mut self.io) {
                Ok(e) => {
                    moving_s = job.interp.moving_s();
                    e
                }
                Err(e) => {
                    // A job that cannot go on stops where it is with an alarm; the
                    // controller goes on serving (as a DX200 does).
                    fault = Some((job.name.clone(), e.to_string()));
                    Vec::new()
                }
            };
            self.axes = *job.interp.axes();
            for e in events {
                match e {
                    ControllerEvent::ArcOn { job: w } | ControllerEvent::ArcSet { job: w } => {
                        if job.layer.is_none() {
                            job.layer = Some(self.next_layer);
                            self.last_layer = self.next_layer;
                            self.next_layer += 1;
                        }
                        self.arc_request = Some(w);
                        out.push(CellEvent::Arc { on: true, job: w });
                    }
                    ControllerEvent::ArcOff => {
                        self.arc_request = None;
                        out.push(CellEvent::Arc { on: false, job: 0 });
                    }
                    ControllerEvent::Output { output, on } => io_events.push((output, on)),
                    ControllerEvent::Finished => {}
                }
            }
            if fault.is_some() {
                self.hses.running = false;
                self.arc_request = None;
            } else if job.interp.finished() {
                self.hses.running = false;
                self.arc_request = None;
                out.push(CellEvent::JobFinished {
                    job: job.name.clone(),
                    sim_time_s: self.sim_s + dt_s,
                });
                self.end_job()?;
            }
        }
        if let Some((job, why)) = fault {
            self.raise_alarm(ALARM_JOB_FAULT, &why)?;
            out.push(CellEvent::JobAlarm { job, why });
            self.end_job()?;
        }
        for e in self.io.tick(dt_s) {
            if let ControllerEvent::Output { output, on } = e {
                io_events.push((output, on));
            }
        }
        for (output, on) in io_events {
            self.note(
                "dx200 io",
                if on { "output_on" } else { "output_off" },
                output.into(),
                String::new(),
            )?;
        }
        self.sim_s += dt_s;
        let t_s = self.sim_s;
        self.tpsi.set_down(self.faults.modbus_down(t_s) || self.modbus_cut);
        if let Some(at) = self.faults.arc_loss_at_s
            && t_s >= at
            && t_s - dt_s < at
        {
            let burning = {
                let mut src = self.tpsi.source();
                let burning = src.arc_state() != crate::sim::weld_source::ArcState::Off;
                src.lose_arc();
                burning
            };
            self.note(
                "fronius-tpsi",
                "arc_lost",
                i64::from(burning),
                "fault: arc_loss_at_s".into(),
            )?;
        }
        // The physical axes: what the drives really did (a drifting joint under a fault).
        let mut a = self.axes;
        if let Some([from_s, rate]) = self.faults.welder_drift
            && t_s > from_s
        {
            a.welder[0] += rate * (t_s - from_s);
        }
        // The weld source, and the bead it lays while the arc burns.
        let mut watchdog_silence_s = None;
        let mut stuck = None;
        let (burning, feed_ipm, material, current_a, droplet_hz) = {
            let quiet = self.tpsi.last_write_ns().map(|t| (self.clock.now_ns() - t) as f64 * 1e-9);
            let mut s = self.tpsi.source();
            let was_on = s.arc_state() != ArcState::Off;
            s.set_master_quiet_on_clock(quiet);
            // The wire's extension beyond nominal acts on the arc's current.
            s.set_extension_mm(self.extension_mm);
            s.step(dt_s);
            self.world.current_scale = s.current_scale();
            let dog = s.watchdog_s().is_some_and(|w| s.since_write_s() > w);
            if was_on && s.arc_state() == ArcState::Off && dog {
                watchdog_silence_s = Some(s.since_write_s());
            }
            let burning = s.arc_state() == ArcState::Burning;
            if burning && !self.burning {
                self.welds_struck += 1;
                if self.faults.wire_stick_at_weld_end == Some(self.welds_struck) {
                    s.stick_wire_at_stop();
                }
            }
            if s.wire_stuck() && !self.wire_was_stuck {
                stuck = Some(s.read().error_code);
            }
            self.wire_was_stuck = s.wire_stuck();
            let feed = s.feed_m_per_min() / waam_schemas::units::M_PER_MIN_PER_IPM;
            (burning, feed, s.job_material().map(str::to_owned), s.current_a(), s.droplet_hz())
        };
        if let Some(silent_s) = watchdog_silence_s {
            // Stamped on simulation time, as the arc it puts out.
            let row = TruthDevice {
                t_ns: self.now_ns(),
                device: "fronius-tpsi".into(),
                command: "watchdog_arc_off".into(),
                value: (silent_s * 1e3).round() as i64,
                detail: "no register write from the master: arc out".into(),
            };
            self.note_all(vec![row])?;
        }
        if let Some(code) = stuck {
            let detail = format!("fault: wire_stick_at_weld_end, error {code} latched");
            self.note("fronius-tpsi", "wire_stuck", i64::from(self.welds_struck), detail)?;
        }
        if self.burning && !burning && watchdog_silence_s.is_none() {
            self.welds_ended += 1;
            if self.faults.modbus_down_after_weld_end == Some(self.welds_ended) {
                // Down from the next step on, for good.
                self.modbus_cut = true;
                let detail = "fault: modbus_down_after_weld_end".to_string();
                self.note("fronius-tpsi", "modbus_cut", i64::from(self.welds_ended), detail)?;
            }
        }
        if burning != self.burning {
            self.burning = burning;
            out.push(CellEvent::Burning(burning));
        }
        if burning && self.material != material {
            self.set_material(material)?;
        }
        let world_from_plate = self.kin.positioner.world_from_plate(&a.positioner);
        let world_from_tip = self.kin.welder.world_from_tcp(&a.welder);
        let tip =
            (world_from_plate.inverse() * Point3::from(world_from_tip.translation.vector)).coords;
        self.world.cool(dt_s, burning);
        let layer = self.last_layer;
        let mut pool_below_tip_mm = 0.0;
        if burning {
            self.report.arc_time_s += dt_s;
            if let Some(prev) = self.last_tip {
                if let Some(d) = (tip - prev).try_normalize(1e-9) {
                    self.travel = Some(d);
                }
                // The step's travel over the time the arms moved, the rest a dwell (a move
                // that ended at an ARCOF waiting for the arc to go out, or began after an
                // ARCON's): averaged over the whole step, its speed would be too low. A tip
                // that moved with no move running (a drifting joint) moved all the step.
                let move_s = if moving_s > 1e-12 { moving_s.min(dt_s) } else { dt_s };
                self.world.deposit(layer, prev, tip, move_s, feed_ipm, t_s);
                if dt_s - move_s > 1e-12 {
                    self.world.deposit(layer, tip, tip, dt_s - move_s, feed_ipm, t_s);
                }
            }
            self.last_tip = Some(tip);
            // The true stick-out: nominal, plus how far the tip sits above the bead top just
            // laid under it (negative: the wire is in the bead). Recorded while the torch
            // travels, not in the dwells at the ends of a bead: how long the arm waits at an
            // ARCON for the arc to be established follows the host's latency (on a fast clock,
            // tenths of a second of cell time more on a loaded machine), and a mean over the
            // dwells would weigh that in.
            if let Some(b) = self.world.layer_beads(layer).last() {
                let up = world_from_plate.inverse().rotation * Vec3::z();
                pool_below_tip_mm = (tip - b.end).dot(&up);
                self.extension_mm = pool_below_tip_mm;
                let travelling = moving_s > 1e-12;
                while self.c_truth.due(t_s * 1e9).is_some() {
                    if !travelling {
                        continue;
                    }
                    self.stickout_rows.push(TruthStickout {
                        t_ns: self.now_ns(),
                        layer,
                        stickout_mm: self.stickout_mm + pool_below_tip_mm,
                    });
                }
                if self.stickout_rows.len() >= 25 {
                    self.flush_stickout()?;
                }
            }
        } else {
            self.last_tip = None;
            self.extension_mm = 0.0;
            while self.c_truth.due(t_s * 1e9).is_some() {}
        }
        self.send_feedback(&a)?;
        let view = CellView {
            sim_ns: t_s * 1e9,
            t0_ns: self.clock.origin_ns(),
            axes: &a,
            world_from_part: world_from_plate,
            world_from_tip,
            tip_part: tip,
            travel: self.last_tip.and(self.travel),
            burning,
            current_a,
            droplet_hz,
            world: &self.world,
            layer,
            stickout_mm: self.stickout_mm,
            pool_below_tip_mm,
        };
        let now = self.now_ns();
        let faults = &self.faults;
        let s = &mut self.sensors;
        let st = &mut self.streams;
        pump(&mut s.clamp, &view, faults, &mut st.current, now)?;
        pump(&mut s.mic, &view, faults, &mut st.audio, now)?;
        pump(&mut s.mocap, &view, faults, &mut st.mocap, now)?;
        if let Some(cam) = s.ir.as_mut() {
            pump(cam, &view, faults, &mut st.ir, now)?;
        }
        pump(&mut s.laser, &view, faults, &mut st.laser, now)?;
        if let Some(n) = self.scan()? {
            out.push(CellEvent::Scanned { points: n });
        }
        // What the weld source received.
        let (rx, writes, reads) = self.tpsi.take_received();
        self.report.modbus_writes = writes;
        self.report.modbus_reads = reads;
        self.note_all(rx)?;
        self.note_closed_streams()?;
        Ok(out)
    }

    fn set_material(&mut self, material: Option<String>) -> Result<()> {
        // A fresh part takes the wire of its first weld; a part already started keeps its
        // model (one wire per part).
        if let Some(m) = material.as_deref().and_then(|m| self.materials.materials.get(m))
            && self.world.beads.is_empty()
        {
            self.world =
                Deposition::new(DepositionModel::default(), m, m.feed_ipm, self.seed ^ 0xbead, 0.0);
        }
        self.material = material;
        Ok(())
    }

    fn send_feedback(&mut self, a: &Axes) -> Result<()> {
        let silent = self.faults.feedback_silence_after_s.is_some_and(|s| self.sim_s >= s);
        while self.next_feedback_s <= self.sim_s {
            let (line, step) =
                self.job.as_ref().map_or((0, 0), |j| (j.interp.line(), j.interp.step_count()));
            let mut flags = 0;
            if self.hses.running {
                flags |= StatusFlags::RUNNING;
            }
            if self.hses.servo_on {
                flags |= StatusFlags::SERVO_ON;
            }
            if self.arc_request.is_some() && self.hses.running && !self.hses.hold {
                flags |= StatusFlags::ARC_COMMAND;
            }
            let mut f = feedback_datagram(
                self.next_feedback_s * 1e9,
                a,
                line,
                step,
                (&self.ppd[0], &self.ppd[1], &self.ppd[2]),
                StatusFlags(flags),
            );
            f.reserved[0] = self.arc_request.unwrap_or(0) as i32;
            if !silent {
                self.feedback.send(&f)?;
            }
            self.next_feedback_s += 1.0 / self.feedback_rate_hz;
        }
        Ok(())
    }

    /// The 3-D scanner: while a client is connected it takes a frame every 1/rate s of cell
    /// time from where the robot carrying it holds it (its true pose: the robot's joints and
    /// the scanner's true mount), and sends the surface newly seen; when the client has gone,
    /// the scan is over: the number of points it gave.
    fn scan(&mut self) -> Result<Option<usize>> {
        if self.streams.scan.subscribers() == 0 {
            let Some(scan) = self.scanning.take() else { return Ok(None) };
            let (n, all) = scan.coverage();
            if let Some(pose) = scan.plate_from_scan() {
                let (ot, oq) = (pose.translation.vector, pose.rotation.quaternion());
                self.truth_scans.push(TruthScan {
                    t_ns: self.scan_started_ns,
                    plate_from_scan_translation_mm: vec![ot.x, ot.y, ot.z],
                    plate_from_scan_rotation_wxyz: vec![oq.w, oq.i, oq.j, oq.k],
                    points: n as u64,
                });
            }
            self.note(
                "artec scanner",
                "scan",
                n as i64,
                format!(
                    "{} frames, {n} of {all} surface points seen ({:.1}%)",
                    scan.frames,
                    100.0 * n as f64 / all.max(1) as f64
                ),
            )?;
            return Ok(Some(n));
        }
        let Some(arm) = self.kin.scanner.as_ref() else { return Ok(None) };
        if self.scanning.is_none() {
            self.scanning = Some(crate::sim::scanner::Scan::new(&self.world.beads, &mut self.rng));
            self.next_scan_s = self.sim_s;
            self.scan_started_ns = self.now_ns();
        }
        while self.sim_s >= self.next_scan_s {
            self.next_scan_s += 1.0 / self.scan_rate_hz;
            // The scanner rides the monitoring robot (the only arm the cell moves besides
            // the welder).
            let world_from_scanner = arm.chain.world_from_base
                * arm.chain.fk(&self.axes.monitor)
                * arm.flange_from_tcp
                * self.scanner_mount_error;
            let plate_from_scanner =
                self.kin.positioner.world_from_plate(&self.axes.positioner).inverse()
                    * world_from_scanner;
            let t = self.now_ns();
            let Some(scan) = self.scanning.as_mut() else { break };
            let points = scan.frame(&plate_from_scanner, &mut self.rng);
            let frame = ScanFrame {
                t_ns: t,
                seq: scan.frames - 1,
                points_mm: points,
                triangles: vec![],
                // The scanner does not know where it is: the recorder adds the pose.
                world_from_scanner_translation_mm: vec![],
                world_from_scanner_rotation_wxyz: vec![],
            };
            self.streams.scan.push(vec![frame], t)?;
            self.streams.scan.flush()?;
        }
        Ok(None)
    }

    fn note_closed_streams(&mut self) -> Result<()> {
        let s = &self.streams;
        let closed = [
            (CurrentSample::TOPIC.name, s.current.closed()),
            (AudioChunk::TOPIC.name, s.audio.closed()),
            (IrFrame::TOPIC.name, s.ir.closed()),
            (MocapFrame::TOPIC.name, s.mocap.closed()),
            (LaserProfile::TOPIC.name, s.laser.closed()),
            (ScanFrame::TOPIC.name, s.scan.closed()),
        ];
        for (topic, list) in closed {
            for c in list {
                match self.report.stream_rows.iter_mut().find(|(t, _)| *t == topic) {
                    Some((_, n)) => *n += c.rows,
                    None => self.report.stream_rows.push((topic, c.rows)),
                }
                self.note(
                    "streams",
                    "stream_closed",
                    c.rows as i64,
                    format!("{topic} to {}", c.peer),
                )?;
            }
        }
        Ok(())
    }

    /// Runs on its clock until `stop()` says so or `seconds` of cell time have passed,
    /// telling `on_event` what happens.
    pub fn run(
        &mut self,
        seconds: Option<f64>,
        stop: &dyn Fn() -> bool,
        on_event: &mut dyn FnMut(f64, &CellEvent),
    ) -> Result<()> {
        let sim0 = self.sim_s;
        let end = seconds.map_or(f64::INFINITY, |s| sim0 + s);
        while !stop() && self.sim_s + STEP_S * 0.5 < end {
            let target = self.clock.elapsed_s();
            self.report.max_lag_s = self.report.max_lag_s.max(target - self.sim_s - STEP_S);
            while self.sim_s + STEP_S <= target && self.sim_s + STEP_S * 0.5 < end {
                let began = std::time::Instant::now();
                let events = self.step(STEP_S)?;
                let took = began.elapsed().as_secs_f64();
                if took > self.report.longest_step.0 {
                    self.report.longest_step = (took, self.sim_s);
                }
                for e in events {
                    on_event(self.sim_s, &e);
                }
                if stop() {
                    break;
                }
            }
            let tick = STEP_S.max(HOST_TICK_S * self.clock.speed());
            self.clock.sleep_until(self.sim_s + tick, Duration::from_micros(500));
        }
        Ok(())
    }

    /// Stops: the beads and the counts into the truth log, closed.
    pub fn finish(mut self) -> Result<CellReport> {
        self.end_job()?;
        self.feedback.flush()?;
        if let Some(cam) = self.sensors.ir.as_mut() {
            // The frames still being rendered.
            let mut frames = Vec::new();
            cam.finish(&mut frames);
            let (t0, now) = (self.clock.origin_ns(), self.now_ns());
            device_clock(&self.faults, IrFrame::TOPIC.name, t0, &mut frames);
            self.streams.ir.push(frames, now)?;
        }
        for r in [
            self.streams.current.flush(),
            self.streams.audio.flush(),
            self.streams.ir.flush(),
            self.streams.mocap.flush(),
            self.streams.laser.flush(),
        ] {
            r?;
        }
        self.note_closed_streams()?;
        let (rx, writes, reads) = self.tpsi.take_received();
        self.report.modbus_writes = writes;
        self.report.modbus_reads = reads;
        self.note_all(rx)?;
        self.flush_stickout()?;
        let mut report = std::mem::take(&mut self.report);
        report.sim_time_s = self.sim_s;
        report.feedback_sent = self.feedback.offered - self.feedback.dropped;
        report.feedback_dropped = self.feedback.dropped;
        let s = &self.streams;
        report.stream_dropped = s.current.dropped_rows
            + s.audio.dropped_rows
            + s.ir.dropped_rows
            + s.mocap.dropped_rows
            + s.laser.dropped_rows;
        if let Some(t) = self.truth.take() {
            let t_end = self.clock.origin_ns() + (self.sim_s * 1e9) as i64;
            let counts = [
                ("modbus", "writes", report.modbus_writes),
                ("modbus", "reads", report.modbus_reads),
                ("dx200 hses", "commands", report.hses_commands),
                ("dx200 ftp", "uploads", report.uploads),
                ("dx200", "feedback_sent", report.feedback_sent),
            ];
            let rows: Vec<TruthDevice> = counts
                .iter()
                .map(|(d, c, n)| TruthDevice {
                    t_ns: t_end,
                    device: (*d).into(),
                    command: format!("total_{c}"),
                    value: *n as i64,
                    detail: String::new(),
                })
                .collect();
            t.device.publish_blocking(&rows, t_end)?;
            let beads_pub = t.log.publisher::<TruthBead>()?;
            let rows: Vec<TruthBead> = self
                .world
                .beads
                .iter()
                .map(|b| TruthBead {
                    t_ns: self.clock.origin_ns() + (b.t_s * 1e9) as i64,
                    layer: b.layer,
                    start_mm: b.start.as_slice().to_vec(),
                    end_mm: b.end.as_slice().to_vec(),
                    up: b.up.as_slice().to_vec(),
                    height_mm: b.height_mm,
                    width_mm: b.width_mm,
                })
                .collect();
            for chunk in rows.chunks(1000) {
                beads_pub.publish_blocking(chunk, t_end)?;
            }
            if !self.truth_scans.is_empty() {
                t.log.publisher::<TruthScan>()?.publish_blocking(&self.truth_scans, t_end)?;
            }
            drop((beads_pub, t.stickout, t.layer, t.device));
            let closed = t.log.close()?;
            report.truth = Some(closed.path);
        }
        Ok(report)
    }

    /// Runs the cell on a thread of its own until the handle stops it.
    pub fn spawn(mut self, cell: &CellConfig) -> Result<CellHandle> {
        let stop = Arc::new(AtomicBool::new(false));
        let (control_tx, control_rx) = std::sync::mpsc::channel::<PathBuf>();
        let addresses = self.addresses;
        let s = stop.clone();
        let cell = cell.clone();
        let thread = std::thread::Builder::new()
            .name("virtual-cell".into())
            .spawn(move || -> Result<CellReport> {
                let mut err = None;
                while !s.load(Ordering::SeqCst) {
                    if let Ok(path) = control_rx.try_recv()
                        && let Err(e) = self.set_truth(path, &cell)
                    {
                        err = Some(e);
                        break;
                    }
                    // Control is looked at every 10 ms of cell time.
                    let stop_now = || s.load(Ordering::SeqCst);
                    if let Err(e) = self.run(Some(0.01), &stop_now, &mut |_, _| {}) {
                        err = Some(e);
                        break;
                    }
                }
                let report = self.finish();
                match err {
                    Some(e) => Err(e),
                    None => report,
                }
            })
            .map_err(|e| Error::Invalid(format!("cannot start the virtual cell thread: {e}")))?;
        Ok(CellHandle { stop, thread: Some(thread), control: control_tx, addresses })
    }
}

/// A virtual cell running on its own thread.
#[derive(Debug)]
pub struct CellHandle {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<CellReport>>>,
    control: std::sync::mpsc::Sender<PathBuf>,
    addresses: CellAddresses,
}

impl CellHandle {
    pub fn addresses(&self) -> CellAddresses {
        self.addresses
    }

    /// The truth log goes to `path` from now on.
    pub fn set_truth(&self, path: PathBuf) -> Result<()> {
        self.control.send(path).map_err(|_| Error::Invalid("the virtual cell has stopped".into()))
    }

    /// Whether the cell still runs (it stops on an error of its own).
    pub fn running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the cell and waits for its report.
    pub fn stop(mut self) -> Result<CellReport> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(Error::Invalid("the virtual cell thread panicked".into())),
            None => Err(Error::Invalid("the virtual cell was stopped already".into())),
        }
    }
}

impl Drop for CellHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The virtual source's fieldbus watchdog at `speed`: the configured one, and at least
/// twice [`crate::print::interlocks::HOST_FLOOR_S`] of host time on a fast clock, as the
/// interlock's weld-state limit: the virtual source's server shares a loaded host with the
/// cell's stepping, and a reply 50 ms of host time late was seen at layer 50 of an hour's
/// print at 10x (a real source answers from hardware of its own).
pub fn watchdog_s(cell: &CellConfig, speed: f64) -> f64 {
    let floor =
        if speed > 1.0 { 2.0 * crate::print::interlocks::HOST_FLOOR_S * speed } else { 0.0 };
    (cell.devices.weld_source.watchdog_ms * 1e-3).max(floor)
}

/// The host time the virtual controller waits at least for the arc on a fast clock (s): five
/// times [`crate::print::interlocks::HOST_FLOOR_S`], since it spans two round trips through
/// the host, not one. Twice the floor (200 ms) was too little: a two-process print at 20x
/// beside other tests on 2 cores answered an `ARCON` 256 ms of host time late (stop 32's CI).
/// Waiting longer for an arc costs a fast clock nothing; an arc that never comes still alarms.
pub const ARC_START_HOST_FLOOR_S: f64 = 0.5;

/// The virtual controller's arc-start timeout at `speed`: the configured one, and at least
/// [`ARC_START_HOST_FLOOR_S`] of host time on a fast clock. The arc-established input the
/// `ARCON` waits for comes through the host: it reads the source's motion release over Modbus
/// and writes the controller's network input over HSES, two host cycles after the
/// controller's arc command reached the source the same way; the configured 1.5 s is 75 ms of
/// host time at 20x, less than the host stalls a loaded 2-core machine was seen to take (110
/// ms, [`crate::print::interlocks::HOST_FLOOR_S`]). On real hardware (speed 1) the configured
/// timeout holds. The arc-shortage time is not floored: a late host delays the input's going
/// off, it never turns it off.
pub fn arc_start_timeout_s(cell: &CellConfig, speed: f64) -> f64 {
    let floor = if speed > 1.0 { ARC_START_HOST_FLOOR_S * speed } else { 0.0 };
    cell.devices.controller.arc_start_timeout_s.max(floor)
}

/// `topic`'s rows restamped on the sensor's own clock when `[faults.sensor_clock]` sets it
/// off the cell's (whose start is `t0_ns`).
fn device_clock<R: Row + Stamped>(faults: &FaultsConfig, topic: &str, t0_ns: i64, rows: &mut [R]) {
    if let Some(clock) = faults.sensor_clock.as_ref().filter(|c| c.topic == topic) {
        for r in rows {
            r.set_t_ns(clock.stamp(t0_ns, r.t_ns()));
        }
    }
}

/// What `source` has due, to its stream (a stalled sensor delivers nothing).
fn pump<S: SensorSource>(
    source: &mut S,
    view: &CellView<'_>,
    faults: &FaultsConfig,
    stream: &mut StreamServer<S::Row>,
    now_ns: i64,
) -> Result<()>
where
    S::Row: Stamped,
{
    let topic = source.topic();
    let mut rows = Vec::new();
    source.poll(view, &|t_ns| !faults.stalled(topic, t_ns * 1e-9), &mut rows);
    device_clock(faults, topic, view.t0_ns, &mut rows);
    if faults.cut(topic, view.sim_ns * 1e-9) && !stream.is_cut() {
        stream.cut_all();
    }
    stream.push(rows, now_ns)
}

/// The feedback datagram of the axes `a` at `t_ns` (ns from the controller's start).
pub(crate) fn feedback_datagram(
    t_ns: f64,
    a: &Axes,
    line: usize,
    step: u32,
    ppd: (&[f64], &[f64], &[f64]),
    status: StatusFlags,
) -> Feedback {
    let pulses = |q: &[f64], p: &[f64]| -> Vec<i32> {
        q.iter().zip(p).map(|(r, k)| (r.to_degrees() * k).round() as i32).collect()
    };
    let e4 = |q: &[f64]| -> Vec<i32> {
        q.iter().map(|r| (r.to_degrees() * 1e4).round() as i32).collect()
    };
    let arr6 =
        |v: Vec<i32>| -> [i32; 6] { std::array::from_fn(|i| v.get(i).copied().unwrap_or(0)) };
    let arr2 =
        |v: Vec<i32>| -> [i32; 2] { std::array::from_fn(|i| v.get(i).copied().unwrap_or(0)) };
    Feedback {
        clock_ms: (t_ns * 1e-6).round() as u32,
        reserved: [0; 2],
        r1_pulses: arr6(pulses(&a.welder, ppd.0)),
        r2_pulses: arr6(pulses(&a.monitor, ppd.1)),
        s1_pulses: arr2(pulses(&a.positioner, ppd.2)),
        status,
        job_line: line as i32,
        job_step: step as i32,
        r1_deg_e4: arr6(e4(&a.welder)),
        r2_deg_e4: arr6(e4(&a.monitor)),
        s1_deg_e4: arr2(e4(&a.positioner)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_arc_start_timeout_is_the_configured_one_on_hardware_and_floored_on_a_fast_clock() {
        let cell = CellConfig::reference();
        let configured = cell.devices.controller.arc_start_timeout_s;
        assert!((configured - 1.5).abs() < 1e-12, "config/cell.toml's {configured} s");
        assert_eq!(arc_start_timeout_s(&cell, 1.0), configured);
        // 2x: 0.5 s of host time is 1 s of cell time, under the configured 1.5 s.
        assert_eq!(arc_start_timeout_s(&cell, 2.0), configured);
        // 20x: 0.5 s of host time, 10 s of cell time (the configured 1.5 s would be 75 ms).
        assert!((arc_start_timeout_s(&cell, 20.0) - 10.0).abs() < 1e-12);
    }
}
