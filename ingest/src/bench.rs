//! The measurements behind `waam bench print`, `replay`, `evaluate` and `track`: each prints
//! a part on the virtual cell and measures what it runs on that print, against a baseline in
//! the same process where there is one (the figures are ratios, since the machines are shared
//! and noisy). Each returns a report the command line prints as text ([`fmt::Display`]) or
//! JSON (its fields).
//!
//! Reading the clock is this module's job (the pure crates never do); processes and memory
//! are read from Linux's `/proc` (elsewhere those figures are `None`).

use std::fmt;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use waam_pipeline::evaluate::{EvaluateConfig, EvaluationRecord, evaluate_run, input_from_run};
use waam_pipeline::kin::Iso;
use waam_pipeline::metrology::{IcpConfig, Surface, register, sample_mesh};
use waam_pipeline::parts::Part;
use waam_pipeline::track::{TorchTemplate, TrackConfig, Tracker};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::{IrFrame, RunEvent, RunEventKind};

use crate::print::{CellTarget, PrintOptions, PrintReport, cpu_seconds_by_thread, print};
use crate::virtual_cell::use_free_ports;
use crate::{Error, Result};

/// A scratch folder under the system's temporary one, named for the bench and this process.
fn scratch(name: &str) -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("waam-bench-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io { path: dir.clone(), source })?;
    Ok(dir)
}

/// A `kB` field of a `/proc/<pid>/status` file in MB (Linux), e.g. `VmRSS:`.
fn status_mb(path: &str, field: &str) -> Option<f64> {
    let status = std::fs::read_to_string(path).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kb: f64 = line[field.len()..].trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb / 1024.0)
}

/// A `kB` field of this process's `/proc/self/status` in MB.
fn own_status_mb(field: &str) -> Option<f64> {
    status_mb("/proc/self/status", field)
}

/// The cup stretched in height for about `hours` of printing, as an STL file in `dir`: the
/// whole cup (32 layers) takes 576 s of cell time; stretched 7 times it took 3,710 s in 215
/// layers.
pub fn tall_cup(dir: &Path, hours: f64) -> Result<PathBuf> {
    if !(hours > 0.0 && hours <= 24.0) {
        return Err(Error::Invalid(format!(
            "--hours {hours}: give a duration above 0 and at most 24 hours"
        )));
    }
    let mut mesh = Part::Cup.mesh();
    let stretch = 7.0 * hours;
    for v in &mut mesh.vertices {
        v.z *= stretch;
    }
    let path = dir.join(format!("cup-x{stretch:.2}.stl"));
    mesh.write(&path, waam_pipeline::mesh::Format::StlBinary)?;
    Ok(path)
}

/// `waam sim` (the binary `exe`) in a child process serving a reference cell on free
/// loopback ports at `speed`, its cell.toml and truth log in `dir`; the cell it serves, once
/// it says it does.
fn spawn_sim(exe: &Path, dir: &Path, speed: f64) -> Result<(CellConfig, Child)> {
    let mut cell = CellConfig::reference();
    cell.cell.clock_speed = speed;
    use_free_ports(&mut cell).map_err(|source| Error::Io { path: "127.0.0.1".into(), source })?;
    let toml = dir.join("cell.toml");
    std::fs::write(&toml, cell.to_toml_string())
        .map_err(|source| Error::Io { path: toml.clone(), source })?;
    let mut child = Command::new(exe)
        .arg("sim")
        .arg("--cell")
        .arg(&toml)
        .arg("--truth")
        .arg(dir.join("truth.mcap"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|source| Error::Io { path: exe.to_path_buf(), source })?;
    let Some(out) = child.stdout.take() else {
        let _ = child.kill();
        return Err(Error::Invalid("waam sim: no output to read".into()));
    };
    let mut lines = std::io::BufReader::new(out).lines();
    match lines.next() {
        Some(Ok(l)) if l.contains("serving") => {}
        other => {
            let _ = child.kill();
            let _ = child.wait();
            return Err(Error::Invalid(format!("waam sim did not start: {other:?}")));
        }
    }
    // Its events are read and dropped, so it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    Ok((cell, child))
}

/// Runs `exe` with `args` and polls its peak resident memory (`VmHWM`) until it ends: its
/// output, peak MB and wall seconds.
fn child_peak(exe: &Path, args: &[&std::ffi::OsStr]) -> Result<(Output, Option<f64>, f64)> {
    let t0 = Instant::now();
    let child = Command::new(exe)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| Error::Io { path: exe.to_path_buf(), source })?;
    let status = format!("/proc/{}/status", child.id());
    let done = Arc::new(AtomicBool::new(false));
    let poll = {
        let done = done.clone();
        std::thread::spawn(move || {
            let mut peak = None;
            while !done.load(Ordering::Relaxed) {
                peak = status_mb(&status, "VmHWM:").or(peak);
                std::thread::sleep(Duration::from_millis(20));
            }
            peak
        })
    };
    let out = child.wait_with_output().map_err(|source| Error::Io { path: exe.into(), source })?;
    done.store(true, Ordering::Relaxed);
    let peak = poll.join().unwrap_or(None);
    Ok((out, peak, t0.elapsed().as_secs_f64()))
}

