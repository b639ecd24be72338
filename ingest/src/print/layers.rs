//! The layers of a print: each planned (or re-planned on the tracker's slice), uploaded over
//! FTP, started over HSES, and run to its end while the session records and watches.

use std::time::Duration;

use waam_pipeline::vec3::Vec3;
use waam_schemas::config::CellConfig;
use waam_schemas::rows::{ControllerJob, LayerWaypoint, ProgramText, RunEventKind, ScanFrame};

use super::drivers::ClockOffset;

use super::interlocks::Trip;
use super::options::{PrintOptions, PrintProgress, UPLOAD_ATTEMPTS};
use super::session::Session;
use super::setup::Plan;
use crate::Result;
use waam_codecs::hses::{JobName, Request, Switch};

/// How long a started job may take to show as running in the feedback: time of the
/// controller's own, as its feedback stamps it (a controller that lags the host clock, as a
/// loaded virtual cell may, is not taken for one that refuses; one that goes silent trips
/// the feedback interlock).
pub const START_TIMEOUT_S: f64 = 2.0;

/// How the layers went.
#[derive(Debug, Default)]
pub(crate) struct Outcome {
    pub layers_done: usize,
    pub interrupted: Option<String>,
    pub trip: Option<(i64, String)>,
}

/// Prints the layers of `plan`.
pub(crate) fn run_layers(
    s: &mut Session,
    plan: &Plan,
    opts: &PrintOptions,
    progress: &mut dyn FnMut(PrintProgress),
) -> Result<Outcome> {
    let closed_loop = opts.closed_loop && opts.ir;
    let mut picks = plan.picks.clone();
    let mut next_slice: Option<usize> = None;
    // The travel speed the tracker asks of the next layer (flame-speed adaptation).
    let mut next_speed: Option<f64> = None;
    let n_layers = plan.rows.len();
    let mut out = Outcome::default();
    for li in 0..n_layers {
        let (layer_rows, layer_jobs) = match next_slice.filter(|_| closed_loop && li > 0) {
            Some(slice) if slice >= plan.slices.len() => {
                let t = s.now_ns();
                let n = plan.slices.len();
                s.event(
                    t,
                    RunEventKind::Note,
                    "tracker",
                    format!("the next slice {slice} lies beyond the part ({n} slices): done"),
                )?;
                break;
            }
            Some(slice) => {
                picks.truncate(li);
                picks.push(slice);
                let (planned, trip) = while_recording(s, || plan.replan(&picks, next_speed))?;
                if let Some(trip) = trip {
                    tripped(s, &mut out, trip)?;
                    break;
                }
                planned?
            }
            None => {
                let r = plan.rows[li].clone();
                let layer = r.first().map_or(0, |w| w.layer);
                (r, plan.jobs.iter().filter(|j| j.layer == layer).cloned().collect())
            }
        };
        let Some(first) = layer_rows.first() else { break };
        let layer = first.layer;
        s.state.layer = layer;
        if let Some(why) = prepare(s, &layer_rows, &layer_jobs)? {
            out.interrupted = Some(why);
            break;
        }
        let entry = layer_jobs.first().map(|j| j.name.clone()).unwrap_or_default();
        if let Some(why) = source_ready(s, layer, &entry)? {
            out.interrupted = Some(why);
            break;
        }
        if let Some(why) = start(s, &entry)? {
            out.interrupted = Some(why);
            break;
        }
        // On the cell's time as its data has it, so frames line up with their layer.
        let t = s.device_now_ns();
        s.event(
            t,
            RunEventKind::LayerStart,
            "controller",
            format!("job {entry}: layer {layer}, slice {}", first.slice_layer),
        )?;
        if let Some(trip) = run_job(s, &entry, li, n_layers, progress, &mut |_| Ok(()))? {
            tripped(s, &mut out, trip)?;
            break;
        }
        end_layer(s, li, &picks, closed_loop, &mut next_slice, &mut next_speed)?;
        out.layers_done += 1;
        progress(PrintProgress { layer: li + 1, layers: n_layers, sim_time_s: sim_s(s) });
    }
    Ok(out)
}

