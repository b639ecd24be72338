//! The run catalogue: which runs live under a folder, what each one recorded (its logs and
//! their topics) and its manifest (part, material, start, duration, status, versions).
//!
//! A run is a folder holding `session.mcap` (DESIGN.md §2). Its other top-level logs
//! (`evaluate.mcap`, the virtual cell's `truth.mcap`) add the topics the session lacks
//! (`/metrology/*`, `/truth/*`); their own copies of session topics (`/run/config`) are left
//! out so a table holds each run's rows once. `replay/<stage>-<hash>.mcap` files are kept
//! apart: their topics become `replay_<table>` tables with a `replay` column naming the file.
//! A single `.mcap` file is a run of its own. Files still being written (`*.mcap.part`) are
//! skipped: `waam log recover` turns them into logs.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use waam_schemas::log::{LogReader, TimeRange, TopicInfo};
use waam_schemas::rows::{RunConfig, RunEvent, RunEventKind};

use crate::{Error, Result};

/// Where a log of a run comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    /// `session.mcap`, or a lone file.
    Session,
    /// Another top-level log of the run folder (`evaluate`, `truth`: the file stem).
    Derived(String),
    /// `replay/<stem>.mcap`.
    Replay(String),
}

/// One log of a run, opened.
#[derive(Debug)]
pub struct RunLog {
    pub source: Source,
    pub reader: Arc<LogReader>,
    /// Its topics (from the summary), with the row-time statistics pushdown uses.
    pub topics: Vec<TopicInfo>,
}

/// A run's manifest: the `runs` table's row.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Manifest {
    pub run_id: String,
    pub part: String,
    pub material: String,
    /// First and last row time over the session's topics.
    pub start_ns: Option<i64>,
    pub end_ns: Option<i64>,
    pub duration_s: Option<f64>,
    /// `complete`, `stopped` (the print ended early: operator stop, fault), `incomplete` (no
    /// stop event: the recording was cut), or `faulted` (complete, with faults).
    pub status: String,
    pub layers: u32,
    pub faults: u32,
    pub waam_version: String,
    /// Stage name = version, comma separated.
    pub stages: String,
    pub path: PathBuf,
}

/// One run: its manifest and logs (the session first).
#[derive(Debug)]
pub struct Run {
    pub manifest: Manifest,
    pub logs: Vec<RunLog>,
}

/// The runs found under a path.
#[derive(Debug, Default)]
pub struct Catalog {
    pub runs: Vec<Run>,
}

