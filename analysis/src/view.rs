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
    fn finish(mut self, target: &Target) -> Result<(Vec<String>, u64, Option<PathBuf>, u64)> {
        let flushed = match target {
            Target::Rrd(_) => self.rec.flush_blocking(),
            Target::Connect(_) => self.rec.flush_with_timeout(CONNECT_FLUSH_TIMEOUT),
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
fn viewer_listening(addr: &str) -> Result<()> {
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
            match (e.kind, e.layer) {
                (RunEventKind::LayerStart, Some(n)) => l.starts.push((e.t_ns, i64::from(n))),
                (RunEventKind::LayerEnd, Some(n)) => {
                    if let Some(&(s, _)) = l.starts.iter().rev().find(|s| s.1 == i64::from(n)) {
                        l.windows.push((s, e.t_ns, i64::from(n)));
                    }
                }
                _ => {}
            }
        }
        l.starts.sort_unstable();
        l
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

fn m(p: &Point3<f64>) -> [f32; 3] {
    [(p.x * MM) as f32, (p.y * MM) as f32, (p.z * MM) as f32]
}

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

/// A chain drawn as a strip: base, each joint, the flange, then the tool point if given.
fn chain_strip(chain: &Chain, q: &[f64], world_from_tool: Option<&Iso>) -> Vec<[f32; 3]> {
    let f = chain.frames(q);
    let w = &chain.world_from_base;
    let mut s = vec![m(&(w * Point3::origin()))];
    s.extend(f.origin.iter().map(|o| m(&(w * Point3::from(*o)))));
    s.push(m(&(w * f.base_from_flange * Point3::origin())));
    if let Some(t) = world_from_tool {
        s.push(m(&(t * Point3::origin())));
    }
    s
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

fn blueprint(plan: bool) -> Blueprint {
    let cell = Spatial3DView::new("Cell").with_origin("world");
    if plan {
        return Blueprint::new(Horizontal::new([
            cell.into(),
            Vertical::new([
                TimeSeriesView::new("Joint speed (% of limit)").with_origin("series/plan").into(),
                TextLogView::new("Plan checks").with_origin("events").into(),
            ])
            .into(),
        ]))
        .with_time_panel(TimePanel::new().with_timeline(PLAN_TIME));
    }
    Blueprint::new(
        Horizontal::new([
            cell.into(),
            Vertical::new([
                Spatial2DView::new("IR camera").with_origin("world/ir_camera").into(),
                TimeSeriesView::new("Weld source").with_origin("series/weld").into(),
                Tabs::new([
                    TimeSeriesView::new("Tracker")
                        .with_contents(["series/track/**", "series/truth/**"])
                        .into(),
                    TimeSeriesView::new("Clamp and microphone")
                        .with_contents(["series/clamp/**", "series/audio/**"])
                        .into(),
                    TimeSeriesView::new("Per layer").with_origin("layers").into(),
                    TimeSeriesView::new("Width along z").with_origin("metrology").into(),
                    Spatial2DView::new("Laser profile (mm)").with_origin("laser").into(),
                ])
                .into(),
                TextLogView::new("Events").with_origin("events").into(),
            ])
            .into(),
        ])
        .with_column_shares([0.55, 0.45]),
    )
    .with_time_panel(TimePanel::new().with_timeline(TIME))
}

/// What a run view reads once and every part of it needs.
struct RunCtx<'a> {
    logs: RunLogs<'a>,
    cell: CellKinematics,
    plate_from_part: Iso,
    layers: Layers,
    arcs: Vec<(i64, i64)>,
    end_ns: i64,
}

fn view_run(path: &Path, target: &Target, opts: &ViewOptions) -> Result<ViewSummary> {
    let catalog = Catalog::discover(path)?;
    let [run] = catalog.runs.as_slice() else {
        return Err(Error::Invalid(format!(
            "{}: holds {} runs; a view is of one run (name its folder)",
            path.display(),
            catalog.runs.len()
        )));
    };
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
    let events = logs.rows::<RunEvent>()?;
    let (cell_config, cell) = cell_of(&config, &source)?;
    let ctx = RunCtx {
        cell,
        plate_from_part,
        layers: Layers::from_events(&events),
        arcs: arc_windows(&events),
        end_ns: run.manifest.end_ns.unwrap_or(0),
        logs,
    };

    let mut rec = Rec::open(target, &run.manifest.run_id, blueprint(false))?;
    log_cell_statics(&mut rec, &ctx.plate_from_part)?;
    log_events(&mut rec, &events, &ctx.layers)?;
    log_slices(&mut rec, &ctx.logs.rows::<SlicePoint>()?)?;
    let planned = log_planned(&mut rec, &ctx.logs.rows::<LayerWaypoint>()?)?;
    let (poses, deviation) = log_motion(&mut rec, &ctx, &planned, opts.joint_hz)?;
    log_beads(&mut rec, &ctx)?;
    let tracks = ctx.logs.rows::<TrackFrame>()?;
    let cam = &cell_config.devices.ir_camera;
    let (ir_frames, track_overlays) = log_ir(&mut rec, &ctx, &tracks, cam, opts.ir_hz)?;
    log_signals(&mut rec, &ctx, &tracks)?;
    log_profiles(&mut rec, &ctx, opts.profile_hz)?;
    log_per_layer(&mut rec, &ctx)?;
    log_scans(&mut rec, &ctx.logs, opts.max_scan_points, &ctx.layers)?;
    log_metrology(&mut rec, &ctx)?;

    let (entities, series_points, rrd, rrd_bytes) = rec.finish(target)?;
    Ok(ViewSummary {
        kind: "run",
        source,
        run_id: run.manifest.run_id.clone(),
        entities,
        layers: ctx.layers.starts.len() as u32,
        poses,
        ir_frames,
        track_overlays,
        series_points,
        events: events.len() as u64,
        path_deviation: deviation,
        rrd,
        rrd_bytes,
    })
}

/// The run events as text logs: faults as errors, gaps as warnings.
fn log_events(rec: &mut Rec, events: &[RunEvent], layers: &Layers) -> Result<()> {
    for e in events {
        rec.at(e.t_ns, layers.at(e.t_ns));
        let level = match e.kind {
            RunEventKind::Fault => rerun::TextLogLevel::ERROR,
            RunEventKind::Gap => rerun::TextLogLevel::WARN,
            _ => rerun::TextLogLevel::INFO,
        };
        let mut text = format!("{} [{}]", e.kind.as_str(), e.source);
        if let Some(l) = e.layer {
            text.push_str(&format!(" layer {l}"));
        }
        if let Some(t) = &e.topic {
            text.push_str(&format!(" {t}"));
        }
        if !e.message.is_empty() {
            text.push_str(": ");
            text.push_str(&e.message);
        }
        rec.log("events", &TextLog::new(text).with_level(level))?;
    }
    Ok(())
}

/// The sliced layers, static: the plan every layer came from.
fn log_slices(rec: &mut Rec, slices: &[SlicePoint]) -> Result<()> {
    if slices.is_empty() {
        return Ok(());
    }
    rec.log_static(
        "world/plate/part/slices",
        &LineStrips3D::new(slice_strips(slices))
            .with_radii([0.0002])
            .with_colors([Color::from_unmultiplied_rgba(180, 180, 190, 160)]),
    )
}

fn log_planned_layer(rec: &mut Rec, layer: i64, strips: &[Vec<[f64; 3]>]) -> Result<()> {
    rec.log(
        &entity_layer("world/plate/part/path/planned", layer),
        &LineStrips3D::new(strips.iter().map(|s| to_m(s)))
            .with_radii([0.0006])
            .with_colors([Color::from_rgb(90, 200, 255)]),
    )
}

/// Each layer's planned weld path at the time it was planned; returns the strips per layer.
fn log_planned(rec: &mut Rec, rows: &[LayerWaypoint]) -> Result<BTreeMap<i64, Vec<Vec<[f64; 3]>>>> {
    let mut by: BTreeMap<i64, Vec<&LayerWaypoint>> = BTreeMap::new();
    for w in rows {
        by.entry(i64::from(w.layer)).or_default().push(w);
    }
    let mut planned = BTreeMap::new();
    for (layer, mut rows) in by {
        rows.sort_by_key(|w| (w.segment, w.index));
        let strips = planned_weld_strips(&rows);
        rec.at(rows[0].t_ns, Some(layer));
        log_planned_layer(rec, layer, &strips)?;
        planned.insert(layer, strips);
    }
    Ok(planned)
}

/// The mechanisms at `joint_hz`, and the wire tip in the part frame while the arc burns (every
/// feedback sample), measured against the layer's planned weld path.
fn log_motion(
    rec: &mut Rec,
    ctx: &RunCtx<'_>,
    planned: &BTreeMap<i64, Vec<Vec<[f64; 3]>>>,
    joint_hz: f64,
) -> Result<(u64, Deviation)> {
    let mut poses = 0u64;
    let mut executed: BTreeMap<i64, Vec<Vec<[f64; 3]>>> = BTreeMap::new();
    let mut deviation = Deviation::default();
    let mut pose_due = Every::new(joint_hz);
    let mut was_burning = false;
    let cell = &ctx.cell;
    ctx.logs.each::<JointState>(|rows| {
        for j in rows {
            let layer = ctx.layers.at(j.t_ns);
            let arc = burning(&ctx.arcs, j.t_ns);
            let s1 = joints2(&j.s1_rad);
            if pose_due.due(j.t_ns) {
                rec.at(j.t_ns, layer);
                log_cell_pose(rec, cell, &j.r1_rad, Some(&j.r2_rad), &s1)?;
                poses += 1;
            }
            if let (true, Some(l)) = (arc, layer) {
                let world_from_part = cell.positioner.world_from_plate(&s1) * ctx.plate_from_part;
                let tip = world_from_part.inverse()
                    * (cell.welder.world_from_tcp(&j.r1_rad) * Point3::origin());
                let p = [tip.x, tip.y, tip.z];
                let strips = executed.entry(l).or_default();
                if !was_burning || strips.is_empty() {
                    strips.push(Vec::new());
                }
                if let Some(s) = strips.last_mut() {
                    s.push(p);
                }
                if let Some(plan) = planned.get(&l) {
                    deviation.add(distance_to_strips(&p, plan));
                }
            }
            was_burning = arc;
        }
        Ok(())
    })?;
    for (layer, strips) in &executed {
        rec.at(ctx.layers.end_of(*layer).unwrap_or(ctx.end_ns), Some(*layer));
        rec.log(
            &entity_layer("world/plate/part/path/executed", *layer),
            &LineStrips3D::new(strips.iter().map(|s| to_m(s)))
                .with_radii([0.0004])
                .with_colors([Color::from_rgb(255, 80, 60)]),
        )?;
    }
    Ok((poses, deviation))
}

/// The positioner's two joints; missing ones are 0.
fn joints2(q: &[f64]) -> [f64; 2] {
    [q.first().copied().unwrap_or(0.0), q.get(1).copied().unwrap_or(0.0)]
}

/// The as-built beads (the virtual cell's ground truth), each layer's as it ends.
fn log_beads(rec: &mut Rec, ctx: &RunCtx<'_>) -> Result<()> {
    let beads = ctx.logs.rows::<TruthBead>()?;
    let mut by_layer: BTreeMap<i64, Vec<&TruthBead>> = BTreeMap::new();
    for b in &beads {
        by_layer.entry(i64::from(b.layer)).or_default().push(b);
    }
    for (layer, beads) in by_layer {
        rec.at(ctx.layers.end_of(layer).unwrap_or(beads[0].t_ns), Some(layer));
        rec.log(
            &entity_layer("world/plate/deposited", layer),
            &LineStrips3D::new(beads.iter().map(|b| [mm3(&b.start_mm), mm3(&b.end_mm)]))
                .with_radii(beads.iter().map(|b| (0.5 * b.width_mm * MM) as f32))
                .with_colors([layer_colour(layer)]),
        )?;
    }
    Ok(())
}

/// IR frames at `ir_hz` as 16-bit images behind a pinhole (the cell's intrinsics) at the camera's recorded pose, with
/// the tracker's overlays of the same frame. Returns (frames, overlays).
fn log_ir(
    rec: &mut Rec,
    ctx: &RunCtx<'_>,
    tracks: &[TrackFrame],
    cam: &waam_schemas::config::IrCameraConfig,
    ir_hz: f64,
) -> Result<(u64, u64)> {
    if ir_hz <= 0.0 {
        return Ok((0, 0));
    }
    let track_by_seq: BTreeMap<u32, &TrackFrame> =
        tracks.iter().map(|t| (t.frame_seq, t)).collect();
    let (mut frames_logged, mut overlays) = (0u64, 0u64);
    let mut due = Every::new(ir_hz);
    let mut pinhole_logged = false;
    ctx.logs.each::<IrFrame>(|frames| {
        for f in frames {
            if !due.due(f.t_ns) {
                continue;
            }
            let (w, h) = (f64::from(f.width), f64::from(f.height));
            if !pinhole_logged {
                let (fx, fy, cx, cy) = (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px);
                rec.log_static(
                    "world/ir_camera",
                    &Pinhole::from_focal_length_and_resolution(
                        [fx as f32, fy as f32],
                        [w as f32, h as f32],
                    )
                    .with_principal_point([cx as f32, cy as f32])
                    .with_image_plane_distance(0.15),
                )?;
                pinhole_logged = true;
            }
            rec.at(f.t_ns, ctx.layers.at(f.t_ns));
            if let Some(pose) =
                iso_of(&f.world_from_camera_translation_mm, &f.world_from_camera_rotation_wxyz)
            {
                rec.log("world/ir_camera", &transform(&pose))?;
            }
            if f.counts.len() == usize::from(f.width) * usize::from(f.height) {
                rec.log(
                    "world/ir_camera/image",
                    &Image::from_elements(
                        &f.counts,
                        [u32::from(f.width), u32::from(f.height)],
                        ColorModel::L,
                    ),
                )?;
                frames_logged += 1;
            }
            if let Some(t) = track_by_seq.get(&f.seq) {
                log_overlays(rec, t)?;
                overlays += 1;
            }
        }
        Ok(())
    })?;
    Ok((frames_logged, overlays))
}

/// Rows thinned to `hz`: time is cut into cells `1 / hz` long from the first row's, and the
/// first row of each cell is kept. A source at a whole multiple of `hz` keeps one row in
/// that multiple even when its stamps jitter by a nanosecond (counting `1 / hz` from each
/// kept row skips one row more whenever the next one comes a nanosecond early).
#[derive(Debug)]
struct Every {
    step_ns: i64,
    first_ns: Option<i64>,
    last_cell: i64,
}

impl Every {
    fn new(hz: f64) -> Self {
        Every { step_ns: ((1e9 / hz) as i64).max(1), first_ns: None, last_cell: i64::MIN }
    }

    /// Whether the row at `t_ns` is kept.
    fn due(&mut self, t_ns: i64) -> bool {
        let first = *self.first_ns.get_or_insert(t_ns);
        let cell = (t_ns - first).div_euclid(self.step_ns);
        let keep = cell > self.last_cell;
        self.last_cell = self.last_cell.max(cell);
        keep
    }
}

/// The laser-line profiles at `profile_hz` in the profiler's frame (x across the bead, z the
/// distance down from the scanner, both mm, as a 2D view with y down): the measured cross
/// section of the bead just laid, on real hardware as on the virtual cell. Points with no
/// return (intensity 0) are left out.
fn log_profiles(rec: &mut Rec, ctx: &RunCtx<'_>, profile_hz: f64) -> Result<()> {
    if profile_hz <= 0.0 {
        return Ok(());
    }
    let mut due = Every::new(profile_hz);
    ctx.logs.each::<LaserProfile>(|profiles| {
        for p in profiles {
            if !due.due(p.t_ns) {
                continue;
            }
            let mut strips: Vec<Vec<[f32; 2]>> = vec![Vec::new()];
            for ((x, z), i) in p.x_mm.iter().zip(&p.z_mm).zip(&p.intensity) {
                match (*i > 0, strips.last_mut()) {
                    (true, Some(s)) => s.push([*x, *z]),
                    (false, Some(s)) if !s.is_empty() => strips.push(Vec::new()),
                    _ => {}
                }
            }
            strips.retain(|s| !s.is_empty());
            rec.at(p.t_ns, ctx.layers.at(p.t_ns));
            rec.log(
                "laser/profile",
                &LineStrips2D::new(strips)
                    .with_radii([0.1])
                    .with_colors([Color::from_rgb(255, 60, 60)]),
            )?;
        }
        Ok(())
    })
}

/// A scalar series: times (ns) and values.
type Series = (Vec<i64>, Vec<f64>);

/// `N` series from one pass over a topic's rows, at each row's `t_ns` (a row whose values are
/// `None` is left out).
fn columns<R: Row, const N: usize>(
    logs: &RunLogs<'_>,
    values: impl Fn(&R) -> Option<[f64; N]>,
) -> Result<[Series; N]> {
    let mut out: [Series; N] = std::array::from_fn(|_| Default::default());
    logs.each::<R>(|rows| {
        for r in &rows {
            if let Some(vs) = values(r) {
                for (s, v) in out.iter_mut().zip(vs) {
                    s.0.push(r.t_ns());
                    s.1.push(v);
                }
            }
        }
        Ok(())
    })?;
    Ok(out)
}

/// The weld source, the clamp, the microphone level, the tracker's and the true stick-out.
fn log_signals(rec: &mut Rec, ctx: &RunCtx<'_>, tracks: &[TrackFrame]) -> Result<()> {
    let logs = &ctx.logs;
    let f = f64::from;
    let [current, voltage, wire] = columns::<WeldState, 3>(logs, |r| {
        Some([f(r.current_a), f(r.voltage_v), f(r.wire_speed_m_per_min)])
    })?;
    let [clamp] = columns::<CurrentSample, 1>(logs, |r| Some([f(r.current_a)]))?;
    let [audio] = columns::<AudioChunk, 1>(logs, |r| level_dbfs(&r.samples).map(|l| [l]))?;
    let [truth] = columns::<TruthStickout, 1>(logs, |r| Some([r.stickout_mm]))?;
    let pool = || tracks.iter().filter(|t| t.pool_found);
    let series: [(&str, &str, Series); 8] = [
        ("series/weld/current_a", "weld current (A)", current),
        ("series/weld/voltage_v", "arc voltage (V)", voltage),
        ("series/weld/wire_speed_m_per_min", "wire speed (m/min)", wire),
        ("series/clamp/current_a", "clamp current (A)", clamp),
        ("series/audio/level_dbfs", "microphone level (dBFS, 10 ms)", audio),
        (
            "series/track/stickout_mm",
            "stick-out, per frame (mm)",
            pool().map(|t| (t.t_ns, t.stickout_mm)).unzip(),
        ),
        (
            "series/track/stickout_smoothed_mm",
            "stick-out, smoothed (mm)",
            pool().map(|t| (t.t_ns, t.stickout_smoothed_mm)).unzip(),
        ),
        ("series/truth/stickout_mm", "true stick-out (mm)", truth),
    ];
    for (entity, label, (t, v)) in &series {
        if !t.is_empty() {
            rec.series(entity, &ctx.layers, t, v)?;
            rec.log_static(entity, &SeriesLines::new().with_names([*label]))?;
        }
    }
    Ok(())
}

/// RMS level of an audio chunk (dB full scale), None for an empty chunk.
fn level_dbfs(samples: &[f32]) -> Option<f64> {
    if samples.is_empty() {
        return None;
    }
    let ms = samples.iter().map(|s| f64::from(*s).powi(2)).sum::<f64>() / samples.len() as f64;
    Some(10.0 * ms.max(1e-12).log10())
}

/// The tracker's per-layer decisions and the true layers, on the layer timeline.
fn log_per_layer(rec: &mut Rec, ctx: &RunCtx<'_>) -> Result<()> {
    let track = ctx.logs.rows::<TrackLayer>()?;
    let ls: Vec<i64> = track.iter().map(|l| i64::from(l.layer)).collect();
    let col = |f: fn(&TrackLayer) -> f64| track.iter().map(f).collect::<Vec<f64>>();
    rec.per_layer("layers/height_estimate_mm", &ls, &col(|l| l.height_estimate_mm))?;
    rec.per_layer("layers/mean_stickout_mm", &ls, &col(|l| l.mean_stickout_mm))?;
    rec.per_layer("layers/next_slice", &ls, &col(|l| f64::from(l.next_slice)))?;
    let truth = ctx.logs.rows::<TruthLayer>()?;
    let ls: Vec<i64> = truth.iter().map(|l| i64::from(l.layer)).collect();
    let col = |f: fn(&TruthLayer) -> f64| truth.iter().map(f).collect::<Vec<f64>>();
    rec.per_layer("layers/truth_height_mm", &ls, &col(|l| l.mean_height_mm))?;
    rec.per_layer("layers/truth_width_mm", &ls, &col(|l| l.mean_width_mm))
}

/// The evaluated scan coloured by distance from the CAD and by wall width, and the width
/// along the build height (1 mm bins of z on a `z_mm` timeline).
fn log_metrology(rec: &mut Rec, ctx: &RunCtx<'_>) -> Result<()> {
    let points = ctx.logs.rows::<MetrologyPoint>()?;
    if points.is_empty() {
        return Ok(());
    }
    let summary = ctx.logs.rows::<MetrologySummary>()?;
    rec.at(summary.first().map_or(points[0].t_ns, |s| s.t_ns), None);
    let emax = points.iter().map(|p| p.error_mm.abs()).fold(0.0, f64::max);
    let has_width = |p: &&MetrologyPoint| p.width_mm.is_finite() && p.width_mm > 0.0;
    let (wlo, whi) = points
        .iter()
        .filter(has_width)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), p| (lo.min(p.width_mm), hi.max(p.width_mm)));
    let pos: Vec<[f32; 3]> = points.iter().map(|p| mm3(&[p.x_mm, p.y_mm, p.z_mm])).collect();
    rec.log(
        "world/plate/part/scan_error",
        &Points3D::new(pos.iter().copied())
            .with_radii([0.0005])
            .with_colors(points.iter().map(|p| ramp(p.error_mm.abs(), 0.0, emax))),
    )?;
    rec.log(
        "world/plate/part/scan_width",
        &Points3D::new(pos)
            .with_radii([0.0005])
            .with_colors(points.iter().map(|p| ramp(p.width_mm, wlo, whi))),
    )?;
    let mut bins: BTreeMap<i64, (f64, u64)> = BTreeMap::new();
    for p in points.iter().filter(has_width) {
        let e = bins.entry(p.z_mm.floor() as i64).or_default();
        e.0 += p.width_mm;
        e.1 += 1;
    }
    let means: Vec<f64> = bins.values().map(|(s, n)| s / *n as f64).collect();
    rec.columns(
        "metrology/width_mm",
        TimeColumn::new_sequence("z_mm", bins.keys().copied()),
        &means,
    )
}

