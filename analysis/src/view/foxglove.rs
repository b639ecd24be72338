//! `waam log convert --to foxglove`: a recorded run in Foxglove's own schemas, as an MCAP file
//! the Foxglove app opens with its 3D, Image, Plot and Log panels ready.
//!
//! Topics (lengths in metres, Foxglove's convention; the logs keep millimetres):
//! - `/tf` (`foxglove.FrameTransforms`): `world` -> `plate` (the positioner), `world` ->
//!   `torch` (the welder's TCP, the wire tip), `world` -> `r2_tcp` (the monitoring robot's
//!   tool), from forward kinematics of the recorded joints at `joint_hz`; `plate` -> `part`
//!   (the placement); `world` -> `ir_camera` at each IR frame (its recorded pose) and `world`
//!   -> `scanner` (the scan's frame).
//! - `/cell` (`foxglove.SceneUpdate`): the three mechanisms as line strips through their
//!   joints, in `world`, with every pose of `/tf`.
//! - `/paths` (`foxglove.SceneUpdate`): each layer's planned weld path (`planned/Lnnnn`, when
//!   it was planned), the wire tip while the arc burned (`executed/Lnnnn`, when the layer
//!   ended) and the as-built beads (`deposited/Lnnnn`, virtual cell), all in `part` or
//!   `plate`.
//! - `/ir/image` (`foxglove.RawImage`, `mono16`: the raw counts little-endian, or `rgb8`
//!   through a colour map over the run's range) and `/ir/calibration`
//!   (`foxglove.CameraCalibration`, the cell's intrinsics), in `ir_camera`.
//! - `/laser/profile` (`foxglove.PointCloud` in `laser`: x across the bead, z down from the
//!   profiler, intensity), `/scan/points` (`foxglove.PointCloud` in `scanner`), and
//!   `/metrology/points` (`foxglove.PointCloud` in `part`: the evaluated wall's centres with
//!   their error and width).
//! - `/events` (`foxglove.Log`): the run events, faults as errors and gaps as warnings.
//! - The signals as JSON messages with a JSON schema from the row's Arrow schema, for the
//!   Plot panel (`/weld/state.current_a`): `/weld/state`, `/weld/command`,
//!   `/current/samples`, `/track/frame`, `/track/layer`, `/controller/status`,
//!   `/truth/stickout`, `/truth/layer`. JSON numbers are doubles: a time stamp in ns keeps
//!   about 256 ns; the message's log time keeps it exactly.
//!
//! Every message's log time is its row's `t_ns`. Topics are written one after another
//! (an MCAP reader orders them by the chunk index), so memory is one topic's batch at a time.

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};

use ::foxglove::Encode;
use ::foxglove::messages::{
    CameraCalibration, Color as FColor, FrameTransform, FrameTransforms, LinePrimitive, Log,
    PackedElementField, Point3 as FPoint3, PointCloud, Quaternion as FQuat, RawImage, SceneEntity,
    SceneUpdate, Timestamp, Vector3 as FVec3, line_primitive, log, packed_element_field,
};
use arrow_schema::{DataType, Field};
use serde::Serialize;
use waam_schemas::rows::{ControllerStatus, TruthLayer, WeldCommand};

use super::run::{Every, joints2, planned_by_layer};
use super::*;
use crate::media::{Colormap, check_ir_frame, rgb8};

/// How a run is converted.
#[derive(Debug, Clone, PartialEq)]
pub struct FoxgloveOptions {
    /// Rate of the robot poses on `/tf` and `/cell` (Hz); the feedback comes at 250 Hz.
    pub joint_hz: f64,
    /// The IR frames as raw 16-bit counts, or through this colour map.
    pub colormap: Colormap,
}

impl Default for FoxgloveOptions {
    fn default() -> Self {
        FoxgloveOptions { joint_hz: 50.0, colormap: Colormap::Raw }
    }
}

/// What a conversion wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoxgloveSummary {
    pub source: PathBuf,
    pub run_id: String,
    pub out: PathBuf,
    pub bytes: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
}

