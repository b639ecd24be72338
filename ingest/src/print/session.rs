//! A print session: the drivers and the recorder on the cell's clock. One [`Session::poll`]
//! reads whatever has arrived (feedback, weld state, sensor rows, controller status), writes
//! the weld command block when it is due, and looks at the interlocks.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use nalgebra::Point3;
use waam_pipeline::kin::{CellKinematics, Iso};
use waam_pipeline::track::TrackStage;
use waam_pipeline::vec3::Vec3;
use waam_schemas::config::CellConfig;
use waam_schemas::log::{LogWriter, Publisher};
use waam_schemas::rows::{
    AudioChunk, ClockSync, ControllerJob, ControllerStatus, CurrentSample, IrFrame, JointState,
    LaserProfile, LayerWaypoint, MocapFrame, ProgramText, Row, RunEvent, RunEventKind, ScanFrame,
    TrackFrame, TrackLayer, WeldCommand, WeldState,
};

use super::drivers::{ClockOffset, Drivers};
use super::interlocks::{self, DriverState, Limits, Trip};
use super::recorder::{Batch, joint_row, polyline_distance, watch_event};
use super::tracker::{LiveTracker, Tracked};
use crate::Result;
use crate::clock::CellClock;
use crate::sensors::{Stamped, VirtualMicrophone};
use crate::streams::StreamClient;
use crate::watch::{StreamWatch, WatchEvent};
use waam_codecs::feedback::{SequenceEvent, StatusFlags};
use waam_codecs::hses::{ReplyBody, Request, RequestKind, Switch, network_byte_of_input};
use waam_codecs::weldcom::StatusBits;

/// How long an HSES command may take to be answered (host time).
pub const HSES_TIMEOUT: Duration = Duration::from_secs(2);

/// How long the arc-established relay waits for the controller to confirm its write (host
/// time; the poll loop waits with it).
const ARC_RELAY_TIMEOUT: Duration = Duration::from_millis(200);
/// How often the controller's status is polled over HSES (cell time).
pub const STATUS_PERIOD_S: f64 = 0.1;

/// How long the host waits for the controller's alarm code before it trips without it (s,
/// cell time).
pub const ALARM_READ_S: f64 = 0.2;

/// The recorder's publishers and batches.
pub(crate) struct Recorder {
    pub joints: Batch<JointState>,
    pub weld_state: Batch<WeldState>,
    pub weld_cmd: Batch<WeldCommand>,
    pub current: Batch<CurrentSample>,
    pub audio: Batch<AudioChunk>,
    pub ir: Batch<IrFrame>,
    pub mocap: Batch<MocapFrame>,
    pub clock_sync: Batch<ClockSync>,
    pub controller_job: Batch<ControllerJob>,
    pub scan: Batch<ScanFrame>,
    pub laser: Batch<LaserProfile>,
    pub status: Batch<ControllerStatus>,
    pub track_frames: Batch<TrackFrame>,
    pub program: Publisher<ProgramText>,
    pub motion: Publisher<LayerWaypoint>,
    pub track_layer: Publisher<TrackLayer>,
}

impl Recorder {
    pub fn new(log: &LogWriter) -> Result<Self> {
        Ok(Recorder {
            // Messages of at most 40 ms of rows, so a killed recorder loses little (the log's
            // open chunk, 50 ms, and these). A 5-datagram (20 ms) reorder window: late
            // feedback still lands in time order.
            joints: Batch::new(log, 10)?.with_reorder_window(5),
            weld_state: Batch::new(log, 4)?,
            weld_cmd: Batch::new(log, 1)?,
            current: Batch::new(log, 40)?,
            audio: Batch::new(log, 1)?,
            ir: Batch::new(log, 1)?,
            mocap: Batch::new(log, 10)?,
            clock_sync: Batch::new(log, 1)?,
            controller_job: Batch::new(log, 1)?,
            scan: Batch::new(log, 1)?,
            laser: Batch::new(log, 1)?,
            status: Batch::new(log, 1)?,
            track_frames: Batch::new(log, 1)?,
            program: log.publisher()?,
            motion: log.publisher()?,
            track_layer: log.publisher()?,
        })
    }

    pub fn flush(&mut self) -> Result<()> {
        for f in [
            self.joints.flush(),
            self.weld_state.flush(),
            self.weld_cmd.flush(),
            self.current.flush(),
            self.audio.flush(),
            self.ir.flush(),
            self.mocap.flush(),
            self.clock_sync.flush(),
            self.controller_job.flush(),
            self.scan.flush(),
            self.laser.flush(),
            self.status.flush(),
            self.track_frames.flush(),
        ] {
            f?;
        }
        Ok(())
    }