fn log_overlays(rec: &mut Rec, t: &TrackFrame) -> Result<()> {
    if t.torch_found {
        rec.log(
            "world/ir_camera/image/torch",
            &Points2D::new([[t.torch_u_px as f32, t.torch_v_px as f32]])
                .with_radii([3.0])
                .with_colors([Color::from_rgb(80, 220, 255)])
                .with_labels([format!("torch ncc {:.2}", t.torch_ncc)]),
        )?;
    } else {
        rec.log("world/ir_camera/image/torch", &rerun::Clear::flat())?;
    }
    if t.pool_found {
        let r = (f64::from(t.pool_area_px) / std::f64::consts::PI).sqrt().max(2.0);
        rec.log(
            "world/ir_camera/image/pool",
            &Points2D::new([[t.pool_u_px as f32, t.pool_v_px as f32]])
                .with_radii([r as f32])
                .with_colors([Color::from_unmultiplied_rgba(255, 90, 40, 110)])
                .with_labels([format!("stick-out {:.2} mm", t.stickout_mm)]),
        )?;
    } else {
        rec.log("world/ir_camera/image/pool", &rerun::Clear::flat())?;
    }
    Ok(())
}

fn log_scans(rec: &mut Rec, logs: &RunLogs<'_>, max_points: usize, layers: &Layers) -> Result<()> {
    let Some(reader) = logs.reader_of(ScanFrame::TOPIC.name) else {
        return Ok(());
    };
    let total: usize =
        reader.read_rows::<ScanFrame>(TimeRange::ALL)?.iter().map(|f| f.points_mm.len() / 3).sum();
    let stride = total.div_ceil(max_points.max(1)).max(1);
    // The frames of a fused scan each carry the surface newly seen, all in the frame of the
    // first: the whole scan is shown at once, when its last frame is in, at the first frame's
    // pose.
    let mut pose = None;
    let mut last_ns = 0;
    let mut pts: Vec<[f32; 3]> = Vec::new();
    logs.each::<ScanFrame>(|frames| {
        for f in frames {
            let Some(p) =
                iso_of(&f.world_from_scanner_translation_mm, &f.world_from_scanner_rotation_wxyz)
            else {
                continue;
            };
            pose.get_or_insert(p);
            last_ns = last_ns.max(f.t_ns);
            pts.extend(
                f.points_mm
                    .chunks_exact(3)
                    .step_by(stride)
                    .map(|p| [p[0] * MM as f32, p[1] * MM as f32, p[2] * MM as f32]),
            );
        }
        Ok(())
    })?;
    let Some(pose) = pose else { return Ok(()) };
    rec.at(last_ns, layers.at(last_ns));
    rec.log("world/scanner", &transform(&pose))?;
    rec.log(
        "world/scanner/points",
        &Points3D::new(pts).with_radii([0.0003]).with_colors([Color::from_rgb(200, 200, 200)]),
    )
}