impl std::fmt::Display for FoxgloveSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n: u64 = self.topics.values().sum();
        writeln!(
            f,
            "wrote {} ({:.1} MB): run {} in Foxglove's schemas, {n} messages on {} topics",
            self.out.display(),
            self.bytes as f64 / 1e6,
            self.run_id,
            self.topics.len()
        )?;
        for (topic, count) in &self.topics {
            writeln!(f, "  {topic}: {count}")?;
        }
        write!(f, "Open it in Foxglove (File > Open local file)")
    }
}

/// Converts the run at `path` (its folder or its `session.mcap`) into `out`, written as
/// `<out>.part` and renamed when complete (an existing `out` is replaced only then).
pub fn convert_to_foxglove(
    path: &Path,
    out: &Path,
    opts: &FoxgloveOptions,
) -> Result<FoxgloveSummary> {
    let catalog = Catalog::discover(path)?;
    let run = one_run(&catalog, path, "a conversion")?;
    if run.logs.iter().any(|l| same_file(l.reader.path(), out)) {
        return Err(Error::Invalid(format!(
            "--out {}: is one of the run's own logs (give a new file)",
            out.display()
        )));
    }
    let Recorded { logs, source, config, plate_from_part } = recorded(run)?;
    let (cell_config, cell) = cell_of(&config, &source)?;
    let events = logs.rows::<RunEvent>()?;
    let part = part_path(out);
    let written = (|| {
        let file = std::fs::File::create(&part).map_err(|e| io_error(&part, e))?;
        let mut w = Out::new(BufWriter::new(file), &part)?;
        let t0 = events.first().map_or(0, |e| e.t_ns);
        let layers = Layers::from_events(&events);
        w.write(
            "/tf",
            t0,
            &FrameTransforms { transforms: vec![tf(t0, "plate", "part", &plate_from_part)] },
        )?;
        write_events(&mut w, &events)?;
        write_motion(&mut w, &logs, &cell, &plate_from_part, &layers, &events, opts.joint_hz)?;
        write_beads(&mut w, &logs, &layers)?;
        write_ir(&mut w, &logs, &cell_config.devices.ir_camera, opts.colormap, &source)?;
        write_profiles(&mut w, &logs)?;
        write_scans(&mut w, &logs)?;
        write_metrology(&mut w, &logs)?;
        write_json::<WeldState>(&mut w, &logs)?;
        write_json::<WeldCommand>(&mut w, &logs)?;
        write_json::<CurrentSample>(&mut w, &logs)?;
        write_json::<TrackFrame>(&mut w, &logs)?;
        write_json::<TrackLayer>(&mut w, &logs)?;
        write_json::<ControllerStatus>(&mut w, &logs)?;
        write_json::<TruthStickout>(&mut w, &logs)?;
        write_json::<TruthLayer>(&mut w, &logs)?;
        w.finish()
    })();
    let topics = match written {
        Ok(t) => t,
        Err(e) => {
            let _ = std::fs::remove_file(&part);
            return Err(e);
        }
    };
    std::fs::rename(&part, out).map_err(|e| io_error(out, e))?;
    let bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(FoxgloveSummary {
        source,
        run_id: run.manifest.run_id.clone(),
        out: out.to_path_buf(),
        bytes,
        topics,
    })
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

fn io_error(path: &Path, e: std::io::Error) -> Error {
    Error::Invalid(format!("{}: {e}", path.display()))
}

/// The MCAP being written: a schema and a channel per topic, made when first written.
struct Out<W: Write + std::io::Seek> {
    mcap: mcap::Writer<W>,
    path: PathBuf,
    channels: BTreeMap<String, (u16, u32)>,
}

impl<W: Write + std::io::Seek> std::fmt::Debug for Out<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Out").field("path", &self.path).finish_non_exhaustive()
    }
}

impl<W: Write + std::io::Seek> Out<W> {
    fn new(w: W, path: &Path) -> Result<Self> {
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("waam ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(|e| mcap_error(path, e))?;
        Ok(Out { mcap, path: path.to_path_buf(), channels: BTreeMap::new() })
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: &str,
        encoding: &str,
        data: &[u8],
        message_encoding: &str,
    ) -> Result<u16> {
        if let Some((id, _)) = self.channels.get(topic) {
            return Ok(*id);
        }
        let path = self.path.clone();
        let schema_id =
            self.mcap.add_schema(schema, encoding, data).map_err(|e| mcap_error(&path, e))?;
        let id = self
            .mcap
            .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())
            .map_err(|e| mcap_error(&path, e))?;
        self.channels.insert(topic.to_string(), (id, 0));
        Ok(id)
    }

