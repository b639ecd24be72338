//! INFORM jobs checked the way the virtual controller runs them (`waam program check`).
//!
//! Each file is parsed ([`inform::parse`]), the jobs it calls are read from the jobs folder,
//! the whole is converted for the cell's groups ([`inform::link_with_lines`]) and run on the
//! virtual controller's interpreter on a simulated clock, with no signals wired: what it moves,
//! how long it takes, how long the arc burns, which outputs it switches. The first problem
//! (a parse error, a missing called job, a target out of reach, a group the cell lacks) is
//! reported with the file and source line; every file is checked, and the command exits 1 when
//! any has a problem.

use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::sim::controller::{Axes, ControllerEvent, Interpreter, Io};
use waam_pipeline::kin::CellKinematics;
use waam_pipeline::program::from_plan::cell_groups;
use waam_pipeline::program::inform::{self, ParsedInstruction, ParsedJob};
use waam_pipeline::program::model::Instruction;
use waam_schemas::config::CellConfig;

/// The interpreter's step (s): events are timed to it.
const STEP_S: f64 = 0.01;
/// The longest job the check runs (s of controller time).
const MAX_RUN_S: f64 = 24.0 * 3600.0;

/// What one job does.
#[derive(Debug, Serialize)]
pub struct JobReport {
    pub file: String,
    pub job: String,
    /// The jobs it calls or starts, from the jobs folder.
    pub calls: Vec<String>,
    /// The jobs it starts on parallel tasks (`NAME on SUBn`), in the order they start.
    pub parallel: Vec<String>,
    /// Tool files its positions were taught with that the cell does not have (`group tool`):
    /// their lines move the flange (an unset tool file), which a real cell may not.
    pub unknown_tools: Vec<String>,
    /// Program instructions after conversion (calls followed).
    pub instructions: usize,
    /// Motion instructions, and per group how many move it.
    pub moves: usize,
    pub group_moves: BTreeMap<String, usize>,
    pub arc_starts: usize,
    /// Controller time from start to end (s), to the step.
    pub duration_s: f64,
    /// Time with the arc asked for (s).
    pub arc_s: f64,
    /// Time in `TIMER`s (s).
    pub timer_s: f64,
    /// Outputs the job switches on at some point.
    pub outputs_on: Vec<u16>,
    /// A `WAIT` without a time limit on an input nothing drives: the job would wait there
    /// (`job:line`, input); the times above run to that line.
    pub waits_forever: Option<(String, u16)>,
}

/// A problem in `file`, the file itself the place.
fn at(file: &Path, what: impl std::fmt::Display) -> Problem {
    Problem::new(file, file, None, what)
}

/// Reads and parses one job file (`entry` the file checked).
fn read_job(entry: &Path, file: &Path) -> Result<ParsedJob, Problem> {
    let text = std::fs::read_to_string(file).map_err(|e| Problem::new(entry, file, None, e))?;
    inform::parse(&text).map_err(|e| Problem::new(entry, file, e.line(), e))
}

/// The job file `name` in `dir` (`NAME.JBI`, any case of the extension).
fn find_job(dir: &Path, name: &str) -> Option<PathBuf> {
    ["JBI", "jbi", "Jbi"].iter().map(|ext| dir.join(format!("{name}.{ext}"))).find(|p| p.is_file())
}

/// The entry job and every job it calls or starts, transitively, from `dir`, with their files.
fn with_calls(file: &Path, dir: &Path) -> Result<Vec<(ParsedJob, PathBuf)>, Problem> {
    let mut jobs = vec![(read_job(file, file)?, file.to_path_buf())];
    let mut next = 0;
    while next < jobs.len() {
        let calls: Vec<(usize, String)> = jobs[next]
            .0
            .instructions
            .iter()
            .filter_map(|l| match &l.instruction {
                ParsedInstruction::Call { job } | ParsedInstruction::Pstart { job, .. } => {
                    Some((l.line, job.clone()))
                }
                _ => None,
            })
            .collect();
        let (caller, caller_file) = (jobs[next].0.name.clone(), jobs[next].1.clone());
        for (line, name) in calls {
            if jobs.iter().any(|(j, _)| j.name == name) {
                continue;
            }
            let path = find_job(dir, &name).ok_or_else(|| {
                Problem::new(
                    file,
                    &caller_file,
                    Some(line),
                    format!(
                        "job {caller} line {line}: JOB:{name}: no {name}.JBI in {}",
                        dir.display()
                    ),
                )
            })?;
            jobs.push((read_job(file, &path)?, path));
        }
        next += 1;
    }
    Ok(jobs)
}