/// A virtual print of `layers` layers of `part` into `dir` (every sensor, IR as `ir` says),
/// which must end whole.
fn print_run(
    dir: &Path,
    part: &str,
    layers: Option<usize>,
    speed: f64,
    ir: bool,
) -> Result<PrintReport> {
    let opts = PrintOptions {
        part: part.into(),
        runs_dir: dir.join("runs"),
        max_layers: layers,
        speed: Some(speed),
        ir,
        ..Default::default()
    };
    let r = print(&opts, &CellConfig::reference(), &MaterialTable::reference(), &mut |_| {})?;
    if let Some(why) = &r.interrupted {
        return Err(Error::Invalid(format!("the virtual print of {part} stopped: {why}")));
    }
    Ok(r)
}

fn mb_text(m: Option<f64>) -> String {
    m.map_or("?".to_string(), |m| format!("{m:.0} MB"))
}

// ---------------------------------------------------------------------------------------------
// waam bench print
// ---------------------------------------------------------------------------------------------

/// What `waam bench print` prints.
#[derive(Debug, Clone)]
pub struct PrintBenchOptions {
    /// A test part (ignored with `hours`).
    pub part: String,
    pub layers: usize,
    /// Print the cup stretched for about this long instead ([`tall_cup`]).
    pub hours: Option<f64>,
    pub speed: f64,
    /// The cell in a `waam sim` child process (run from `exe`) instead of in this one.
    pub sim_process: bool,
    /// The `waam` binary, for `waam sim`.
    pub exe: PathBuf,
}

/// The CPU one thread used.
#[derive(Debug, Clone, Serialize)]
pub struct ThreadCpu {
    pub thread: String,
    pub cpu_s: f64,
}

/// A virtual print's speed, log rate, CPU and memory.
#[derive(Debug, Clone, Serialize)]
pub struct PrintBench {
    pub part: String,
    pub hours: Option<f64>,
    pub layers: usize,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    /// Slicing and planning before the cell's clock starts.
    pub setup_wall_s: f64,
    /// From the cell's clock starting to the log closed.
    pub print_wall_s: f64,
    pub x_real_time: f64,
    pub speed: f64,
    pub cell_max_lag_s: Option<f64>,
    pub cell_kept_up: Option<bool>,
    pub stream_rows_dropped: Option<u64>,
    pub interrupted: Option<String>,
    pub bytes: u64,
    pub mb_per_s_wall: f64,
    pub mb_per_s_sim: f64,
    pub recorder_cpu_s: Option<f64>,
    pub process_cpu_s: Option<f64>,
    pub recorder_cpu_share: Option<f64>,
    /// Resident memory after the first simulated minute (everything allocated) and at the end.
    pub rss_mb_after_1_min: Option<f64>,
    pub rss_mb_end: Option<f64>,
    pub peak_rss_mb: Option<f64>,
    pub sim_process: bool,
    pub sim_peak_rss_mb: Option<f64>,
    /// CPU by thread as of the last layer (threads that ended before are not in it).
    pub cpu_s_by_thread: Vec<ThreadCpu>,
}