    /// One message of a Foxglove schema at `t_ns`.
    fn write<T: Encode>(&mut self, topic: &str, t_ns: i64, msg: &T) -> Result<()> {
        let Some(schema) = T::get_schema() else {
            return Err(Error::Invalid(format!("{topic}: a message type without a schema")));
        };
        let id = self.channel(
            topic,
            &schema.name,
            &schema.encoding,
            &schema.data,
            &T::get_message_encoding(),
        )?;
        let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
        msg.encode(&mut buf)
            .map_err(|e| Error::Invalid(format!("{}: {topic}: {e}", self.path.display())))?;
        self.put(topic, id, t_ns, &buf)
    }

    fn put(&mut self, topic: &str, id: u16, t_ns: i64, data: &[u8]) -> Result<()> {
        let (_, seq) = self.channels.get_mut(topic).ok_or_else(|| {
            Error::Invalid(format!("{topic}: written before its channel was made"))
        })?;
        *seq += 1;
        let t = u64::try_from(t_ns).unwrap_or(0);
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: *seq,
            log_time: t,
            publish_time: t,
        };
        let path = self.path.clone();
        self.mcap.write_to_known_channel(&header, data).map_err(|e| mcap_error(&path, e))
    }

    /// Closes the file; returns the messages per topic.
    fn finish(mut self) -> Result<BTreeMap<String, u64>> {
        let path = self.path.clone();
        self.mcap.finish().map_err(|e| mcap_error(&path, e))?;
        self.mcap.into_inner().flush().map_err(|e| io_error(&path, e))?;
        Ok(self.channels.into_iter().map(|(t, (_, n))| (t, u64::from(n))).collect())
    }
}

fn mcap_error(path: &Path, e: mcap::McapError) -> Error {
    Error::Invalid(format!("{}: writing MCAP: {e}", path.display()))
}

fn stamp(t_ns: i64) -> Option<Timestamp> {
    let t = u64::try_from(t_ns).unwrap_or(0);
    Some(Timestamp::new(
        u32::try_from(t / 1_000_000_000).unwrap_or(u32::MAX),
        (t % 1_000_000_000) as u32,
    ))
}

fn vec_m(v: &nalgebra::Vector3<f64>) -> FVec3 {
    FVec3 { x: v.x * MM, y: v.y * MM, z: v.z * MM }
}

fn quat(iso: &Iso) -> FQuat {
    let q = iso.rotation.quaternion();
    FQuat { x: q.i, y: q.j, z: q.k, w: q.w }
}

/// `parent_from_child` as a transform of `child` in `parent` (metres).
pub(super) fn tf(t_ns: i64, parent: &str, child: &str, parent_from_child: &Iso) -> FrameTransform {
    FrameTransform {
        timestamp: stamp(t_ns),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(vec_m(&parent_from_child.translation.vector)),
        rotation: Some(quat(parent_from_child)),
    }
}

fn colour(r: u8, g: u8, b: u8) -> Option<FColor> {
    Some(FColor {
        r: f64::from(r) / 255.0,
        g: f64::from(g) / 255.0,
        b: f64::from(b) / 255.0,
        a: 1.0,
    })
}

fn strip(
    points: impl IntoIterator<Item = [f64; 3]>,
    thickness_m: f64,
    c: Option<FColor>,
) -> LinePrimitive {
    LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        thickness: thickness_m,
        points: points
            .into_iter()
            .map(|p| FPoint3 { x: p[0] * MM, y: p[1] * MM, z: p[2] * MM })
            .collect(),
        color: c,
        ..Default::default()
    }
}

fn entity(t_ns: i64, frame: &str, id: String, lines: Vec<LinePrimitive>) -> SceneEntity {
    SceneEntity { timestamp: stamp(t_ns), frame_id: frame.into(), id, lines, ..Default::default() }
}

fn layer_id(prefix: &str, layer: i64) -> String {
    format!("{prefix}/L{layer:04}")
}

