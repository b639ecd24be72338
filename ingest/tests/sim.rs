//! The virtual cell alone (`waam sim`), driven by an external client over its protocols only:
//! FTP upload, HSES host control, the UDP joint feedback, a Modbus monitor of the weld source.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use waam_codecs::feedback::{Feedback, deg_e4_to_rad};
use waam_codecs::hses::{JobName, ReplyBody, Request, Switch};
use waam_codecs::weldcom::{BLOCK_LEN, READ_BASE, ReadBlock, StatusBits};
use waam_ingest::clock::CellClock;
use waam_ingest::net::feedback::FeedbackReceiver;
use waam_ingest::net::ftp::upload;
use waam_ingest::net::hses::HsesClient;
use waam_ingest::net::modbus::WeldDriver;
use waam_ingest::virtual_cell::{CellEvent, Ports, VirtualCell, VirtualCellOptions};
use waam_pipeline::plan::stage::{PlanFile, plan_rows};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate};
use waam_pipeline::slice::{SliceConfig, slice_source};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::rows::{LayerWaypoint, PartPlacement, ProgramText, RunConfig};

/// The INFORM jobs of the cup's first layer and its planned waypoints.
fn cup_layer(cell: &CellConfig) -> (Vec<ProgramText>, Vec<LayerWaypoint>) {
    let materials = MaterialTable::reference();
    let (slices, _) = slice_source(
        "cup",
        waam_pipeline::mesh::Units::Mm,
        &SliceConfig::default(),
        false,
        &mut |_| {},
    )
    .unwrap();
    let cfg = PlanConfig { max_layers: Some(1), ..PlanConfig::default() };
    let motion = plan(&slices.layers, cell, materials.get("ER4043").unwrap(), &cfg).unwrap();
    let rows = plan_rows(&motion);
    let file = PlanFile {
        run: RunConfig {
            cell_toml: cell.to_toml_string(),
            materials_toml: materials.to_toml_string(),
            part: "cup".into(),
            material: "ER4043".into(),
            ..RunConfig::default()
        },
        placement: PartPlacement::default(),
        layers: rows.clone(),
    };
    let opts = ProgramOptions {
        dialect: Dialect::Inform,
        date: "2026-12-13 00:00:00".into(),
        ..Default::default()
    };
    (generate(&file, &opts).unwrap(), rows.into_iter().next().unwrap())
}

fn request(client: &mut HsesClient, r: Request) -> ReplyBody {
    let (id, kind) = client.send(r).unwrap();
    client.reply(id, kind, Duration::from_secs(2)).unwrap()
}

/// Reads the weld source's state block with function 3, as a second Modbus client would.
fn weld_state(rt: &tokio::runtime::Runtime, addr: std::net::SocketAddr) -> ReadBlock {
    use tokio_modbus::client::Reader;
    rt.block_on(async {
        let mut ctx = tokio_modbus::client::tcp::connect(addr).await.unwrap();
        let words = ctx.read_holding_registers(READ_BASE, BLOCK_LEN as u16).await.unwrap().unwrap();
        ReadBlock::from_registers(&words).unwrap()
    })
}

