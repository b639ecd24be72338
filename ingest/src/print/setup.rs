//! Before anything moves: the stages (slice, plan, program) exactly as `waam slice | plan |
//! program` run them, and the run's log with its configuration, plan and tracker inputs.

use std::path::Path;

use waam_pipeline::mesh::Mesh;
use waam_pipeline::plan::stage::{plan_rows, waypoint_rows};
use waam_pipeline::plan::{LayerPlanner, PlanConfig, PlannerState, plan};
use waam_pipeline::program::stage::{Dialect, ProgramOptions, Programmer};
use waam_pipeline::run_settings::RunSettings;
use waam_pipeline::slice::spill::{LayerFile, LayerFileWriter};
use waam_pipeline::slice::{layer_rows, slice_source_each};
use waam_pipeline::track::TrackInputs;
use waam_schemas::Timestamp;
use waam_schemas::config::{CellConfig, Material, MaterialTable};
use waam_schemas::log::LogWriter;
use waam_schemas::rows::{
    LayerWaypoint, PartPlacement, ProgramText, RunConfig, SlicePoint, StageVersion,
};
use waam_schemas::run_id::RunId;

use super::options::PrintOptions;
use crate::{Error, Result};

/// The planned print.
#[derive(Debug)]
pub(crate) struct Plan {
    /// What was sliced (a part name or a mesh file).
    pub source: String,
    /// The dense slices, in a temporary file: a tall part's are too big to hold.
    pub slices: LayerFile,
    pub mesh: Mesh,
    pub material: Material,
    pub plan_cfg: PlanConfig,
    /// The slice each layer of the open-loop plan prints: the planner's own schedule.
    pub picks: Vec<usize>,
    pub placement_plan: waam_pipeline::plan::Placement,
    /// The waypoints of each layer, and every layer's jobs.
    pub rows: Vec<Vec<LayerWaypoint>>,
    pub jobs: Vec<ProgramText>,
    pub nominal_increment: u32,
    /// The planner's layer height over the slice spacing, unrounded.
    pub nominal_increment_exact: f64,
    pub program_options: ProgramOptions,
    pub run: RunConfig,
    pub placement: PartPlacement,
    pub run_id: RunId,
    pub t0: i64,
    /// The slicer's and planner's settings as the print uses them (the tracker's are the
    /// tracker inputs'): with the run as `run.toml`.
    settings: RunSettings,
    /// The closed loop's planner, resumed layer by layer, and its programmer.
    closed: std::sync::Mutex<ClosedLoop>,
    programmer: Programmer,
}

/// The closed loop's planner and the layers it planned so far: each one's dense slice and
/// the planner's state after it, so the next layer is planned from there.
#[derive(Debug)]
struct ClosedLoop {
    planner: LayerPlanner,
    carry: Vec<(usize, PlannerState)>,
}