/// Where Foxglove messages go: the converted MCAP file, or a live server's clients.
pub(super) trait Publish {
    /// One message of a Foxglove schema on `topic` at `t_ns`.
    fn write<T: Encode>(&mut self, topic: &str, t_ns: i64, msg: &T) -> Result<()>;
}

impl<W: Write + std::io::Seek> Publish for Out<W> {
    fn write<T: Encode>(&mut self, topic: &str, t_ns: i64, msg: &T) -> Result<()> {
        Out::write(self, topic, t_ns, msg)
    }
}

/// A run event as a Foxglove log line: faults as errors, gaps as warnings.
pub(super) fn event_log(e: &RunEvent) -> Log {
    let level = match e.kind {
        RunEventKind::Fault => log::Level::Error,
        RunEventKind::Gap => log::Level::Warning,
        _ => log::Level::Info,
    };
    let mut message = format!("{}: {}", e.kind.as_str(), e.message);
    if let Some(l) = e.layer {
        message = format!("[layer {l}] {message}");
    }
    Log {
        timestamp: stamp(e.t_ns),
        level: level as i32,
        message,
        name: e.source.clone(),
        ..Default::default()
    }
}

fn write_events(w: &mut impl Publish, events: &[RunEvent]) -> Result<()> {
    for e in events {
        w.write("/events", e.t_ns, &event_log(e))?;
    }
    Ok(())
}

/// One entity of line strips (mm) in `frame`, as a scene update.
fn strips_update(
    t_ns: i64,
    frame: &str,
    id: String,
    strips: &[Vec<[f64; 3]>],
    thickness_m: f64,
    c: Option<FColor>,
) -> SceneUpdate {
    let lines = strips
        .iter()
        .filter(|s| s.len() > 1)
        .map(|s| strip(s.iter().copied(), thickness_m, c))
        .collect();
    SceneUpdate { entities: vec![entity(t_ns, frame, id, lines)], ..Default::default() }
}

/// A layer's planned weld path (part frame).
pub(super) fn planned_update(layer: i64, t_ns: i64, strips: &[Vec<[f64; 3]>]) -> SceneUpdate {
    strips_update(t_ns, "part", layer_id("planned", layer), strips, 0.0012, colour(90, 200, 255))
}

/// The wire tip of a layer while the arc burned (part frame).
pub(super) fn executed_update(layer: i64, t_ns: i64, strips: &[Vec<[f64; 3]>]) -> SceneUpdate {
    strips_update(t_ns, "part", layer_id("executed", layer), strips, 0.0008, colour(255, 80, 60))
}

/// A layer's as-built beads (plate frame), each as thick as it is wide.
pub(super) fn deposited_update(layer: i64, t_ns: i64, beads: &[TruthBead]) -> SceneUpdate {
    let p = |v: &[f64]| {
        [
            v.first().copied().unwrap_or(0.0),
            v.get(1).copied().unwrap_or(0.0),
            v.get(2).copied().unwrap_or(0.0),
        ]
    };
    let lines = beads
        .iter()
        .map(|b| strip([p(&b.start_mm), p(&b.end_mm)], b.width_mm * MM, colour(200, 120, 60)))
        .collect();
    let id = layer_id("deposited", layer);
    SceneUpdate { entities: vec![entity(t_ns, "plate", id, lines)], ..Default::default() }
}

/// The cell at one joint sample: `/tf` (plate, torch, the monitoring robot's tool) and `/cell`
/// (the mechanisms through their joints), given the plate's and the tip's poses.
pub(super) fn cell_pose(
    cell: &CellKinematics,
    j: &JointState,
    world_from_plate: &Iso,
    world_from_tip: &Iso,
) -> (FrameTransforms, SceneUpdate) {
    let s1 = joints2(&j.s1_rad);
    let mut transforms = vec![
        tf(j.t_ns, "world", "plate", world_from_plate),
        tf(j.t_ns, "world", "torch", world_from_tip),
    ];
    let mut lines = vec![
        strip(
            chain_points(&cell.welder.chain, &j.r1_rad, Some(world_from_tip)),
            0.05,
            colour(230, 160, 30),
        ),
        strip(
            chain_points(&cell.positioner.chain, &s1, Some(world_from_plate)),
            0.08,
            colour(120, 120, 130),
        ),
    ];
    if let Some(mon) = &cell.monitor
        && j.r2_rad.len() == mon.chain.dof()
    {
        let world_from_tool = mon.world_from_tcp(&j.r2_rad);
        transforms.push(tf(j.t_ns, "world", "r2_tcp", &world_from_tool));
        lines.push(strip(
            chain_points(&mon.chain, &j.r2_rad, Some(&world_from_tool)),
            0.04,
            colour(70, 140, 220),
        ));
    }
    let update = SceneUpdate {
        entities: vec![entity(j.t_ns, "world", "links".into(), lines)],
        ..Default::default()
    };
    (FrameTransforms { transforms }, update)
}