/// A waypoint's move duration on the plan timeline (ns); negative or NaN durations are 0.
pub fn duration_ns(duration_s: f64) -> i64 {
    if duration_s.is_finite() && duration_s > 0.0 { (duration_s * 1e9).round() as i64 } else { 0 }
}

/// One waypoint's joints: welder, monitor (if planned), positioner.
#[derive(Debug, Clone)]
struct PlanJoints {
    r1: Vec<f64>,
    r2: Option<Vec<f64>>,
    s1: [f64; 2],
}

impl PlanJoints {
    fn of(w: &LayerWaypoint) -> Option<PlanJoints> {
        (w.welder_q_rad.len() == 6 && w.positioner_q_rad.len() == 2).then(|| PlanJoints {
            r1: w.welder_q_rad.clone(),
            r2: (w.monitor_q_rad.len() == 6).then(|| w.monitor_q_rad.clone()),
            s1: joints2(&w.positioner_q_rad),
        })
    }

    /// Joint-space interpolation towards `to` (fraction `a`).
    fn mix(&self, to: &PlanJoints, a: f64) -> PlanJoints {
        let mix = |x: &[f64], y: &[f64]| -> Vec<f64> {
            x.iter().zip(y).map(|(x, y)| x + (y - x) * a).collect()
        };
        let s1 = mix(&self.s1, &to.s1);
        PlanJoints {
            r1: mix(&self.r1, &to.r1),
            r2: match (&self.r2, &to.r2) {
                (Some(x), Some(y)) => Some(mix(x, y)),
                _ => None,
            },
            s1: joints2(&s1),
        }
    }
}

