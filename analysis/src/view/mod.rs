//! `waam view`: a run, or a plan before it runs, as a Rerun recording (an `.rrd` file or a
//! live viewer).
//!
//! A run shows:
//! - `world/{r1,r2,s1}/links`: the three mechanisms as line strips through their joints, from
//!   forward kinematics of the recorded joints (`/robot/joint_state`, at `joint_hz`);
//! - `world/r1/torch`: the wire tip's frame; `world/plate`: the positioner's plate frame,
//!   with `world/plate/part` (the placement) holding everything in the part frame:
//!   - `slices`: the sliced layers;
//!   - `path/planned/Lnnn` and `path/executed/Lnnn`: the planned weld path of each layer and
//!     the wire tip while the arc burned, from the recorded joints of both the welder and the
//!     positioner;
//!   - `world/plate/deposited/Lnnn`: the as-built beads (`truth.mcap`, virtual cell only; plate frame);
//!   - `scan_error` and `scan_width`: the evaluated scan coloured by distance from the CAD and
//!     by wall width (`evaluate.mcap`);
//! - `world/scanner/points`: the raw 3D-scanner frames (the whole scan, when it is in);
//! - `world/ir_camera`: the IR camera as a pinhole at its recorded pose, its 16-bit frames
//!   (`image`) and the tracker's overlays (`image/torch`, `image/pool`);
//! - `series/...`: weld current, voltage and wire speed, the clamp, the microphone level, the
//!   tracker's stick-out; `layers/...`: per-layer values on the layer timeline; `metrology/...`
//!   the width along the build height;
//! - `laser/profile`: the laser-line profiles (the bead's measured cross section);
//! - `events`: the run events as text logs (faults as errors, gaps as warnings).
//!
//! Timelines: `log_time` (the samples' own time, UTC) and `layer` (the printed layer the
//! sample belongs to, from the layer-start events). A blueprint lays out the cell, the IR
//! camera, the weld signals, the tracker and the events.
//!
//! A plan file (from `waam plan`) shows the same cell moving through the planned waypoints on
//! a `plan_time` timeline, as a preview before anything runs, and checks each waypoint's
//! stored torch pose against forward kinematics of its stored joints (a plan made for another
//! cell shows up here).
//!
//! Lengths are logged in metres (Rerun's convention); the logs keep millimetres.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
use rerun::blueprint::{
    Blueprint, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextLogView, TimePanel,
    TimeSeriesView, Vertical,
};
use rerun::{
    Color, ColorModel, Image, LineStrips2D, LineStrips3D, Pinhole, Points2D, Points3D,
    RecordingStream, RecordingStreamBuilder, Scalars, SeriesLines, TextLog, TimeColumn,
    Transform3D, TransformAxes3D, ViewCoordinates,
};
use waam_pipeline::kin::{CellKinematics, Chain, Iso};
use waam_schemas::config::CellConfig;
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::{
    AudioChunk, CurrentSample, IrFrame, JointState, LaserProfile, LayerWaypoint, MetrologyPoint,
    MetrologySummary, PartPlacement, Row, RunConfig, RunEvent, RunEventKind, ScanFrame, SlicePoint,
    TrackFrame, TrackLayer, TruthBead, TruthLayer, TruthStickout, WaypointKind, WeldState,
};

use crate::catalog::Catalog;
use crate::{Error, Result};

/// The recorded time of a run's samples.
pub const TIME: &str = "log_time";
/// The printed layer a sample belongs to.
pub const LAYER: &str = "layer";
/// Seconds since the start of a previewed plan.
pub const PLAN_TIME: &str = "plan_time";
/// The application id the recordings are filed under in the viewer.
pub const APP_ID: &str = "waam";

/// Where a view goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// An `.rrd` file, written beside as `<file>.part` and renamed when complete.
    Rrd(PathBuf),
    /// A running viewer's gRPC address (`rerun+http://127.0.0.1:9876/proxy`).
    Connect(String),
}

/// How much of a run to show.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewOptions {
    /// Rate of the robot poses (Hz); the feedback comes at 250 Hz.
    pub joint_hz: f64,
    /// Rate of the IR frames (Hz); the camera records 30 Hz of 150 kB frames.
    pub ir_hz: f64,
    /// Rate of the laser-line profiles (Hz); the profiler records 140 Hz.
    pub profile_hz: f64,
    /// Most raw scanner points shown (strided evenly over the frames).
    pub max_scan_points: usize,
}

