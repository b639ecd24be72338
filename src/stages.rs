//! `waam plan`, `waam program`, `waam calibrate`, `waam bench plan`: argument handling and
//! printing around the pipeline's plan, program and calibrate stages.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use waam_pipeline::calibrate::{calibrate, observations};
use waam_pipeline::plan::stage::{PlanContext, read_plan, read_slice_file, write_plan};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate, write_programs};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::{JointState, MocapFrame};

#[derive(Args, Debug)]
pub struct PlanArgs {
    /// A slice file from `waam slice`.
    slices: PathBuf,
    /// The wire (a name in the material table).
    #[arg(long, default_value = "ER4043")]
    material: String,
    /// Cell configuration (default: the embedded reference cell).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Planner settings as TOML (`[plan]` keys of `PlanConfig`; default: REFERENCE.md §4).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print at most this many layers.
    #[arg(long)]
    layers: Option<usize>,
    /// Relative travel speed (mm/s; default: the material's).
    #[arg(long)]
    speed: Option<f64>,
    /// Do not plan the monitoring robot.
    #[arg(long)]
    no_monitor: bool,
    #[arg(long, default_value = "plan.mcap")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

pub fn plan_cmd(args: PlanArgs) -> Result<ExitCode> {
    let cell = match &args.cell {
        Some(p) => CellConfig::load(p)?,
        None => CellConfig::reference(),
    };
    let materials = MaterialTable::reference();
    let material = materials.get(&args.material)?;
    let mut cfg = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("{}", p.display()))?;
            toml::from_str::<PlanConfig>(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?
        }
        None => PlanConfig::default(),
    };
    if let Some(n) = args.layers {
        cfg.max_layers = Some(n);
    }
    if let Some(v) = args.speed {
        cfg.travel_speed_mm_per_s = Some(v);
    }
    if args.no_monitor {
        cfg.monitor = false;
    }
    cfg.validate().map_err(|e| anyhow::anyhow!("plan config: {e}"))?;
    let slices = read_slice_file(&args.slices)?;
    let motion = plan(&slices.layers, &cell, material, &cfg)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.slices.display()))?;
    let summary = write_plan(
        &args.out,
        &slices.layers,
        &motion,
        &PlanContext {
            part: &slices.part,
            material: &args.material,
            cell: &cell,
            materials: &materials,
            config: &cfg,
            prior_stages: &slices.stages,
        },
    )?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{} in {}: {} layers ({:.2} mm each at {:.1} mm/s, {:.0} ipm, weld job {}), {} waypoints ({} welding, {} in the positioner's singular zone)",
            summary.part,
            summary.material,
            summary.layers,
            summary.layer_height_mm,
            summary.travel_speed_mm_per_s,
            summary.feed_ipm,
            summary.weld_job,
            summary.waypoints,
            summary.weld_waypoints,
            summary.singular_waypoints
        );
        println!(
            "arc time {:.0} s, motion time {:.0} s; peak joint speed while welding: welder {:.1}%, positioner {:.1}%, monitor {:.1}%",
            summary.arc_time_s,
            summary.motion_time_s,
            summary.peak_welder_percent,
            summary.peak_positioner_percent,
            summary.peak_monitor_percent
        );
        println!("wrote {}", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct ProgramArgs {
    /// A plan file from `waam plan`.
    plan: PathBuf,
    /// inform (Yaskawa .JBI), rapid (ABB .mod), fanuc (TP .LS) or script (the universal
    /// motion script .wms).
    #[arg(long, default_value = "inform")]
    dialect: String,
    /// Output folder (created if needed).
    #[arg(long)]
    out: PathBuf,
    /// Date stamped into the programs, `yyyy-mm-dd hh:mm:ss` (default: now, UTC).
    #[arg(long)]
    date: Option<String>,
    /// Leave the monitoring robot out of the programs.
    #[arg(long)]
    no_monitor: bool,
    /// INFORM: most lines per job before paging.
    #[arg(long, default_value_t = 2000)]
    max_lines: usize,
    #[arg(long)]
    json: bool,
}

pub fn program_cmd(args: ProgramArgs) -> Result<ExitCode> {
    let dialect: Dialect =
        args.dialect.parse().map_err(|e: String| anyhow::anyhow!("--dialect: {e}"))?;
    let date = match args.date {
        Some(d) => d,
        None => {
            let now_ns = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i64);
            let c = waam_schemas::time::utc_compact(waam_schemas::time::Timestamp(now_ns));
            format!(
                "{}-{}-{} {}:{}:{}",
                &c[0..4],
                &c[4..6],
                &c[6..8],
                &c[9..11],
                &c[11..13],
                &c[13..15]
            )
        }
    };
    if args.max_lines < 100 {
        bail!("--max-lines: expected at least 100, found {}", args.max_lines);
    }
    let plan = read_plan(&args.plan)?;
    let options =
        ProgramOptions { dialect, date, monitor: !args.no_monitor, max_lines: args.max_lines };
    let programs =
        generate(&plan, &options).map_err(|e| anyhow::anyhow!("{}: {e}", args.plan.display()))?;
    let summary = write_programs(&args.out, &programs, &plan, &options)?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{} layers -> {} {} files in {} (longest {} lines), and program.mcap",
            summary.layers,
            summary.files,
            dialect.as_str(),
            summary.out_dir.display(),
            summary.max_lines
        );
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// A run folder (its session.mcap) or a log with /mocap/markers and /robot/joint_state.
    input: PathBuf,
    /// The cell configuration to start from (default: the embedded reference cell).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Where to write the calibrated cell.toml.
    #[arg(long)]
    out: PathBuf,
    /// The robot whose base is the world frame.
    #[arg(long, default_value = "r1")]
    reference: String,
    /// Also write the estimated torch TCP position.
    #[arg(long)]
    tcp: bool,
    #[arg(long)]
    json: bool,
}