/// Slices, plans and programs the part; `t0` is the run's start on the cell's clock.
pub(crate) fn plan_print(
    opts: &PrintOptions,
    cell: &CellConfig,
    materials: &MaterialTable,
    t0: i64,
) -> Result<Plan> {
    let material = materials.get(&opts.material)?.clone();
    // Spilled as they are made: only the layer being sliced is in memory.
    let file =
        tempfile::tempfile().map_err(|e| Error::Io { path: std::env::temp_dir(), source: e })?;
    let mut spill = LayerFileWriter::new(file, "the print's dense slices (a temporary file)");
    let (_, mesh) = slice_source_each(
        &opts.part,
        waam_pipeline::mesh::Units::Mm,
        &opts.slice,
        false,
        &mut |layer| spill.push(&layer),
    )?;
    let slices = spill.finish()?;
    let heights = slices.heights_mm();
    let source = opts.part.clone();
    let plan_cfg =
        PlanConfig { max_layers: opts.max_layers.or(opts.plan.max_layers), ..opts.plan.clone() };
    let settings = RunSettings {
        slice: opts.slice.clone(),
        plan: plan_cfg.clone(),
        track: opts.track.clone(),
    };
    // The nominal increment of dense slices the tracker corrects from; the slices, as the
    // planner's own schedule picks them (the open loop prints these; the closed loop starts
    // from the same first layer and then follows the tracker).
    let slice_step_mm = match (heights.first(), heights.get(1)) {
        (Some(a), Some(b)) => (b - a).max(1e-6),
        _ => 0.1,
    };
    let dh = waam_pipeline::plan::layer_height_mm(&material, &plan_cfg);
    let nominal_increment_exact = dh / slice_step_mm;
    let nominal_increment = nominal_increment_exact.round().max(1.0) as u32;
    let fixed = waam_pipeline::plan::pick_heights(
        &heights,
        &|i| slices.longest_segment(i) >= 2,
        dh,
        plan_cfg.max_layers,
    );
    let layers = slices.sparse(&fixed)?;
    let plan_cfg = PlanConfig { slices: Some(fixed), ..plan_cfg };
    let motion = plan(&layers, cell, &material, &plan_cfg)?;
    drop(layers);
    let rows = plan_rows(&motion);
    let picks: Vec<usize> = motion.layers.iter().map(|l| l.slice_layer as usize).collect();
    let run_id =
        RunId::new(Timestamp(t0), &source, &opts.material, (t0 as u32) ^ std::process::id())?;
    let version = |name: &str, hash: String| StageVersion {
        name: name.into(),
        version: env!("CARGO_PKG_VERSION").into(),
        config_hash: hash,
    };
    let run = RunConfig {
        t_ns: t0,
        run_id: run_id.to_string(),
        cell_toml: cell.to_toml_string(),
        materials_toml: materials.to_toml_string(),
        part: source.clone(),
        material: opts.material.clone(),
        waam_version: env!("CARGO_PKG_VERSION").into(),
        stages: vec![
            version("slice", opts.slice.hash()),
            version("plan", motion.config_hash.clone()),
        ],
    };
    let t = motion.placement.plate_from_part.translation.vector;
    let q = motion.placement.plate_from_part.rotation.quaternion();
    let placement = PartPlacement {
        t_ns: t0,
        part: source.clone(),
        plate_from_part_translation_mm: vec![t.x, t.y, t.z],
        plate_from_part_rotation_wxyz: vec![q.w, q.i, q.j, q.k],
        footprint_centre_mm: motion.placement.footprint_centre_mm.as_slice().to_vec(),
    };
    let program_options = ProgramOptions {
        dialect: Dialect::Inform,
        date: waam_schemas::time::utc_date_time(Timestamp(t0)),
        ..Default::default()
    };
    let programmer = Programmer::new(cell, &source, &program_options)?;
    let mut jobs = Vec::new();
    for layer in &rows {
        jobs.extend(programmer.layer(layer)?);
    }
    let planner = LayerPlanner::new(cell, &material, &plan_cfg, motion.placement.clone())?;
    Ok(Plan {
        source,
        slices,
        mesh,
        material,
        plan_cfg,
        picks,
        placement_plan: motion.placement,
        rows,
        jobs,
        nominal_increment,
        nominal_increment_exact,
        program_options,
        run,
        placement,
        run_id,
        t0,
        settings,
        closed: std::sync::Mutex::new(ClosedLoop { planner, carry: Vec::new() }),
        programmer,
    })
}