impl Default for ViewOptions {
    fn default() -> Self {
        ViewOptions { joint_hz: 50.0, ir_hz: 10.0, profile_hz: 10.0, max_scan_points: 200_000 }
    }
}

/// Distances of one path from another (mm).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Deviation {
    pub points: u64,
    pub mean_mm: f64,
    pub max_mm: f64,
}

impl Deviation {
    fn add(&mut self, d: f64) {
        self.points += 1;
        self.mean_mm += (d - self.mean_mm) / self.points as f64;
        self.max_mm = self.max_mm.max(d);
    }
}

/// What a view holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ViewSummary {
    /// `run` or `plan`.
    pub kind: &'static str,
    pub source: PathBuf,
    pub run_id: String,
    /// Every entity logged, sorted.
    pub entities: Vec<String>,
    pub layers: u32,
    /// Robot poses logged (one per mechanism and sample).
    pub poses: u64,
    pub ir_frames: u64,
    pub track_overlays: u64,
    pub series_points: u64,
    pub events: u64,
    /// Run: the wire tip from the recorded joints against the planned weld path of its layer,
    /// while the arc burned. Plan: FK of each waypoint's joints against its stored tip pose.
    pub path_deviation: Deviation,
    /// The file written, if any, and its size.
    pub rrd: Option<PathBuf>,
    pub rrd_bytes: u64,
}

/// Where the view went, what it holds, and how far the executed (or stored) tip lay from
/// the planned path.
impl std::fmt::Display for ViewSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plan = self.kind == "plan";
        let what = if plan {
            format!("{} poses over {} layers", self.poses, self.layers)
        } else {
            format!(
                "{} layers, {} robot poses, {} IR frames ({} with tracker overlays), {} samples, {} events",
                self.layers,
                self.poses,
                self.ir_frames,
                self.track_overlays,
                self.series_points,
                self.events
            )
        };
        match &self.rrd {
            Some(file) => write!(
                f,
                "wrote {} ({:.1} MB): {what}; {} entities. Open it with `rerun {}`",
                file.display(),
                self.rrd_bytes as f64 / 1e6,
                self.entities.len(),
                file.display()
            )?,
            None => write!(f, "sent to the viewer: {what}; {} entities", self.entities.len())?,
        }
        let d = &self.path_deviation;
        if d.points > 0 {
            let against = if plan {
                "stored tip poses vs FK of the stored joints"
            } else {
                "executed tip (FK of the recorded joints) vs the planned weld path"
            };
            write!(
                f,
                "\n{against}: mean {:.3} mm, max {:.3} mm over {} points",
                d.mean_mm, d.max_mm, d.points
            )?;
        }
        Ok(())
    }
}

/// Where a view of `path` is written by default: `<run>/artifacts/<run folder name>.rrd`
/// for a run (its folder or its `session.mcap`), `<plan>.rrd` beside a plan file.
pub fn default_rrd(path: &Path) -> Result<PathBuf> {
    let run_dir = if path.is_dir() {
        Some(path.to_path_buf())
    } else if path.file_name().is_some_and(|n| n == "session.mcap") {
        path.parent().map(Path::to_path_buf)
    } else {
        None
    };
    match run_dir {
        Some(dir) => {
            let name = dir.file_name().map(|n| n.to_string_lossy().into_owned());
            let name = name.filter(|n| !n.is_empty()).unwrap_or_else(|| "run".into());
            Ok(dir.join("artifacts").join(format!("{name}.rrd")))
        }
        None if path.exists() => Ok(path.with_extension("rrd")),
        None => Err(Error::Invalid(format!("{}: no such run or plan file", path.display()))),
    }
}

/// Views a run (a run folder, its `session.mcap`) or a plan file.
pub fn view(path: &Path, target: &Target, opts: &ViewOptions) -> Result<ViewSummary> {
    if opts.joint_hz.is_nan() || opts.joint_hz <= 0.0 || opts.ir_hz.is_nan() || opts.ir_hz < 0.0 {
        return Err(Error::Invalid(format!(
            "--joint-hz must be > 0 and --ir-hz >= 0 (got {} and {})",
            opts.joint_hz, opts.ir_hz
        )));
    }
    if path.is_file() && path.file_name().is_some_and(|n| n != "session.mcap") {
        let reader = LogReader::open(path)?;
        let has = |t: &str| reader.channels.values().any(|c| c.topic == t);
        if has(LayerWaypoint::TOPIC.name) && !has(JointState::TOPIC.name) {
            return view_plan(path, &reader, target, opts);
        }
    }
    view_run(path, target, opts)
}