    /// Rows recorded per topic.
    pub fn counts(&self) -> Vec<(&'static str, u64)> {
        vec![
            (JointState::TOPIC.name, self.joints.sent),
            (WeldState::TOPIC.name, self.weld_state.sent),
            (WeldCommand::TOPIC.name, self.weld_cmd.sent),
            (CurrentSample::TOPIC.name, self.current.sent),
            (AudioChunk::TOPIC.name, self.audio.sent),
            (IrFrame::TOPIC.name, self.ir.sent),
            (MocapFrame::TOPIC.name, self.mocap.sent),
            (ClockSync::TOPIC.name, self.clock_sync.sent),
            (ControllerJob::TOPIC.name, self.controller_job.sent),
            (ScanFrame::TOPIC.name, self.scan.sent),
            (LaserProfile::TOPIC.name, self.laser.sent),
            (ControllerStatus::TOPIC.name, self.status.sent),
        ]
    }
}

/// One sensor stream's watch and clock.
pub(crate) struct Watched {
    pub watch: StreamWatch,
    pub clock: ClockOffset,
    /// The newest row's time (host clock).
    pub last_t_ns: Option<i64>,
}

/// The drivers' state between polls.
#[derive(Debug, Default)]
pub(crate) struct State {
    pub seq: u32,
    pub last_feedback_s: f64,
    pub weld_unknown_since_s: Option<f64>,
    pub weld_error: u16,
    pub next_status_s: f64,
    pub next_sync_s: f64,
    pub status_pending: Option<(u8, RequestKind, f64)>,
    pub last_status: Option<(bool, bool, bool, bool)>,
    /// The controller's alarm: when its status first showed it, the alarm read asked for
    /// it (HSES 0x70), and its code once read.
    pub alarm_seen_s: Option<f64>,
    pub alarm_pending: Option<(u8, RequestKind, f64)>,
    pub alarm_code: Option<u32>,
    /// This layer's job: seen running in the feedback, and ended.
    pub job_seen_running: bool,
    pub job_done: bool,
    pub late_in_layer: u64,
    pub layer: u32,
    pub deviation_mm: f64,
    pub worst_deviation_mm: f64,
    pub arc_time_s: f64,
    pub welding_since_s: Option<f64>,
    pub job_name: String,
    /// The newest feedback datagram's time on the host clock: the cell's "now" as its data
    /// says (behind the host's when the cell lags).
    pub device_now_ns: i64,
    /// The newest in-order joints: time (host clock), R2's and S1's (rad).
    pub last_joints: Option<(i64, Vec<f64>, Vec<f64>)>,
    /// The arc-established input as last written to the controller.
    pub arc_established: bool,
}

/// A print session on one cell.
pub(crate) struct Session {
    pub clock: CellClock,
    pub log: LogWriter,
    pub rec: Recorder,
    pub drivers: Drivers,
    pub stage: Option<LiveTracker>,
    pub kin: CellKinematics,
    pub part_from_plate: Iso,
    pub limits: Limits,
    pub feedback_clock: ClockOffset,
    pub current: Watched,
    pub audio: Watched,
    pub ir: Option<Watched>,
    pub mocap: Watched,
    pub laser: Watched,
    pub state: State,
    pub planned_path: Vec<Vec3>,
    /// The box around every weld waypoint planned so far (part frame): what the scan looks at.
    pub printed_box: Option<(Vec3, Vec3)>,
    pub stop: Option<Arc<AtomicBool>>,
    pub controller: String,
    /// The controller's FTP user and password.
    pub ftp_login: (String, String),
    /// The run's start on the cell's clock.
    pub t0: i64,
    /// Passive recording: nothing is commanded; jobs and arcs are seen, not driven.
    pub passive: bool,
    /// The arc as the weld source reports it (passive).
    pub arc_seen: bool,
    /// IR frames recorded, not yet shown to the tracker ([`Session::feed_tracker`]).
    pub pending_ir: Vec<IrFrame>,
    /// The newest frame the tracker has seen.
    pub last_fed_ir_ns: Option<i64>,
    /// The controller's arc-established input (`devices.controller.arc_established_input`):
    /// its number, and the network input byte and bit that drive it.
    pub arc_established_input: Option<(u16, u16, u8)>,
}

fn watched(
    topic: &'static str,
    rate_hz: f64,
    device: &'static str,
    start_s: f64,
    limits: &Limits,
) -> Watched {
    // Rows come over a network in batches: a stream is silent only past three periods, at
    // least 50 ms, plus the transport's slack.
    let mut watch = StreamWatch::new(topic, rate_hz, start_s);
    watch.slack_s = limits.stream_slack_s;
    Watched {
        watch,
        clock: ClockOffset::new(device, "sensor stream (Arrow IPC over TCP)", 1),
        last_t_ns: None,
    }
}

