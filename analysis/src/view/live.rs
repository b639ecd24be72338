//! A run shown while it is recorded (`waam view <run> --follow`, `waam print --view rerun`,
//! `waam record --view rerun`): the follower reads the run's growing `session.mcap.part`
//! ([`Tail`]) and logs what it reads to a Rerun viewer or an `.rrd`, thinned to what a viewer
//! takes. The recorder does not know it is there: it writes its file and never waits, so a
//! viewer that falls behind, stalls or goes away slows only the follower.
//!
//! Shown (the entities of a finished run's view, [`super::view`]): the three mechanisms from
//! forward kinematics of the recorded joints, the torch frame, each layer's planned weld path
//! and the wire tip while the arc burns, the IR camera at its recorded pose with its frames
//! and the tracker's overlays, the weld source's current, voltage and wire speed, the clamp,
//! the tracker's stick-out, the laser-line profiles, the per-layer height estimate, and the
//! run events.

use std::collections::VecDeque;
use std::sync::{Arc, OnceLock, mpsc};
use std::time::{Duration, Instant};

use waam_schemas::log::tail::{Decoders, Tail, TailMessage};

use super::run::{
    Every, Strips, joints2, log_ir_frame, log_overlays, log_planned_layer, log_profile,
};
use super::*;

/// How much of a live run is shown.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveOptions {
    /// Robot poses per second.
    pub joint_hz: f64,
    /// IR frames per second (0 leaves them out).
    pub ir_hz: f64,
    /// Samples per second of each signal.
    pub signal_hz: f64,
    /// Wire-tip points per second while the arc burns.
    pub tip_hz: f64,
    /// How often the file is looked at when nothing new was read.
    pub poll: Duration,
    /// Stop following a log that has not grown for this long and has no end (its recorder
    /// has likely stopped: a crash leaves the `.part`, which `waam log recover` closes).
    /// `None` follows until `stop` says so.
    pub stalled_after: Option<Duration>,
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            joint_hz: 10.0,
            ir_hz: 2.0,
            signal_hz: 20.0,
            tip_hz: 25.0,
            poll: Duration::from_millis(100),
            stalled_after: None,
        }
    }
}

/// What a follower showed.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LiveSummary {
    pub source: PathBuf,
    /// Messages read from the log (all of them, shown or not).
    pub messages: u64,
    /// Reads of the file that found something new: one when the whole run was there at the
    /// start, about one per `poll` when it was followed as it was written.
    pub reads: u64,
    pub poses: u64,
    pub ir_frames: u64,
    pub track_overlays: u64,
    /// Laser-line profiles shown (at a quarter of `signal_hz`).
    pub profiles: u64,
    pub series_points: u64,
    pub events: u64,
    /// Layers whose planned path was shown.
    pub layers_planned: u64,
    /// Messages passed over because their payload did not decode against their schema.
    pub unreadable: u64,
    /// Whether the log's end was read (the recording closed its file).
    pub finished: bool,
    /// Whether the follower gave up on a log that stopped growing without an end
    /// ([`LiveOptions::stalled_after`]).
    pub stalled: bool,
    /// Every entity logged, sorted.
    pub entities: Vec<String>,
}

impl std::fmt::Display for LiveSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "followed {} ({}): {} messages read; shown {} layers' plans, {} robot poses, {} IR frames ({} with tracker overlays), {} laser profiles, {} samples, {} events",
            self.source.display(),
            match (self.finished, self.stalled) {
                (true, _) => "to its end",
                (false, true) =>
                    "it stopped growing before its end: its recorder may have \
                    stopped; `waam log recover` closes a crashed run's .part",
                (false, false) => "stopped before its end",
            },
            self.messages,
            self.layers_planned,
            self.poses,
            self.ir_frames,
            self.track_overlays,
            self.profiles,
            self.series_points,
            self.events
        )
    }
}

/// The log a run folder is being written to: its `session.mcap.part` while it is recorded,
/// its `session.mcap` once closed (a path to a file is taken as it is).
pub fn live_log(run: &Path) -> Option<PathBuf> {
    if run.is_file() {
        return Some(run.to_path_buf());
    }
    ["session.mcap.part", "session.mcap"].iter().map(|n| run.join(n)).find(|p| p.is_file())
}