/// The recording stream and the entities logged to it. Dropped before [`Rec::finish`] (an
/// error on the way), it removes its half-written `.rrd.part`.
struct Rec {
    rec: RecordingStream,
    entities: BTreeSet<String>,
    series_points: u64,
    part: Option<PathBuf>,
}

impl Drop for Rec {
    fn drop(&mut self) {
        if let Some(part) = self.part.take() {
            // The sink closes the file when the stream goes; the name is gone either way.
            let _ = std::fs::remove_file(part);
        }
    }
}

impl Rec {
    fn open(target: &Target, recording_id: &str, blueprint: Blueprint) -> Result<Rec> {
        let builder = RecordingStreamBuilder::new(APP_ID)
            .recording_id(recording_id)
            .with_blueprint(blueprint);
        let (rec, part) = match target {
            Target::Rrd(file) => {
                let part = part_path(file);
                if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
                }
                let rec = builder.save(&part).map_err(|e| rerun_error(&part, e))?;
                (rec, Some(part))
            }
            Target::Connect(addr) => {
                viewer_listening(addr)?;
                let rec = builder
                    .connect_grpc_opts(addr.clone())
                    .map_err(|e| Error::Invalid(format!("Rerun viewer at {addr}: {e}")))?;
                (rec, None)
            }
        };
        // The samples carry their own time: no wall-clock `log_time` of the logging itself.
        rec.set_log_time_enabled(false);
        Ok(Rec { rec, entities: BTreeSet::new(), series_points: 0, part })
    }

    fn log(&mut self, entity: &str, what: &impl rerun::AsComponents) -> Result<()> {
        self.entities.insert(entity.to_string());
        self.rec.log(entity, what).map_err(|e| Error::Invalid(format!("Rerun {entity}: {e}")))
    }

    fn log_static(&mut self, entity: &str, what: &impl rerun::AsComponents) -> Result<()> {
        self.entities.insert(entity.to_string());
        self.rec
            .log_static(entity, what)
            .map_err(|e| Error::Invalid(format!("Rerun {entity}: {e}")))
    }

    /// Sets the time of what is logged next; `layer` None leaves the layer timeline out.
    fn at(&self, t_ns: i64, layer: Option<i64>) {
        self.rec.set_timestamp_nanos_since_epoch(TIME, t_ns);
        match layer {
            Some(l) => self.rec.set_time_sequence(LAYER, l),
            None => self.rec.disable_timeline(LAYER),
        }
    }

    /// A scalar series in columns, split where the layer changes.
    fn series(&mut self, entity: &str, layers: &Layers, t_ns: &[i64], v: &[f64]) -> Result<()> {
        let mut start = 0;
        while start < t_ns.len() {
            let layer = layers.at(t_ns[start]);
            let end = start + t_ns[start..].partition_point(|&t| layers.at(t) == layer);
            let mut index = vec![TimeColumn::new_timestamp_nanos_since_epoch(
                TIME,
                t_ns[start..end].iter().copied(),
            )];
            if let Some(l) = layer {
                index.push(TimeColumn::new_sequence(LAYER, std::iter::repeat_n(l, end - start)));
            }
            self.send(entity, index, &v[start..end])?;
            start = end;
        }
        Ok(())
    }

    /// A per-layer value on the layer timeline only.
    fn per_layer(&mut self, entity: &str, layers: &[i64], v: &[f64]) -> Result<()> {
        self.columns(entity, TimeColumn::new_sequence(LAYER, layers.iter().copied()), v)
    }

    /// Scalars against one index column.
    fn columns(&mut self, entity: &str, index: TimeColumn, v: &[f64]) -> Result<()> {
        self.send(entity, vec![index], v)
    }

    /// Scalars against index columns of the same length (nothing when empty).
    fn send(&mut self, entity: &str, index: Vec<TimeColumn>, v: &[f64]) -> Result<()> {
        if v.is_empty() {
            return Ok(());
        }
        self.entities.insert(entity.to_string());
        self.series_points += v.len() as u64;
        let columns = Scalars::new(v.iter().copied())
            .columns_of_unit_batches()
            .map_err(|e| Error::Invalid(format!("Rerun {entity}: {e}")))?;
        self.rec
            .send_columns(entity, index, columns)
            .map_err(|e| Error::Invalid(format!("Rerun {entity}: {e}")))
    }

    /// Flushes and closes the stream; an `.rrd` is renamed into place only when complete.
    fn finish(self, target: &Target) -> Result<(Vec<String>, u64, Option<PathBuf>, u64)> {
        self.finish_within(target, CONNECT_FLUSH_TIMEOUT)
    }

    /// [`Rec::finish`], giving a connected viewer `timeout` to take what is queued.
    fn finish_within(
        mut self,
        target: &Target,
        timeout: std::time::Duration,
    ) -> Result<(Vec<String>, u64, Option<PathBuf>, u64)> {
        let flushed = match target {
            Target::Rrd(_) => self.rec.flush_blocking(),
            Target::Connect(_) => self.rec.flush_with_timeout(timeout),
        };
        flushed.map_err(|e| Error::Invalid(format!("Rerun: sending the recording: {e}")))?;
        // The file sink writes the footer and closes the file when its stream is dropped.
        let part = self.part.take();
        let entities = std::mem::take(&mut self.entities).into_iter().collect();
        let series_points = self.series_points;
        drop(self);
        let (rrd, bytes) = match (target, part) {
            (Target::Rrd(file), Some(part)) => {
                let bytes = std::fs::metadata(&part).map(|m| m.len()).unwrap_or(0);
                if bytes == 0 {
                    let _ = std::fs::remove_file(&part);
                    return Err(Error::Invalid(format!("{}: nothing was written", part.display())));
                }
                std::fs::rename(&part, file)
                    .map_err(|e| Error::Invalid(format!("{}: {e}", file.display())))?;
                (Some(file.clone()), bytes)
            }
            _ => (None, 0),
        };
        Ok((entities, series_points, rrd, bytes))
    }
}