impl Session {
    /// A session on `clock` from `t0` (the run's start on it), recording into `log`.
    pub fn new(
        clock: CellClock,
        log: LogWriter,
        drivers: Drivers,
        cell: &CellConfig,
        stage: Option<TrackStage>,
        plate_from_part: Iso,
        stop: Option<Arc<AtomicBool>>,
    ) -> Result<Self> {
        let t0 = clock.origin_ns();
        let d = &cell.devices;
        let start_s = clock.elapsed_s();
        let rec = Recorder::new(&log)?;
        let limits = Limits::for_speed(clock.speed());
        let ir = drivers.sensors.as_ref().is_some_and(|s| s.ir.is_some()).then(|| {
            watched(IrFrame::TOPIC.name, d.ir_camera.rate_hz, "ir camera", start_s, &limits)
        });
        Ok(Session {
            clock,
            log,
            rec,
            stage: stage.map(LiveTracker::start).transpose()?,
            kin: CellKinematics::from_config(cell)?,
            part_from_plate: plate_from_part.inverse(),
            limits,
            feedback_clock: ClockOffset::new("dx200 feedback", "controller clock (ms)", 1),
            current: watched(
                CurrentSample::TOPIC.name,
                d.current_clamp.rate_hz as f64,
                "current clamp",
                start_s,
                &limits,
            ),
            audio: watched(
                AudioChunk::TOPIC.name,
                VirtualMicrophone::CHUNK_HZ,
                "microphone",
                start_s,
                &limits,
            ),
            ir,
            mocap: watched(
                MocapFrame::TOPIC.name,
                d.mocap.rate_hz,
                "motion capture",
                start_s,
                &limits,
            ),
            laser: watched(
                LaserProfile::TOPIC.name,
                d.laser.rate_hz,
                "laser profiler",
                start_s,
                &limits,
            ),
            state: State { last_feedback_s: start_s, next_sync_s: start_s, ..State::default() },
            drivers,
            planned_path: Vec::new(),
            printed_box: None,
            stop,
            controller: format!("dx200 at {}", cell.devices.controller.address),
            ftp_login: (
                cell.devices.controller.ftp_user.clone(),
                cell.devices.controller.ftp_password.clone(),
            ),
            t0,
            passive: false,
            arc_seen: false,
            pending_ir: Vec::new(),
            last_fed_ir_ns: None,
            arc_established_input: d
                .controller
                .arc_established_input
                .and_then(|n| network_byte_of_input(n).map(|(byte, bit)| (n, byte, bit))),
        })
    }

    /// Cell time now (ns since the epoch).
    pub fn now_ns(&self) -> i64 {
        self.clock.now_ns()
    }

    /// The cell's time as its newest feedback says (the host's before any).
    pub fn device_now_ns(&self) -> i64 {
        if self.state.device_now_ns > 0 { self.state.device_now_ns } else { self.now_ns() }
    }

    /// Records a run event (the tracker sees it too).
    pub fn event(
        &mut self,
        t: i64,
        kind: RunEventKind,
        source: &str,
        message: String,
    ) -> Result<()> {
        let layer = Some(self.state.layer as i32);
        // An event the tracker uses is never stamped at or before a frame it has already been
        // given: stamped so, a replay (reading in time order) would apply it to that frame,
        // which the live tracker tracked without it (under load an arc-off from the driver
        // came in 1 of 3,481 frames late and the frame's pool differed). It is stamped just
        // after that frame instead: the log says what the tracker saw, a frame period at most
        // later than the cell did it.
        use RunEventKind as K;
        let t = match self.last_fed_ir_ns {
            Some(l)
                if self.stage.is_some()
                    && t <= l
                    && matches!(kind, K::ArcOn | K::ArcOff | K::LayerStart) =>
            {
                l + 1
            }
            _ => t,
        };
        if let Some(st) = self.stage.as_ref() {
            st.event(kind, t, layer)?;
        }
        self.write_event(RunEvent {
            t_ns: t,
            kind,
            source: source.into(),
            layer,
            message,
            ..Default::default()
        })
    }

    /// Writes a run event to the log, and says it on stderr with `waam -v` (faults and gaps
    /// as warnings), as it is recorded.
    fn write_event(&mut self, e: RunEvent) -> Result<()> {
        let t_s = (e.t_ns - self.t0) as f64 * 1e-9;
        let layer = e.layer.map_or_else(|| "-".to_string(), |l| l.to_string());
        let (kind, source, message) = (e.kind, &e.source, &e.message);
        if matches!(kind, RunEventKind::Fault | RunEventKind::Gap) {
            tracing::warn!("{t_s:.3} s, layer {layer}: {kind:?} {source}: {message}");
        } else {
            tracing::info!("{t_s:.3} s, layer {layer}: {kind:?} {source}: {message}");
        }
        Ok(self.log.event_blocking(e)?)
    }

    /// An HSES command, its reply checked: a refusal or no answer is an error naming the
    /// controller's code.
    pub fn hses(&mut self, request: Request) -> Result<ReplyBody> {
        let what = request.kind();
        let reply = self.drivers.hses.call(request, HSES_TIMEOUT);
        match &reply {
            Ok(_) => tracing::debug!("hses {what}: done"),
            Err(e) => tracing::debug!("hses {what}: {e}"),
        }
        reply
    }