/// `waam bench print`: one virtual print, every sensor on, with its resident memory followed
/// through the run (does the recorder grow with the run's length?).
pub fn print_bench(o: &PrintBenchOptions) -> Result<PrintBench> {
    let dir = scratch("print")?;
    let (part, max_layers) = match o.hours {
        Some(h) => (tall_cup(&dir, h)?.display().to_string(), None),
        None => (o.part.clone(), Some(o.layers)),
    };
    let mut cell = CellConfig::reference();
    let mut opts = PrintOptions {
        part: part.clone(),
        runs_dir: dir.join("runs"),
        max_layers,
        speed: Some(o.speed),
        ..Default::default()
    };
    let mut sim = None;
    if o.sim_process {
        let (c, child) = spawn_sim(&o.exe, &dir, o.speed)?;
        (cell, sim) = (c, Some(child));
        opts.target = CellTarget::External;
    }
    let sim_pid = sim.as_ref().map(Child::id);
    let (mut rss, mut sim_peak_mb): (Vec<(f64, f64)>, Option<f64>) = (Vec::new(), None);
    let mut threads = Vec::new();
    let result = print(&opts, &cell, &MaterialTable::reference(), &mut |p| {
        if let Some(mb) = own_status_mb("VmRSS:") {
            rss.push((p.sim_time_s, mb));
        }
        threads = cpu_seconds_by_thread();
        if let Some(pid) = sim_pid {
            sim_peak_mb = status_mb(&format!("/proc/{pid}/status"), "VmHWM:").or(sim_peak_mb);
        }
    });
    let peak_rss_mb = own_status_mb("VmHWM:");
    if let Some(mut child) = sim {
        let _ = child.kill();
        let _ = child.wait();
    }
    let _ = std::fs::remove_dir_all(&dir);
    let r = result?;
    let print_wall_s = (r.wall_time_s - r.setup_wall_s).max(1e-9);
    let mb = r.log.bytes as f64 / 1e6;
    Ok(PrintBench {
        part,
        hours: o.hours,
        layers: r.layers,
        sim_time_s: r.sim_time_s,
        wall_time_s: r.wall_time_s,
        setup_wall_s: r.setup_wall_s,
        print_wall_s,
        x_real_time: r.sim_time_s / print_wall_s,
        speed: o.speed,
        cell_max_lag_s: r.cell.as_ref().map(|c| c.max_lag_s),
        cell_kept_up: r.cell.as_ref().map(crate::virtual_cell::CellReport::kept_up),
        stream_rows_dropped: r.cell.as_ref().map(|c| c.stream_dropped),
        interrupted: r.interrupted.clone(),
        bytes: r.log.bytes,
        mb_per_s_wall: mb / print_wall_s,
        mb_per_s_sim: mb / r.sim_time_s,
        recorder_cpu_s: r.recorder_cpu_s,
        process_cpu_s: r.process_cpu_s,
        recorder_cpu_share: r.recorder_cpu_s.zip(r.process_cpu_s).map(|(w, p)| w / p),
        rss_mb_after_1_min: rss.iter().find(|(t, _)| *t >= 60.0).map(|r| r.1),
        rss_mb_end: rss.last().map(|r| r.1),
        peak_rss_mb,
        sim_process: o.sim_process,
        sim_peak_rss_mb: sim_peak_mb,
        cpu_s_by_thread: threads
            .into_iter()
            .map(|(thread, cpu_s)| ThreadCpu { thread, cpu_s })
            .collect(),
    })
}

impl fmt::Display for PrintBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let speed = self.speed;
        writeln!(
            f,
            "virtual print of {} {} layers, every sensor on (IR 30 FPS, audio 44.1 kHz, joints 250 Hz, weld 100 Hz, clamp 1 kHz, mocap 240 Hz): {:.1} s simulated in {:.2} s = {:.1}x real time (after {:.1} s of setup)",
            self.layers,
            self.part,
            self.sim_time_s,
            self.print_wall_s,
            self.x_real_time,
            self.setup_wall_s
        )?;
        match (self.cell_kept_up, self.cell_max_lag_s) {
            (Some(true), _) => writeln!(f, "the virtual cell kept its clock at {speed}x")?,
            (Some(false), Some(lag)) => writeln!(
                f,
                "the virtual cell fell up to {lag:.1} s of cell time behind its clock at {speed}x: the figure above is the print's, slowed to what the cell could do"
            )?,
            _ => {}
        }
        writeln!(
            f,
            "log {:.1} MB ({:.1} MB/s of wall time, {:.1} MB/s of cell time); recorder thread {} of the process's CPU",
            self.bytes as f64 / 1e6,
            self.mb_per_s_wall,
            self.mb_per_s_sim,
            self.recorder_cpu_share
                .map_or("(unknown on this OS)".to_string(), |s| format!("{:.1}%", 100.0 * s))
        )?;
        write!(
            f,
            "resident memory {} {} after 1 simulated minute, {} at the end, peak {}",
            if self.sim_process {
                "of the recorder's process"
            } else {
                "of the process (cell and recorder)"
            },
            mb_text(self.rss_mb_after_1_min),
            mb_text(self.rss_mb_end),
            mb_text(self.peak_rss_mb)
        )?;
        if self.sim_process {
            write!(f, "\nthe cell's process (waam sim): peak {}", mb_text(self.sim_peak_rss_mb))?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// waam bench replay
// ---------------------------------------------------------------------------------------------

/// One print of `waam bench replay` and its replay.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayRun {
    pub layers: usize,
    pub sim_time_s: f64,
    pub log_mb: f64,
    pub track_frames: u64,
    pub replay_peak_rss_mb: Option<f64>,
    pub replay_wall_s: f64,
    pub x_real_time: f64,
    pub verdict: serde_json::Value,
}