/// How long a live viewer may take to receive a whole recording.
const CONNECT_FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(120);

/// Fails fast when nothing listens at a viewer address (the SDK would buffer and wait
/// forever): `rerun+http://host:port/proxy` or `rerun://host:port`.
pub fn viewer_listening(addr: &str) -> Result<()> {
    let rest = ["rerun+http://", "rerun+https://", "rerun://"]
        .iter()
        .find_map(|s| addr.strip_prefix(s))
        .ok_or_else(|| {
            Error::Invalid(format!(
                "--connect {addr}: expected rerun+http://host:port/proxy (the viewer's address)"
            ))
        })?;
    let host_port = rest.split('/').next().unwrap_or(rest);
    let timeout = std::time::Duration::from_secs(2);
    let reachable = std::net::ToSocketAddrs::to_socket_addrs(host_port)
        .map_err(|e| Error::Invalid(format!("--connect {addr}: {host_port}: {e}")))?
        .any(|a| std::net::TcpStream::connect_timeout(&a, timeout).is_ok());
    if reachable {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "--connect {addr}: no Rerun viewer listens at {host_port} (start one with `rerun`, \
             or write a file with --rrd)"
        )))
    }
}

fn part_path(file: &Path) -> PathBuf {
    let mut name = file.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".part-{}", std::process::id()));
    file.with_file_name(name)
}

fn rerun_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {e}", path.display()))
}

/// The layer windows of a run, from its layer-start events.
#[derive(Debug, Default)]
struct Layers {
    /// (start time, layer), sorted by time.
    starts: Vec<(i64, i64)>,
    /// (start, end, layer) of each layer that ended.
    windows: Vec<(i64, i64, i64)>,
}

impl Layers {
    fn from_events(events: &[RunEvent]) -> Layers {
        let mut l = Layers::default();
        for e in events {
            l.push(e);
        }
        l
    }

    /// Takes one event: a layer's start opens its window, its end closes the window last
    /// opened for that layer; other events are passed over. Events may come out of order
    /// (the starts stay sorted by time).
    fn push(&mut self, e: &RunEvent) {
        match (e.kind, e.layer) {
            (RunEventKind::LayerStart, Some(n)) => {
                let start = (e.t_ns, i64::from(n));
                let i = self.starts.partition_point(|s| *s <= start);
                self.starts.insert(i, start);
            }
            (RunEventKind::LayerEnd, Some(n)) => {
                if let Some(s) = self.start_of(i64::from(n)) {
                    self.windows.push((s, e.t_ns, i64::from(n)));
                }
            }
            _ => {}
        }
    }