impl Catalog {
    /// Discovers the runs at `path`: a run folder, a folder of run folders, or one `.mcap`
    /// file. A log that does not open is an error naming it (`waam log recover` repairs a
    /// cut one); a folder with no runs is an error too.
    pub fn discover(path: &Path) -> Result<Catalog> {
        let meta = std::fs::metadata(path)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        let mut runs = Vec::new();
        let run_folder =
            path.parent().filter(|_| path.file_name().is_some_and(|n| n == "session.mcap"));
        if let Some(dir) = run_folder.filter(|_| meta.is_file()) {
            // A run's session.mcap stands for its run folder (evaluation, replays and all).
            let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
            runs.push(open_run(dir, run_files(dir)?)?);
        } else if meta.is_file() {
            runs.push(open_run(
                path.parent().unwrap_or(Path::new(".")),
                vec![(Source::Session, path.to_path_buf())],
            )?);
        } else if path.join("session.mcap").is_file() {
            runs.push(open_run(path, run_files(path)?)?);
        } else {
            let mut dirs: Vec<PathBuf> =
                read_dir(path)?.into_iter().filter(|p| p.join("session.mcap").is_file()).collect();
            dirs.sort();
            for d in dirs {
                let files = run_files(&d)?;
                runs.push(open_run(&d, files)?);
            }
        }
        if runs.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no runs here (a run is a folder with session.mcap, or an .mcap file)",
                path.display()
            )));
        }
        Self::of(runs)
    }

    /// Discovers the runs under an object-store prefix as [`Catalog::discover`] does in a
    /// folder: the prefix itself a run (it holds `session.mcap`), or a run per
    /// `<folder>/session.mcap` under it, each with its other `.mcap` logs and `replay/*.mcap`.
    /// Every log is read by ranged requests ([`crate::remote::RemoteObject`]).
    pub fn discover_remote(remote: &crate::remote::Remote) -> Result<Catalog> {
        let objects: BTreeMap<String, u64> = remote.objects()?.into_iter().collect();
        let dirs: Vec<&str> = objects
            .keys()
            .filter_map(|k| match k.rsplit_once('/') {
                None if k == "session.mcap" => Some(""),
                Some((d, "session.mcap")) if !d.contains('/') => Some(d),
                _ => None,
            })
            .collect();
        let mut runs = Vec::new();
        for d in dirs {
            let rel =
                |name: &str| if d.is_empty() { name.to_string() } else { format!("{d}/{name}") };
            let mut files = vec![(Source::Session, PathBuf::from(rel("session.mcap")))];
            let under = |folder: &str, k: &str| {
                let rest = if folder.is_empty() {
                    Some(k)
                } else {
                    k.strip_prefix(folder)?.strip_prefix('/')
                };
                rest.filter(|r| !r.contains('/'))?.strip_suffix(".mcap").map(str::to_string)
            };
            for k in objects.keys() {
                if let Some(stem) = under(d, k).filter(|s| s != "session") {
                    files.push((Source::Derived(stem), PathBuf::from(k)));
                }
            }
            for k in objects.keys() {
                if let Some(stem) = under(&rel("replay"), k) {
                    files.push((Source::Replay(stem), PathBuf::from(k)));
                }
            }
            let open = |p: &Path| -> Result<LogReader> {
                let key = p.to_string_lossy();
                let object = remote.object(&key, objects[key.as_ref()]);
                Ok(LogReader::open_source(PathBuf::from(remote.url_of(&key)), Box::new(object))?)
            };
            runs.push(open_run_with(&PathBuf::from(remote.url_of(d)), files, &open)?);
        }
        if runs.is_empty() {
            return Err(Error::Invalid(format!(
                "{}: no runs here (no session.mcap under it) and not a waam Parquet export (no \
                 waam-export.json)",
                remote.url
            )));
        }
        Self::of(runs)
    }

    /// The catalogue of `runs`, each run id once.
    fn of(runs: Vec<Run>) -> Result<Catalog> {
        let mut seen = BTreeSet::new();
        for r in &runs {
            if !seen.insert(r.manifest.run_id.clone()) {
                return Err(Error::Invalid(format!(
                    "{}: run id {} appears twice (a copied run folder?)",
                    r.manifest.path.display(),
                    r.manifest.run_id
                )));
            }
        }
        Ok(Catalog { runs })
    }

    /// Chunks read so far by every log of the catalogue.
    pub fn chunks_read(&self) -> u64 {
        self.runs.iter().flat_map(|r| &r.logs).map(|l| l.reader.chunks_read()).sum()
    }

    /// Every table: name -> (topic, replay or not), in name order.
    pub fn tables(&self) -> BTreeMap<String, (String, bool)> {
        let mut out = BTreeMap::new();
        for r in &self.runs {
            for log in &r.logs {
                for t in &log.topics {
                    let replay = matches!(log.source, Source::Replay(_));
                    out.insert(table_name(&t.topic, replay), (t.topic.clone(), replay));
                }
            }
        }
        out
    }
}

/// The SQL table of a topic: `/weld/state` -> `weld_state`; a replay's: `replay_weld_state`.
pub fn table_name(topic: &str, replay: bool) -> String {
    let base: String = topic
        .trim_start_matches('/')
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' })
        .collect();
    if replay { format!("replay_{base}") } else { base }
}

fn read_dir(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd =
        std::fs::read_dir(dir).map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
        out.push(e.path());
    }
    out.sort();
    Ok(out)
}

/// The logs of a run folder: session first, then the other top-level logs, then replays.
fn run_files(dir: &Path) -> Result<Vec<(Source, PathBuf)>> {
    let mut files = vec![(Source::Session, dir.join("session.mcap"))];
    let is_mcap = |p: &Path| p.is_file() && p.extension().is_some_and(|e| e == "mcap");
    for p in read_dir(dir)? {
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        if is_mcap(&p) && stem != "session" {
            files.push((Source::Derived(stem), p));
        }
    }
    let replay = dir.join("replay");
    if replay.is_dir() {
        for p in read_dir(&replay)? {
            if is_mcap(&p) {
                let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned());
                files.push((Source::Replay(stem.unwrap_or_default()), p));
            }
        }
    }
    Ok(files)
}

