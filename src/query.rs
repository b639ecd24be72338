//! `waam sql`, `waam export`, `waam report`, `waam view` and `waam bench sql`: the analysis
//! crate on the command line.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use waam_analysis::export::export;
use waam_analysis::sql::{Format, SqlSession, schema_text, write_file, write_text};
use waam_schemas::config::{CellConfig, MaterialTable};

#[derive(Args, Debug)]
pub struct SqlArgs {
    /// One read-only query (SELECT, WITH, EXPLAIN, SHOW TABLES). Tables: one per topic
    /// (`/weld/state` -> `weld_state`) with `run_id` and `t` added, `replay_*`, and `runs`.
    query: Option<String>,
    /// Runs: a folder of run folders, one run folder, an .mcap file, or a Parquet export.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// table, csv, json (an array of objects) or parquet (needs --out).
    #[arg(long, default_value = "table")]
    format: String,
    /// Write the answer to this file (written whole or not at all).
    #[arg(long)]
    out: Option<PathBuf>,
    /// List the tables and their columns instead of running a query.
    #[arg(long)]
    schema: bool,
}

pub fn sql_cmd(args: SqlArgs) -> Result<ExitCode> {
    let format: Format = args.format.parse()?;
    let session = SqlSession::open(&args.runs)?;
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
            eprintln!("wrote {} row(s) to {}", answer.num_rows(), path.display());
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

fn write_out(out: &mut dyn Write, text: &str) -> Result<()> {
    // A closed pipe ends the output quietly.
    let _ = out.write_all(text.as_bytes());
    Ok(())
}

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct ExportArgs {
    #[command(subcommand)]
    format: Option<ExportFormat>,
    /// Runs: a folder of run folders, one run folder or an .mcap file.
    #[arg(required = true)]
    runs: Option<PathBuf>,
    /// The export's folder (must not exist): `<table>/run_id=<id>/part-0.parquet`.
    #[arg(long, required = true)]
    parquet: Option<PathBuf>,
    #[arg(long)]
    json: bool,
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
    let (Some(runs), Some(parquet)) = (args.runs, args.parquet) else {
        anyhow::bail!(
            "waam export: give the runs and --parquet <folder>, or `research <run> <folder>`"
        );
    };
    let session = SqlSession::open(&runs)?;
    let t = Instant::now();
    let report = export(&session, &parquet)?;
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

/// The fastest of `reps` runs of `f`, in seconds, with its last result.
fn best<T>(reps: usize, mut f: impl FnMut() -> Result<T>) -> Result<(f64, T)> {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        let v = f()?;
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(v);
    }
    Ok((best, out.context("no repetition ran")?))
}

pub fn bench_sql_cmd(runs: usize, minutes: f64, reps: usize, json: bool) -> Result<ExitCode> {
    use waam_ingest::synthetic::{SessionOptions, record_session};
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::workload::Stream;
    let dir = std::env::temp_dir().join(format!("waam-bench-sql-{}", std::process::id()));
    let _cleanup = Cleanup(dir.clone());
    let runs_dir = dir.join("runs");
    let cell = CellConfig::reference();
    let materials = MaterialTable::reference();
    // Layers of 20 s with 5 s hops, weld source, clamp and joints: what the aggregate reads.
    let layers = ((minutes * 60.0) / 25.0).ceil().max(1.0) as u32;
    let t = Instant::now();
    let mut paths = Vec::new();
    for i in 0..runs {
        let opts = SessionOptions {
            runs_dir: runs_dir.clone(),
            material: ["ER4043", "ER70S-6", "ER316L"][i % 3].into(),
            layers,
            layer_secs: 20.0,
            hop_secs: 5.0,
            seed: i as u64,
            streams: vec![Stream::Weld, Stream::Current, Stream::Joints],
            ..SessionOptions::default()
        };
        let r = record_session(&opts, &cell, &materials, |_| {})?;
        paths.push((r.run_id.to_string(), r.path));
        eprint!("\rrecorded {}/{runs} synthetic runs of {minutes} min", i + 1);
    }
    eprintln!();
    let record_s = t.elapsed().as_secs_f64();
    let mcap_bytes: u64 =
        paths.iter().map(|p| std::fs::metadata(&p.1).map_or(0, |m| m.len())).sum();
    let session = SqlSession::open(&runs_dir)?;
    let lake_dir = dir.join("lake");
    let t = Instant::now();
    let exported = export(&session, &lake_dir)?;
    let export_s = t.elapsed().as_secs_f64();
    let lake = SqlSession::open(&lake_dir)?;

    // The baseline: the same per-run sums straight from the log reader, no query engine.
    let (baseline_s, baseline_rows) = best(reps, || {
        let mut rows = 0u64;
        for (_, p) in &paths {
            let reader = LogReader::open(p)?;
            let mut sum = 0.0f64;
            for b in reader.batches("/current/samples", TimeRange::ALL)? {
                let b = b?;
                let c = b
                    .column_by_name("current_a")
                    .and_then(|c| c.as_any().downcast_ref::<arrow_array::Float32Array>())
                    .context("current_a")?;
                sum += c.values().iter().map(|v| f64::from(*v)).sum::<f64>();
                rows += b.num_rows() as u64;
            }
            std::hint::black_box(sum);
        }
        Ok(rows)
    })?;
    let aggregate = "SELECT run_id, COUNT(*) AS n, AVG(current_a) AS mean_a, MAX(current_a) AS max_a \
                     FROM current_samples GROUP BY run_id";
    let (mcap_s, a) = best(reps, || Ok(session.query(aggregate)?))?;
    let (parquet_s, b) = best(reps, || Ok(lake.query(aggregate)?))?;
    if a.num_rows() != runs || b.num_rows() != runs {
        bail!("the aggregate gave {} and {} rows for {runs} runs", a.num_rows(), b.num_rows());
    }
    // A 10-second window in the middle of one run.
    let reader = LogReader::open(&paths[0].1)?;
    let info =
        reader.topics()?.into_iter().find(|t| t.topic == "/current/samples").context("topic")?;
    let mid = (info.first_ns.unwrap_or(0) + info.last_ns.unwrap_or(0)) / 2;
    let window = format!(
        "SELECT * FROM current_samples WHERE run_id = '{}' AND t_ns >= {mid} AND t_ns < {}",
        paths[0].0,
        mid + 10_000_000_000
    );
    let fresh = SqlSession::open(&runs_dir)?;
    let opened = fresh.chunks_read();
    let (window_mcap_s, w) = best(reps, || Ok(fresh.query(&window)?))?;
    let chunks_read = (fresh.chunks_read() - opened) / reps.max(1) as u64;
    let channel = reader.channel("/current/samples")?.id;
    let chunks_total = reader
        .chunk_indexes
        .iter()
        .filter(|c| c.message_index_offsets.contains_key(&channel))
        .count();
    let (window_parquet_s, w2) = best(reps, || Ok(lake.query(&window)?))?;
    if w.num_rows() != w2.num_rows() || w.num_rows() == 0 {
        bail!("the window gave {} rows from MCAP and {} from Parquet", w.num_rows(), w2.num_rows());
    }
    let figures = serde_json::json!({
        "runs": runs,
        "minutes_per_run": minutes,
        "rows_aggregated": baseline_rows,
        "mcap_bytes": mcap_bytes,
        "parquet_bytes": exported.bytes,
        "record_s": record_s,
        "export_s": export_s,
        "baseline_reader_s": baseline_s,
        "aggregate_mcap_s": mcap_s,
        "aggregate_parquet_s": parquet_s,
        "aggregate_mcap_over_parquet": mcap_s / parquet_s,
        "aggregate_mcap_over_baseline": mcap_s / baseline_s,
        "window_rows": w.num_rows(),
        "window_mcap_s": window_mcap_s,
        "window_parquet_s": window_parquet_s,
        "window_chunks_read": chunks_read,
        "window_chunks_of_run": chunks_total,
    });
    if json {
        println!("{}", serde_json::to_string_pretty(&figures)?);
    } else {
        println!(
            "{runs} synthetic runs of {minutes} min ({baseline_rows} clamp rows, MCAP {:.0} MB, Parquet {:.0} MB; recorded in {record_s:.1} s, exported in {export_s:.1} s)",
            mcap_bytes as f64 / 1e6,
            exported.bytes as f64 / 1e6
        );
        println!(
            "per-run aggregate over current_samples: MCAP {mcap_s:.3} s, Parquet {parquet_s:.3} s (MCAP/Parquet {:.2}); the bare log reader summing the same column: {baseline_s:.3} s (SQL over MCAP {:.2}x it)",
            mcap_s / parquet_s,
            mcap_s / baseline_s
        );
        println!(
            "10-second window of one run ({} rows): MCAP {:.1} ms reading {chunks_read} of the run's {chunks_total} chunks, Parquet {:.1} ms",
            w.num_rows(),
            window_mcap_s * 1e3,
            window_parquet_s * 1e3
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Removes the bench's folder however the bench ends.
struct Cleanup(PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[derive(Args, Debug)]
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
            eprintln!("wrote {} ({} runs)", out.display(), figures.len());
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
    #[arg(long)]
    json: bool,
}

pub fn view_cmd(args: ViewArgs) -> Result<ExitCode> {
    use waam_analysis::view::{Target, ViewOptions, view};
    let target = match (&args.rrd, &args.connect) {
        (_, Some(addr)) => Target::Connect(addr.clone()),
        (Some(file), None) => Target::Rrd(file.clone()),
        (None, None) => Target::Rrd(default_rrd(&args.path)?),
    };
    let opts = ViewOptions {
        joint_hz: args.joint_hz,
        ir_hz: args.ir_hz,
        profile_hz: args.profile_hz,
        max_scan_points: args.max_scan_points,
    };
    let summary = view(&args.path, &target, &opts)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(ExitCode::SUCCESS);
    }
    let d = summary.path_deviation;
    let what = if summary.kind == "plan" {
        format!("{} poses over {} layers", summary.poses, summary.layers)
    } else {
        format!(
            "{} layers, {} robot poses, {} IR frames ({} with tracker overlays), {} samples, {} events",
            summary.layers,
            summary.poses,
            summary.ir_frames,
            summary.track_overlays,
            summary.series_points,
            summary.events
        )
    };
    match &summary.rrd {
        Some(f) => println!(
            "wrote {} ({:.1} MB): {what}; {} entities. Open it with `rerun {}`",
            f.display(),
            summary.rrd_bytes as f64 / 1e6,
            summary.entities.len(),
            f.display()
        ),
        None => println!("sent to the viewer: {what}; {} entities", summary.entities.len()),
    }
    if d.points > 0 {
        let against = if summary.kind == "plan" {
            "stored tip poses vs FK of the stored joints"
        } else {
            "executed tip (FK of the recorded joints) vs the planned weld path"
        };
        println!(
            "{against}: mean {:.3} mm, max {:.3} mm over {} points",
            d.mean_mm, d.max_mm, d.points
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `<run>/artifacts/<run_id>.rrd` for a run, `<plan>.rrd` beside a plan file.
fn default_rrd(path: &std::path::Path) -> Result<PathBuf> {
    let run_dir = if path.is_dir() {
        Some(path.to_path_buf())
    } else if path.file_name().is_some_and(|n| n == "session.mcap") {
        path.parent().map(std::path::Path::to_path_buf)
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
        None => bail!("{}: no such run or plan file", path.display()),
    }
}