    /// One poll of every driver; a trip if an interlock fired.
    pub fn poll(&mut self) -> Result<Option<Trip>> {
        self.drain_feedback()?;
        self.weld_results()?;
        self.poll_status()?;
        self.drain_sensors()?;
        self.sync_rows()?;
        if self.passive {
            return Ok(None);
        }
        let now_s = self.clock.elapsed_s();
        let welding = self.drivers.weld.weld_start();
        let last_rx_s = (self.drivers.feedback.last_rx_ns() - self.clock.origin_ns()) as f64 * 1e-9;
        let s = DriverState {
            now_s,
            last_feedback_s: self.state.last_feedback_s.max(last_rx_s),
            welding,
            weld_unknown_since_s: self.state.weld_unknown_since_s,
            weld_error: self.state.weld_error,
            deviation_mm: self.state.deviation_mm,
            stop_requested: self.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst)),
            // Tripped once the alarm's code is read, or a moment after (the read may fail).
            controller_alarm: self
                .state
                .alarm_seen_s
                .is_some_and(|t| self.state.alarm_code.is_some() || now_s - t > ALARM_READ_S),
            controller_alarm_code: self.state.alarm_code,
        };
        Ok(interlocks::check(&s, &self.limits))
    }

    /// The joint feedback that has arrived, in arrival order: joint rows, the job's progress,
    /// and its arc command (the weld source's command block follows it).
    pub(crate) fn drain_feedback(&mut self) -> Result<()> {
        let datagrams = self.drivers.feedback.drain();
        // The offset from the freshest datagram of the first batch (older ones waited in
        // the socket); held from then on, so the mapped times stay in order.
        if self.feedback_clock.offset_ns().is_none()
            && let Some((f, _, host_ns)) = datagrams.last()
        {
            self.feedback_clock.sample(i64::from(f.clock_ms) * 1_000_000, *host_ns);
        }
        for (f, e, host_ns) in datagrams {
            self.feedback_clock.sample(i64::from(f.clock_ms) * 1_000_000, host_ns);
            self.state.device_now_ns = self
                .state
                .device_now_ns
                .max(self.feedback_clock.to_host(i64::from(f.clock_ms) * 1_000_000));
            self.state.seq += 1;
            let t_ns = self.feedback_clock.to_host(i64::from(f.clock_ms) * 1_000_000);
            let row = joint_row(t_ns, self.state.seq, &f);
            let in_order =
                !matches!(e, SequenceEvent::Late { .. } | SequenceEvent::Duplicate { .. });
            if in_order {
                self.follow_job(f.status, f.reserved[0], row.t_ns)?;
                self.state.last_joints = Some((row.t_ns, row.r2_rad.clone(), row.s1_rad.clone()));
            }
            // The driver watches the torch against the plan while welding.
            if self.drivers.weld.weld_start() && row.r1_rad.len() == 6 && row.s1_rad.len() == 2 {
                let tip_plate = self.kin.tip_in_plate(&row.r1_rad, &[row.s1_rad[0], row.s1_rad[1]]);
                let tip = (self.part_from_plate * Point3::from(tip_plate)).coords;
                let d = polyline_distance(&self.planned_path, &tip);
                if d.is_finite() {
                    self.state.worst_deviation_mm = self.state.worst_deviation_mm.max(d);
                    self.state.deviation_mm = self.state.deviation_mm.max(d);
                }
            }
            match e {
                SequenceEvent::Gap { missing, first_missing_ms, .. } => {
                    let first =
                        self.feedback_clock.to_host(i64::from(first_missing_ms) * 1_000_000);
                    self.write_event(RunEvent {
                        t_ns: first,
                        kind: RunEventKind::Gap,
                        source: "feedback driver".into(),
                        layer: Some(self.state.layer as i32),
                        topic: Some(JointState::TOPIC.name.into()),
                        dropped_messages: Some(u64::from(missing)),
                        gap_start_ns: Some(first),
                        gap_end_ns: Some(first + i64::from(missing.saturating_sub(1)) * 4_000_000),
                        message: format!("{missing} feedback datagram(s) missing from controller clock {first_missing_ms} ms"),
                    })?;
                    self.rec.joints.push(row)?;
                }
                SequenceEvent::Late { .. } => {
                    self.state.late_in_layer += 1;
                    self.rec.joints.push_late(row)?;
                }
                SequenceEvent::Duplicate { .. } => {}
                _ => self.rec.joints.push(row)?,
            }
        }
        Ok(())
    }

    /// The job's state from a datagram: running, ended, and whether it asks for the arc.
    fn follow_job(&mut self, status: StatusFlags, weld_job: i32, t_ns: i64) -> Result<()> {
        if self.passive {
            // Run and layer boundaries from the job's start and end.
            if status.running() && !self.state.job_seen_running {
                self.state.job_seen_running = true;
                self.event(
                    t_ns,
                    RunEventKind::LayerStart,
                    "controller",
                    format!("a job started (line {})", 0),
                )?;
            } else if !status.running() && self.state.job_seen_running {
                self.state.job_seen_running = false;
                self.event(t_ns, RunEventKind::LayerEnd, "controller", "the job ended".into())?;
                self.state.layer += 1;
            }
            return Ok(());
        }
        if status.running() {
            self.state.job_seen_running = true;
        } else if self.state.job_seen_running {
            self.state.job_done = true;
        }
        let want = status.arc_command() && status.running();
        let welding = self.drivers.weld.weld_start();
        // Stamped with the datagram's time, so the arc events line up with the data of the
        // same instant (the joint rows, the frames the tracker reads against them), but never
        // later than now: the mapped time carries the offset's error, and a command stamped
        // after it was issued would reach the source "before" it was sent.
        let t_ns = t_ns.min(self.now_ns());
        if want && !welding {
            let job = u16::try_from(weld_job).unwrap_or(0);
            let cmd = self.drivers.weld.command(true, job, t_ns);
            self.rec.weld_cmd.push(cmd)?;
            self.state.welding_since_s = Some(self.clock.elapsed_s());
            let what = format!("ARCON ASF#({job}): weld start");
            self.event(t_ns, RunEventKind::ArcOn, "weld driver", what)?;
        } else if !want && welding {
            self.arc_off_at(t_ns, "weld driver", "ARCOF: weld stop".into())?;
        }
        Ok(())
    }

    /// Clears weld start (written at the next cycle) and records it.
    pub fn arc_off(&mut self, source: &str, message: String) -> Result<()> {
        let now = self.now_ns();
        self.arc_off_at(now, source, message)
    }

    /// [`Session::arc_off`] stamped `now`.
    fn arc_off_at(&mut self, now: i64, source: &str, message: String) -> Result<()> {
        let cmd = self.drivers.weld.command(false, 0, now);
        self.rec.weld_cmd.push(cmd)?;
        if let Some(since) = self.state.welding_since_s.take() {
            self.state.arc_time_s += self.clock.elapsed_s() - since;
        }
        self.event(now, RunEventKind::ArcOff, source, message)
    }

    /// Drives the controller's arc-established input (when the cell has one) to `on` if it
    /// is not already: one network-input write over HSES. Turning it on is a run event (its
    /// time against the `ARCON`'s is the arc's start delay); a write the controller does not
    /// confirm is a fault (its `ARCON` or `ARCOF` then ends in an alarm).
    fn relay_arc_established(&mut self, on: bool, t: i64) -> Result<()> {
        let Some((input, byte, bit)) = self.arc_established_input else { return Ok(()) };
        if self.passive || self.state.arc_established == on {
            return Ok(());
        }
        self.state.arc_established = on;
        let value = if on { bit } else { 0 };
        match self.drivers.hses.call(Request::WriteIo { byte, value }, ARC_RELAY_TIMEOUT) {
            Ok(_) if on => self.event(
                t,
                RunEventKind::Note,
                "weld driver",
                format!("arc established (the weld source's motion release): IN#({input}) on"),
            ),
            Ok(_) => Ok(()),
            Err(e) => self.event(
                t,
                RunEventKind::Fault,
                "hses driver",
                format!("arc-established input IN#({input}) not written: {e}"),
            ),
        }
    }

    /// What the weld master's cycles brought: state rows, or the source not answering.
    fn weld_results(&mut self) -> Result<()> {
        for (t, res) in self.drivers.weld.drain() {
            self.weld_result(t, res)?;
        }
        Ok(())
    }

    fn weld_result(&mut self, t: i64, res: Result<WeldState>) -> Result<()> {
        let t_s = (t - self.clock.origin_ns()) as f64 * 1e-9;
        match res {
            Ok(row) => {
                if let Some(since) = self.state.weld_unknown_since_s.take() {
                    let ms = (t_s - since) * 1e3;
                    let n = self.drivers.weld.reconnects();
                    self.event(t, RunEventKind::Note, "weld driver", format!("weld source answering again after {ms:.0} ms ({n} reconnection(s) so far)"))?;
                }
                let burning = row.status_bits & waam_codecs::weldcom::StatusBits::ARC_STABLE != 0;
                if self.passive && burning != self.arc_seen {
                    self.arc_seen = burning;
                    let (kind, what) = if burning {
                        (RunEventKind::ArcOn, "the weld source reports the arc stable")
                    } else {
                        (RunEventKind::ArcOff, "the weld source reports the arc out")
                    };
                    self.event(t, kind, "weld monitor", what.into())?;
                }
                // Arc confirmation: the source's motion release (its arc established),
                // relayed to the controller's input: its ARCON waits for it on, its ARCOF off.
                if !self.passive {
                    let release = row.status_bits & StatusBits::MOTION_RELEASE != 0;
                    self.relay_arc_established(release, t)?;
                }
                if row.error_code != self.state.weld_error {
                    self.state.weld_error = row.error_code;
                    if row.error_code != 0 {
                        self.event(
                            t,
                            RunEventKind::Note,
                            "weld driver",
                            format!("the weld source reports error {}", row.error_code),
                        )?;
                    }
                }
                self.rec.weld_state.push(row)?;
            }
            Err(e) => {
                if self.state.weld_unknown_since_s.is_none() {
                    self.state.weld_unknown_since_s = Some(t_s);
                    self.event(
                        t,
                        RunEventKind::Fault,
                        "weld driver",
                        format!("weld state unknown: {e}"),
                    )?;
                }
            }
        }
        Ok(())
    }

    /// The next weld cycle now, and its result (the arc-off of a trip, a layer's end).
    pub fn cycle_now(&mut self) -> Result<()> {
        self.weld_results()?;
        self.drivers.weld.urgent();
        if let Some((t, res)) = self.drivers.weld.next(Duration::from_millis(500)) {
            self.weld_result(t, res)?;
        }
        Ok(())
    }

    /// The controller's status over HSES (every [`STATUS_PERIOD_S`]), without waiting.
    fn poll_status(&mut self) -> Result<()> {
        let now_s = self.clock.elapsed_s();
        if let Some((id, kind, sent_s)) = self.state.status_pending {
            match self.drivers.hses.try_reply(id, kind)? {
                Some(ReplyBody::Status(st)) => {
                    self.state.status_pending = None;
                    let now = (st.running(), st.servo_on(), st.hold(), st.alarm());
                    if self.state.last_status != Some(now) {
                        self.state.last_status = Some(now);
                        self.rec.status.push(ControllerStatus {
                            t_ns: self.now_ns(),
                            controller: self.controller.clone(),
                            running: now.0,
                            servo_on: now.1,
                            hold: now.2,
                            alarm: now.3,
                            alarm_code: None,
                            job_name: Some(self.state.job_name.clone()),
                            job_line: 0,
                            job_step: 0,
                        })?;
                    }
                }
                Some(_) => self.state.status_pending = None,
                // No answer within a second of cell time: ask again.
                None if now_s - sent_s > 1.0 => self.state.status_pending = None,
                None => {}
            }
        }
        if let Some(st) = self.state.last_status
            && st.3
            && self.state.alarm_seen_s.is_none()
        {
            self.state.alarm_seen_s = Some(now_s);
            let (id, kind) = self.drivers.hses.send(Request::ReadAlarm(1))?;
            self.state.alarm_pending = Some((id, kind, now_s));
        }
        if let Some((id, kind, _)) = self.state.alarm_pending {
            match self.drivers.hses.try_reply(id, kind)? {
                Some(ReplyBody::Alarm(a)) => {
                    self.state.alarm_pending = None;
                    self.record_alarm(a.code, &a.name_text(), "")?;
                }
                Some(_) => self.state.alarm_pending = None,
                None => {}
            }
        }
        if self.state.status_pending.is_none() && now_s >= self.state.next_status_s {
            self.state.next_status_s = now_s + STATUS_PERIOD_S;
            let (id, kind) = self.drivers.hses.send(Request::ReadStatus)?;
            self.state.status_pending = Some((id, kind, now_s));
        }
        Ok(())
    }

    /// Rows from every sensor stream, onto the host clock, watched and recorded; IR frames
    /// through the live tracker.
    fn drain_sensors(&mut self) -> Result<()> {
        let host = self.now_ns();
        let t0 = self.t0;
        let mut events = Vec::new();
        let Some(s) = self.drivers.sensors.as_mut() else { return Ok(()) };
        // The four streams that go straight to the log.
        macro_rules! take {
            ($f:ident) => {
                take(&mut s.$f, &mut self.$f, &mut self.rec.$f, host, t0, &mut events, &mut |_| {})?
            };
        }
        take!(current);
        take!(audio);
        take!(mocap);
        take!(laser);
        if let (Some(c), Some(w)) = (s.ir.as_mut(), self.ir.as_mut()) {
            let pending = &mut self.pending_ir;
            take(c, w, &mut self.rec.ir, host, t0, &mut events, &mut |f| pending.push(f.clone()))?;
        }
        self.feed_tracker(false)?;
        let now_s = (host - t0) as f64 * 1e-9;
        for w in [&mut self.current, &mut self.audio, &mut self.mocap, &mut self.laser] {
            events.extend(w.watch.check(now_s));
        }
        if let Some(w) = self.ir.as_mut() {
            events.extend(w.watch.check(now_s));
        }
        for e in events {
            self.write_event(watch_event(t0, self.state.layer, &e))?;
        }
        Ok(())
    }

    /// IR frames to the live tracker once the feedback has passed their time, so the arc and
    /// layer events before a frame (they come from the feedback) are always in before it,
    /// as a replay, reading in time order, has them. `all`: every frame left (the end).
    pub fn feed_tracker(&mut self, all: bool) -> Result<()> {
        // At the end the tracker is synced even with nothing new: frames fed earlier may
        // still be in its queue, and their rows belong in the log (a replay tracks them).
        if self.pending_ir.is_empty() && !all {
            return Ok(());
        }
        let upto = if all { i64::MAX } else { self.state.device_now_ns };
        let n = self.pending_ir.partition_point(|f| f.t_ns <= upto);
        let Some(st) = self.stage.as_ref() else {
            self.pending_ir.clear();
            return Ok(());
        };
        for f in self.pending_ir.drain(..n) {
            self.last_fed_ir_ns = Some(f.t_ns);
            st.frame(f)?;
        }
        let done = if all { st.sync()? } else { st.tracked() };
        self.record_tracked(done)
    }

    /// What the live tracker made of its frames, into the log.
    pub fn record_tracked(&mut self, done: Vec<Tracked>) -> Result<()> {
        for r in done {
            if let Tracked::Frame(row, note) = r {
                if let Some(row) = row {
                    self.rec.track_frames.push(row)?;
                }
                if let Some((t, n)) = note {
                    self.event(t, RunEventKind::Note, "tracker", n)?;
                }
            }
        }
        Ok(())
    }

    /// `/clock/sync` once a second of cell time: each device clock's measured offset.
    fn sync_rows(&mut self) -> Result<()> {
        let now_s = self.clock.elapsed_s();
        if now_s < self.state.next_sync_s {
            return Ok(());
        }
        self.state.next_sync_s += 1.0;
        let t = self.now_ns();
        let mut rows: Vec<ClockSync> = self.feedback_clock.row(t).into_iter().collect();
        for w in [&mut self.current, &mut self.audio, &mut self.mocap, &mut self.laser] {
            rows.extend(w.clock.row(t));
        }
        if let Some(w) = self.ir.as_mut() {
            rows.extend(w.clock.row(t));
        }
        for r in rows {
            self.rec.clock_sync.push(r)?;
        }
        Ok(())
    }

    /// Acts on a trip: weld start cleared and written at once over Modbus, hold over HSES,
    /// then why, into the log.
    pub fn act_on_trip(&mut self, trip: &Trip) -> Result<i64> {
        let t = self.now_ns();
        if self.drivers.weld.weld_start() {
            self.arc_off("interlock", format!("arc off: {}", trip.cause))?;
        }
        // The arc-off goes out now, not at the next cycle.
        self.cycle_now()?;
        if let Err(e) = self.hses(Request::Hold(Switch::On)) {
            let now = self.now_ns();
            self.event(now, RunEventKind::Note, "hses driver", format!("hold not confirmed: {e}"))?;
        }
        self.event(t, RunEventKind::Fault, "interlock", trip.why.clone())?;
        Ok(t)
    }

    /// After a trip on a controller alarm whose code had not come back in time: the alarm read
    /// now (over HSES, waiting for it), recorded as the controller's fault, and its text;
    /// `None` when the code was already read or cannot be (a failed read is a note).
    pub fn alarm_after_trip(&mut self) -> Result<Option<String>> {
        if self.state.alarm_code.is_some() || self.state.alarm_seen_s.is_none() {
            return Ok(None);
        }
        match self.hses(Request::ReadAlarm(1)) {
            Ok(ReplyBody::Alarm(a)) => {
                let text = a.name_text();
                self.record_alarm(a.code, &text, " (read after the trip)")?;
                Ok(Some(format!("alarm {}: {text}", a.code)))
            }
            Ok(_) => Ok(None),
            Err(e) => {
                let t = self.now_ns();
                self.event(t, RunEventKind::Note, "hses driver", format!("alarm not read: {e}"))?;
                Ok(None)
            }
        }
    }

    /// The controller's alarm read back: its code kept, a controller fault event
    /// (`alarm CODE: TEXT` and `suffix`) and a status row with the code.
    fn record_alarm(&mut self, code: u32, text: &str, suffix: &str) -> Result<()> {
        self.state.alarm_code = Some(code);
        let t = self.now_ns();
        self.event(t, RunEventKind::Fault, "controller", format!("alarm {code}: {text}{suffix}"))?;
        let st = self.state.last_status.unwrap_or_default();
        self.rec.status.push(ControllerStatus {
            t_ns: t,
            controller: self.controller.clone(),
            running: st.0,
            servo_on: st.1,
            hold: st.2,
            alarm: st.3,
            alarm_code: i32::try_from(code).ok(),
            job_name: Some(self.state.job_name.clone()),
            job_line: 0,
            job_step: 0,
        })?;
        Ok(())
    }

    /// Sleeps a little: 2 ms of cell time, at most 1 ms of host time.
    pub fn idle(&self) {
        self.clock.sleep_until(self.clock.elapsed_s() + 0.002, Duration::from_millis(1));
    }

    /// Ends the session: the sensor streams read to their end (a stream that does not end
    /// cleanly is a note), every batch flushed, the stop event with `end(state)`'s message, the
    /// drivers dropped; returns the log still open (the caller closes it), the rows received
    /// per topic, the final driver state and the feedback's sequence statistics.
    #[allow(clippy::type_complexity)]
    pub fn end(
        mut self,
        end: impl FnOnce(&State) -> String,
    ) -> Result<(
        LogWriter,
        Vec<(&'static str, u64)>,
        State,
        i64,
        waam_codecs::feedback::SequenceStats,
    )> {
        if let Err(e) = self.close_streams() {
            let t = self.now_ns();
            self.event(
                t,
                RunEventKind::Note,
                "recorder",
                format!("a sensor stream did not end cleanly: {e}"),
            )?;
        }
        self.rec.flush()?;
        let received = self.rec.counts();
        let t_end = self.now_ns();
        let message = end(&self.state);
        self.event(t_end, RunEventKind::Stop, "recorder", message)?;
        let state = std::mem::take(&mut self.state);
        let stats = self.drivers.feedback.stats();
        let Session { log, rec, drivers, .. } = self;
        drop((rec, drivers));
        Ok((log, received, state, t_end, stats))
    }

    /// Ends the sensor streams (each read to its end).
    pub fn close_streams(&mut self) -> Result<()> {
        let host = self.now_ns();
        let t0 = self.t0;
        let mut events = Vec::new();
        let Some(s) = self.drivers.sensors.take() else { return Ok(()) };
        let timeout = Duration::from_secs(5);
        macro_rules! close {
            ($f:ident) => {
                close(
                    s.$f,
                    &mut self.$f,
                    &mut self.rec.$f,
                    host,
                    t0,
                    timeout,
                    &mut events,
                    &mut |_| {},
                )?
            };
        }
        close!(current);
        close!(audio);
        close!(mocap);
        close!(laser);
        if let (Some(c), Some(w)) = (s.ir, self.ir.as_mut()) {
            let mut frames = Vec::new();
            close(c, w, &mut self.rec.ir, host, t0, timeout, &mut events, &mut |f| {
                frames.push(f.clone())
            })?;
            self.pending_ir.extend(frames);
        }
        // Every recorded frame is seen by the tracker, as on a replay.
        self.feed_tracker(true)?;
        for e in events {
            self.write_event(watch_event(t0, self.state.layer, &e))?;
        }
        Ok(())
    }
}