    /// When `layer` last started.
    fn start_of(&self, layer: i64) -> Option<i64> {
        self.starts.iter().rev().find(|s| s.1 == layer).map(|s| s.0)
    }

    /// The layer last started at or before `t_ns`.
    fn at(&self, t_ns: i64) -> Option<i64> {
        let i = self.starts.partition_point(|s| s.0 <= t_ns);
        (i > 0).then(|| self.starts[i - 1].1)
    }

    fn end_of(&self, layer: i64) -> Option<i64> {
        self.windows.iter().rev().find(|w| w.2 == layer).map(|w| w.1)
    }
}

/// Arc-on windows from the arc events.
fn arc_windows(events: &[RunEvent]) -> Vec<(i64, i64)> {
    let mut out = Vec::new();
    let mut on = None;
    for e in events {
        match e.kind {
            RunEventKind::ArcOn => on = Some(e.t_ns),
            RunEventKind::ArcOff => {
                if let Some(a) = on.take() {
                    out.push((a, e.t_ns));
                }
            }
            _ => {}
        }
    }
    if let Some(a) = on {
        out.push((a, i64::MAX));
    }
    out.sort_unstable();
    out
}

fn burning(arcs: &[(i64, i64)], t: i64) -> bool {
    let i = arcs.partition_point(|a| a.0 <= t);
    i > 0 && t < arcs[i - 1].1
}

/// The logs of one run, each topic read from the first log that has it.
struct RunLogs<'a> {
    readers: Vec<&'a LogReader>,
}

impl RunLogs<'_> {
    fn reader_of(&self, topic: &str) -> Option<&LogReader> {
        self.readers.iter().copied().find(|r| r.channels.values().any(|c| c.topic == topic))
    }

    fn rows<R: Row>(&self) -> Result<Vec<R>> {
        match self.reader_of(R::TOPIC.name) {
            Some(r) => Ok(r.read_rows(TimeRange::ALL)?),
            None => Ok(Vec::new()),
        }
    }

    /// Streams `R`'s rows batch by batch.
    fn each<R: Row>(&self, mut f: impl FnMut(Vec<R>) -> Result<()>) -> Result<()> {
        if let Some(r) = self.reader_of(R::TOPIC.name) {
            for b in r.batches(R::TOPIC.name, TimeRange::ALL)? {
                f(R::from_batch(&b?)?)?;
            }
        }
        Ok(())
    }
}

const MM: f64 = 1e-3;

fn mm3(v: &[f64]) -> [f32; 3] {
    let g = |i: usize| (v.get(i).copied().unwrap_or(0.0) * MM) as f32;
    [g(0), g(1), g(2)]
}

fn iso_of(translation_mm: &[f64], rotation_wxyz: &[f64]) -> Option<Iso> {
    let [x, y, z] = <[f64; 3]>::try_from(translation_mm).ok()?;
    let [w, i, j, k] = <[f64; 4]>::try_from(rotation_wxyz).ok()?;
    let q = UnitQuaternion::try_new(Quaternion::new(w, i, j, k), 1e-9)?;
    Some(Iso::from_parts(Translation3::new(x, y, z), q))
}

