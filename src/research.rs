//! `waam import research` and `waam export research`: the research tools' recording
//! formats in and out (the logic is `waam_pipeline::research`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::{Args, Subcommand};
use waam_pipeline::research::{export, import};
use waam_schemas::config::MaterialTable;

#[derive(Subcommand, Debug)]
pub enum ImportCommand {
    /// The lab's own recordings (CSV, WAV, PCD; `data/research/README.md`) into runs: one run
    /// per recording folder, every stream aligned to one clock where the data allows.
    ///
    /// Example: waam import research ../shared/data/research/recordings --out runs
    Research(ImportResearchArgs),
}

#[derive(Args, Debug)]
pub struct ImportResearchArgs {
    /// A recording folder, or a folder of recording folders.
    folder: PathBuf,
    /// The folder of runs to import into.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// The cell configuration (pulses per degree of raw pulse recordings; recorded with the
    /// run). Default: the reference cell.
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Import the files that can be read when some cannot (each named as a fault in the
    /// run); without it, an unreadable file stops the import and nothing is written.
    #[arg(long)]
    partial: bool,
    #[arg(long)]
    json: bool,
}

pub fn import_cmd(cmd: ImportCommand) -> Result<ExitCode> {
    let ImportCommand::Research(args) = cmd;
    let cell = crate::stages::load_cell(args.cell.as_deref())?;
    let materials = MaterialTable::reference();
    let folders = import::recording_folders(&args.folder)?;
    // Read every folder first: without --partial, one bad file means no run is written.
    let recordings = folders
        .iter()
        .map(|f| import::read_folder(f, &cell, args.partial))
        .collect::<waam_pipeline::Result<Vec<_>>>()?;
    let t = std::time::Instant::now();
    let mut reports = vec![];
    for rec in &recordings {
        reports.push(import::import_folder(rec, &args.out, &cell, &materials)?);
    }
    let secs = t.elapsed().as_secs_f64();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            if r.already_imported {
                println!(
                    "{}: already imported as {} (skipped)",
                    r.folder.display(),
                    r.path.display()
                );
                continue;
            }
            println!("{} -> {}", r.folder.display(), r.path.display());
            for s in &r.streams {
                let file = s.file.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
                let error = match s.error_ns {
                    Some(e) => format!("±{:.1} ms", e as f64 * 1e-6),
                    None => "NOT ALIGNED".into(),
                };
                println!(
                    "  {file:<22} {:>7} rows  {:>8.3} s  {error:<12} {}",
                    s.rows,
                    (s.last_ns - s.first_ns) as f64 * 1e-9,
                    s.method
                );
            }
            if r.scan_points > 0 {
                println!("  scan: {} points", r.scan_points);
            }
            for (p, e) in &r.failed {
                println!("  NOT IMPORTED {}: {e}", p.display());
            }
            for w in &r.warnings {
                println!("  WARNING {w}");
            }
            for (p, why) in &r.ignored {
                println!("  ignored {}: {why}", p.display());
            }
        }
        let rows: u64 = reports.iter().map(|r| r.rows).sum();
        println!("{} run(s), {rows} rows in {secs:.2} s", reports.len());
        if let Some(r) = reports.first() {
            println!("next: waam log info {}", r.path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `waam export research <run> <folder>`.
#[derive(Args, Debug)]
pub struct ExportResearchArgs {
    /// A run folder or its session.mcap.
    run: PathBuf,
    /// The folder to write (must not exist).
    folder: PathBuf,
    #[arg(long)]
    json: bool,
}

pub fn export_cmd(args: ExportResearchArgs) -> Result<ExitCode> {
    let log = if args.run.is_dir() { args.run.join("session.mcap") } else { args.run.clone() };
    if !log.is_file() {
        bail!("{}: no session.mcap here", args.run.display());
    }
    let report = export::export_run(&log, &args.folder)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        for (f, n) in &report.files {
            println!("  {f:<22} {n:>8} rows");
        }
        println!("exported {} to {}", log.display(), report.folder.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// `waam bench import`: the best of `reps` imports of `folder` (read, align, write a run
/// into a scratch folder), against the best of `reps` plain reads of the same files that
/// count their lines (the floor any reader pays).
pub fn bench_import_cmd(folder: &std::path::Path, reps: usize, json: bool) -> Result<ExitCode> {
    let cell = waam_schemas::config::CellConfig::reference();
    let materials = MaterialTable::reference();
    let folders = import::recording_folders(folder)?;
    let files: Vec<PathBuf> = folders
        .iter()
        .flat_map(|f| std::fs::read_dir(f).into_iter().flatten().flatten().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    let reps = reps.max(1);
    let mut baseline = f64::INFINITY;
    let mut bytes = 0usize;
    for _ in 0..reps {
        let t = std::time::Instant::now();
        let mut lines = 0usize;
        bytes = 0;
        for f in &files {
            let b = std::fs::read(f)?;
            lines += b.iter().filter(|&&c| c == b'\n').count();
            bytes += b.len();
        }
        std::hint::black_box(lines);
        baseline = baseline.min(t.elapsed().as_secs_f64());
    }
    let mut best = f64::INFINITY;
    let mut rows = 0u64;
    for _ in 0..reps {
        let scratch =
            std::env::temp_dir().join(format!("waam-bench-import-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&scratch);
        let t = std::time::Instant::now();
        rows = 0;
        for f in &folders {
            let rec = import::read_folder(f, &cell, false)?;
            rows += import::import_folder(&rec, &scratch, &cell, &materials)?.rows;
        }
        best = best.min(t.elapsed().as_secs_f64());
        let _ = std::fs::remove_dir_all(&scratch);
    }
    let v = serde_json::json!({
        "folders": folders.len(),
        "files": files.len(),
        "bytes": bytes,
        "rows": rows,
        "import_s": best,
        "rows_per_s": rows as f64 / best,
        "baseline_read_s": baseline,
        "x_baseline": best / baseline,
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
    });
    if json {
        println!("{v}");
    } else {
        println!(
            "{} folder(s), {} files, {:.1} MB, {rows} rows: imported in {best:.3} s ({:.0} rows/s), {:.1}x a plain read of the bytes ({baseline:.4} s); {} build",
            folders.len(),
            files.len(),
            bytes as f64 / 1e6,
            rows as f64 / best,
            best / baseline,
            v["profile"].as_str().unwrap_or_default()
        );
    }
    Ok(ExitCode::SUCCESS)
}