/// Checks one job file.
pub fn check_job(cell: &CellConfig, file: &Path, dir: Option<&Path>) -> Result<JobReport, Problem> {
    let dir = dir.map(Path::to_path_buf).unwrap_or_else(|| {
        file.parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."))
    });
    let (jobs, files): (Vec<ParsedJob>, Vec<PathBuf>) = with_calls(file, &dir)?.into_iter().unzip();
    // The file a job of the program lies in.
    let file_of =
        |job: &str| jobs.iter().position(|j| j.name == job).map_or(file, |i| files[i].as_path());
    let entry = jobs[0].name.clone();
    let groups = cell_groups(cell, true).map_err(|e| at(file, e))?;
    let (program, lines) =
        inform::link_with_lines(&jobs, &entry, &groups).map_err(|e| match e {
            inform::InformError::InJob { job, source } => {
                Problem::new(file, file_of(&job), source.line(), source)
            }
            e => Problem::new(file, file, e.line(), e),
        })?;
    // A fault of the interpreter, in the job file whose line it is.
    let fault = |it: &Interpreter, e: &dyn std::fmt::Display| match it.fault_source() {
        Some(s) => Problem::new(file, file_of(&s.job), Some(s.line), e),
        None => at(file, e),
    };
    let source = |i: usize| {
        lines
            .get(i)
            .map_or_else(|| format!("job {entry}"), |s| format!("job {} line {}", s.job, s.line))
    };
    let mut group_moves = BTreeMap::new();
    let (mut moves, mut arc_starts, mut timer_s) = (0, 0, 0.0);
    let mut parallel = Vec::new();
    // The program and the jobs it starts on parallel tasks.
    let mut todo = vec![&program];
    while let Some(p) = todo.pop() {
        for ins in &p.instructions {
            match ins {
                Instruction::Move { moves: m, .. } => {
                    moves += 1;
                    for g in m {
                        *group_moves.entry(p.groups[g.group].name.clone()).or_insert(0) += 1;
                    }
                }
                Instruction::ArcOn(_) => arc_starts += 1,
                Instruction::Wait { seconds } => timer_s += seconds,
                Instruction::StartTask { task, program: sub } => {
                    parallel.push(format!("{} on SUB{task}", sub.name));
                    todo.push(sub);
                }
                _ => {}
            }
        }
    }
    let kin = CellKinematics::from_config(cell).map_err(|e| at(file, e))?;
    let home = waam_pipeline::plan::PlanConfig::default();
    let axes = Axes {
        welder: home.welder_home_rad,
        positioner: [0.0, 0.0],
        monitor: home.monitor_home_rad,
    };
    let instructions = program.instructions.clone();
    // The tools of every line, the parallel jobs' too.
    let mut all_lines: Vec<&inform::SourceLine> = lines.iter().collect();
    let mut k = 0;
    while k < all_lines.len() {
        all_lines.extend(all_lines[k].task.iter());
        k += 1;
    }
    let unknown_tools: std::collections::BTreeSet<String> = all_lines
        .iter()
        .flat_map(|l| &l.tools)
        .filter(|(g, t)| program.groups[*g].tool_number.is_some_and(|own| own != *t))
        .map(|(g, t)| format!("{} tool {t}", program.groups[*g].name))
        .collect();
    let mut it =
        Interpreter::new(kin, program, axes).map_err(|e| at(file, e))?.with_source(lines.clone());
    let mut io = Io::default();
    let (mut t, mut arc_s, mut arc_on) = (0.0, 0.0, false);
    let mut outputs_on = Vec::new();
    let mut waits_forever = None;
    while !it.finished() {
        if t > MAX_RUN_S {
            return Err(at(
                file,
                format!("{}: still running after {MAX_RUN_S} s", source(it.line() - 1)),
            ));
        }
        let pc = it.line() - 1;
        if it.waiting()
            && let Some(Instruction::WaitInput { input, timeout_s: None, .. }) =
                instructions.get(pc)
        {
            waits_forever = Some((source(pc), *input));
            break;
        }
        let events = it.advance(STEP_S, &mut io).map_err(|e| fault(&it, &e))?;
        io.tick(STEP_S);
        if arc_on {
            arc_s += STEP_S;
        }
        t += STEP_S;
        for e in events {
            match e {
                ControllerEvent::ArcOn { .. } | ControllerEvent::ArcSet { .. } => arc_on = true,
                ControllerEvent::ArcOff => arc_on = false,
                ControllerEvent::Output { output, on: true } if !outputs_on.contains(&output) => {
                    outputs_on.push(output)
                }
                _ => {}
            }
        }
    }
    outputs_on.sort_unstable();
    Ok(JobReport {
        file: file.display().to_string(),
        job: entry,
        calls: jobs[1..].iter().map(|j| j.name.clone()).collect(),
        parallel,
        unknown_tools: unknown_tools.into_iter().collect(),
        instructions: instructions.len(),
        moves,
        group_moves,
        arc_starts,
        duration_s: t,
        arc_s,
        timer_s,
        outputs_on,
        waits_forever,
    })
}