/// Replay's memory against the run's length.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayBench {
    pub part: String,
    pub speed: f64,
    pub runs: Vec<ReplayRun>,
    pub log_ratio_longest_to_shortest: Option<f64>,
    pub peak_rss_ratio_longest_to_shortest: Option<f64>,
}

/// `waam bench replay`: a print of each length in `layers`, the tracker replayed on each by
/// `exe replay <run> --stage track --json` in a child process; peak memory against the log's
/// size and the run's length.
pub fn replay_bench(exe: &Path, part: &str, layers: &[usize], speed: f64) -> Result<ReplayBench> {
    let dir = scratch("replay")?;
    let mut runs = Vec::new();
    for &n in layers {
        let run_dir = dir.join(format!("{n}"));
        let r = print_run(&run_dir, part, Some(n), speed, true)?;
        let args: [&std::ffi::OsStr; 5] = [
            "replay".as_ref(),
            r.path.as_os_str(),
            "--stage".as_ref(),
            "track".as_ref(),
            "--json".as_ref(),
        ];
        let (out, peak_mb, wall_s) = child_peak(exe, &args)?;
        let report: serde_json::Value =
            serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
        if report.is_null() {
            return Err(Error::Invalid(format!(
                "the replay of {} failed: {}",
                r.path.display(),
                String::from_utf8_lossy(&out.stderr)
            )));
        }
        runs.push(ReplayRun {
            layers: r.layers,
            sim_time_s: r.sim_time_s,
            log_mb: r.log.bytes as f64 / 1e6,
            track_frames: report["topics"][0]["recorded_rows"].as_u64().unwrap_or(0),
            replay_peak_rss_mb: peak_mb,
            replay_wall_s: wall_s,
            x_real_time: r.sim_time_s / wall_s.max(1e-9),
            verdict: report["verdict"].clone(),
        });
        let _ = std::fs::remove_dir_all(&run_dir);
    }
    let _ = std::fs::remove_dir_all(&dir);
    let ratio = |k: fn(&ReplayRun) -> Option<f64>| {
        let (a, b) = (k(runs.first()?)?, k(runs.last()?)?);
        Some(b / a.max(1e-9))
    };
    Ok(ReplayBench {
        part: part.to_string(),
        speed,
        log_ratio_longest_to_shortest: ratio(|r| Some(r.log_mb)),
        peak_rss_ratio_longest_to_shortest: ratio(|r| r.replay_peak_rss_mb),
        runs,
    })
}

impl fmt::Display for ReplayBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "replay of the tracker on virtual prints of {} (each replay in its own process):",
            self.part
        )?;
        writeln!(
            f,
            "| layers | cell s | log MB | IR frames tracked | replay peak RSS MB | replay s | x real time | verdict |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|---|---|")?;
        for r in &self.runs {
            writeln!(
                f,
                "| {} | {:.0} | {:.0} | {} | {:.0} | {:.1} | {:.1} | {} |",
                r.layers,
                r.sim_time_s,
                r.log_mb,
                r.track_frames,
                r.replay_peak_rss_mb.unwrap_or(f64::NAN),
                r.replay_wall_s,
                r.x_real_time,
                r.verdict.as_str().unwrap_or("?"),
            )?;
        }
        write!(
            f,
            "longest/shortest: log {:.2}x, replay peak memory {:.2}x",
            self.log_ratio_longest_to_shortest.unwrap_or(f64::NAN),
            self.peak_rss_ratio_longest_to_shortest.unwrap_or(f64::NAN)
        )
    }
}

// ---------------------------------------------------------------------------------------------
// waam bench evaluate
// ---------------------------------------------------------------------------------------------