/// The rows `client` has received: onto the host clock, seen by the watch, shown to
/// `inspect`, recorded.
fn take<R: Row + Stamped>(
    client: &mut StreamClient<R>,
    w: &mut Watched,
    batch: &mut Batch<R>,
    host_ns: i64,
    t0: i64,
    events: &mut Vec<WatchEvent>,
    inspect: &mut dyn FnMut(&R),
) -> Result<()> {
    let mut rows = Vec::new();
    let drained = client.drain(&mut rows);
    record(rows, w, batch, client.last_arrival_ns.unwrap_or(host_ns), t0, events, inspect)?;
    // A broken stream is that sensor's fault, not the print's.
    if let Err(e) = drained {
        events.push(w.watch.broken((host_ns - t0) as f64 * 1e-9, e.to_string()));
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn close<R: Row + Stamped>(
    client: StreamClient<R>,
    w: &mut Watched,
    batch: &mut Batch<R>,
    host_ns: i64,
    t0: i64,
    timeout: Duration,
    events: &mut Vec<WatchEvent>,
    inspect: &mut dyn FnMut(&R),
) -> Result<()> {
    let mut client = client;
    take(&mut client, w, batch, host_ns, t0, events, inspect)?;
    let mut rest = Vec::new();
    client.close(timeout, &mut rest)?;
    record(rest, w, batch, host_ns, t0, events, inspect)
}

fn record<R: Row + Stamped>(
    rows: Vec<R>,
    w: &mut Watched,
    batch: &mut Batch<R>,
    host_ns: i64,
    t0: i64,
    events: &mut Vec<WatchEvent>,
    inspect: &mut dyn FnMut(&R),
) -> Result<()> {
    if let Some(last) = rows.last() {
        w.clock.sample(last.t_ns(), host_ns);
    }
    // Rows that arrive while the watch says silent end the gap (sample, below) first.
    let arrived = !rows.is_empty();
    for mut row in rows {
        let t = w.clock.to_host(row.t_ns());
        row.set_t_ns(t);
        w.last_t_ns = Some(t);
        events.extend(w.watch.sample((t - t0) as f64 * 1e-9));
        inspect(&row);
        batch.push(row)?;
    }
    if arrived {
        w.watch.arrived((host_ns - t0) as f64 * 1e-9);
    }
    Ok(())
}