/// The interlock tripped: it acts (arc off, hold), and the print ends with why.
fn tripped(s: &mut Session, out: &mut Outcome, trip: Trip) -> Result<()> {
    let t = s.act_on_trip(&trip)?;
    out.trip = Some((t, trip.cause.to_string()));
    // A controller alarm tripped on before its code came back: what it was, read now.
    let late = if trip.cause == "controller alarm" { s.alarm_after_trip()? } else { None };
    out.interrupted = Some(match late {
        Some(text) => format!("{} ({text}, read after the trip)", trip.why),
        None => trip.why,
    });
    Ok(())
}

/// Runs `work` (the next layer's planning, an upload) on a thread of its own while the
/// session goes on recording and watching: feedback, weld state, sensors, clock offsets and
/// the interlocks. The first trip meanwhile comes back with the work's result.
fn while_recording<T: Send>(
    s: &mut Session,
    work: impl FnOnce() -> T + Send,
) -> Result<(T, Option<Trip>)> {
    std::thread::scope(|scope| {
        let worker = std::thread::Builder::new()
            .name("layer-setup".into())
            .spawn_scoped(scope, work)
            .map_err(|e| crate::Error::Invalid(format!("cannot start the layer setup: {e}")))?;
        // Polled every 20 ms of cell time (the interlock's limits are 100 ms and more): the
        // reader threads, which stamp each arrival, keep the host's cores meanwhile.
        let mut trip = None;
        while !worker.is_finished() {
            let t = s.poll()?;
            trip = trip.or(t);
            s.clock.sleep_until(s.clock.elapsed_s() + 0.02, Duration::from_millis(5));
        }
        let done = worker
            .join()
            .map_err(|_| crate::Error::Invalid("the layer setup thread panicked".into()))?;
        Ok((done, trip))
    })
}

fn sim_s(s: &Session) -> f64 {
    (s.now_ns() - s.t0) as f64 * 1e-9
}

/// Records the layer's plan and jobs and uploads the jobs; why not, if it could not.
fn prepare(
    s: &mut Session,
    rows: &[LayerWaypoint],
    jobs: &[ProgramText],
) -> Result<Option<String>> {
    let t = s.now_ns();
    let layer = s.state.layer;
    if !rows.is_empty() {
        s.rec.motion.publish_blocking(rows, t)?;
    }
    for j in jobs {
        s.rec.program.publish_blocking(std::slice::from_ref(j), t)?;
        s.rec.controller_job.push(ControllerJob {
            t_ns: t,
            controller: s.controller.clone(),
            dialect: "inform".into(),
            job_name: j.name.clone(),
            program: j.text.clone(),
            sha256: j.sha256.clone(),
        })?;
    }
    s.planned_path = rows
        .iter()
        .filter(|w| w.kind.is_weld())
        .filter(|w| w.tip_mm.len() == 3)
        .map(|w| Vec3::new(w.tip_mm[0], w.tip_mm[1], w.tip_mm[2]))
        .collect();
    for p in &s.planned_path {
        let (lo, hi) = s.printed_box.get_or_insert((*p, *p));
        (*lo, *hi) = (lo.inf(p), hi.sup(p));
    }
    // Upload over FTP (credentials from cell.toml); the controller runs what arrived.
    let ftp = s.drivers.addresses.ftp;
    let (user, password) = s.ftp_login.clone();
    for j in jobs {
        // Not on a thread while recording: the first layer's upload would then overlap the
        // first samples, from which the device clocks' offsets are measured (a print test
        // saw them 20 ms late under the extra load); an upload takes milliseconds.
        let mut failures = Vec::new();
        let uploaded = crate::net::ftp::upload_reporting(
            ftp,
            &user,
            &password,
            &j.name,
            &j.text,
            UPLOAD_ATTEMPTS,
            &mut |attempt, why| failures.push(format!("attempt {attempt}: {why}")),
        );
        let t = s.now_ns();
        for f in &failures {
            s.event(
                t,
                RunEventKind::Note,
                "ftp driver",
                format!("upload of {}.JBI failed, {f}", j.name),
            )?;
        }
        match uploaded {
            Ok(attempts) if attempts > 1 => {
                s.event(
                    t,
                    RunEventKind::Note,
                    "ftp driver",
                    format!("{} uploaded after {attempts} attempts", j.name),
                )?;
            }
            Ok(_) => {}
            Err(e) => {
                let why = format!("layer {layer} not started: {e}");
                s.event(t, RunEventKind::Fault, "ftp driver", why.clone())?;
                return Ok(Some(why));
            }
        }
    }
    if s.stop.as_ref().is_some_and(|x| x.load(std::sync::atomic::Ordering::SeqCst)) {
        let why = format!("operator stop before layer {layer}");
        s.event(t, RunEventKind::Fault, "operator", why.clone())?;
        return Ok(Some(why));
    }
    Ok(None)
}