fn transform(iso: &Iso) -> Transform3D {
    let t = iso.translation.vector * MM;
    let q = iso.rotation.quaternion();
    Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

/// A chain's points in the world (mm): base, each joint, the flange, then the tool point if
/// given.
fn chain_points(chain: &Chain, q: &[f64], world_from_tool: Option<&Iso>) -> Vec<[f64; 3]> {
    let f = chain.frames(q);
    let w = &chain.world_from_base;
    let p = |v: Point3<f64>| [v.x, v.y, v.z];
    let mut s = vec![p(w * Point3::origin())];
    s.extend(f.origin.iter().map(|o| p(w * Point3::from(*o))));
    s.push(p(w * f.base_from_flange * Point3::origin()));
    if let Some(t) = world_from_tool {
        s.push(p(t * Point3::origin()));
    }
    s
}

/// A chain drawn as a strip ([`chain_points`], in metres).
fn chain_strip(chain: &Chain, q: &[f64], world_from_tool: Option<&Iso>) -> Vec<[f32; 3]> {
    to_m(&chain_points(chain, q, world_from_tool))
}

/// The wire tip in the part frame while the arc burns, per layer: a strip for each burn.
#[derive(Debug, Default)]
struct ExecutedTips {
    strips: BTreeMap<i64, Vec<Vec<[f64; 3]>>>,
    was_burning: bool,
}

impl ExecutedTips {
    /// The sample at `tip` (part frame, mm) in `layer`, kept when the arc burns.
    fn add(
        &mut self,
        layer: Option<i64>,
        arc: bool,
        tip: impl FnOnce() -> [f64; 3],
    ) -> Option<[f64; 3]> {
        let kept = match (arc, layer) {
            (true, Some(l)) => {
                let p = tip();
                let strips = self.strips.entry(l).or_default();
                if !self.was_burning || strips.is_empty() {
                    strips.push(Vec::new());
                }
                if let Some(s) = strips.last_mut() {
                    s.push(p);
                }
                Some(p)
            }
            _ => None,
        };
        self.was_burning = arc;
        kept
    }
}

/// Colour of `v` on a blue-green-red ramp over `[lo, hi]`.
fn ramp(v: f64, lo: f64, hi: f64) -> Color {
    const STOPS: [[f64; 3]; 3] = [[40.0, 80.0, 220.0], [60.0, 200.0, 90.0], [230.0, 50.0, 40.0]];
    let x = if hi > lo { ((v - lo) / (hi - lo)).clamp(0.0, 1.0) } else { 0.5 };
    let (a, b, f) =
        if x < 0.5 { (STOPS[0], STOPS[1], 2.0 * x) } else { (STOPS[1], STOPS[2], 2.0 * x - 1.0) };
    let c = |i: usize| (a[i] + (b[i] - a[i]) * f).round() as u8;
    Color::from_rgb(c(0), c(1), c(2))
}

fn layer_colour(layer: i64) -> Color {
    const P: [(u8, u8, u8); 6] = [
        (230, 120, 40),
        (60, 150, 220),
        (90, 190, 90),
        (200, 80, 160),
        (220, 190, 50),
        (120, 110, 220),
    ];
    let (r, g, b) = P[layer.rem_euclid(6) as usize];
    Color::from_rgb(r, g, b)
}

fn entity_layer(prefix: &str, layer: i64) -> String {
    format!("{prefix}/L{layer:03}")
}

/// The planned tip path of a layer (part frame, mm) as strips of consecutive weld waypoints.
fn planned_weld_strips(rows: &[&LayerWaypoint]) -> Vec<Vec<[f64; 3]>> {
    let mut strips: Vec<Vec<[f64; 3]>> = Vec::new();
    let mut current: Vec<[f64; 3]> = Vec::new();
    let mut prev: Option<[f64; 3]> = None;
    for w in rows {
        let Ok(p) = <[f64; 3]>::try_from(w.tip_mm.as_slice()) else { continue };
        if w.kind == WaypointKind::Weld {
            if current.is_empty()
                && let Some(pp) = prev
            {
                current.push(pp);
            }
            current.push(p);
        } else if !current.is_empty() {
            strips.push(std::mem::take(&mut current));
        }
        prev = Some(p);
    }
    if !current.is_empty() {
        strips.push(current);
    }
    strips
}

/// Distance from `p` to the nearest segment of `strips`.
fn distance_to_strips(p: &[f64; 3], strips: &[Vec<[f64; 3]>]) -> f64 {
    let mut best = f64::INFINITY;
    for s in strips {
        for w in s.windows(2) {
            let (a, b) = (w[0], w[1]);
            let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
            let len2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2];
            let t = if len2 > 0.0 {
                ((ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let d = [ap[0] - t * ab[0], ap[1] - t * ab[1], ap[2] - t * ab[2]];
            best = best.min((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
        }
        if s.len() == 1 {
            let d = [p[0] - s[0][0], p[1] - s[0][1], p[2] - s[0][2]];
            best = best.min((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt());
        }
    }
    best
}

fn to_m(strip: &[[f64; 3]]) -> Vec<[f32; 3]> {
    strip.iter().map(|p| mm3(p)).collect()
}

/// The sliced layers as strips in the part frame (a closed contour repeats its first point).
fn slice_strips(rows: &[SlicePoint]) -> Vec<Vec<[f32; 3]>> {
    let mut by: BTreeMap<(u32, u32), Vec<&SlicePoint>> = BTreeMap::new();
    for r in rows {
        by.entry((r.layer, r.segment)).or_default().push(r);
    }
    by.into_values()
        .map(|mut pts| {
            pts.sort_by_key(|p| p.index);
            let mut s: Vec<[f32; 3]> = pts.iter().map(|p| mm3(&[p.x_mm, p.y_mm, p.z_mm])).collect();
            if pts.first().is_some_and(|p| p.closed)
                && let Some(&first) = s.first()
            {
                s.push(first);
            }
            s
        })
        .collect()
}

/// The one run `catalog` (of `path`) holds; `what` is for the error ("a view").
fn one_run<'c>(catalog: &'c Catalog, path: &Path, what: &str) -> Result<&'c crate::catalog::Run> {
    match catalog.runs.as_slice() {
        [run] => Ok(run),
        runs => Err(Error::Invalid(format!(
            "{}: holds {} runs; {what} is of one run (name its folder)",
            path.display(),
            runs.len()
        ))),
    }
}

/// A run as recorded: its logs (not its replays), where it is, its `/run/config` and its
/// placement (identity when none was recorded).
struct Recorded<'a> {
    logs: RunLogs<'a>,
    source: PathBuf,
    config: RunConfig,
    plate_from_part: Iso,
}

fn recorded(run: &crate::catalog::Run) -> Result<Recorded<'_>> {
    let source = run.manifest.path.clone();
    let logs = RunLogs {
        readers: run
            .logs
            .iter()
            .filter(|l| !matches!(l.source, crate::catalog::Source::Replay(_)))
            .map(|l| l.reader.as_ref())
            .collect(),
    };
    let config = logs.rows::<RunConfig>()?.into_iter().next().ok_or_else(|| {
        Error::Invalid(format!("{}: no /run/config row: not a waam run", source.display()))
    })?;
    let plate_from_part = match logs.rows::<PartPlacement>()?.first() {
        Some(p) => placement_iso(p, &source)?,
        None => Iso::identity(),
    };
    Ok(Recorded { logs, source, config, plate_from_part })
}

/// The run's cell (`/run/config`) and its kinematics.
fn cell_of(config: &RunConfig, source: &Path) -> Result<(CellConfig, CellKinematics)> {
    let cell =
        CellConfig::from_toml_str(&config.cell_toml, &format!("{} /run/config", source.display()))?;
    let kin = CellKinematics::from_config(&cell)
        .map_err(|e| Error::Invalid(format!("{}: /run/config cell_toml: {e}", source.display())))?;
    Ok((cell, kin))
}

fn placement_iso(p: &PartPlacement, source: &Path) -> Result<Iso> {
    iso_of(&p.plate_from_part_translation_mm, &p.plate_from_part_rotation_wxyz).ok_or_else(|| {
        Error::Invalid(format!(
            "{}: /plan/placement: plate_from_part needs 3 translations and a unit quaternion",
            source.display()
        ))
    })
}

fn log_cell_statics(rec: &mut Rec, plate_from_part: &Iso) -> Result<()> {
    rec.log_static("world", &ViewCoordinates::RIGHT_HAND_Z_UP())?;
    rec.log_static("world/r1/torch", &TransformAxes3D::new(0.05))?;
    rec.log_static("world/plate", &TransformAxes3D::new(0.1))?;
    rec.log_static("world/plate/part", &transform(plate_from_part))
}

/// Logs the three mechanisms at one set of joints; returns world_from_plate.
fn log_cell_pose(
    rec: &mut Rec,
    cell: &CellKinematics,
    r1: &[f64],
    r2: Option<&[f64]>,
    s1: &[f64; 2],
) -> Result<Iso> {
    let world_from_tip = cell.welder.world_from_tcp(r1);
    rec.log(
        "world/r1/links",
        &LineStrips3D::new([chain_strip(&cell.welder.chain, r1, Some(&world_from_tip))])
            .with_radii([0.025])
            .with_colors([Color::from_rgb(230, 160, 30)]),
    )?;
    rec.log("world/r1/torch", &transform(&world_from_tip))?;
    if let (Some(mon), Some(q)) = (&cell.monitor, r2) {
        let world_from_cam = mon.world_from_tcp(q);
        rec.log(
            "world/r2/links",
            &LineStrips3D::new([chain_strip(&mon.chain, q, Some(&world_from_cam))])
                .with_radii([0.02])
                .with_colors([Color::from_rgb(70, 140, 220)]),
        )?;
    }
    let world_from_plate = cell.positioner.world_from_plate(s1);
    rec.log(
        "world/s1/links",
        &LineStrips3D::new([chain_strip(&cell.positioner.chain, s1, Some(&world_from_plate))])
            .with_radii([0.04])
            .with_colors([Color::from_rgb(120, 120, 130)]),
    )?;
    rec.log("world/plate", &transform(&world_from_plate))?;
    Ok(world_from_plate)
}

mod blueprint;
pub mod foxglove;
pub mod foxglove_live;
pub mod live;
mod plan;
mod run;

use blueprint::blueprint;
pub use plan::duration_ns;
use plan::view_plan;
use run::view_run;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_that_fails_half_way_leaves_no_file() {
        use waam_schemas::log::{LogWriter, WriterOptions, ipc};
        let dir = tempfile::tempdir().expect("temp dir");
        let run = dir.path().join("r1");
        std::fs::create_dir(&run).expect("run dir");
        let log =
            LogWriter::create(run.join("session.mcap"), WriterOptions::default()).expect("log");
        let config = RunConfig {
            run_id: "r1".into(),
            cell_toml: CellConfig::reference().to_toml_string(),
            part: "cup".into(),
            material: "ER4043".into(),
            ..Default::default()
        };
        log.publisher::<RunConfig>().expect("config").publish_blocking(&[config], 0).expect("row");
        // A joint-state message that holds a weld-state batch: found only when it is read.
        let joints = log
            .raw_publisher(
                JointState::TOPIC.name,
                &JointState::TOPIC.schema_name(),
                &JointState::schema(),
                JointState::TOPIC.compression,
            )
            .expect("channel");
        let weld = WeldState::to_batch(&[WeldState::default()]).expect("batch");
        let payload = ipc::encode_batch(&weld).expect("payload");
        joints.publish_encoded_blocking(payload, 1, (0, 0), 0, 0).expect("message");
        drop(joints);
        log.close().expect("close");
        let out = dir.path().join("v.rrd");
        let err = view(&run, &Target::Rrd(out.clone()), &ViewOptions::default())
            .expect_err("a payload that does not decode");
        assert!(err.to_string().contains("/robot/joint_state"), "{err}");
        let left: Vec<String> = std::fs::read_dir(dir.path())
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(left, vec!["r1".to_string()], "nothing but the run is left");
    }

    #[test]
    fn a_point_on_a_strip_is_at_distance_zero_and_off_it_at_its_offset() {
        let strips = vec![vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]]];
        assert!(distance_to_strips(&[5.0, 0.0, 0.0], &strips) < 1e-12);
        assert!((distance_to_strips(&[5.0, 2.0, 0.0], &strips) - 2.0).abs() < 1e-12);
        assert!((distance_to_strips(&[13.0, 5.0, 4.0], &strips) - 5.0).abs() < 1e-12);
        // Beyond the end: the distance to the end point.
        assert!((distance_to_strips(&[-3.0, 4.0, 0.0], &strips) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn layers_are_found_by_their_start_events() {
        let ev = |t, kind, layer| RunEvent { t_ns: t, kind, layer, ..Default::default() };
        let l = Layers::from_events(&[
            ev(10, RunEventKind::LayerStart, Some(0)),
            ev(20, RunEventKind::LayerEnd, Some(0)),
            ev(30, RunEventKind::LayerStart, Some(1)),
        ]);
        assert_eq!(l.at(5), None);
        assert_eq!(l.at(10), Some(0));
        assert_eq!(l.at(25), Some(0));
        assert_eq!(l.at(31), Some(1));
        assert_eq!(l.end_of(0), Some(20));
        assert_eq!(l.end_of(1), None);
    }

    #[test]
    fn weld_strips_start_at_the_waypoint_before_the_arc() {
        let w = |kind: WaypointKind, x: f64| LayerWaypoint {
            kind,
            tip_mm: vec![x, 0.0, 0.0],
            ..Default::default()
        };
        use WaypointKind::{Traverse, Weld};
        let rows = [w(Traverse, 0.0), w(Weld, 1.0), w(Weld, 2.0), w(Traverse, 3.0), w(Weld, 4.0)];
        let refs: Vec<&LayerWaypoint> = rows.iter().collect();
        let s = planned_weld_strips(&refs);
        assert_eq!(
            s,
            vec![
                vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
                vec![[3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
            ]
        );
    }
}