pub fn calibrate_cmd(args: CalibrateArgs) -> Result<ExitCode> {
    let mut cell = match &args.cell {
        Some(p) => CellConfig::load(p)?,
        None => CellConfig::reference(),
    };
    let log =
        if args.input.is_dir() { args.input.join("session.mcap") } else { args.input.clone() };
    let reader = LogReader::open(&log)?;
    let joints = reader.read_rows::<JointState>(TimeRange::ALL)?;
    let frames = reader.read_rows::<MocapFrame>(TimeRange::ALL)?;
    if joints.is_empty() || frames.is_empty() {
        bail!(
            "{}: needs /robot/joint_state and /mocap/markers rows (found {} and {})",
            log.display(),
            joints.len(),
            frames.len()
        );
    }
    // Joint feedback comes every 4 ms; a mocap frame more than 10 ms from both neighbours is skipped.
    let obs = observations(&joints, &frames, 10_000_000);
    let cal = calibrate(&cell, &obs, &args.reference)
        .map_err(|e| anyhow::anyhow!("{}: {e}", log.display()))?;
    cal.apply(&mut cell, args.tcp);
    cell.validate(&args.out.display().to_string())?;
    let text = cell.to_toml_string();
    let tmp = args.out.with_extension("toml.part");
    std::fs::write(&tmp, &text).with_context(|| tmp.display().to_string())?;
    std::fs::rename(&tmp, &args.out).with_context(|| args.out.display().to_string())?;
    if args.json {
        println!("{}", serde_json::to_string(&cal.summary())?);
    } else {
        for s in cal.summary() {
            println!(
                "{}: base at ({:.3}, {:.3}, {:.3}) mm, q = ({:.6}, {:.6}, {:.6}, {:.6}); body origin on the flange ({:.2}, {:.2}, {:.2}) mm; rms {:.3} mm, {} inliers, {} outliers",
                s.robot,
                s.world_from_base_translation_mm[0],
                s.world_from_base_translation_mm[1],
                s.world_from_base_translation_mm[2],
                s.world_from_base_rotation_wxyz[0],
                s.world_from_base_rotation_wxyz[1],
                s.world_from_base_rotation_wxyz[2],
                s.world_from_base_rotation_wxyz[3],
                s.point_in_flange_mm[0],
                s.point_in_flange_mm[1],
                s.point_in_flange_mm[2],
                s.rms_mm,
                s.inliers,
                s.outliers
            );
        }
        println!("wrote {}", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}

pub fn bench_plan_cmd(reps: usize, json: bool) -> Result<ExitCode> {
    let r = waam_pipeline::bench::bench_plan(reps)?;
    if json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "IK (MA2010, all branches, one thread): {:.0} solves/s ({:.2} us each, {:.1} branches/solve; target >= 300000/s); nearest branch {:.0}/s",
        r.ik_solves_per_s,
        1e6 / r.ik_solves_per_s,
        r.branches_per_solve,
        r.ik_nearest_per_s
    );
    println!(
        "FK baseline {:.0}/s: an IK solve costs {:.1} FK evaluations",
        r.fk_per_s, r.ik_over_fk
    );
    println!(
        "{:<8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>6} {:>12}",
        "part", "slices", "layers", "waypoints", "plan s", "emit s", "jobs", "waypoints/s"
    );
    for c in &r.cases {
        println!(
            "{:<8} {:>7} {:>7} {:>9} {:>9.3} {:>9.3} {:>6} {:>12.0}",
            c.name,
            c.slice_layers,
            c.printed_layers,
            c.waypoints,
            c.plan_seconds,
            c.emit_seconds,
            c.jobs,
            c.waypoints_per_s
        );
    }
    Ok(ExitCode::SUCCESS)
}
