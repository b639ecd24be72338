//! A recorded run as a Rerun recording: the cell from its recorded joints, the planned and
//! executed paths, the beads, IR, profiles, signals, metrology, scans and events.

use super::*;

/// What a run view reads once and every part of it needs.
struct RunCtx<'a> {
    logs: RunLogs<'a>,
    cell: CellKinematics,
    plate_from_part: Iso,
    layers: Layers,
    arcs: Vec<(i64, i64)>,
    end_ns: i64,
}

pub(super) fn view_run(path: &Path, target: &Target, opts: &ViewOptions) -> Result<ViewSummary> {
    let catalog = Catalog::discover(path)?;
    let run = one_run(&catalog, path, "a view")?;
    let Recorded { logs, source, config, plate_from_part } = recorded(run)?;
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
pub(super) fn log_events(rec: &mut Rec, events: &[RunEvent], layers: &Layers) -> Result<()> {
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
pub(super) fn log_slices(rec: &mut Rec, slices: &[SlicePoint]) -> Result<()> {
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

pub(super) fn log_planned_layer(rec: &mut Rec, layer: i64, strips: &[Vec<[f64; 3]>]) -> Result<()> {
    rec.log(
        &entity_layer("world/plate/part/path/planned", layer),
        &LineStrips3D::new(strips.iter().map(|s| to_m(s)))
            .with_radii([0.0006])
            .with_colors([Color::from_rgb(90, 200, 255)]),
    )
}

/// Each layer's planned weld path at the time it was planned; returns the strips per layer.
fn log_planned(rec: &mut Rec, rows: &[LayerWaypoint]) -> Result<BTreeMap<i64, Vec<Vec<[f64; 3]>>>> {
    let mut planned = BTreeMap::new();
    for (layer, (t_ns, strips)) in planned_by_layer(rows) {
        rec.at(t_ns, Some(layer));
        log_planned_layer(rec, layer, &strips)?;
        planned.insert(layer, strips);
    }
    Ok(planned)
}

/// Polylines of points (mm).
pub(super) type Strips = Vec<Vec<[f64; 3]>>;

/// Each layer's planned weld path (part frame, mm) and the time it was planned.
pub(super) fn planned_by_layer(rows: &[LayerWaypoint]) -> BTreeMap<i64, (i64, Strips)> {
    let mut by: BTreeMap<i64, Vec<&LayerWaypoint>> = BTreeMap::new();
    for w in rows {
        by.entry(i64::from(w.layer)).or_default().push(w);
    }
    by.into_iter()
        .map(|(layer, mut rows)| {
            rows.sort_by_key(|w| (w.segment, w.index));
            (layer, (rows[0].t_ns, planned_weld_strips(&rows)))
        })
        .collect()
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
    let mut executed = ExecutedTips::default();
    let mut deviation = Deviation::default();
    let mut pose_due = Every::new(joint_hz);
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
            let tip = || {
                let world_from_part = cell.positioner.world_from_plate(&s1) * ctx.plate_from_part;
                let tip = world_from_part.inverse()
                    * (cell.welder.world_from_tcp(&j.r1_rad) * Point3::origin());
                [tip.x, tip.y, tip.z]
            };
            if let (Some(p), Some(l)) = (executed.add(layer, arc, tip), layer)
                && let Some(plan) = planned.get(&l)
            {
                deviation.add(distance_to_strips(&p, plan));
            }
        }
        Ok(())
    })?;
    for (layer, strips) in &executed.strips {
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
pub(super) fn joints2(q: &[f64]) -> [f64; 2] {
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
            rec.at(f.t_ns, ctx.layers.at(f.t_ns));
            frames_logged += u64::from(log_ir_frame(rec, cam, &f, &mut pinhole_logged)?);
            if let Some(t) = track_by_seq.get(&f.seq) {
                log_overlays(rec, t)?;
                overlays += 1;
            }
        }
        Ok(())
    })?;
    Ok((frames_logged, overlays))
}

/// One IR frame at its time (set by the caller): the camera's pose, and the image when its
/// counts fill it (returns whether it did); the pinhole of the cell's intrinsics first.
pub(super) fn log_ir_frame(
    rec: &mut Rec,
    cam: &waam_schemas::config::IrCameraConfig,
    f: &IrFrame,
    pinhole_logged: &mut bool,
) -> Result<bool> {
    if !*pinhole_logged {
        rec.log_static(
            "world/ir_camera",
            &Pinhole::from_focal_length_and_resolution(
                [cam.fx_px as f32, cam.fy_px as f32],
                [f32::from(f.width), f32::from(f.height)],
            )
            .with_principal_point([cam.cx_px as f32, cam.cy_px as f32])
            .with_image_plane_distance(0.15),
        )?;
        *pinhole_logged = true;
    }
    if let Some(pose) =
        iso_of(&f.world_from_camera_translation_mm, &f.world_from_camera_rotation_wxyz)
    {
        rec.log("world/ir_camera", &transform(&pose))?;
    }
    if f.counts.len() != usize::from(f.width) * usize::from(f.height) {
        return Ok(false);
    }
    rec.log(
        "world/ir_camera/image",
        &Image::from_elements(&f.counts, [u32::from(f.width), u32::from(f.height)], ColorModel::L),
    )?;
    Ok(true)
}

/// Rows thinned to `hz`: time is cut into cells `1 / hz` long from the first row's, and the
/// first row of each cell is kept. A source at a whole multiple of `hz` keeps one row in
/// that multiple even when its stamps jitter by a nanosecond (counting `1 / hz` from each
/// kept row skips one row more whenever the next one comes a nanosecond early).
#[derive(Debug)]
pub(super) struct Every {
    step_ns: i64,
    first_ns: Option<i64>,
    last_cell: i64,
}

impl Every {
    pub(super) fn new(hz: f64) -> Self {
        Every { step_ns: ((1e9 / hz) as i64).max(1), first_ns: None, last_cell: i64::MIN }
    }

    /// Whether the row at `t_ns` is kept.
    pub(super) fn due(&mut self, t_ns: i64) -> bool {
        let first = *self.first_ns.get_or_insert(t_ns);
        let cell = (t_ns - first).div_euclid(self.step_ns);
        let keep = cell > self.last_cell;
        self.last_cell = self.last_cell.max(cell);
        keep
    }

    /// Whether a row at `t_ns` would be kept, without keeping it.
    pub(super) fn due_peek(&self, t_ns: i64) -> bool {
        self.first_ns.is_none_or(|first| (t_ns - first).div_euclid(self.step_ns) > self.last_cell)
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
            rec.at(p.t_ns, ctx.layers.at(p.t_ns));
            log_profile(rec, &p)?;
        }
        Ok(())
    })
}

/// One laser-line profile (its time set by the caller), the points with a return as strips.
pub(super) fn log_profile(rec: &mut Rec, p: &LaserProfile) -> Result<()> {
    let mut strips: Vec<Vec<[f32; 2]>> = vec![Vec::new()];
    for ((x, z), i) in p.x_mm.iter().zip(&p.z_mm).zip(&p.intensity) {
        match (*i > 0, strips.last_mut()) {
            (true, Some(s)) => s.push([*x, *z]),
            (false, Some(s)) if !s.is_empty() => strips.push(Vec::new()),
            _ => {}
        }
    }
    strips.retain(|s| !s.is_empty());
    rec.log(
        "laser/profile",
        &LineStrips2D::new(strips).with_radii([0.1]).with_colors([Color::from_rgb(255, 60, 60)]),
    )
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

pub(super) fn log_overlays(rec: &mut Rec, t: &TrackFrame) -> Result<()> {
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
}