/// A layer starts only on a weld source that answers and has no error latched: a latched
/// source ignores weld start, so the job would run its path with no arc until its ARCON's
/// arc-start check stopped it on an alarm, the torch already over the part (a wire stuck at
/// the last bead's end, a comms-lost error from an outage after the arc went out); one that
/// does not answer would trip the interlock at the ARCON. The reading is a fresh cycle's,
/// taken after the upload; a source that does not answer is waited for as long as the
/// interlock would wait while welding. Why not, if it is not ready.
fn source_ready(s: &mut Session, layer: u32, entry: &str) -> Result<Option<String>> {
    s.cycle_now()?;
    let from_s = s.clock.elapsed_s();
    while s.state.weld_unknown_since_s.is_some()
        && s.clock.elapsed_s() - from_s <= s.limits.weld_unknown_s
    {
        s.cycle_now()?;
    }
    if let Some(since) = s.state.weld_unknown_since_s {
        let ms = (s.clock.elapsed_s() - since) * 1e3;
        let why = format!(
            "weld state unknown for {ms:.0} ms (the weld source does not answer): layer {layer} (job {entry}) not started"
        );
        let t = s.now_ns();
        s.event(t, RunEventKind::Fault, "weld driver", why.clone())?;
        return Ok(Some(why));
    }
    let code = s.state.weld_error;
    if code == 0 {
        return Ok(None);
    }
    let why = format!(
        "the weld source reports error {code} (latched): layer {layer} (job {entry}) not started; reset the error at the source and print again"
    );
    let t = s.now_ns();
    s.event(t, RunEventKind::Fault, "weld driver", why.clone())?;
    Ok(Some(why))
}

/// Servo on, select the job, start it over HSES, every reply checked; why not, if refused.
fn start(s: &mut Session, entry: &str) -> Result<Option<String>> {
    let job = JobName::new(entry).map_err(|e| crate::Error::Device {
        device: "dx200".into(),
        message: format!("job {entry}: {e}"),
    })?;
    s.state.job_name = entry.to_string();
    for request in
        [Request::Servo(Switch::On), Request::SelectJob { job, line: 0 }, Request::StartJob]
    {
        let what = request.kind();
        if let Err(e) = s.hses(request) {
            let t = s.now_ns();
            let why = format!("{what} for job {entry}: {e}");
            s.event(t, RunEventKind::Fault, "hses driver", why.clone())?;
            return Ok(Some(why));
        }
    }
    let t = s.now_ns();
    s.event(
        t,
        RunEventKind::Note,
        "hses driver",
        format!("servo on, job {entry} selected and started over HSES"),
    )?;
    s.state.job_seen_running = false;
    s.state.job_done = false;
    s.state.deviation_mm = 0.0;
    Ok(None)
}