/// The evaluation of a printed part against reading its inputs.
#[derive(Debug, Clone, Serialize)]
pub struct EvaluateBench {
    pub part: String,
    pub layers: usize,
    pub reps: usize,
    pub scan_points: u64,
    /// Reading the scan and the CAD (the fastest of `reps`).
    pub read_scan_s: f64,
    /// The whole evaluation, reading included (the fastest of `reps`).
    pub evaluate_s: f64,
    pub ratio_to_reading: f64,
    pub fitness: f64,
    pub iterations: u32,
    pub problem: Option<String>,
}

/// `waam bench evaluate`: a virtual print of `part` (its scan included), then its evaluation
/// `reps` times against reading its scan and CAD as often.
pub fn evaluate_bench(
    part: &str,
    layers: Option<usize>,
    speed: f64,
    reps: usize,
) -> Result<EvaluateBench> {
    let dir = scratch("evaluate")?;
    let r = print_run(&dir, part, layers, speed, false)?;
    let record = EvaluationRecord { part: None, config: EvaluateConfig::default() };
    let out = dir.join("evaluate.mcap");
    let (mut read_s, mut eval_s) = (f64::INFINITY, f64::INFINITY);
    let mut summary = None;
    let reps = reps.max(1);
    for _ in 0..reps {
        let t = Instant::now();
        let input = input_from_run(&r.path, None)?;
        read_s = read_s.min(t.elapsed().as_secs_f64());
        std::hint::black_box(&input);
        // Each repetition writes its evaluation anew (an evaluation never overwrites one).
        let _ = std::fs::remove_file(&out);
        let t = Instant::now();
        summary = Some(evaluate_run(&r.path, &record, &out)?.0);
        eval_s = eval_s.min(t.elapsed().as_secs_f64());
    }
    let _ = std::fs::remove_dir_all(&dir);
    let s = summary.ok_or_else(|| Error::Invalid("no evaluation ran".into()))?;
    Ok(EvaluateBench {
        part: part.to_string(),
        layers: r.layers,
        reps,
        scan_points: s.scan_points,
        read_scan_s: read_s,
        evaluate_s: eval_s,
        ratio_to_reading: eval_s / read_s.max(1e-9),
        fitness: s.fitness,
        iterations: s.iterations,
        problem: s.problem,
    })
}

impl fmt::Display for EvaluateBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "evaluate of {} ({} layers, {} scan points): {:.2} s (fastest of {}), reading its scan and CAD {:.3} s: {:.1}x; fitness {:.3}, {} ICP iterations",
            self.part,
            self.layers,
            self.scan_points,
            self.evaluate_s,
            self.reps,
            self.read_scan_s,
            self.ratio_to_reading,
            self.fitness,
            self.iterations
        )
    }
}

// ---------------------------------------------------------------------------------------------
// waam bench track
// ---------------------------------------------------------------------------------------------

/// The tracker's frame rate against a read-only pass over the same pixels, and ICP against
/// building its k-d tree.
#[derive(Debug, Clone, Serialize)]
pub struct TrackBench {
    pub frames: usize,
    pub tracker_frames_per_s: f64,
    pub tracker_x_camera_rate: f64,
    pub camera_rate_hz: f64,
    pub read_only_frames_per_s: f64,
    pub tracker_over_read_only: f64,
    pub icp_scan_points: usize,
    pub icp_seconds: f64,
    pub icp_iterations: usize,
    pub icp_fitness: f64,
    pub icp_over_cad_index_build: f64,
    pub cad_index_seconds: f64,
    /// Sums of what was read and found, so that nothing is optimised away.
    pub checksum: u64,
    pub torch_found_frames: usize,
    pub arc_on_frames: usize,
}