/// The cell at `joint_hz` on `/tf` and `/cell`, the planned paths, and the wire tip in the
/// part frame while the arc burns (every sample) on `/paths`.
fn write_motion(
    w: &mut impl Publish,
    logs: &RunLogs<'_>,
    cell: &CellKinematics,
    plate_from_part: &Iso,
    layers: &Layers,
    events: &[RunEvent],
    joint_hz: f64,
) -> Result<()> {
    for (layer, (t, strips)) in planned_by_layer(&logs.rows::<LayerWaypoint>()?) {
        w.write("/paths", t, &planned_update(layer, t, &strips))?;
    }
    let arcs = arc_windows(events);
    let mut due = Every::new(joint_hz.max(1e-3));
    let mut executed = ExecutedTips::default();
    let mut last_ns = 0;
    logs.each::<JointState>(|rows| {
        for j in rows {
            let world_from_plate = cell.positioner.world_from_plate(&joints2(&j.s1_rad));
            let world_from_tip = cell.welder.world_from_tcp(&j.r1_rad);
            last_ns = j.t_ns;
            if due.due(j.t_ns) {
                let (transforms, links) = cell_pose(cell, &j, &world_from_plate, &world_from_tip);
                w.write("/tf", j.t_ns, &transforms)?;
                w.write("/cell", j.t_ns, &links)?;
            }
            executed.add(layers.at(j.t_ns), burning(&arcs, j.t_ns), || {
                let tip = (world_from_plate * plate_from_part).inverse()
                    * (world_from_tip * Point3::origin());
                [tip.x, tip.y, tip.z]
            });
        }
        Ok(())
    })?;
    for (layer, strips) in executed.strips {
        let t = layers.end_of(layer).unwrap_or(last_ns);
        w.write("/paths", t, &executed_update(layer, t, &strips))?;
    }
    Ok(())
}

/// The as-built beads, each layer's as it ends (plate frame).
fn write_beads(w: &mut impl Publish, logs: &RunLogs<'_>, layers: &Layers) -> Result<()> {
    let mut by_layer: BTreeMap<i64, Vec<TruthBead>> = BTreeMap::new();
    for b in logs.rows::<TruthBead>()? {
        by_layer.entry(i64::from(b.layer)).or_default().push(b);
    }
    for (layer, beads) in by_layer {
        let t = layers.end_of(layer).unwrap_or(beads[0].t_ns);
        w.write("/paths", t, &deposited_update(layer, t, &beads))?;
    }
    Ok(())
}

/// One IR frame: the camera's recorded pose (`/tf`, when the frame has one), the image
/// (raw counts as `mono16`, or `rgb8` through `colormap` over `[lo, hi]`) and the
/// calibration (`/ir/calibration`).
pub(super) fn ir_messages(
    f: &IrFrame,
    cam: &waam_schemas::config::IrCameraConfig,
    colormap: Colormap,
    (lo, hi): (u16, u16),
) -> (Option<FrameTransforms>, RawImage, CameraCalibration) {
    let pose = iso_of(&f.world_from_camera_translation_mm, &f.world_from_camera_rotation_wxyz)
        .map(|pose| FrameTransforms { transforms: vec![tf(f.t_ns, "world", "ir_camera", &pose)] });
    let (width, height) = (u32::from(f.width), u32::from(f.height));
    let (encoding, step, data): (&str, u32, Vec<u8>) = match colormap {
        Colormap::Raw => {
            ("mono16", 2 * width, f.counts.iter().flat_map(|c| c.to_le_bytes()).collect())
        }
        map => ("rgb8", 3 * width, rgb8(&f.counts, map, lo, hi)),
    };
    let image = RawImage {
        timestamp: stamp(f.t_ns),
        frame_id: "ir_camera".into(),
        width,
        height,
        encoding: encoding.into(),
        step,
        data: data.into(),
    };
    let (fx, fy, cx, cy) = (cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px);
    let calibration = CameraCalibration {
        timestamp: stamp(f.t_ns),
        frame_id: "ir_camera".into(),
        width,
        height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    };
    (pose, image, calibration)
}