impl Plan {
    /// The waypoints and jobs of the last layer of `picks` (the dense slice of each printed
    /// layer so far: the closed loop), planned as the plan of all of them plans it, from
    /// the planner's state after the layers before it (kept from the calls before, so each
    /// layer is planned once, at the same cost however many came before). `speed`: the
    /// travel speed the tracker asks of this layer, if it adapts it (else the plan's).
    pub(crate) fn replan(
        &self,
        picks: &[usize],
        speed: Option<f64>,
    ) -> Result<(Vec<LayerWaypoint>, Vec<ProgramText>)> {
        let li = picks.len().saturating_sub(1);
        let mut closed = self.closed.lock().unwrap_or_else(|p| p.into_inner());
        let ClosedLoop { planner, carry } = &mut *closed;
        // The layers before the last whose slices are those planned before.
        let known = carry.iter().zip(&picks[..li]).take_while(|((s, _), p)| s == *p).count();
        carry.truncate(known);
        planner.resume(known, known.checked_sub(1).map(|k| carry[k].1));
        let mut last = None;
        for &slice in &picks[known..] {
            let layer = self.slices.get(slice)?;
            let motion = planner.plan_layer(slice, &layer, speed)?;
            carry.extend(planner.state().map(|st| (slice, st)));
            last = Some(motion);
        }
        let motion =
            last.ok_or_else(|| Error::Invalid(format!("the closed-loop plan has no layer {li}")))?;
        let layer_rows = waypoint_rows(
            &motion,
            speed.unwrap_or(planner.travel_speed_mm_per_s),
            planner.feed_ipm,
            planner.weld_job,
        );
        drop(closed);
        let jobs = self.programmer.layer(&layer_rows)?;
        Ok((layer_rows, jobs))
    }

    /// The tracker's inputs besides the log (recorded as `track.json`).
    pub(crate) fn track_inputs(&self, opts: &PrintOptions, cell: &CellConfig) -> TrackInputs {
        // The stick-out target: the configured one, else the cell's torch's.
        let mut config = opts.track.clone();
        config.target_stickout_mm = config
            .target_stickout_mm
            .or_else(|| cell.tools.get("torch").and_then(|t| t.stickout_mm));
        TrackInputs {
            config,
            camera: cell.devices.ir_camera.clone(),
            nominal_increment_slices: self.nominal_increment,
            slice_heights_mm: self.slices.heights_mm(),
            nominal_increment_exact: Some(self.nominal_increment_exact),
            height_speed_exponent: self
                .material
                .height_fit(self.plan_cfg.feed_ipm.unwrap_or(self.material.feed_ipm))
                .map(|f| f.a),
            nominal_speed_mm_per_s: Some(
                self.plan_cfg.travel_speed_mm_per_s.unwrap_or(self.material.travel_speed_mm_per_s),
            ),
        }
    }

    /// The run's log: configuration and part as attachments, the run config, placement and
    /// dense slices, the tracker's inputs.
    pub(crate) fn open_log(
        &self,
        dir: &Path,
        cell: &CellConfig,
        track: &TrackInputs,
    ) -> Result<LogWriter> {
        let t0 = self.t0;
        let log = LogWriter::create(
            dir.join("session.mcap"),
            waam_schemas::log::WriterOptions::from(&cell.log),
        )?;
        log.attach("cell.toml", "application/toml", self.run.cell_toml.clone().into_bytes(), t0)?;
        log.attach(
            "materials.toml",
            "application/toml",
            self.run.materials_toml.clone().into_bytes(),
            t0,
        )?;
        let stl = self
            .mesh
            .encode(waam_pipeline::mesh::Format::StlBinary)
            .map_err(|e| Error::Io { path: dir.join("session.mcap"), source: e })?;
        log.attach("part.stl", "model/stl", stl, t0)?;
        let settings = RunSettings { track: track.config.clone(), ..self.settings.clone() };
        log.attach("run.toml", "application/toml", settings.to_toml_string().into_bytes(), t0)?;
        log.publisher::<RunConfig>()?.publish_blocking(std::slice::from_ref(&self.run), t0)?;
        log.publisher::<PartPlacement>()?
            .publish_blocking(std::slice::from_ref(&self.placement), t0)?;
        // The plan the print follows, so the run replays from its own log: dense slices (the
        // tracker picks layers from them) and, as each layer is planned, its waypoints.
        let slices_pub = log.publisher::<SlicePoint>()?;
        for (li, layer) in self.slices.iter().enumerate() {
            slices_pub.publish_blocking(&layer_rows(li, &layer?), t0)?;
        }
        log.attach(
            "track.json",
            "application/json",
            serde_json::to_vec_pretty(track).unwrap_or_default(),
            t0,
        )?;
        Ok(log)
    }
}