/// What a vendor's simulator would flag at a waypoint: the singular zone, joint speeds beyond
/// the limits, welder joints beyond their limits.
fn plan_checks(
    cell: &CellKinematics,
    w: &LayerWaypoint,
    q: &PlanJoints,
) -> Vec<(&'static str, String)> {
    let mut problems = Vec::new();
    if w.singular {
        problems.push((rerun::TextLogLevel::WARN, "in the positioner's singular zone".to_string()));
    }
    for (name, pct) in [
        ("welder", w.welder_percent),
        ("positioner", w.positioner_percent),
        ("monitor", w.monitor_percent),
    ] {
        if pct > 100.0 {
            problems.push((
                rerun::TextLogLevel::ERROR,
                format!("{name} needs {pct:.0}% of its joint speed limit"),
            ));
        }
    }
    if let Some((j, by)) = cell.welder.chain.limit_violation(&q.r1) {
        problems.push((
            rerun::TextLogLevel::ERROR,
            format!("welder joint {} beyond its limit by {by:.4} rad", j + 1),
        ));
    }
    problems
}

fn view_plan(
    path: &Path,
    reader: &LogReader,
    target: &Target,
    opts: &ViewOptions,
) -> Result<ViewSummary> {
    // The program stage's reader of plan files: the run config, the placement, the waypoints.
    let plan = waam_pipeline::plan::stage::read_plan(path).map_err(|e| match e {
        waam_pipeline::Error::Stage { message, .. } => Error::Invalid(message),
        e => Error::Invalid(e.to_string()),
    })?;
    let config = plan.run;
    let (_, cell) = cell_of(&config, path)?;
    let plate_from_part = placement_iso(&plan.placement, path)?;
    let mut rows: Vec<LayerWaypoint> = plan.layers.into_iter().flatten().collect();
    rows.sort_by_key(|w| (w.layer, w.segment, w.index));
    let mut rec = Rec::open(target, &config.run_id, blueprint(true))?;
    log_cell_statics(&mut rec, &plate_from_part)?;
    if reader.channels.values().any(|c| c.topic == SlicePoint::TOPIC.name) {
        log_slices(&mut rec, &reader.read_rows::<SlicePoint>(TimeRange::ALL)?)?;
    }
    let mut by_layer: BTreeMap<i64, Vec<&LayerWaypoint>> = BTreeMap::new();
    for w in &rows {
        by_layer.entry(i64::from(w.layer)).or_default().push(w);
    }
    let set_time = |rec: &Rec, t: i64, layer: i64| {
        rec.rec.set_time(PLAN_TIME, rerun::TimeCell::from_duration_nanos(t));
        rec.rec.set_time_sequence(LAYER, layer);
    };
    let pose = |rec: &mut Rec, q: &PlanJoints| {
        log_cell_pose(rec, &cell, &q.r1, q.r2.as_deref(), &q.s1).map(|_| ())
    };
    let (mut deviation, mut poses, mut events) = (Deviation::default(), 0u64, 0u64);
    // Integer nanoseconds, so a waypoint's time is exactly the sum of the durations before it.
    let mut t: i64 = 0;
    let step = (1e9 / opts.joint_hz).round().max(1.0) as i64;
    let mut prev: Option<PlanJoints> = None;
    let (mut tw, mut pw, mut pp) = (Vec::new(), Vec::new(), Vec::new());
    for (&layer, wps) in &by_layer {
        set_time(&rec, t, layer);
        log_planned_layer(&mut rec, layer, &planned_weld_strips(wps))?;
        for w in wps {
            let mut problems = Vec::new();
            match PlanJoints::of(w) {
                None => problems.push((rerun::TextLogLevel::ERROR, "joints missing".to_string())),
                Some(q) => {
                    // The move to this waypoint, interpolated in joint space over its duration.
                    let dur = duration_ns(w.duration_s);
                    if let Some(p) = &prev {
                        let n = dur / step;
                        for k in 1..n {
                            set_time(&rec, t + k * step, layer);
                            pose(&mut rec, &p.mix(&q, k as f64 / n as f64))?;
                            poses += 1;
                        }
                    }
                    t += dur;
                    set_time(&rec, t, layer);
                    pose(&mut rec, &q)?;
                    poses += 1;
                    tw.push(t);
                    pw.push(w.welder_percent);
                    pp.push(w.positioner_percent);
                    // The stored tip pose against FK of the stored joints.
                    if let Some(stored) =
                        iso_of(&w.world_from_tip_translation_mm, &w.world_from_tip_rotation_wxyz)
                    {
                        let fk = cell.welder.world_from_tcp(&q.r1);
                        deviation.add((fk.translation.vector - stored.translation.vector).norm());
                    }
                    problems = plan_checks(&cell, w, &q);
                    prev = Some(q);
                }
            }
            for (level, text) in problems {
                let at = format!("layer {layer} waypoint {}/{} ({})", w.segment, w.index, w.kind);
                rec.log("events", &TextLog::new(format!("{at}: {text}")).with_level(level))?;
                events += 1;
            }
        }
    }
    for (name, v) in [("welder_percent", &pw), ("positioner_percent", &pp)] {
        let index = TimeColumn::new_duration_nanos(PLAN_TIME, tw.iter().copied());
        rec.columns(&format!("series/plan/{name}"), index, v)?;
    }
    let (entities, series_points, rrd, rrd_bytes) = rec.finish(target)?;
    Ok(ViewSummary {
        kind: "plan",
        source: path.to_path_buf(),
        run_id: config.run_id,
        entities,
        layers: by_layer.len() as u32,
        poses,
        ir_frames: 0,
        track_overlays: 0,
        series_points,
        events,
        path_deviation: deviation,
        rrd,
        rrd_bytes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_one_row_per_period_whatever_the_jitter() {
        // 140 Hz to 10 Hz: one in 14, with stamps jittering by up to 2 ns either way, and
        // through a gap of 0.35 s.
        let mut every = Every::new(10.0);
        let mut kept = 0;
        for k in 0..1400i64 {
            if (700..749).contains(&k) {
                continue;
            }
            let jitter = [0, -1, 2, -2, 1][(k % 5) as usize];
            let t = 5_000_000_000 + (k as f64 * 1e9 / 140.0).round() as i64 + jitter;
            kept += usize::from(every.due(t));
        }
        // 10 s of cells less the 3 whole cells inside the gap.
        assert_eq!(kept, 100 - 3);
    }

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