/// Writes one IR frame's messages ([`ir_messages`]).
pub(super) fn write_ir_frame(
    w: &mut impl Publish,
    f: &IrFrame,
    cam: &waam_schemas::config::IrCameraConfig,
    colormap: Colormap,
    range: (u16, u16),
) -> Result<()> {
    let (pose, image, calibration) = ir_messages(f, cam, colormap, range);
    if let Some(pose) = pose {
        w.write("/tf", f.t_ns, &pose)?;
    }
    w.write("/ir/image", f.t_ns, &image)?;
    w.write("/ir/calibration", f.t_ns, &calibration)
}

fn write_ir(
    w: &mut impl Publish,
    logs: &RunLogs<'_>,
    cam: &waam_schemas::config::IrCameraConfig,
    colormap: Colormap,
    source: &Path,
) -> Result<()> {
    // The colour map spans the run's range of counts: one pass for it first.
    let (mut lo, mut hi) = (u16::MAX, u16::MIN);
    if colormap != Colormap::Raw {
        logs.each::<IrFrame>(|frames| {
            for f in &frames {
                for c in &f.counts {
                    (lo, hi) = (lo.min(*c), hi.max(*c));
                }
            }
            Ok(())
        })?;
    }
    logs.each::<IrFrame>(|frames| {
        for f in &frames {
            check_ir_frame(source, f)?;
            write_ir_frame(w, f, cam, colormap, (lo, hi))?;
        }
        Ok(())
    })
}

/// A point cloud of `fields` (all f32, in this order) at `stride` floats a point.
fn cloud(t_ns: i64, frame: &str, fields: &[&str], values: &[f32]) -> PointCloud {
    let n = fields.len() as u32;
    PointCloud {
        timestamp: stamp(t_ns),
        frame_id: frame.into(),
        pose: None,
        point_stride: 4 * n,
        fields: fields
            .iter()
            .enumerate()
            .map(|(i, name)| PackedElementField {
                name: (*name).into(),
                offset: 4 * i as u32,
                r#type: packed_element_field::NumericType::Float32 as i32,
            })
            .collect(),
        data: values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>().into(),
    }
}

/// A laser-line profile in the profiler's frame (`laser`: x across, z down from it, m);
/// points with no return (intensity 0) are left out.
pub(super) fn profile_cloud(p: &LaserProfile) -> PointCloud {
    let m = MM as f32;
    let values: Vec<f32> = p
        .x_mm
        .iter()
        .zip(&p.z_mm)
        .zip(&p.intensity)
        .filter(|(_, i)| **i > 0)
        .flat_map(|((x, z), i)| [x * m, 0.0, z * m, f32::from(*i)])
        .collect();
    cloud(p.t_ns, "laser", &["x", "y", "z", "intensity"], &values)
}

fn write_profiles(w: &mut impl Publish, logs: &RunLogs<'_>) -> Result<()> {
    logs.each::<LaserProfile>(|profiles| {
        for p in &profiles {
            w.write("/laser/profile", p.t_ns, &profile_cloud(p))?;
        }
        Ok(())
    })
}

/// One scanner frame with its newly seen surface, in `scanner`: the frame of the scan's first
/// frame (where a fused scan keeps all its points), placed by that frame's pose on `/tf` the
/// first time (`placed`).
pub(super) fn write_scan_frame(
    w: &mut impl Publish,
    f: &ScanFrame,
    placed: &mut bool,
) -> Result<()> {
    if !*placed
        && let Some(pose) =
            iso_of(&f.world_from_scanner_translation_mm, &f.world_from_scanner_rotation_wxyz)
    {
        w.write(
            "/tf",
            f.t_ns,
            &FrameTransforms { transforms: vec![tf(f.t_ns, "world", "scanner", &pose)] },
        )?;
        *placed = true;
    }
    let m = MM as f32;
    let values: Vec<f32> = f.points_mm.iter().map(|v| v * m).collect();
    w.write("/scan/points", f.t_ns, &cloud(f.t_ns, "scanner", &["x", "y", "z"], &values))
}

