//! `waam sql`, `waam export`, `waam report`, `waam view` and `waam bench sql`: the analysis
//! crate on the command line.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use waam_analysis::export::export_to;
use waam_analysis::sql::{Format, SqlSession, schema_text, write_file, write_text};

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam sql \"SELECT run_id, COUNT(*) AS n FROM weld_state GROUP BY run_id\"
  waam sql --schema                                   # the tables and their columns
  waam sql \"SELECT * FROM runs\" --format csv --out runs.csv
  waam sql \"SELECT AVG(current_a) FROM current_samples\" --runs lake/   # a Parquet export")]
pub struct SqlArgs {
    /// One read-only query (SELECT, WITH, EXPLAIN, SHOW TABLES). Tables: one per topic
    /// (`/weld/state` -> `weld_state`) with `run_id` and `t` added, `replay_*`, and `runs`.
    query: Option<String>,
    /// Runs: a folder of run folders, one run folder, an .mcap file, or a Parquet export
    /// (a folder, or an object-store prefix such as `s3://bucket/lake`).
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// table, csv, json (one array of objects), jsonl (JSON lines: an object per row) or
    /// parquet (needs --out).
    #[arg(long, default_value = "table", value_parser = crate::one_of::<Format>(&["table", "csv", "json", "jsonl", "parquet"]))]
    format: Format,
    /// Write the answer to this file (written whole or not at all).
    #[arg(long)]
    out: Option<PathBuf>,
    /// List the tables and their columns instead of running a query.
    #[arg(long)]
    schema: bool,
}