/// Polls until the job ends (its feedback stops saying running) or an interlock trips;
/// `during` runs at every poll (what else the job's time is spent reading).
fn run_job(
    s: &mut Session,
    entry: &str,
    li: usize,
    n_layers: usize,
    progress: &mut dyn FnMut(PrintProgress),
    during: &mut dyn FnMut(&mut Session) -> Result<()>,
) -> Result<Option<Trip>> {
    let started_s = s.clock.elapsed_s();
    // The feedback silence counts from the start (a job that never streams trips too).
    s.state.last_feedback_s = s.state.last_feedback_s.max(started_s);
    let mut next_progress_s = started_s;
    let mut done_at: Option<f64> = None;
    // The controller's time at the start: the feedback that waited while the job was
    // uploaded and started is read first (its old datagrams would count as time waited).
    s.drain_feedback()?;
    let started_device_ns = s.device_now_ns();
    loop {
        if let Some(trip) = s.poll()? {
            return Ok(Some(trip));
        }
        during(s)?;
        let now_s = s.clock.elapsed_s();
        // The feedback says the job ended; the controller's status confirms it (or a
        // second of cell time passes).
        if s.state.job_done {
            let done = *done_at.get_or_insert(now_s);
            let confirmed =
                s.state.last_status.is_some_and(|st| !st.0) && s.state.status_pending.is_none();
            // A job the controller stopped on an alarm did not end: the interlock trips on it
            // (once its code is read).
            if (confirmed || now_s - done > 1.0) && s.state.alarm_seen_s.is_none() {
                return Ok(None);
            }
        }
        let device_waited_s = (s.device_now_ns() - started_device_ns) as f64 * 1e-9;
        if !s.state.job_seen_running && device_waited_s > START_TIMEOUT_S {
            return Ok(Some(Trip {
                cause: "job not running",
                why: format!(
                    "the controller acknowledged the start of job {entry} but does not run it ({START_TIMEOUT_S:.0} s): robot held"
                ),
            }));
        }
        if now_s >= next_progress_s {
            next_progress_s = now_s + 0.25;
            progress(PrintProgress { layer: li, layers: n_layers, sim_time_s: sim_s(s) });
        }
        s.idle();
    }
}

/// The end of a layer: late-feedback note, the layer's end, the tracker's decision.
fn end_layer(
    s: &mut Session,
    li: usize,
    picks: &[usize],
    closed_loop: bool,
    next_slice: &mut Option<usize>,
    next_speed: &mut Option<f64>,
) -> Result<()> {
    // Weld stop goes out with the job's ARCOF; make sure it is written before the next job.
    if s.drivers.weld.weld_start() {
        s.arc_off("weld driver", "job ended: weld stop".into())?;
    }
    s.cycle_now()?;
    // The layer ends just after the newest IR frame recorded: every frame before it has
    // been seen by the tracker, every later one comes after (frames arrive in order), so a
    // replay, which reads them in time order, decides on the same frames.
    s.feed_tracker(false)?;
    let now = s.device_now_ns();
    let t = s.last_fed_ir_ns.map_or(now, |l| l + 1);
    let layer = s.state.layer;
    if s.state.late_in_layer > 0 {
        let n = std::mem::take(&mut s.state.late_in_layer);
        s.event(
            t,
            RunEventKind::Note,
            "feedback driver",
            format!("{n} feedback datagram(s) arrived out of order"),
        )?;
    }
    s.event(t, RunEventKind::LayerEnd, "controller", format!("layer {layer} done"))?;
    let slice = picks.get(li).copied().unwrap_or(0);
    let previous = li.checked_sub(1).and_then(|p| picks.get(p)).copied();
    let decision = match s.stage.as_ref() {
        Some(st) => {
            let (before, decision) = st.end_layer(t, layer, slice, previous)?;
            s.record_tracked(before)?;
            decision
        }
        None => None,
    };
    if let Some(row) = decision {
        s.event(
            t,
            RunEventKind::Note,
            "tracker",
            format!(
                "layer {layer}: stick-out {:.2} mm over {} frames, height estimate {:.2} mm; next slice {} (+{} slices, nominal {}){}{}",
                row.mean_stickout_mm,
                row.frames,
                row.height_estimate_mm,
                row.next_slice,
                row.increment_slices,
                row.nominal_increment_slices,
                row.next_speed_mm_per_s.map_or(String::new(), |v| format!(" at {v:.2} mm/s")),
                if closed_loop { "" } else { " (open loop: not used)" }
            ),
        )?;
        *next_slice = Some(row.next_slice as usize);
        *next_speed = row.next_speed_mm_per_s;
        s.rec.track_layer.publish_blocking(std::slice::from_ref(&row), t)?;
    }
    Ok(())
}