fn write_scans(w: &mut impl Publish, logs: &RunLogs<'_>) -> Result<()> {
    let mut placed = false;
    logs.each::<ScanFrame>(|frames| {
        for f in &frames {
            write_scan_frame(w, f, &mut placed)?;
        }
        Ok(())
    })
}

/// The evaluated wall (`evaluate.mcap`): its centres in the part frame, with the error from
/// the CAD and the width (mm).
fn write_metrology(w: &mut impl Publish, logs: &RunLogs<'_>) -> Result<()> {
    let points = logs.rows::<MetrologyPoint>()?;
    let Some(first) = points.first() else { return Ok(()) };
    let values: Vec<f32> = points
        .iter()
        .flat_map(|p| {
            [
                (p.x_mm * MM) as f32,
                (p.y_mm * MM) as f32,
                (p.z_mm * MM) as f32,
                p.error_mm as f32,
                p.width_mm as f32,
            ]
        })
        .collect();
    w.write(
        "/metrology/points",
        first.t_ns,
        &cloud(first.t_ns, "part", &["x", "y", "z", "error_mm", "width_mm"], &values),
    )
}

/// Every row of `R` as a JSON message on its topic, with a JSON schema of its Arrow schema.
fn write_json<R: Row + Serialize>(
    w: &mut Out<impl Write + std::io::Seek>,
    logs: &RunLogs<'_>,
) -> Result<()> {
    let topic = R::TOPIC.name;
    if logs.reader_of(topic).is_none() {
        return Ok(());
    }
    let (name, schema) = row_json_schema::<R>()?;
    let id = w.channel(topic, &name, "jsonschema", &schema, "json")?;
    logs.each::<R>(|rows| {
        for r in &rows {
            w.put(topic, id, r.t_ns(), &row_json(r)?)?;
        }
        Ok(())
    })
}

/// The name and JSON schema of `R`'s rows as JSON messages (`waam.<schema>`).
pub(super) fn row_json_schema<R: Row>() -> Result<(String, Vec<u8>)> {
    let topic = R::TOPIC.name;
    let schema = json_schema(&R::schema().fields().iter().map(|f| f.as_ref()).collect::<Vec<_>>());
    let schema =
        serde_json::to_vec(&schema).map_err(|e| Error::Invalid(format!("{topic}: {e}")))?;
    Ok((format!("waam.{}", R::TOPIC.schema), schema))
}

/// One row as a JSON message.
pub(super) fn row_json<R: Row + Serialize>(r: &R) -> Result<Vec<u8>> {
    serde_json::to_vec(r).map_err(|e| Error::Invalid(format!("{}: {e}", R::TOPIC.name)))
}

/// A JSON schema (draft 2020-12's vocabulary, as Foxglove reads it) of Arrow fields.
fn json_schema(fields: &[&Field]) -> serde_json::Value {
    let properties: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|f| (f.name().clone(), json_type(f.data_type(), f.is_nullable())))
        .collect();
    serde_json::json!({ "type": "object", "properties": properties })
}

fn json_type(t: &DataType, nullable: bool) -> serde_json::Value {
    let base = match t {
        DataType::Boolean => serde_json::json!({ "type": "boolean" }),
        t if t.is_integer() => serde_json::json!({ "type": "integer" }),
        t if t.is_floating() => serde_json::json!({ "type": "number" }),
        DataType::List(f) | DataType::LargeList(f) | DataType::FixedSizeList(f, _) => {
            serde_json::json!({ "type": "array", "items": json_type(f.data_type(), f.is_nullable()) })
        }
        DataType::Struct(fields) => {
            json_schema(&fields.iter().map(|f| f.as_ref()).collect::<Vec<_>>())
        }
        _ => serde_json::json!({ "type": "string" }),
    };
    match (nullable, base.get("type").cloned()) {
        (true, Some(serde_json::Value::String(ty))) => {
            let mut b = base;
            b["type"] = serde_json::json!([ty, "null"]);
            b
        }
        _ => base,
    }
}