fn open_run(dir: &Path, files: Vec<(Source, PathBuf)>) -> Result<Run> {
    open_run_with(dir, files, &|p: &Path| Ok(LogReader::open(p)?))
}

/// [`open_run`] with each log opened by `open` (a local file, or an object's ranged reads).
fn open_run_with(
    dir: &Path,
    files: Vec<(Source, PathBuf)>,
    open: &dyn Fn(&Path) -> Result<LogReader>,
) -> Result<Run> {
    let mut logs: Vec<RunLog> = Vec::new();
    for (source, path) in files {
        let reader = Arc::new(open(&path)?);
        let mut topics = reader.topics()?;
        if let Source::Derived(_) = source {
            // Only what the session lacks: a derived log's own /run/config is not the run's.
            let session: BTreeSet<&str> = logs
                .first()
                .map(|l| l.topics.iter().map(|t| t.topic.as_str()).collect())
                .unwrap_or_default();
            topics.retain(|t| !session.contains(t.topic.as_str()));
        }
        logs.push(RunLog { source, reader, topics });
    }
    let manifest = manifest(dir, &logs[0])?;
    Ok(Run { manifest, logs })
}

fn manifest(dir: &Path, session: &RunLog) -> Result<Manifest> {
    let reader = &session.reader;
    let has = |topic: &str| session.topics.iter().any(|t| t.topic == topic);
    let config: Option<RunConfig> = if has(waam_schemas::topics::RUN_CONFIG.name) {
        reader.read_rows::<RunConfig>(TimeRange::ALL)?.into_iter().next()
    } else {
        None
    };
    let events: Vec<RunEvent> = if has(waam_schemas::topics::RUN_EVENT.name) {
        reader.read_rows(TimeRange::ALL)?
    } else {
        Vec::new()
    };
    let file_stem = reader.path().file_stem().map(|s| s.to_string_lossy().into_owned());
    let run_id = match &config {
        Some(c) if !c.run_id.is_empty() => c.run_id.clone(),
        _ if reader.path().file_name().is_some_and(|n| n == "session.mcap") => {
            dir.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
        }
        _ => file_stem.unwrap_or_default(),
    };
    let faults = events.iter().filter(|e| e.kind == RunEventKind::Fault).count() as u32;
    let layers = events.iter().filter(|e| e.kind == RunEventKind::LayerEnd).count() as u32;
    let stop = events.iter().rfind(|e| e.kind == RunEventKind::Stop);
    // The run's span: its start and stop events; lacking them, the recorded rows (plan rows
    // carry no time of their own, t_ns 0, and do not count).
    let start_ns = events
        .iter()
        .find(|e| e.kind == RunEventKind::Start)
        .map(|e| e.t_ns)
        .or(config.as_ref().map(|c| c.t_ns).filter(|t| *t > 0))
        .or_else(|| session.topics.iter().filter_map(|t| t.first_ns).filter(|t| *t > 0).min());
    let end_ns =
        stop.map(|e| e.t_ns).or_else(|| session.topics.iter().filter_map(|t| t.last_ns).max());
    let status = match stop {
        None => "incomplete",
        Some(s) if s.message.contains("stopped") => "stopped",
        Some(_) if faults > 0 => "faulted",
        Some(_) => "complete",
    };
    Ok(Manifest {
        run_id,
        part: config.as_ref().map(|c| c.part.clone()).unwrap_or_default(),
        material: config.as_ref().map(|c| c.material.clone()).unwrap_or_default(),
        start_ns,
        end_ns,
        duration_s: start_ns.zip(end_ns).map(|(a, b)| (b - a) as f64 * 1e-9),
        status: status.into(),
        layers,
        faults,
        waam_version: config.as_ref().map(|c| c.waam_version.clone()).unwrap_or_default(),
        stages: config
            .as_ref()
            .map(|c| {
                c.stages
                    .iter()
                    .map(|s| format!("{}={}", s.name, s.version))
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .unwrap_or_default(),
        path: reader.path().to_path_buf(),
    })
}