/// The scan job's name on the controller.
pub const SCAN_JOB: &str = "WAAM_SCAN";

/// The scan of the printed part: the scan path planned from where the robots stand
/// ([`waam_pipeline::scan_path`]), its job uploaded and run like a layer's, and the scanner's
/// frames recorded while it runs. The scanner is connected before the robots move: its fused
/// scan is in the frame of its first frame, whose pose the recorder takes from forward
/// kinematics of the joints the controller reported then (`tools.scanner` on its robot), and
/// writes on every frame. The points it gave.
pub(crate) fn scan_part(
    s: &mut Session,
    plan: &Plan,
    cell: &CellConfig,
    timeout: Duration,
) -> Result<usize> {
    use waam_pipeline::scan_path::{ScanPathConfig, plan_views, scan_program};
    let dev = |message: String| crate::Error::Device { device: "scanner".into(), message };
    let Some((lo, hi)) = s.printed_box else {
        return Err(dev("nothing was printed: no part to scan".into()));
    };
    let centre = s.part_from_plate.inverse() * nalgebra::Point3::from((lo + hi) * 0.5);
    s.drain_feedback()?;
    let standing = |s: &Session| -> Result<([f64; 2], [f64; 6])> {
        match &s.state.last_joints {
            Some((_, r2, s1)) if r2.len() == 6 && s1.len() == 2 => {
                let mut q = [0.0; 6];
                q.copy_from_slice(r2);
                Ok(([s1[0], s1[1]], q))
            }
            _ => Err(dev(
                "no joint feedback from R2 and S1: where the robots stand is unknown".into()
            )),
        }
    };
    // The robots standing still first (the last layer's job may end before its last motion
    // has): the same joints for 0.2 s of cell time.
    let deadline = std::time::Instant::now() + timeout;
    let (mut still, mut since) = (standing(s)?, s.clock.elapsed_s());
    while s.clock.elapsed_s() - since < 0.2 {
        let _ = s.poll()?;
        s.idle();
        s.drain_feedback()?;
        let now = standing(s)?;
        if now != still {
            (still, since) = (now, s.clock.elapsed_s());
        }
        if std::time::Instant::now() > deadline {
            return Err(dev(format!("the robots did not stand still within {timeout:?}")));
        }
    }
    let cfg = ScanPathConfig::default();
    let views = plan_views(&s.kin, &centre.coords, still, &cfg)?;
    let groups = waam_pipeline::program::from_plan::cell_groups(cell, true)?;
    let mount = cell.tools.get("scanner").map(|t| t.mount.as_str()).unwrap_or_default();
    let robot = groups.iter().position(|g| g.name == mount);
    let station =
        groups.iter().position(|g| g.kind == waam_pipeline::program::model::GroupKind::Station);
    let (Some(robot), Some(station)) = (robot, station) else {
        return Err(dev(format!(
            "the scanner's robot {mount:?} is not a motion group of the cell"
        )));
    };
    let program = scan_program(SCAN_JOB, &groups, (robot, station), &views, &cfg)?;
    let jobs: Vec<ProgramText> =
        waam_pipeline::program::inform::emit(&program, &plan.program_options.inform())
            .map_err(|e| dev(format!("the scan job: {e}")))?
            .into_iter()
            .map(|j| ProgramText {
                t_ns: 0,
                layer: s.state.layer,
                dialect: "inform".into(),
                file_name: j.file_name(),
                lines: j.text.lines().count() as u32,
                sha256: ControllerJob::program_sha256(&j.text),
                name: j.name,
                text: j.text,
            })
            .collect();
    let planned_path = std::mem::take(&mut s.planned_path);
    let prepared = prepare(s, &[], &jobs);
    s.planned_path = planned_path;
    if let Some(why) = prepared? {
        return Err(dev(why));
    }
    let mut client = crate::streams::StreamClient::<ScanFrame>::connect(
        s.drivers.addresses.scan,
        super::drivers::CONNECT_TIMEOUT,
        s.clock,
    )?;
    let mut clock = ClockOffset::new("scanner", "sensor stream (Arrow IPC over TCP)", 1);
    let mut frames = Vec::new();
    let late = |what: &str| dev(format!("{what} within {timeout:?} (host time)"));
    while frames.is_empty() {
        if !client.drain(&mut frames)? {
            return Err(dev("the scanner ended its stream before its first frame".into()));
        }
        if std::time::Instant::now() > deadline {
            return Err(late("no first frame from the scanner"));
        }
        let _ = s.poll()?;
        s.idle();
    }
    // The robots have not moved since the print: the joints now are those of the first frame.
    s.drain_feedback()?;
    let (_, r2) = standing(s)?;
    let Some(arm) = s.kin.scanner.as_ref() else {
        return Err(dev("the cell has no tools.scanner".into()));
    };
    let pose = arm.world_from_tcp(&r2);
    let (pt, pq) = (pose.translation.vector, pose.rotation.quaternion());
    let mut n = 0;
    let mut record = |s: &mut Session, frames: &mut Vec<ScanFrame>| -> Result<()> {
        for mut f in frames.drain(..) {
            let host = s.now_ns();
            if clock.offset_ns().is_none() {
                clock.sample(f.t_ns, host);
            }
            f.t_ns = clock.to_host(f.t_ns);
            f.world_from_scanner_translation_mm = vec![pt.x, pt.y, pt.z];
            f.world_from_scanner_rotation_wxyz = vec![pq.w, pq.i, pq.j, pq.k];
            n += f.points_mm.len() / 3;
            s.rec.scan.push(f)?;
        }
        Ok(())
    };
    record(s, &mut frames)?;
    if let Some(why) = start(s, SCAN_JOB)? {
        return Err(dev(why));
    }
    let t = s.device_now_ns();
    s.event(
        t,
        RunEventKind::Note,
        "scanner",
        format!("scan: {} views, {} mm from the part", views.len(), cfg.distance_mm),
    )?;
    // The scanner goes on taking frames while the job runs; they are read as they come.
    let mut pump = |s: &mut Session| -> Result<()> {
        client.drain(&mut frames)?;
        record(s, &mut frames)
    };
    let ran = run_job(s, SCAN_JOB, 0, 1, &mut |_| {}, &mut pump);
    if let Some(trip) = ran? {
        s.act_on_trip(&trip)?;
        return Err(dev(format!("the scan job stopped: {}", trip.why)));
    }
    // The frames of the last view, then the end of the scan.
    let until = s.clock.elapsed_s() + 2.0 / cell.devices.scanner.rate_hz;
    while s.clock.elapsed_s() < until {
        let _ = s.poll()?;
        pump(s)?;
        s.idle();
    }
    client.close(Duration::from_secs(5), &mut frames)?;
    record(s, &mut frames)?;
    Ok(n)
}