pub fn sql_cmd(args: SqlArgs) -> Result<ExitCode> {
    let format = args.format;
    let session = SqlSession::open_location(&args.runs.to_string_lossy())?;
    let mut stdout = std::io::stdout().lock();
    if args.schema {
        write_out(&mut stdout, &schema_text(&session))?;
        return Ok(ExitCode::SUCCESS);
    }
    let Some(query) = args.query else {
        bail!("give a query (waam sql \"SELECT ...\") or --schema to list the tables");
    };
    let answer = session.query(&query)?;
    match &args.out {
        Some(path) => {
            write_file(&answer, format, path)?;
            status!("wrote {} row(s) to {}", answer.num_rows(), path.display());
        }
        None => {
            let mut buf = Vec::new();
            write_text(&answer, format, &mut buf)?;
            if stdout.write_all(&buf).is_err() {
                // A closed pipe (`| head`) is the reader's choice, not an error.
                return Ok(ExitCode::SUCCESS);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam serve --flight-sql                      # 127.0.0.1:32010, the runs under ./runs
  waam serve --flight-sql 127.0.0.1:0 --runs lake/   # an ephemeral port, a Parquet export
  WAAM_FLIGHT_TOKEN=s3cret waam serve --flight-sql 0.0.0.0:32010   # the lab network

From Python (pip install adbc-driver-flightsql pyarrow pandas):
  import adbc_driver_flightsql.dbapi as fs
  with fs.connect(\"grpc://127.0.0.1:32010\") as conn, conn.cursor() as cur:
      cur.execute(\"SELECT run_id, AVG(current_a) FROM current_samples GROUP BY run_id\")
      print(cur.fetch_df())")]
pub struct ServeArgs {
    /// Serve Arrow Flight SQL on this address (loopback by default; any other address needs
    /// a bearer token in WAAM_FLIGHT_TOKEN, which every client then sends as
    /// `authorization: Bearer <token>`). Port 0 picks a free one, printed at the start.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = waam_analysis::flight::DEFAULT_ADDR, required = true)]
    flight_sql: Option<String>,
    /// Runs: a folder of run folders, one run folder, an .mcap file, or a Parquet export
    /// (a folder, or an object-store prefix such as `s3://bucket/lake`).
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
}

/// `waam serve`: until the process is stopped (nothing is written, so Ctrl-C loses nothing).
pub fn serve_cmd(args: ServeArgs) -> Result<ExitCode> {
    use waam_analysis::flight::{TOKEN_VAR, check_bind, serve};
    let Some(addr) = args.flight_sql else { bail!("waam serve: give --flight-sql [ADDR]") };
    let addr: std::net::SocketAddr =
        addr.parse().with_context(|| format!("--flight-sql {addr:?}: expected IP:PORT"))?;
    let token = std::env::var(TOKEN_VAR).ok();
    // Refused before anything is opened or bound.
    check_bind(addr, token.as_deref())?;
    let session = SqlSession::open_location(&args.runs.to_string_lossy())?;
    let listener = std::net::TcpListener::bind(addr)
        .with_context(|| format!("--flight-sql {addr}: cannot listen"))?;
    let at = listener.local_addr()?;
    println!(
        "serving Flight SQL on grpc://{at} over {} ({} tables){}",
        session.origin,
        session.tables().len(),
        if token.is_some() { ", bearer token required" } else { "" }
    );
    let _ = std::io::stdout().flush();
    serve(session, listener, token, std::future::pending())?;
    Ok(ExitCode::SUCCESS)
}

fn write_out(out: &mut dyn Write, text: &str) -> Result<()> {
    // A closed pipe ends the output quietly.
    let _ = out.write_all(text.as_bytes());
    Ok(())
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
#[command(after_help = "Examples:
  waam export runs --parquet lake/                    # every run, a folder per table
  waam export runs/<run_id> --wav mic.wav
  waam export runs/<run_id> --ir-png frames/ --colormap viridis")]
pub struct ExportArgs {
    #[command(subcommand)]
    format: Option<ExportFormat>,
    /// Runs: a folder of run folders, one run folder, an .mcap file, or runs on object storage (`s3://bucket/runs`).
    #[arg(required = true)]
    runs: Option<PathBuf>,
    /// The export's folder (must not exist), or an object-store prefix (`s3://bucket/lake`,
    /// which must be empty; credentials from AWS_* variables): `<table>/run_id=<id>/part-0.parquet`.
    #[arg(long, required_unless_present_any = ["wav", "ir_png"], conflicts_with_all = ["wav", "ir_png"])]
    parquet: Option<PathBuf>,
    /// One run's microphone as a mono 32-bit float WAV at its recorded rate (gaps in the
    /// stream as silence, so the file keeps the recording's time).
    #[arg(long, value_name = "FILE", conflicts_with = "ir_png")]
    wav: Option<PathBuf>,
    /// One run's IR frames as `<DIR>/ir_<seq>.png` (DIR must not exist): 16-bit grayscale of
    /// the raw counts, or 8-bit colour with --colormap.
    #[arg(long, value_name = "DIR")]
    ir_png: Option<PathBuf>,
    /// With --ir-png: raw (16-bit counts), or a colour map over the run's range of counts
    /// (the same for every frame).
    #[arg(long, value_enum, default_value_t = ColormapArg::Raw, requires = "ir_png")]
    colormap: ColormapArg,
    #[arg(long)]
    json: bool,
}

/// How IR counts become pixels (`--colormap`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColormapArg {
    /// 16-bit grayscale, the raw radiometric counts unchanged.
    Raw,
    Viridis,
    Copper,
    Bone,
}

impl From<ColormapArg> for waam_analysis::media::Colormap {
    fn from(c: ColormapArg) -> Self {
        use waam_analysis::media::Colormap;
        match c {
            ColormapArg::Raw => Colormap::Raw,
            ColormapArg::Viridis => Colormap::Viridis,
            ColormapArg::Copper => Colormap::Copper,
            ColormapArg::Bone => Colormap::Bone,
        }
    }
}

#[derive(clap::Subcommand, Debug)]
enum ExportFormat {
    /// One run in the research tools' CSV and WAV layout, which their Python scripts read.
    ///
    /// Example: waam export research runs/<run_id> exported/
    Research(crate::research::ExportResearchArgs),
}

pub fn export_cmd(args: ExportArgs) -> Result<ExitCode> {
    if let Some(ExportFormat::Research(a)) = args.format {
        return crate::research::export_cmd(a);
    }
    if let (Some(run), Some(out)) = (&args.runs, &args.wav) {
        return crate::stages::show(&waam_analysis::media::write_wav(run, out)?, args.json);
    }
    if let (Some(run), Some(dir)) = (&args.runs, &args.ir_png) {
        return crate::stages::show(
            &waam_analysis::media::write_ir_pngs(run, dir, args.colormap.into())?,
            args.json,
        );
    }
    let (Some(runs), Some(parquet)) = (args.runs, args.parquet) else {
        anyhow::bail!(
            "waam export: give the runs and --parquet <folder>, or `research <run> <folder>`"
        );
    };
    let session = SqlSession::open_location(&runs.to_string_lossy())?;
    let t = Instant::now();
    let bar = crate::busy(format!("exporting to {}", parquet.display()));
    let report = export_to(&session, &parquet.to_string_lossy());
    bar.finish_and_clear();
    let report = report?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "exported {} run(s): {} tables, {} files, {} rows, {:.1} MB in {:.2} s to {}",
            report.runs,
            report.tables,
            report.files,
            report.rows,
            report.bytes as f64 / 1e6,
            t.elapsed().as_secs_f64(),
            report.dir.display()
        );
        println!("next: waam sql --runs {} \"SELECT * FROM runs\"", report.dir.display());
    }
    Ok(ExitCode::SUCCESS)
}

pub fn bench_sql_cmd(runs: usize, minutes: f64, reps: usize, json: bool) -> Result<ExitCode> {
    let dir = std::env::temp_dir().join(format!("waam-bench-sql-{}", std::process::id()));
    let _cleanup = Cleanup(dir.clone());
    let runs_dir = dir.join("runs");
    let t = Instant::now();
    let paths = waam_ingest::synthetic::record_sql_bench_runs(&runs_dir, runs, minutes, |i| {
        if crate::verbosity() == 0 {
            eprint!("\rrecorded {i}/{runs} synthetic runs of {minutes} min")
        }
    })?;
    status!();
    let record = (t.elapsed().as_secs_f64(), minutes);
    let report =
        waam_analysis::bench::sql_bench(&runs_dir, &paths, &dir.join("lake"), reps, record)?;
    crate::stages::show(&report, json)
}

/// Removes the bench's folder however the bench ends.
struct Cleanup(PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam report runs/<run_id>                           # <run>/artifacts/report/report.md
  waam report --compare runs/ --out compare.md")]
pub struct ReportArgs {
    /// The run (a run folder or its session.mcap); with --compare, any number of runs or
    /// folders of runs.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Tabulate several runs side by side (Markdown on stdout, or --out file).
    #[arg(long)]
    compare: bool,
    /// The report's folder (default `<run>/artifacts/report`), or the comparison's file.
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub fn report_cmd(args: ReportArgs) -> Result<ExitCode> {
    if args.compare {
        let (md, figures) = waam_analysis::report::compare(&args.runs)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&figures)?);
        } else if let Some(out) = &args.out {
            std::fs::write(out, md).with_context(|| format!("{}", out.display()))?;
            status!("wrote {} ({} runs)", out.display(), figures.len());
        } else {
            let _ = std::io::stdout().lock().write_all(md.as_bytes());
        }
        return Ok(ExitCode::SUCCESS);
    }
    if args.runs.len() != 1 {
        bail!("a report is of one run; waam report --compare <runs...> tabulates several");
    }
    let files = waam_analysis::report::report(&args.runs[0], args.out.as_deref())?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&files)?);
    } else {
        println!("wrote {} and {} plot(s)", files.markdown.display(), files.plots.len());
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
#[command(after_help = "Examples:
  waam view runs/<run_id>                             # writes <run>/artifacts/<run_id>.rrd
  waam view runs/<run_id> --connect                   # to a running `rerun` viewer
  waam view plan.mcap                                 # a plan's motion, before printing
  waam view runs/<run_id> --follow --connect          # a run being recorded, live
  waam view runs/<run_id> --follow --foxglove         # the same, served to Foxglove")]
pub struct ViewArgs {
    /// A run folder (or its session.mcap), or a plan file from `waam plan`.
    path: PathBuf,
    /// Write this .rrd file (open it with `rerun <file>`). Default: `<run>/artifacts/<run_id>.rrd`,
    /// or `<plan>.rrd` beside a plan file.
    #[arg(long, conflicts_with = "connect")]
    rrd: Option<PathBuf>,
    /// Stream to a running Rerun viewer instead (its gRPC address).
    #[arg(long, num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    connect: Option<String>,
    /// With --follow: serve the run over the Foxglove WebSocket protocol at this address
    /// instead (in Foxglove: Open connection > Foxglove WebSocket).
    #[arg(
        long,
        num_args = 0..=1,
        default_missing_value = waam_analysis::view::foxglove_live::DEFAULT_ADDR,
        requires = "follow",
        conflicts_with_all = ["rrd", "connect"]
    )]
    foxglove: Option<String>,
    /// Robot poses per second (the feedback is 250 Hz).
    #[arg(long, default_value_t = 50.0)]
    joint_hz: f64,
    /// IR frames per second (the camera records 30; 0 leaves them out).
    #[arg(long, default_value_t = 10.0)]
    ir_hz: f64,
    /// Laser-line profiles per second (the profiler records 140; 0 leaves them out).
    #[arg(long, default_value_t = 10.0)]
    profile_hz: f64,
    /// Most raw 3D-scanner points shown.
    #[arg(long, default_value_t = 200_000)]
    max_scan_points: usize,
    /// Follow a run while it is recorded (its growing session.mcap.part), until its log
    /// closes or Ctrl-C: the cell, IR, signals and events as they come, at --joint-hz and
    /// --ir-hz. The recorder never waits on the view.
    #[arg(long)]
    follow: bool,
    /// With --follow: stop when the log has not grown for this many seconds and has no end
    /// (its recorder stopped; a crash leaves the .part). 0 follows until Ctrl-C.
    #[arg(long, default_value_t = 30.0, requires = "follow")]
    stalled_after: f64,
    #[arg(long)]
    json: bool,
}