/// `waam bench track`: the tracker on the IR frames of a one-layer virtual print of the cup
/// (`reps` times, the fastest kept), and the evaluator's ICP on a 100k-point blade scan.
pub fn track_bench(reps: usize) -> Result<TrackBench> {
    let dir = scratch("track")?;
    let cell = CellConfig::reference();
    let opts = PrintOptions {
        part: "cup".into(),
        runs_dir: dir.clone(),
        max_layers: Some(1),
        scan: false,
        ..Default::default()
    };
    let result = print(&opts, &cell, &MaterialTable::reference(), &mut |_| {});
    let rows = result.as_ref().map_err(|_| ()).and_then(|r| {
        let reader = LogReader::open(&r.path).map_err(|_| ())?;
        let frames: Vec<IrFrame> = reader.read_rows(TimeRange::ALL).map_err(|_| ())?;
        let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL).map_err(|_| ())?;
        Ok((frames, events))
    });
    let _ = std::fs::remove_dir_all(&dir);
    result?;
    let (frames, events) =
        rows.map_err(|()| Error::Invalid("the bench print's log could not be read".into()))?;
    // The arc's state at each frame, from the recorded arc events (as the live tracker has it).
    let arcs: Vec<bool> = frames
        .iter()
        .map(|f| {
            events
                .iter()
                .rfind(|e| {
                    e.t_ns <= f.t_ns && matches!(e.kind, RunEventKind::ArcOn | RunEventKind::ArcOff)
                })
                .is_some_and(|e| e.kind == RunEventKind::ArcOn)
        })
        .collect();
    let cfg = TrackConfig::default();
    // The template from the frame with the hottest pixel (the arc burning).
    let reference = frames
        .iter()
        .max_by_key(|f| f.counts.iter().max().copied().unwrap_or(0))
        .ok_or_else(|| Error::Invalid("the bench print recorded no IR frames".into()))?;
    let template = TorchTemplate::from_frame(reference, &cfg)?;
    let (mut best_track, mut best_read) = (f64::INFINITY, f64::INFINITY);
    let (mut checksum, mut found_last) = (0u64, 0usize);
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        for f in &frames {
            checksum = checksum.wrapping_add(f.counts.iter().map(|c| u64::from(*c)).sum::<u64>());
        }
        best_read = best_read.min(t.elapsed().as_secs_f64());
        let mut tracker =
            Tracker::new(cfg.clone(), cell.devices.ir_camera.clone(), template.clone());
        let t = Instant::now();
        let mut found = 0usize;
        for (f, arc) in frames.iter().zip(&arcs) {
            found += usize::from(tracker.frame(f, 0, *arc).torch_found);
        }
        best_track = best_track.min(t.elapsed().as_secs_f64());
        checksum = checksum.wrapping_add(found as u64);
        found_last = found;
    }
    let n = frames.len() as f64;
    let fps = n / best_track;
    // The evaluator: a 100k-point blade scan moved by 3 mm (along the diagonal) and 5 degrees
    // (about x), against its CAD.
    let mesh = Part::Blade.mesh();
    let cad = sample_mesh(&mesh, 100_000, 1);
    let d = 3.0 / 3f64.sqrt();
    let moved = sample_mesh(&mesh, 100_000, 2).transformed(&Iso::from_parts(
        nalgebra::Translation3::new(d, d, d),
        nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Vector3::x_axis(), 5f64.to_radians()),
    ));
    let t = Instant::now();
    let surface = Surface::new(cad)?;
    let index_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let reg = register(&moved, &surface, &IcpConfig::default())?;
    let icp_s = t.elapsed().as_secs_f64();
    let rate = cell.devices.ir_camera.rate_hz;
    Ok(TrackBench {
        frames: frames.len(),
        tracker_frames_per_s: fps,
        tracker_x_camera_rate: fps / rate,
        camera_rate_hz: rate,
        read_only_frames_per_s: n / best_read,
        tracker_over_read_only: best_track / best_read,
        icp_scan_points: 100_000,
        icp_seconds: icp_s,
        icp_iterations: reg.iterations,
        icp_fitness: reg.fitness,
        icp_over_cad_index_build: icp_s / index_s,
        cad_index_seconds: index_s,
        checksum,
        torch_found_frames: found_last,
        arc_on_frames: arcs.iter().filter(|a| **a).count(),
    })
}

impl fmt::Display for TrackBench {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "tracker: {} frames of 320x240 ({} with the arc on; torch found in {}), {:.0} frames/s on one core ({:.0}x the camera's {} Hz; target >= 3000/s); a read-only pass over the same pixels runs {:.0} frames/s, the tracker costs {:.1} of it",
            self.frames,
            self.arc_on_frames,
            self.torch_found_frames,
            self.tracker_frames_per_s,
            self.tracker_x_camera_rate,
            self.camera_rate_hz,
            self.read_only_frames_per_s,
            self.tracker_over_read_only
        )?;
        write!(
            f,
            "evaluator: ICP of a {}-point blade scan (3 mm / 5° off) against 100k CAD samples: {:.2} s, {} iterations, fitness {:.3}; {:.1}x the k-d tree build ({:.3} s)",
            self.icp_scan_points,
            self.icp_seconds,
            self.icp_iterations,
            self.icp_fitness,
            self.icp_over_cad_index_build,
            self.cad_index_seconds
        )
    }
}