/// The run folder that appears in `runs_dir` and is not in `before` (the folders there when
/// the recording started), waited for until `give_up` says so; its live log.
pub fn new_run_log(
    runs_dir: &Path,
    before: &BTreeSet<PathBuf>,
    give_up: &dyn Fn() -> bool,
) -> Option<PathBuf> {
    let scan = || {
        std::fs::read_dir(runs_dir).into_iter().flatten().flatten().find_map(|e| {
            let p = e.path();
            (p.is_dir() && !before.contains(&p)).then(|| live_log(&p)).flatten()
        })
    };
    loop {
        if let Some(log) = scan() {
            return Some(log);
        }
        if give_up() {
            // A run that appeared and ended since the last look is still followed.
            return scan();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The folders in `runs_dir` now (for [`new_run_log`]).
pub fn run_folders(runs_dir: &Path) -> BTreeSet<PathBuf> {
    std::fs::read_dir(runs_dir).into_iter().flatten().flatten().map(|e| e.path()).collect()
}

/// A live view of the run a command is about to record: a thread that waits for the new run
/// folder in the runs folder and follows its log to a viewer ([`follow`]).
#[derive(Debug)]
pub struct Follower {
    /// When the recording ended.
    ended: Arc<OnceLock<Instant>>,
    result: mpsc::Receiver<Option<Result<LiveSummary>>>,
}

/// How a [`Follower`] ended.
#[derive(Debug)]
pub enum FollowEnd {
    /// It showed the run to its end (or as far as the recording wrote it).
    Shown(LiveSummary),
    Failed(Error),
    /// No run folder appeared before the recording ended.
    NoRun,
    /// The viewer did not take the view within [`Follower::GRACE`] × 3 of the end; the
    /// follower was left (blocked on the viewer, never on the recording).
    LeftBehind,
}

impl Follower {
    /// How long a follower may take to show the end of a run once it is recorded; a log
    /// that never closes (a crash) is followed this long past the end.
    pub const GRACE: Duration = Duration::from_secs(3);

    /// Checks that a viewer listens at `addr` (before anything is recorded) and starts
    /// following the next run folder to appear in `runs`.
    pub fn start(addr: &str, runs: &Path, opts: LiveOptions) -> Result<Follower> {
        viewer_listening(addr)?;
        let target = Target::Connect(addr.to_string());
        Self::spawn(runs, move |log, past_end| follow(log, &target, &opts, Self::GRACE, past_end))
    }

    /// Starts following the next run folder to appear in `runs` to the clients of a
    /// Foxglove server (started by the caller, so that a port in use fails before anything
    /// is recorded).
    pub fn start_foxglove(
        server: Arc<super::foxglove_live::FoxgloveServer>,
        runs: &Path,
        opts: LiveOptions,
    ) -> Result<Follower> {
        Self::spawn(runs, move |log, past_end| {
            super::foxglove_live::follow_foxglove(log, &server, &opts, past_end)
        })
    }

    fn spawn(
        runs: &Path,
        show: impl FnOnce(&Path, &dyn Fn() -> bool) -> Result<LiveSummary> + Send + 'static,
    ) -> Result<Follower> {
        std::fs::create_dir_all(runs)
            .map_err(|e| Error::Invalid(format!("{}: {e}", runs.display())))?;
        let before = run_folders(runs);
        let ended = Arc::new(OnceLock::<Instant>::new());
        let (tx, result) = mpsc::channel();
        let (runs, end) = (runs.to_path_buf(), ended.clone());
        std::thread::spawn(move || {
            let past_end = || end.get().is_some_and(|t| t.elapsed() > Self::GRACE);
            let r = new_run_log(&runs, &before, &|| end.get().is_some())
                .map(|log| show(&log, &past_end));
            let _ = tx.send(r);
        });
        Ok(Follower { ended, result })
    }

    /// The recording ended: waits up to three [`Follower::GRACE`]s for the follower to show
    /// its end, then leaves it.
    pub fn end(self) -> FollowEnd {
        let _ = self.ended.set(Instant::now());
        match self.result.recv_timeout(3 * Self::GRACE) {
            Ok(Some(Ok(s))) => FollowEnd::Shown(s),
            Ok(Some(Err(e))) => FollowEnd::Failed(e),
            Ok(None) => FollowEnd::NoRun,
            Err(_) => FollowEnd::LeftBehind,
        }
    }
}

/// Follows the log at `log` until its end is read or `stop` says so, showing it on `target`.
/// A connected viewer is given `flush` to take what is still queued at the end.
pub fn follow(
    log: &Path,
    target: &Target,
    opts: &LiveOptions,
    flush: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<LiveSummary> {
    check_rates(opts)?;
    let mut tail = open_tail(log)?;
    let run_id = log.parent().and_then(|d| d.file_name()).map(|n| n.to_string_lossy());
    let rec = Rec::open(target, run_id.as_deref().unwrap_or("live"), blueprint(false))?;
    let mut live = Live::new(rec, log, opts);
    pump(&mut tail, &mut live, opts, stop)?;
    let mut summary = live.summary;
    let (entities, series_points, _, _) = live.rec.finish_within(target, flush)?;
    summary.entities = entities;
    summary.series_points = series_points;
    Ok(summary)
}

/// What a follower shows the run on (a Rerun recording, a Foxglove server's clients).
pub(super) trait Shows {
    /// One message read from the log.
    fn message(&mut self, d: &mut Decoders<'_>, m: &TailMessage<'_>) -> Result<()>;
    /// After each look at the file; `last` after the final one.
    fn after_read(&mut self, last: bool) -> Result<()>;
    fn summary(&mut self) -> &mut LiveSummary;
}

pub(super) fn check_rates(opts: &LiveOptions) -> Result<()> {
    if [opts.joint_hz, opts.signal_hz, opts.tip_hz].iter().any(|r| r.is_nan() || *r <= 0.0)
        || opts.ir_hz.is_nan()
        || opts.ir_hz < 0.0
    {
        return Err(Error::Invalid(format!("live view rates must be > 0: {opts:?}")));
    }
    Ok(())
}

/// The tail of `log`. The writer renames its `.part` when it closes: one found just before
/// that is opened under its final name.
pub(super) fn open_tail(log: &Path) -> Result<Tail> {
    let run_dir = log.parent().unwrap_or(Path::new("."));
    Ok(match Tail::open(log) {
        Err(_) if !log.exists() => Tail::open(&live_log(run_dir).unwrap_or(log.to_path_buf()))?,
        t => t?,
    })
}

/// Reads `tail` until the log's end, `stop`, or (with [`LiveOptions::stalled_after`]) a
/// log that stopped growing, showing every message on `show`; the summary's counts of the
/// reading itself are set.
pub(super) fn pump(
    tail: &mut Tail,
    show: &mut impl Shows,
    opts: &LiveOptions,
    stop: &dyn Fn() -> bool,
) -> Result<()> {
    let mut grew = Instant::now();
    while !stop() {
        // A message that does not decode is counted and passed over, as the tail does a
        // damaged chunk: one bad payload must not end the view.
        let read = tail.poll(64 << 20, |d, m| {
            if let Err(e) = show.message(d, &m) {
                if matches!(e, Error::Schemas(_)) {
                    show.summary().unreadable += 1;
                    return Ok(());
                }
                return Err(e);
            }
            Ok(())
        })?;
        show.summary().reads += u64::from(read > 0);
        show.after_read(false)?;
        if tail.finished() {
            break;
        }
        if read > 0 {
            grew = Instant::now();
        } else if opts.stalled_after.is_some_and(|s| grew.elapsed() >= s) {
            show.summary().stalled = true;
            break;
        } else {
            std::thread::sleep(opts.poll);
        }
    }
    show.after_read(true)?;
    let summary = show.summary();
    summary.messages = tail.messages;
    summary.finished = tail.finished();
    summary.source = tail.path().to_path_buf();
    Ok(())
}

/// What a follower has learnt of the run's own state so far (its cell, the part's placement,
/// the layers' windows, the arc, the plan), whatever it shows the run on.
pub(super) struct RunState {
    pub(super) source: PathBuf,
    pub(super) cell: Option<(CellConfig, CellKinematics)>,
    pub(super) plate_from_part: Iso,
    pub(super) layers: Layers,
    pub(super) arc: bool,
    planned: BTreeMap<i64, Vec<LayerWaypoint>>,
}

/// What a message told a [`RunState`].
pub(super) enum Learnt {
    /// The run's configuration: the cell.
    Cell,
    /// The part's placement on the plate.
    Placement(i64),
    /// Planned waypoints: each layer they touched, when it was planned, its weld strips.
    Planned(Vec<(i64, i64, Strips)>),
    /// Run events (the layers' windows and the arc already taken).
    Events(Vec<RunEvent>),
}

impl RunState {
    pub(super) fn new(source: &Path) -> Self {
        RunState {
            source: source.to_path_buf(),
            cell: None,
            plate_from_part: Iso::identity(),
            layers: Layers::default(),
            arc: false,
            planned: BTreeMap::new(),
        }
    }

    /// Takes a message of the run's own state; `None` for any other topic.
    pub(super) fn take(
        &mut self,
        d: &mut Decoders<'_>,
        m: &TailMessage<'_>,
    ) -> Result<Option<Learnt>> {
        let topic = m.channel.topic.as_str();
        Ok(if topic == RunConfig::TOPIC.name {
            let config = d.rows::<RunConfig>(m)?.and_then(|r| r.into_iter().next());
            match config {
                Some(config) => {
                    self.cell = Some(cell_of(&config, &self.source)?);
                    Some(Learnt::Cell)
                }
                None => None,
            }
        } else if topic == PartPlacement::TOPIC.name {
            match d.rows::<PartPlacement>(m)?.and_then(|r| r.into_iter().next()) {
                Some(p) => {
                    self.plate_from_part = placement_iso(&p, &self.source)?;
                    Some(Learnt::Placement(m.header.log_time as i64))
                }
                None => None,
            }
        } else if topic == LayerWaypoint::TOPIC.name {
            let rows = d.rows::<LayerWaypoint>(m)?.unwrap_or_default();
            let layers: BTreeSet<i64> = rows.iter().map(|w| i64::from(w.layer)).collect();
            for w in rows {
                self.planned.entry(i64::from(w.layer)).or_default().push(w);
            }
            let planned = layers.into_iter().map(|layer| {
                let mut rows: Vec<&LayerWaypoint> = self.planned[&layer].iter().collect();
                rows.sort_by_key(|w| (w.segment, w.index));
                (layer, rows[0].t_ns, planned_weld_strips(&rows))
            });
            Some(Learnt::Planned(planned.collect()))
        } else if topic == RunEvent::TOPIC.name {
            let events = d.rows::<RunEvent>(m)?.unwrap_or_default();
            for e in &events {
                self.layers.push(e);
                match e.kind {
                    RunEventKind::ArcOn => self.arc = true,
                    RunEventKind::ArcOff => self.arc = false,
                    _ => {}
                }
            }
            Some(Learnt::Events(events))
        } else {
            None
        })
    }

    /// Layers whose plan was seen.
    pub(super) fn layers_planned(&self) -> u64 {
        self.planned.len() as u64
    }

    /// Whether a joint message at `t_ns` is worth decoding: every one while the arc burns (the
    /// tip's path), else only one due for a pose.
    pub(super) fn wants_joints(&self, pose_due: &Every, t_ns: i64) -> bool {
        self.arc || pose_due.due_peek(t_ns)
    }
}

/// The wire tip while the arc burns, per layer (part frame, mm), at `tip_hz`, and which
/// layers' paths grew since they were last shown.
pub(super) struct LiveTips {
    tips: BTreeMap<i64, (Strips, bool)>,
    due: Every,
    shown: Instant,
}

impl LiveTips {
    pub(super) fn new(tip_hz: f64) -> Self {
        LiveTips { tips: BTreeMap::new(), due: Every::new(tip_hz), shown: Instant::now() }
    }

    /// A joint sample at `t_ns`: while the arc burns in `layer`, `tip` is taken when due;
    /// once the arc went out, the layer's next bead starts a new strip.
    pub(super) fn sample(
        &mut self,
        t_ns: i64,
        arc: bool,
        layer: Option<i64>,
        tip: impl FnOnce() -> [f64; 3],
    ) {
        if let (true, Some(l)) = (arc, layer)
            && self.due.due(t_ns)
        {
            let (strips, grown) = self.tips.entry(l).or_insert_with(|| (vec![Vec::new()], false));
            strips.last_mut().expect("one strip").push(tip());
            *grown = true;
        } else if !arc
            && let Some((strips, _)) = layer.and_then(|l| self.tips.get_mut(&l))
            && strips.last().is_some_and(|s| !s.is_empty())
        {
            strips.push(Vec::new());
        }
    }

    /// The layers whose paths grew since last asked, at most twice a second (`all`: now).
    pub(super) fn grown(&mut self, all: bool) -> Vec<(i64, Strips)> {
        if !all && self.shown.elapsed() < Duration::from_millis(500) {
            return Vec::new();
        }
        self.shown = Instant::now();
        self.tips
            .iter_mut()
            .filter_map(|(l, (strips, grown))| std::mem::take(grown).then(|| (*l, strips.clone())))
            .collect()
    }
}

const CLAMP: &str = "series/clamp/current_a";

/// The follower's state: what it has learnt of the run so far.
struct Live {
    rec: Rec,
    state: RunState,
    tips: LiveTips,
    pose_due: Every,
    ir_due: Every,
    profile_due: Every,
    signal_due: BTreeMap<&'static str, Every>,
    /// The IR frames shown lately (sequence, time), for the tracker's overlays of them.
    frames_shown: VecDeque<(u32, i64)>,
    pinhole: bool,
    opts: LiveOptions,
    summary: LiveSummary,
}

impl Shows for Live {
    fn message(&mut self, d: &mut Decoders<'_>, m: &TailMessage<'_>) -> Result<()> {
        Live::message(self, d, m)
    }

    fn after_read(&mut self, last: bool) -> Result<()> {
        self.flush_tips(last)
    }

    fn summary(&mut self) -> &mut LiveSummary {
        &mut self.summary
    }
}

impl Live {
    fn new(rec: Rec, source: &Path, opts: &LiveOptions) -> Live {
        Live {
            rec,
            state: RunState::new(source),
            tips: LiveTips::new(opts.tip_hz),
            pose_due: Every::new(opts.joint_hz),
            ir_due: Every::new(opts.ir_hz.max(1e-9)),
            profile_due: Every::new(opts.signal_hz / 4.0),
            signal_due: BTreeMap::new(),
            frames_shown: VecDeque::new(),
            pinhole: false,
            opts: opts.clone(),
            summary: LiveSummary::default(),
        }
    }

    fn message(&mut self, d: &mut Decoders<'_>, m: &TailMessage<'_>) -> Result<()> {
        let t = m.header.log_time as i64;
        if let Some(learnt) = self.state.take(d, m)? {
            match learnt {
                Learnt::Cell | Learnt::Placement(_) => {
                    log_cell_statics(&mut self.rec, &self.state.plate_from_part)?;
                }
                Learnt::Planned(layers) => {
                    for (layer, at, strips) in layers {
                        self.rec.at(at, Some(layer));
                        log_planned_layer(&mut self.rec, layer, &strips)?;
                    }
                    self.summary.layers_planned = self.state.layers_planned();
                }
                Learnt::Events(events) => {
                    super::run::log_events(&mut self.rec, &events, &self.state.layers)?;
                    self.summary.events += events.len() as u64;
                }
            }
            return Ok(());
        }
        match m.channel.topic.as_str() {
            topic if topic == JointState::TOPIC.name => {
                if !self.state.wants_joints(&self.pose_due, t) {
                    return Ok(());
                }
                for j in d.rows::<JointState>(m)?.unwrap_or_default() {
                    self.joints(&j)?;
                }
            }
            topic
                if topic == IrFrame::TOPIC.name && self.opts.ir_hz > 0.0 && self.ir_due.due(t) =>
            {
                for f in d.rows::<IrFrame>(m)?.unwrap_or_default() {
                    self.ir(&f)?;
                }
            }
            topic if topic == LaserProfile::TOPIC.name && self.profile_due.due(t) => {
                for p in d.rows::<LaserProfile>(m)?.unwrap_or_default() {
                    self.rec.at(p.t_ns, self.state.layers.at(p.t_ns));
                    log_profile(&mut self.rec, &p)?;
                    self.summary.profiles += 1;
                }
            }
            topic if topic == TrackFrame::TOPIC.name => {
                for tf in d.rows::<TrackFrame>(m)?.unwrap_or_default() {
                    if let Some(&(_, at)) =
                        self.frames_shown.iter().find(|(seq, _)| *seq == tf.frame_seq)
                    {
                        self.rec.at(at, self.state.layers.at(at));
                        log_overlays(&mut self.rec, &tf)?;
                        self.summary.track_overlays += 1;
                    }
                    if tf.pool_found {
                        self.scalar("series/track/stickout_mm", tf.t_ns, tf.stickout_mm)?;
                        let s = tf.stickout_smoothed_mm;
                        self.scalar("series/track/stickout_smoothed_mm", tf.t_ns, s)?;
                    }
                }
            }
            topic if topic == WeldState::TOPIC.name => {
                for w in d.rows::<WeldState>(m)?.unwrap_or_default() {
                    self.scalar("series/weld/current_a", w.t_ns, f64::from(w.current_a))?;
                    self.scalar("series/weld/voltage_v", w.t_ns, f64::from(w.voltage_v))?;
                    let wire = f64::from(w.wire_speed_m_per_min);
                    self.scalar("series/weld/wire_speed_m_per_min", w.t_ns, wire)?;
                }
            }
            topic
                if topic == CurrentSample::TOPIC.name
                    && self.signal_due.get(CLAMP).is_none_or(|e| e.due_peek(t)) =>
            {
                for c in d.rows::<CurrentSample>(m)?.unwrap_or_default() {
                    self.scalar(CLAMP, c.t_ns, f64::from(c.current_a))?;
                }
            }
            topic if topic == TrackLayer::TOPIC.name => {
                for l in d.rows::<TrackLayer>(m)?.unwrap_or_default() {
                    let layer = [i64::from(l.layer)];
                    self.rec.per_layer(
                        "layers/height_estimate_mm",
                        &layer,
                        &[l.height_estimate_mm],
                    )?;
                    self.rec.per_layer("layers/next_slice", &layer, &[f64::from(l.next_slice)])?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn joints(&mut self, j: &JointState) -> Result<()> {
        let Some((_, cell)) = &self.state.cell else { return Ok(()) };
        let layer = self.state.layers.at(j.t_ns);
        let s1 = joints2(&j.s1_rad);
        if self.pose_due.due(j.t_ns) {
            self.rec.at(j.t_ns, layer);
            log_cell_pose(&mut self.rec, cell, &j.r1_rad, Some(&j.r2_rad), &s1)?;
            self.summary.poses += 1;
        }
        let plate_from_part = self.state.plate_from_part;
        self.tips.sample(j.t_ns, self.state.arc, layer, || {
            let world_from_part = cell.positioner.world_from_plate(&s1) * plate_from_part;
            let tip = world_from_part.inverse()
                * (cell.welder.world_from_tcp(&j.r1_rad) * Point3::origin());
            [tip.x, tip.y, tip.z]
        });
        Ok(())
    }

    /// Logs the layers' tip paths that grew, at most twice a second (`all`: now).
    fn flush_tips(&mut self, all: bool) -> Result<()> {
        for (layer, strips) in self.tips.grown(all) {
            let at = self.state.layers.start_of(layer).unwrap_or(0);
            self.rec.at(at, Some(layer));
            self.rec.log(
                &entity_layer("world/plate/part/path/executed", layer),
                &LineStrips3D::new(strips.iter().filter(|s| s.len() > 1).map(|s| to_m(s)))
                    .with_radii([0.0004])
                    .with_colors([Color::from_rgb(255, 80, 60)]),
            )?;
        }
        Ok(())
    }

    fn ir(&mut self, f: &IrFrame) -> Result<()> {
        let Some((config, _)) = &self.state.cell else { return Ok(()) };
        self.rec.at(f.t_ns, self.state.layers.at(f.t_ns));
        let cam = &config.devices.ir_camera;
        if log_ir_frame(&mut self.rec, cam, f, &mut self.pinhole)? {
            self.summary.ir_frames += 1;
            self.frames_shown.push_back((f.seq, f.t_ns));
            if self.frames_shown.len() > 64 {
                self.frames_shown.pop_front();
            }
        }
        Ok(())
    }

    /// One sample of a signal, if its entity is due one.
    fn scalar(&mut self, entity: &'static str, t_ns: i64, v: f64) -> Result<()> {
        let hz = self.opts.signal_hz;
        if !self.signal_due.entry(entity).or_insert_with(|| Every::new(hz)).due(t_ns) {
            return Ok(());
        }
        self.rec.at(t_ns, self.state.layers.at(t_ns));
        self.rec.log(entity, &Scalars::single(v))?;
        self.rec.series_points += 1;
        Ok(())
    }
}