pub fn view_cmd(args: ViewArgs) -> Result<ExitCode> {
    use waam_analysis::view::{Target, ViewOptions, default_rrd, view};
    let target = match (&args.rrd, &args.connect) {
        (_, Some(addr)) => Target::Connect(addr.clone()),
        (Some(file), None) => Target::Rrd(file.clone()),
        (None, None) => Target::Rrd(default_rrd(&args.path)?),
    };
    if args.follow {
        use waam_analysis::view::live::{LiveOptions, follow, live_log};
        let log = live_log(&args.path).with_context(|| {
            format!("{}: no session.mcap.part or session.mcap to follow", args.path.display())
        })?;
        let stalled_after = (args.stalled_after > 0.0)
            .then(|| std::time::Duration::try_from_secs_f64(args.stalled_after))
            .transpose()
            .with_context(|| format!("--stalled-after {}", args.stalled_after))?;
        let opts = LiveOptions {
            joint_hz: args.joint_hz,
            ir_hz: args.ir_hz,
            stalled_after,
            ..LiveOptions::default()
        };
        let stop = crate::stages::stop_on_ctrl_c()?;
        let flush = std::time::Duration::from_secs(10);
        let stopped = || stop.load(std::sync::atomic::Ordering::SeqCst);
        let summary = match &args.foxglove {
            Some(addr) => {
                use waam_analysis::view::foxglove_live::{FoxgloveServer, follow_foxglove};
                let server = FoxgloveServer::start(addr)?;
                status!(
                    "serving {} at {} (Foxglove: Open connection > Foxglove WebSocket)",
                    log.display(),
                    server.url()
                );
                follow_foxglove(&log, &server, &opts, &stopped)?
            }
            None => follow(&log, &target, &opts, flush, &stopped)?,
        };
        crate::stages::show(&summary, args.json)?;
        // A log that stopped growing without its end is a finding about the run (exit 1).
        return Ok(if summary.stalled { ExitCode::from(1) } else { ExitCode::SUCCESS });
    }
    let opts = ViewOptions {
        joint_hz: args.joint_hz,
        ir_hz: args.ir_hz,
        profile_hz: args.profile_hz,
        max_scan_points: args.max_scan_points,
    };
    crate::stages::show(&view(&args.path, &target, &opts)?, args.json)
}