/// A file that did not pass, and why.
#[derive(Debug, Serialize)]
pub struct Problem {
    /// The file checked.
    pub file: String,
    /// The job file the problem lies in: the file checked, or a job it calls or starts.
    pub job_file: String,
    /// The problem's 1-based line in `job_file`, when it has one.
    pub line: Option<usize>,
    pub message: String,
}

impl Problem {
    fn new(
        file: &Path,
        job_file: &Path,
        line: Option<usize>,
        what: impl std::fmt::Display,
    ) -> Self {
        Problem {
            file: file.display().to_string(),
            job_file: job_file.display().to_string(),
            line,
            message: what.to_string(),
        }
    }
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.job_file, self.message)?;
        if self.job_file != self.file {
            write!(f, " (in the jobs of {})", self.file)?;
        }
        Ok(())
    }
}

/// One line of what a job does.
impl std::fmt::Display for JobReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&summary(self))
    }
}

fn summary(r: &JobReport) -> String {
    let groups: Vec<String> = r.group_moves.iter().map(|(g, n)| format!("{g} {n}")).collect();
    let mut line = format!(
        "{}: job {}, {} instructions, {} moves ({}), {:.2} s",
        r.file,
        r.job,
        r.instructions,
        r.moves,
        groups.join(", "),
        r.duration_s
    );
    if r.arc_starts > 0 {
        line.push_str(&format!(", arc {:.2} s in {} starts", r.arc_s, r.arc_starts));
    }
    if r.timer_s > 0.0 {
        line.push_str(&format!(", timers {:.2} s", r.timer_s));
    }
    if !r.outputs_on.is_empty() {
        line.push_str(&format!(", outputs on {:?}", r.outputs_on));
    }
    if !r.calls.is_empty() {
        line.push_str(&format!(", calls {}", r.calls.join(" ")));
    }
    if !r.parallel.is_empty() {
        line.push_str(&format!(", starts {}", r.parallel.join(", ")));
    }
    if !r.unknown_tools.is_empty() {
        line.push_str(&format!(
            "; tool files not in the cell, run on the flange: {}",
            r.unknown_tools.join(", ")
        ));
    }
    if let Some((at, input)) = &r.waits_forever {
        line.push_str(&format!("; waits for IN#({input}) at {at} (nothing drives it)"));
    }
    line
}
