//! `waam plan`, `waam program`, `waam calibrate`, `waam bench plan`: argument handling and
//! printing around the pipeline's plan, program and calibrate stages.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use waam_pipeline::plan::stage::{PlanContext, read_plan, read_slice_file, write_plan};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate, write_programs};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::LogReader;

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam plan slices.mcap --material ER4043 --layers 10 --out plan.mcap
  waam plan slices.mcap --cell lab.toml --config plan.toml --no-monitor")]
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
    let cell = load_cell(args.cell.as_deref())?;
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
    show(&summary, args.json)?;
    if !args.json {
        println!("wrote {}", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
#[command(after_help = "Examples:
  waam program plan.mcap --out jobs/                  # Yaskawa INFORM, a job per layer
  waam program plan.mcap --dialect rapid --out rapid/
  waam program check jobs/*.JBI --jobs jobs/")]
pub struct ProgramArgs {
    #[command(subcommand)]
    action: Option<ProgramAction>,
    /// A plan file from `waam plan`.
    #[arg(required = true)]
    plan: Option<PathBuf>,
    /// inform (Yaskawa .JBI), rapid (ABB .mod), fanuc (TP .LS) or script (the universal
    /// motion script .wms).
    #[arg(long, default_value = "inform", value_parser = crate::one_of::<Dialect>(&["inform", "rapid", "fanuc", "script"]))]
    dialect: Dialect,
    /// Output folder (created if needed).
    #[arg(long, required = true)]
    out: Option<PathBuf>,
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

#[derive(clap::Subcommand, Debug)]
enum ProgramAction {
    /// Check INFORM jobs as the virtual controller would run them: parse each, resolve the
    /// jobs it calls from --jobs, convert it for the cell's groups and run it on the
    /// controller's interpreter (no I/O wired: a WAIT without a time limit on an input that
    /// stays off is reported, not waited for). Prints what each job moves and for how long;
    /// exits 1 naming the file and line of the first problem.
    ///
    /// Example: waam program check ../shared/data/inform-samples/*.JBI
    Check {
        /// The .JBI files.
        #[arg(required = true)]
        jobs: Vec<PathBuf>,
        /// The folder holding the jobs they CALL (default: each file's own folder).
        #[arg(long = "jobs", value_name = "DIR")]
        dir: Option<PathBuf>,
        /// The cell whose groups the jobs drive (default: the embedded reference cell).
        #[arg(long)]
        cell: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

pub fn program_cmd(args: ProgramArgs) -> Result<ExitCode> {
    if let Some(ProgramAction::Check { jobs, dir, cell, json }) = &args.action {
        let cell = load_cell(cell.as_deref())?;
        return crate::jobcheck::check_cmd(&cell, jobs, dir.as_deref(), *json);
    }
    let (Some(plan_path), Some(out)) = (args.plan.clone(), args.out.clone()) else {
        bail!("waam program: give a plan and --out, or `check <job.JBI>...`");
    };
    let dialect = args.dialect;
    let date = match args.date {
        Some(d) => d,
        None => {
            let now_ns = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as i64);
            waam_schemas::time::utc_date_time(waam_schemas::time::Timestamp(now_ns))
        }
    };
    if args.max_lines < 100 {
        bail!("--max-lines: expected at least 100, found {}", args.max_lines);
    }
    let plan = read_plan(&plan_path)?;
    let options =
        ProgramOptions { dialect, date, monitor: !args.no_monitor, max_lines: args.max_lines };
    let programs =
        generate(&plan, &options).map_err(|e| anyhow::anyhow!("{}: {e}", plan_path.display()))?;
    show(&write_programs(&out, &programs, &plan, &options)?, args.json)
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
#[command(after_help = "Examples:
  waam calibrate runs/<run_id> --out cell.toml --tcp  # bases (and the TCP) from motion capture
  waam calibrate --ph ../shared/data/research/kinematics/MA2010_0516 --robot r1")]
pub struct CalibrateArgs {
    #[command(subcommand)]
    action: Option<CalibrateAction>,
    /// A run folder (its session.mcap) or a log with /mocap/markers and /robot/joint_state.
    #[arg(required_unless_present = "ph")]
    input: Option<PathBuf>,
    /// Product-of-exponentials calibration of --robot's joint axes H and link vectors P from
    /// pose pairs: a folder with robot_q_align.csv and mocap_T_align.csv (the testbed's
    /// layout), or a run with /robot/joint_state and /mocap/markers (its `<robot>_tool` body).
    /// Fitted on alternate blocks of 50 rows, scored on the others; with --out, the chain is
    /// written into the cell.
    #[arg(long, value_name = "FOLDER|RUN")]
    ph: Option<PathBuf>,
    /// The robot --ph calibrates.
    #[arg(long, default_value = "r1", requires = "ph")]
    robot: String,
    /// Another set of pose pairs (another date): base and body refitted on half of it, for the
    /// nominal and the calibrated chain, both scored on the other half.
    #[arg(long, value_name = "FOLDER|RUN", requires = "ph")]
    validate: Vec<PathBuf>,
    /// The cell configuration to start from (default: the embedded reference cell).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Where to write the calibrated cell.toml.
    #[arg(long, required_unless_present = "ph")]
    out: Option<PathBuf>,
    /// The robot whose base is the world frame.
    #[arg(long, default_value = "r1")]
    reference: String,
    /// Also write the estimated torch TCP position.
    #[arg(long)]
    tcp: bool,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Subcommand, Debug)]
enum CalibrateAction {
    /// The cell from the research testbed's own configuration files: robot POE models
    /// (`*_robot_default_config.yml`), pulses per degree, base poses (`D500B_pose.csv`,
    /// `MA1440_pose.csv`) and tool frames (`torch.csv`, `positioner_tcp.csv`, `flir.csv`).
    ///
    /// Example: waam calibrate import-testbed ../shared/data/research/testbed-config --out lab.toml
    ImportTestbed {
        /// The testbed-config folder.
        folder: PathBuf,
        /// The cell to start from (devices, addresses; default: the reference cell).
        #[arg(long)]
        cell: Option<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
}

fn import_testbed_cmd(
    folder: &Path,
    base: Option<&Path>,
    out: &Path,
    json: bool,
) -> Result<ExitCode> {
    let base = load_cell(base)?;
    let (cell, report) = waam_pipeline::research::testbed::import_testbed(folder, &base)?;
    let text = format!(
        "# The research testbed's cell, from the configuration files in {} (waam calibrate import-testbed).\n{}",
        folder.display(),
        cell.to_toml_string()
    );
    waam_schemas::files::write_whole(out, text.as_bytes())?;
    show(&report, json)?;
    if !json {
        println!("wrote {}", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

pub fn calibrate_cmd(args: CalibrateArgs) -> Result<ExitCode> {
    if let Some(CalibrateAction::ImportTestbed { folder, cell, out, json }) = &args.action {
        return import_testbed_cmd(folder, cell.as_deref(), out, *json);
    }
    if let Some(ph) = &args.ph {
        let cell = load_cell(args.cell.as_deref())?;
        return crate::ph::ph_cmd(
            cell,
            ph,
            &args.robot,
            &args.validate,
            args.out.as_deref(),
            args.json,
        );
    }
    let (Some(input), Some(out)) = (args.input.clone(), args.out.clone()) else {
        bail!(
            "waam calibrate: give a log and --out <cell.toml>, or `import-testbed <folder> --out <cell.toml>`"
        );
    };
    let mut cell = load_cell(args.cell.as_deref())?;
    let log = session_of(&input);
    let cal = waam_pipeline::calibrate::calibrate_log(&cell, &log, &args.reference)?;
    cal.apply(&mut cell, args.tcp);
    cell.validate(&out.display().to_string())?;
    waam_schemas::files::write_whole(&out, cell.to_toml_string().as_bytes())?;
    if args.json {
        println!("{}", serde_json::to_string(&cal.summary())?);
    } else {
        for s in cal.summary() {
            println!("{s}");
        }
        println!("wrote {}", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// The benchmarks' clock: seconds on the monotonic clock since its first reading. The
/// library crates' benchmarks are handed it; they never read a clock themselves.
pub fn monotonic_s() -> f64 {
    static ORIGIN: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    ORIGIN.get_or_init(std::time::Instant::now).elapsed().as_secs_f64()
}

pub fn bench_plan_cmd(reps: usize, json: bool) -> Result<ExitCode> {
    show(&waam_pipeline::bench::bench_plan(reps, &monotonic_s)?, json)
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam print --part cup --layers 4                    # the embedded virtual cell, 5x
  waam print --part bell --material ER70S-6 --open-loop --seed 2
  waam print --part part.stl --config stages.toml --json
  waam print --part blade --cell lab.toml --speed 1   # the cell lab.toml points at
  waam print --part cup --view rerun                  # live, in a running `rerun` viewer
  waam print --part cup --view foxglove               # live, at ws://127.0.0.1:8765")]
pub struct PrintArgs {
    /// A test part (blade, cup, bell, funnel, diamond) or a mesh file.
    #[arg(long, default_value = "blade")]
    part: String,
    #[arg(long, default_value = "ER4043")]
    material: String,
    /// Print at most this many layers.
    #[arg(long)]
    layers: Option<usize>,
    /// Drive the cell this file points at, as pure clients (`waam sim` in another process, or
    /// the real cell). Without it: a virtual cell on threads of this process, on ephemeral
    /// loopback ports, reached through the same sockets.
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Where runs/<run_id>/ is created.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// The cell's clock as a multiple of real time (default: 5 for the embedded virtual
    /// cell; the `clock_speed` of --cell, 1 unless set).
    #[arg(long)]
    speed: Option<f64>,
    /// Seed of the virtual cell's random processes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Do not record IR frames.
    #[arg(long)]
    no_ir: bool,
    /// Print the planner's own schedule instead of the slice the IR tracker picks (it
    /// still runs and records what it would pick), to compare with the closed loop.
    #[arg(long)]
    open_loop: bool,
    /// Let the tracker set each next layer's travel speed from the flame intensity
    /// (REFERENCE.md §8: v = 10 + 0.05 (19000 - flame counts), within 7..15 mm/s).
    #[arg(long, conflicts_with = "open_loop")]
    flame_speed: bool,
    /// Do not scan the part after the last layer (`waam evaluate` then has nothing to read).
    #[arg(long)]
    no_scan: bool,
    /// The stages' settings: a TOML file of `[slice]`, `[plan]` and `[track]` sections
    /// (the keys of `waam slice`, `waam plan` and the tracker; default: REFERENCE.md's). The
    /// flags above override it; the run records what it used (`run.toml` in session.mcap).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    live: LiveArgs,
    #[arg(long)]
    json: bool,
}

/// A flag Ctrl-C sets: the first press asks the print to stop cleanly, a second one exits.
pub fn stop_on_ctrl_c() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            eprintln!("\nwaam: second Ctrl-C, exiting now (the log is recoverable with `waam log recover`)");
            std::process::exit(130);
        }
        eprintln!("\nwaam: stopping: arc off, robot held, closing the log (Ctrl-C again to abort)");
    })
    .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C handler: {e}"))?;
    Ok(stop)
}

pub fn print_cmd(args: PrintArgs) -> Result<ExitCode> {
    let cell = load_cell(args.cell.as_deref())?;
    let target = if args.cell.is_some() {
        waam_ingest::print::CellTarget::External
    } else {
        waam_ingest::print::CellTarget::Embedded(waam_ingest::print::Ports::Ephemeral)
    };
    if let Some(s) = args.speed
        && !(s > 0.0 && s.is_finite())
    {
        bail!("--speed: expected a positive multiple of real time, found {s}");
    }
    let settings = match &args.config {
        Some(p) => waam_pipeline::run_settings::RunSettings::load(p)?,
        None => Default::default(),
    };
    let opts = waam_ingest::print::PrintOptions {
        part: args.part.clone(),
        material: args.material.clone(),
        runs_dir: args.runs.clone(),
        max_layers: args.layers,
        seed: args.seed,
        ir: !args.no_ir,
        speed: args.speed,
        target,
        faults: cell.faults.clone(),
        stop: Some(stop_on_ctrl_c()?),
        closed_loop: !args.open_loop,
        scan: !args.no_scan,
        slice: settings.slice,
        plan: settings.plan,
        track: waam_pipeline::track::TrackConfig {
            flame_speed: args.flame_speed || settings.track.flame_speed,
            ..settings.track
        },
    };
    let live = LiveView::start(&args.live, &args.runs)?;
    let r = print_and_report(&opts, &cell, &MaterialTable::reference(), args.json, false);
    live.end();
    r
}

/// Where `--view rerun` streams by default: a Rerun viewer on this machine.
const LIVE_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// `--view` and `--viewer` of the recording commands.
#[derive(Args, Debug)]
pub struct LiveArgs {
    /// Show the run live while it is recorded: `rerun` streams it to the Rerun viewer at
    /// --viewer (start one with `rerun`); `foxglove` serves it over the Foxglove WebSocket
    /// protocol at --viewer (in Foxglove: Open connection > Foxglove WebSocket). The
    /// recording never waits on the viewer: one that falls behind or goes away costs the
    /// view, not the log.
    #[arg(long, value_parser = crate::one_of::<String>(&["rerun", "foxglove"]))]
    view: Option<String>,
    /// The live viewer's address: the Rerun viewer's gRPC address (default
    /// rerun+http://127.0.0.1:9876/proxy), or where the Foxglove server binds (default
    /// 127.0.0.1:8765; port 0 takes a free one).
    #[arg(long, requires = "view")]
    viewer: Option<String>,
}

/// A live view of the run a command records (`--view`), if asked for.
pub struct LiveView(Option<waam_analysis::view::live::Follower>);

impl LiveView {
    pub fn start(args: &LiveArgs, runs: &Path) -> Result<LiveView> {
        use waam_analysis::view::foxglove_live::{DEFAULT_ADDR, FoxgloveServer};
        use waam_analysis::view::live::{Follower, LiveOptions};
        let opts = LiveOptions::default();
        let f = match args.view.as_deref() {
            None => return Ok(LiveView(None)),
            Some("foxglove") => {
                let server = FoxgloveServer::start(args.viewer.as_deref().unwrap_or(DEFAULT_ADDR))?;
                let url = server.url();
                let f = Follower::start_foxglove(std::sync::Arc::new(server), runs, opts)?;
                status!(
                    "live view: open {url} in Foxglove (Open connection > Foxglove WebSocket); the run recorded in {}",
                    runs.display()
                );
                f
            }
            Some(_) => {
                let addr = args.viewer.as_deref().unwrap_or(LIVE_VIEWER);
                let f = Follower::start(addr, runs, opts)?;
                status!("live view at {addr} of the run recorded in {}", runs.display());
                f
            }
        };
        Ok(LiveView(Some(f)))
    }

    pub fn end(self) {
        use waam_analysis::view::live::FollowEnd;
        match self.0.map(|f| f.end()) {
            None => {}
            Some(FollowEnd::Shown(s)) => status!("{s}"),
            Some(FollowEnd::Failed(e)) => eprintln!("waam: warning: the live view: {e}"),
            Some(FollowEnd::NoRun) => {
                eprintln!("waam: warning: the live view: no run was recorded")
            }
            Some(FollowEnd::LeftBehind) => eprintln!(
                "waam: warning: the live viewer did not take the whole view (it fell behind or stopped answering); the recording is complete"
            ),
        }
    }
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam sim --speed 5 --seconds 600                    # on the cell.toml ports
  waam sim --ephemeral-ports --no-ir --truth truth.mcap
  waam sim --seconds 60 --json > sim.jsonl            # JSON lines: serving, events, report")]
pub struct SimArgs {
    /// Cell configuration: the addresses and ports served (default: the reference cell).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// The cell's clock as a multiple of real time (default: the cell's `clock_speed`, 1).
    /// A client must run at the same speed (`waam print --speed`, or `clock_speed`).
    #[arg(long)]
    speed: Option<f64>,
    /// Where the ground truth goes (default: `sim-truth-<start>.mcap` here).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Do not render IR frames.
    #[arg(long)]
    no_ir: bool,
    /// Stop after this many simulated seconds (default: until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// Where the joint feedback goes (default: 127.0.0.1 at the cell's feedback_port).
    #[arg(long)]
    feedback_to: Option<std::net::SocketAddr>,
    /// Serve on ephemeral loopback ports (printed at the start) instead of the cell.toml ones.
    #[arg(long)]
    ephemeral_ports: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// JSON lines on stdout: where it serves first, then one per event ({"t_s", "event"}),
    /// then the report as one object.
    #[arg(long)]
    json: bool,
}

/// `waam sim`: serves the virtual cell until Ctrl-C or `--seconds`, printing what it does.
pub fn sim_cmd(args: SimArgs) -> Result<ExitCode> {
    use waam_ingest::virtual_cell::{Ports, VirtualCell, VirtualCellOptions};
    let cell = load_cell(args.cell.as_deref())?;
    let speed = args.speed.unwrap_or(cell.cell.clock_speed);
    if !(speed > 0.0 && speed.is_finite()) {
        bail!("--speed: expected a positive multiple of real time, found {speed}");
    }
    let ports = if args.ephemeral_ports { Ports::Ephemeral } else { Ports::Cell };
    let feedback_to = match (args.feedback_to, args.ephemeral_ports) {
        (Some(a), _) => Some(a),
        (None, true) => Some(std::net::SocketAddr::from((
            [127, 0, 0, 1],
            cell.devices.controller.feedback_port,
        ))),
        (None, false) => None,
    };
    let clock = waam_ingest::clock::CellClock::start(speed);
    let truth = args.truth.clone().unwrap_or_else(|| {
        PathBuf::from(format!("sim-truth-{}.mcap", clock.origin_ns() / 1_000_000_000))
    });
    let opts = VirtualCellOptions {
        ports,
        feedback_to,
        seed: args.seed,
        ir: !args.no_ir,
        faults: cell.faults.clone(),
        materials: MaterialTable::reference(),
        truth: Some(truth.clone()),
    };
    let mut vcell = VirtualCell::start(&cell, opts, clock)?;
    if args.json {
        let serving =
            serde_json::json!({"serving": vcell.addresses(), "speed": speed, "truth": truth});
        println!("{serving}");
    } else {
        println!("virtual cell serving at {speed}x real time (Ctrl-C stops):");
        println!("{}", vcell.addresses().describe(&cell));
        println!("  ground truth           {}", truth.display());
    }
    let stop = stop_on_ctrl_c()?;
    let json = args.json;
    let run =
        vcell.run(args.seconds, &|| stop.load(std::sync::atomic::Ordering::SeqCst), &mut |t, e| {
            if json {
                println!("{}", serde_json::json!({"t_s": t, "event": e.to_string()}));
            } else {
                println!("{t:10.3} s  {e}")
            }
        });
    let report = vcell.finish()?;
    run?;
    if json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{report}");
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam record --cell lab.toml --duration 600          # ten minutes, then the log closed
  waam record --cell lab.toml --no-ir --json          # until Ctrl-C
  waam record --cell lab.toml --view rerun            # watched live in `rerun`")]
pub struct RecordArgs {
    /// The cell to record (its devices' addresses).
    #[arg(long)]
    cell: PathBuf,
    /// Where runs/<run_id>/ is created.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// Stop after this many seconds of cell time (default: until Ctrl-C).
    #[arg(long)]
    duration: Option<f64>,
    /// The cell's clock as a multiple of real time (default: the cell's `clock_speed`).
    #[arg(long)]
    speed: Option<f64>,
    /// Do not record the IR camera.
    #[arg(long)]
    no_ir: bool,
    #[command(flatten)]
    live: LiveArgs,
    #[arg(long)]
    json: bool,
}

pub fn record_cmd(args: RecordArgs) -> Result<ExitCode> {
    let cell = load_cell(Some(&args.cell))?;
    if let Some(d) = args.duration
        && !(d > 0.0 && d.is_finite())
    {
        bail!("--duration: expected a positive number of seconds, found {d}");
    }
    let opts = waam_ingest::print::record::RecordOptions {
        runs_dir: args.runs.clone(),
        duration_s: args.duration,
        ir: !args.no_ir,
        speed: args.speed,
        stop: Some(stop_on_ctrl_c()?),
    };
    let live = LiveView::start(&args.live, &args.runs)?;
    let r = waam_ingest::print::record::record(&opts, &cell, &MaterialTable::reference());
    live.end();
    let r = r?;
    let summary = waam_ingest::print::record::RecordSummary::of(&r)?;
    show(&summary, args.json)?;
    Ok(if summary.check_ok { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// Prints on the virtual cell with a progress bar, checks the log and summarises it.
pub fn print_and_report(
    opts: &waam_ingest::print::PrintOptions,
    cell: &CellConfig,
    materials: &MaterialTable,
    json: bool,
    evaluate_and_report: bool,
) -> Result<ExitCode> {
    let bar = crate::progress_bar(Some(1));
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} printing [{bar:40}] layer {pos}/{len} {msg} {elapsed}",
        )
        .expect("valid progress template")
        .progress_chars("=> "),
    );
    let report = waam_ingest::print::print(opts, cell, materials, &mut |p| {
        bar.set_length(p.layers as u64);
        bar.set_position(p.layer as u64);
        bar.set_message(format!("{:.0} s simulated", p.sim_time_s));
    })?;
    bar.finish_and_clear();
    let summary = waam_ingest::print::PrintSummary::of(&report, &opts.part, &opts.material)?;
    show(&summary, json)?;
    if let Some(w) = summary.lag_warning() {
        eprintln!("waam: warning: {w}");
    }
    if let Some(why) = &report.interrupted {
        eprintln!(
            "waam: the print stopped early: {why} (the log is closed and complete up to there)"
        );
        let operator =
            opts.stop.as_ref().is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst));
        // 130: stopped by SIGINT, as shells report it.
        return Ok(if operator { ExitCode::from(130) } else { ExitCode::FAILURE });
    }
    if !summary.run.check_ok {
        return Ok(ExitCode::FAILURE);
    }
    if evaluate_and_report {
        evaluate_and_write_report(&report.path, json)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The end of the main job: score the scan against the CAD (`evaluate.mcap`) and write the
/// run's report. Lines go to stderr under `--json` (stdout holds one JSON object).
fn evaluate_and_write_report(session: &Path, json: bool) -> Result<()> {
    use waam_pipeline::evaluate::{EvaluateConfig, EvaluationRecord, evaluate_source};
    let say = |s: String| if json { status!("{s}") } else { println!("{s}") };
    let record = EvaluationRecord { part: None, config: EvaluateConfig::default() };
    let r = evaluate_source(session, &record, None, 0)?;
    let (summary, out) = (&r.summary, &r.out);
    match &summary.problem {
        Some(p) => say(format!("evaluate: {p}")),
        None => say(format!(
            "evaluate: e_avg {:.2} mm, e_max {:.2} mm, width {:.2} mm, sigma/mu {:.1}% (ICP fitness {:.3}) -> {}",
            summary.e_avg_mm,
            summary.e_max_mm,
            summary.width_mean_mm,
            100.0 * summary.width_cv,
            summary.fitness,
            out.display()
        )),
    }
    let files = waam_analysis::report::report(session, None)?;
    say(format!("report: {} ({} plots)", files.markdown.display(), files.plots.len()));
    Ok(())
}

/// Prints a report as one JSON object (its fields) or as text.
pub fn show<R: serde::Serialize + std::fmt::Display>(r: &R, json: bool) -> Result<ExitCode> {
    if json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!("{r}");
    }
    Ok(ExitCode::SUCCESS)
}

pub fn bench_print_cmd(
    part: &str,
    layers: usize,
    hours: Option<f64>,
    speed: f64,
    sim_process: bool,
    json: bool,
) -> Result<ExitCode> {
    let o = waam_ingest::bench::PrintBenchOptions {
        part: part.to_string(),
        layers,
        hours,
        speed,
        sim_process,
        exe: std::env::current_exe()?,
    };
    show(&waam_ingest::bench::print_bench(&o)?, json)
}

/// `waam bench closed-loop`: the matrix of [`waam_ingest::print::loop_matrix`], a line per
/// case as it finishes, then the summary (or one JSON object).
#[allow(clippy::too_many_arguments)]
pub fn bench_closed_loop_cmd(
    parts: &[String],
    materials: &[String],
    seeds: u64,
    layers: usize,
    speed: f64,
    flame_speed: bool,
    keep: Option<&Path>,
    json: bool,
) -> Result<ExitCode> {
    use waam_ingest::print::loop_matrix::{
        LoopMode, cases, run_matrix, summary_text, table_header, to_json,
    };
    let mut modes = vec![LoopMode::Open, LoopMode::Closed];
    if flame_speed {
        modes.push(LoopMode::ClosedFlameSpeed);
    }
    let tmp = std::env::temp_dir().join(format!("waam-bench-loop-{}", std::process::id()));
    let dir = keep.unwrap_or(&tmp);
    if !json {
        println!("{}", table_header(&modes));
    }
    let cases = cases(parts, materials, seeds, layers);
    let results = run_matrix(&cases, &modes, dir, speed, keep.is_some(), &mut |r| {
        if !json {
            println!("{r}");
        }
    });
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    let results = results?;
    match json {
        true => println!("{}", to_json(&results, &modes)),
        false => println!("{}", summary_text(&results, &modes)),
    }
    Ok(ExitCode::SUCCESS)
}

/// `waam bench replay`: prints of each length, the tracker replayed on each in a child
/// process; peak memory against the log's size and the run's length.
pub fn bench_replay_cmd(part: &str, layers: &[usize], speed: f64, json: bool) -> Result<ExitCode> {
    let exe = std::env::current_exe()?;
    show(&waam_ingest::bench::replay_bench(&exe, part, layers, speed)?, json)
}

/// `waam bench evaluate`: the evaluation of a whole printed part against reading its scan.
pub fn bench_evaluate_cmd(
    part: &str,
    layers: Option<usize>,
    speed: f64,
    reps: usize,
    json: bool,
) -> Result<ExitCode> {
    show(&waam_ingest::bench::evaluate_bench(part, layers, speed, reps)?, json)
}

/// The cell configuration of `--cell`, or the embedded reference cell.
pub fn load_cell(path: Option<&std::path::Path>) -> Result<CellConfig> {
    Ok(match path {
        Some(p) => CellConfig::load(p)?,
        None => CellConfig::reference(),
    })
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam evaluate runs/<run_id>                         # the run's scan against its own part
  waam evaluate scan.stl --part cup --out cup-eval.mcap
  waam evaluate runs/<run_id> --config evaluate.toml --json")]
pub struct EvaluateArgs {
    /// A run folder (runs/<run_id>), its session.mcap, or a scan mesh (.stl, .obj, .ply).
    source: PathBuf,
    /// The part: a test part name or a CAD mesh (default for a run: the run's own part).
    #[arg(long)]
    part: Option<String>,
    /// Where /metrology/* goes (default: evaluate.mcap beside the session, or here).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Points sampled from a scan mesh.
    #[arg(long, default_value_t = 100_000)]
    scan_points: usize,
    /// Settings (TOML: keys of the evaluator's config, at the top or under `[evaluate]`,
    /// with `[icp]` and `[metrics]` tables); keys not given keep their defaults. Recorded in
    /// the evaluation (`evaluate.json`).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub use waam_pipeline::evaluate::session_of;

/// `waam evaluate`: registers the scan to the CAD and scores it; exit 1 if it cannot.
pub fn evaluate_cmd(args: EvaluateArgs) -> Result<ExitCode> {
    use waam_pipeline::evaluate::{EvaluateConfig, EvaluationRecord, evaluate_source};
    let config = match &args.config {
        Some(p) => config_overlay(&EvaluateConfig::default(), p, "evaluate")?,
        None => EvaluateConfig::default(),
    };
    let record = EvaluationRecord { part: args.part.clone(), config };
    let bar = crate::busy(format!("evaluating {}", args.source.display()));
    let r = evaluate_source(&args.source, &record, args.out.as_deref(), args.scan_points);
    bar.finish_and_clear();
    let r = r?;
    let Some(p) = &r.summary.problem else { return show(&r, args.json) };
    if args.json {
        show(&r, true)?;
    }
    eprintln!("waam: evaluate {}: {p} (recorded in {})", args.source.display(), r.out.display());
    Ok(ExitCode::FAILURE)
}

/// `waam bench track`: the tracker on the IR frames of a one-layer virtual print, and the
/// evaluator on a 100k-point blade scan; each against a baseline in the same process.
pub fn bench_track_cmd(reps: usize, json: bool) -> Result<ExitCode> {
    show(&waam_ingest::bench::track_bench(reps)?, json)
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam replay runs/<run_id> --stage track                # bit for bit on the recorded settings
  waam replay runs/<run_id> --stage track --config t.toml --tolerance height_estimate_mm=1e-6
  waam replay runs/<run_id> --stage evaluate --part cup.stl
  waam replay runs --all --stage track --json

Verdicts: IDENTICAL (no difference), CHANGED (the outputs differ and the settings or part
differ from the recorded ones), REGRESSION (the outputs differ on the recorded settings: the
code changed). Exit codes: 0 identical, 1 changed or regression, 2 an error (unreadable log,
bad --config).")]
pub struct ReplayArgs {
    /// A run folder or its session.mcap; with --all, a folder of runs.
    run: PathBuf,
    /// The stage to re-run.
    #[arg(long, value_parser = crate::one_of::<waam_pipeline::replay::Stage>(&["track", "evaluate"]))]
    stage: waam_pipeline::replay::Stage,
    /// Settings put over the recorded ones (TOML: the stage's config keys at the top or
    /// under `[track]`/`[evaluate]`); keys not given keep their recorded values.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The part to evaluate against (default: the recorded evaluation's).
    #[arg(long)]
    part: Option<String>,
    /// Numbers within this (absolute) count as equal: `1e-9` for every float field, or
    /// `FIELD=1e-9` for one (repeat it). Default: bit for bit. Integers are always exact.
    #[arg(long)]
    tolerance: Vec<String>,
    /// Replay every run under the folder, one line each.
    #[arg(long)]
    all: bool,
    #[arg(long)]
    json: bool,
}

/// The keys of a TOML settings file as JSON: its `[section]` table if it has one, else the
/// whole file.
fn settings_json(path: &Path, section: &str) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let table = match table.remove(section) {
        Some(toml::Value::Table(t)) => t,
        Some(_) => bail!("{}: [{section}] is not a table", path.display()),
        None => table,
    };
    Ok(serde_json::to_value(table)?)
}

/// `base` with the settings of the TOML file `path` put over it; an unknown key or a value
/// of the wrong type is an error naming the file.
fn config_overlay<T: serde::Serialize + serde::de::DeserializeOwned>(
    base: &T,
    path: &Path,
    section: &str,
) -> Result<T> {
    waam_pipeline::replay::overlay(base, &settings_json(path, section)?)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// `waam replay`: re-runs a stage on recorded inputs and diffs its outputs; exit 1 on a change.
pub fn replay_cmd(args: ReplayArgs) -> Result<ExitCode> {
    use waam_pipeline::replay::{ReplayRequest, Tolerances, replay};
    let section = args.stage.name();
    let req = ReplayRequest {
        overrides: args.config.as_deref().map(|p| settings_json(p, section)).transpose()?,
        part: args.part.clone(),
        tolerances: Tolerances::parse(&args.tolerance).map_err(anyhow::Error::msg)?,
    };
    // A settings file is checked against the stage's config before any run is replayed.
    if let (Some(p), Some(o)) = (&args.config, &req.overrides) {
        args.stage.check_settings(o).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    }
    let sessions = match args.all {
        true => waam_pipeline::replay::sessions_under(&args.run)?,
        false => vec![session_of(&args.run)],
    };
    let mut clean = true;
    for (i, s) in sessions.iter().enumerate() {
        let wall = std::time::Instant::now();
        let bar = crate::busy(format!(
            "replaying {section} on {} ({}/{})",
            s.display(),
            i + 1,
            sessions.len()
        ));
        let r = replay(s, args.stage, &req);
        bar.finish_and_clear();
        let r = match r {
            Ok(r) => r,
            Err(e) if args.all => {
                if args.json {
                    println!(
                        "{}",
                        serde_json::json!({"session": s, "stage": section, "error": format!("{e:#}")})
                    );
                } else {
                    println!("{}: error: {e:#}", s.display());
                }
                clean = false;
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        clean &= r.is_clean();
        if args.json {
            println!("{}", serde_json::to_string(&r)?);
        } else if args.all {
            println!("{}", r.line(s, args.stage));
        } else {
            println!("{r}");
            if let Some(st) = LogReader::open(s).ok().and_then(|r| r.statistics.clone()) {
                let span =
                    (st.message_end_time.saturating_sub(st.message_start_time)) as f64 * 1e-9;
                let secs = wall.elapsed().as_secs_f64();
                println!(
                    "replayed {span:.1} s of recording in {secs:.2} s ({:.0}x real time)",
                    span / secs.max(1e-9)
                );
            }
        }
    }
    Ok(if clean { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// `waam track template`: the torch template from one IR frame of a run.
/// The template into `out`, whole or not at all.
fn write_template(t: &waam_pipeline::track::TorchTemplate, out: &std::path::Path) -> Result<()> {
    Ok(waam_schemas::files::write_whole(out, &t.to_bytes())?)
}

/// `waam track template --from file.npy`: a research tool's template image as ours.
pub fn track_template_npy_cmd(
    npy: &std::path::Path,
    span_counts: f64,
    out: &std::path::Path,
) -> Result<ExitCode> {
    if !(span_counts > 0.0 && span_counts <= 60000.0) {
        bail!("--span-counts: expected a range of counts in (0, 60000], found {span_counts}");
    }
    let name = npy.display().to_string();
    let bytes = std::fs::read(npy).with_context(|| format!("cannot read {name}"))?;
    let a = waam_pipeline::npy::read_npy(&bytes, &name)?;
    let [rows, cols] = a.shape[..] else {
        bail!("{name}: a template image has two dimensions, found shape {:?}", a.shape);
    };
    let cam = CellConfig::reference().devices.ir_camera;
    let t = waam_pipeline::track::TorchTemplate::from_image(
        &a.data,
        cols,
        span_counts,
        (cam.cx_px, cam.cy_px),
        &waam_pipeline::track::TrackConfig::default(),
        &name,
    )?;
    write_template(&t, out)?;
    println!(
        "torch template {cols}x{rows} px from {name}: contact tip at its bottom centre ({:.1}, {:.1}); wrote {}",
        t.tip.0,
        t.tip.1,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

pub fn track_template_cmd(
    run: &std::path::Path,
    seq: u32,
    out: &std::path::Path,
) -> Result<ExitCode> {
    let session = session_of(run);
    let frames: Vec<waam_schemas::rows::IrFrame> =
        LogReader::open(&session)?.read_rows(waam_schemas::log::TimeRange::ALL)?;
    let Some(frame) = frames.iter().find(|f| f.seq == seq) else {
        bail!(
            "{}: no /ir/frame with seq {seq} ({} frames, seq {}..={})",
            session.display(),
            frames.len(),
            frames.first().map_or(0, |f| f.seq),
            frames.last().map_or(0, |f| f.seq)
        );
    };
    let t = waam_pipeline::track::TorchTemplate::from_frame(
        frame,
        &waam_pipeline::track::TrackConfig::default(),
    )?;
    write_template(&t, out)?;
    println!(
        "torch template {}x{} px from frame {seq}: contact tip at ({:.1}, {:.1}) px; wrote {}",
        t.width,
        t.height,
        t.reference_tip.0,
        t.reference_tip.1,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}
