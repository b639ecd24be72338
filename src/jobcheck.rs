//! `waam program check`: the checks of [`waam_ingest::jobcheck`], a line per job (or one
//! JSON object); exit 1 when any file has a problem.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use serde::Serialize;
use waam_ingest::jobcheck::{JobReport, Problem, check_job};
use waam_schemas::config::CellConfig;

pub fn check_cmd(
    cell: &CellConfig,
    files: &[PathBuf],
    dir: Option<&Path>,
    json: bool,
) -> Result<ExitCode> {
    let mut reports = Vec::new();
    let mut problems = Vec::new();
    for f in files {
        let r = match check_job(cell, f, dir) {
            Ok(r) => r,
            Err(p) => {
                eprintln!("waam program check: {p}");
                problems.push(p);
                continue;
            }
        };
        if !json {
            println!("{r}");
        }
        reports.push(r);
    }
    if json {
        println!("{}", serde_json::to_string(&Checked { jobs: &reports, problems: &problems })?);
    }
    Ok(if problems.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// `--json`: every job that passed, and every problem.
#[derive(Serialize)]
struct Checked<'a> {
    jobs: &'a [JobReport],
    problems: &'a [Problem],
}
