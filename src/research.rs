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
    let bar = crate::progress_bar(Some(2 * folders.len() as u64));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} importing [{bar:30}] {msg} {elapsed}")
            .expect("valid progress template")
            .progress_chars("=> "),
    );
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    let recordings = folders
        .iter()
        .map(|f| {
            bar.set_message(format!("reading {}", f.display()));
            let r = import::read_folder(f, &cell, args.partial);
            bar.inc(1);
            r
        })
        .collect::<waam_pipeline::Result<Vec<_>>>();
    let recordings = recordings.inspect_err(|_| bar.finish_and_clear())?;
    let t = std::time::Instant::now();
    let mut reports = vec![];
    for rec in &recordings {
        bar.set_message("writing runs");
        let r = import::import_folder(rec, &args.out, &cell, &materials);
        bar.inc(1);
        reports.push(r.inspect_err(|_| bar.finish_and_clear())?);
    }
    bar.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            println!("{r}");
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
    let log = waam_pipeline::evaluate::session_of(&args.run);
    if !log.is_file() {
        bail!("{}: no session.mcap here", args.run.display());
    }
    let report = export::export_run(&log, &args.folder)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{report}\nexported {} to {}", log.display(), report.folder.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// `waam bench import`: imports of `folder` against plain reads of its files.
pub fn bench_import_cmd(folder: &std::path::Path, reps: usize, json: bool) -> Result<ExitCode> {
    let scratch = std::env::temp_dir().join(format!("waam-bench-import-{}", std::process::id()));
    let r = waam_pipeline::bench::bench_import(folder, &scratch, reps, &crate::stages::monotonic_s);
    crate::stages::show(&r?, json)
}