#[test]
fn an_external_client_uploads_starts_holds_and_resumes_a_job_on_the_virtual_cell() {
    let cell = CellConfig::reference();
    let (jobs, waypoints) = cup_layer(&cell);
    let mut feedback = FeedbackReceiver::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let opts = VirtualCellOptions {
        ports: Ports::Ephemeral,
        feedback_to: Some(feedback.local_addr().unwrap()),
        seed: 7,
        ir: false,
        ..VirtualCellOptions::default()
    };
    // The cell runs at 20x real time on its own thread; everything below goes over sockets.
    let mut vcell = VirtualCell::start(&cell, opts, CellClock::start(20.0)).unwrap();
    // The driver's feedback reader: its own thread, reading all the time, as a UDP reader must.
    let shared: Arc<std::sync::Mutex<Vec<Feedback>>> = Arc::default();
    let reading = Arc::new(AtomicBool::new(true));
    let reader = {
        let (shared, reading) = (shared.clone(), reading.clone());
        std::thread::spawn(move || {
            while reading.load(Ordering::SeqCst) {
                let got = feedback.drain().unwrap();
                shared.lock().unwrap().extend(got.into_iter().map(|(f, _)| f));
                std::thread::sleep(Duration::from_micros(300));
            }
            shared.lock().unwrap().extend(feedback.drain().unwrap().into_iter().map(|(f, _)| f));
            feedback.tracker.stats()
        })
    };
    let last_feedback = || shared.lock().unwrap().last().copied();
    let addr = vcell.addresses();
    for a in [addr.ftp, addr.hses, addr.modbus] {
        assert!(a.ip().is_loopback(), "{a}");
    }
    let stop = Arc::new(AtomicBool::new(false));
    let stop_cell = stop.clone();
    let cell_thread = std::thread::spawn(move || {
        let mut events = Vec::new();
        vcell
            .run(Some(600.0), &|| stop_cell.load(Ordering::SeqCst), &mut |t, e| {
                events.push((t, e.clone()))
            })
            .unwrap();
        let report = vcell.finish().unwrap();
        (events, report.feedback_sent, report.sim_time_s)
    });

    let ctl = &cell.devices.controller;
    let mut hses = HsesClient::connect(addr.hses).unwrap();
    let entry = JobName::new(&jobs[0].name).unwrap();
    // Selecting before the upload: the controller does not have the job.
    assert!(matches!(
        request(&mut hses, Request::SelectJob { job: entry.clone(), line: 0 }),
        ReplyBody::Failure(_)
    ));
    for j in &jobs {
        upload(addr.ftp, &ctl.ftp_user, &ctl.ftp_password, &j.name, &j.text, 3).unwrap();
    }
    std::thread::sleep(Duration::from_millis(20));
    // Starting with the servo off is refused; then servo on, select, start.
    assert!(matches!(request(&mut hses, Request::StartJob), ReplyBody::Failure(_)));
    for r in
        [Request::Servo(Switch::On), Request::SelectJob { job: entry, line: 0 }, Request::StartJob]
    {
        assert_eq!(request(&mut hses, r), ReplyBody::Done);
    }

    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    // The client is the weld source's fieldbus master: it writes the command block every
    // cycle, weld start while the job's feedback asks for the arc, and tells the controller
    // the arc is established (the source's motion release) on its arc-start input, by a
    // network input write (the byte of IN#(8k+1)..IN#(8k+8) is 2701 + k), or ARCON waits.
    let mut weld = WeldDriver::connect(addr.modbus).unwrap();
    // A call may wait 20 ms of host time by default, which a loaded machine exceeds now and
    // then; this client is not what the test is about, so it waits longer instead of failing.
    weld.timeout = Duration::from_secs(1);
    let arc_input = ctl.arc_established_input.expect("the reference cell confirms its arcs");
    let arc_byte = 2701 + (arc_input - 1) / 8;
    let arc_bit = 1u8 << ((arc_input - 1) % 8);
    let mut relayed = false;
    let mut cycle = |weld: &mut WeldDriver, hses: &mut HsesClient, f: Option<Feedback>| {
        let want = f.is_some_and(|f| f.status.arc_command() && f.status.running());
        if want != weld.weld_start() {
            let job = f.map_or(0, |f| f.reserved[0] as u16);
            weld.command(want, job, 0);
        }
        let state = weld.cycle(0).unwrap();
        let release = state.status_bits & StatusBits::MOTION_RELEASE != 0;
        if release != relayed {
            relayed = release;
            let value = if release { arc_bit } else { 0 };
            assert_eq!(request(hses, Request::WriteIo { byte: arc_byte, value }), ReplyBody::Done);
        }
        state
    };
    let mut saw_arc = false;
    let mut held = false;
    let mut hold_checked = false;
    let mut saw_resumed_arc = false;
    // After the resume, until the client relays the arc struck again: where the robot stood.
    let mut restarting: Option<Feedback> = None;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "the job did not finish");
        let last = last_feedback();
        let state = cycle(&mut weld, &mut hses, last);
        if let (Some(at), Some(f)) = (restarting, last) {
            // Read before this cycle's relay: the arc not yet confirmed to the controller.
            assert_eq!(f.r1_pulses, at.r1_pulses, "the robot moved before its arc struck again");
            if state.status_bits & StatusBits::MOTION_RELEASE != 0 {
                restarting = None;
            }
        }
        if !saw_arc && last.is_some() && state.current_a > 50.0 {
            saw_arc = true;
            // Hold mid-weld: the job drops its arc request, the robot stops.
            assert_eq!(request(&mut hses, Request::Hold(Switch::On)), ReplyBody::Done);
            held = true;
            for _ in 0..40 {
                // 0.8 s of cell time, the master cycling.
                cycle(&mut weld, &mut hses, last_feedback());
                std::thread::sleep(Duration::from_millis(1));
            }
            let a = last_feedback().unwrap();
            assert!(!a.status.arc_command(), "no arc request while held");
            for _ in 0..20 {
                cycle(&mut weld, &mut hses, last_feedback());
                std::thread::sleep(Duration::from_millis(1));
            }
            // A datagram newer than `a` (the reader thread may be late on a loaded host).
            let waiting = Instant::now() + Duration::from_secs(2);
            let b = loop {
                let b = last_feedback().unwrap();
                if b.clock_ms > a.clock_ms || Instant::now() > waiting {
                    break b;
                }
                cycle(&mut weld, &mut hses, Some(b));
                std::thread::sleep(Duration::from_millis(1));
            };
            assert_eq!(a.r1_pulses, b.r1_pulses, "the robot stands still on hold");
            assert!(b.clock_ms > a.clock_ms, "the feedback goes on while held");
            let w = cycle(&mut weld, &mut hses, last_feedback());
            assert!(w.current_a < 1.0, "arc out on hold: {} A", w.current_a);
            // Release and start again: the job resumes where it stopped.
            assert_eq!(request(&mut hses, Request::Hold(Switch::Off)), ReplyBody::Done);
            assert_eq!(request(&mut hses, Request::StartJob), ReplyBody::Done);
            restarting = Some(b);
            hold_checked = true;
        }
        if hold_checked && !saw_resumed_arc {
            saw_resumed_arc = state.current_a > 50.0;
        }
        if held && last.is_some_and(|f| !f.status.running() && f.job_step > 0) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(hold_checked);
    // A second client may monitor the source read-only (function 3).
    drop(weld);
    let w = weld_state(&rt, addr.modbus);
    assert!(w.current_a < 1.0, "{w:?}");
    assert!(saw_resumed_arc, "the arc strikes again after the resume");
    std::thread::sleep(Duration::from_millis(20));
    stop.store(true, Ordering::SeqCst);
    let (events, sent, sim_s) = cell_thread.join().unwrap();
    std::thread::sleep(Duration::from_millis(5));
    reading.store(false, Ordering::SeqCst);
    let stats = reader.join().unwrap();
    let received = std::mem::take(&mut *shared.lock().unwrap());

    // Every datagram arrived (loopback, no injected loss), at 250 Hz of simulated time.
    // Every datagram sent arrived or is counted lost by the driver's sequence tracker (a
    // loaded machine may overrun the UDP receive buffer; it must not go unnoticed).
    assert_eq!(received.len() as u64 + stats.lost(), sent, "{stats:?}");
    assert!(stats.lost() * 100 < sent, "{stats:?}");
    assert!((sent as f64 / sim_s / 250.0 - 1.0).abs() < 0.01, "{sent} datagrams in {sim_s} s");
    // The job ran to its end: the robot stands at the layer's last waypoint.
    let last = received.last().unwrap();
    let q: Vec<f64> = last.r1_deg_e4.iter().map(|d| deg_e4_to_rad(*d)).collect();
    let want = &waypoints.last().unwrap().welder_q_rad;
    for (a, b) in q.iter().zip(want) {
        assert!((a - b).abs() < 1e-5, "final joints {q:?} vs planned {want:?}");
    }
    let started = events.iter().filter(|(_, e)| matches!(e, CellEvent::JobStarted { .. })).count();
    assert_eq!(started, 1, "the second start resumes, it does not restart");
    assert!(events.iter().any(|(_, e)| matches!(e, CellEvent::JobFinished { .. })));
    let arcs_on = events.iter().filter(|(_, e)| matches!(e, CellEvent::Burning(true))).count();
    assert!(arcs_on >= 2, "struck, held, struck again: {arcs_on}");
    // The job line and step only move forward.
    assert!(received.windows(2).all(|w| w[1].job_step >= w[0].job_step));
}
