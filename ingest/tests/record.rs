//! `waam record` beside a client that drives the cell as the lab's own scripts would (job
//! upload over FTP, servo, select and start over HSES, the weld source's Modbus master): the
//! recording holds the job's feedback, weld states and boundaries, and the devices count
//! no write from the recorder.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use waam_codecs::hses::{JobName, ReplyBody, Request, Switch};
use waam_ingest::clock::CellClock;
use waam_ingest::net::ftp::upload;
use waam_ingest::net::hses::HsesClient;
use waam_ingest::net::modbus::WeldDriver;
use waam_ingest::print::record::{RecordOptions, record};
use waam_ingest::virtual_cell::{Ports, VirtualCell, VirtualCellOptions};
use waam_pipeline::plan::stage::{PlanFile, plan_rows};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate};
use waam_pipeline::slice::{SliceConfig, slice_source};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::*;

#[test]
fn record_beside_a_driving_client_records_the_job_and_writes_nothing() {
    let materials = MaterialTable::reference();
    let mut cell = CellConfig::reference();
    cell.cell.clock_speed = 20.0;
    cell.devices.controller.feedback_port =
        std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let clock = CellClock::start(20.0);
    let feedback_to =
        std::net::SocketAddr::from(([127, 0, 0, 1], cell.devices.controller.feedback_port));
    let opts = VirtualCellOptions {
        ports: Ports::Ephemeral,
        feedback_to: Some(feedback_to),
        seed: 4,
        ir: false,
        ..VirtualCellOptions::default()
    };
    let vc = VirtualCell::start(&cell, opts, clock).unwrap();
    let addr = vc.addresses();
    let cfg = addr.apply(&cell);
    let handle = vc.spawn(&cell).unwrap();

    // The recorder, in the background, until told to stop.
    let dir = tempfile::tempdir().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let rec_opts = RecordOptions {
        runs_dir: dir.path().to_path_buf(),
        duration_s: None,
        ir: false,
        speed: None,
        stop: Some(stop.clone()),
    };
    let (c, m) = (cfg.clone(), materials.clone());
    let recorder = std::thread::spawn(move || record(&rec_opts, &c, &m));
    std::thread::sleep(Duration::from_millis(200));

    // The lab's script: one cup layer, uploaded and started; the weld source's master
    // welds for 2 s of cell time once the job runs.
    let (slices, _) = slice_source(
        "cup",
        waam_pipeline::mesh::Units::Mm,
        &SliceConfig::default(),
        false,
        &mut |_| {},
    )
    .unwrap();
    let motion = plan(
        &slices.layers,
        &cell,
        materials.get("ER4043").unwrap(),
        &PlanConfig { max_layers: Some(1), ..PlanConfig::default() },
    )
    .unwrap();
    let file = PlanFile {
        run: RunConfig {
            cell_toml: cell.to_toml_string(),
            materials_toml: materials.to_toml_string(),
            ..RunConfig::default()
        },
        placement: PartPlacement::default(),
        layers: plan_rows(&motion),
    };
    let popts = ProgramOptions {
        dialect: Dialect::Inform,
        date: "2026-12-17 00:00:00".into(),
        ..Default::default()
    };
    let jobs = generate(&file, &popts).unwrap();
    let ctl = &cell.devices.controller;
    for j in &jobs {
        upload(addr.ftp, &ctl.ftp_user, &ctl.ftp_password, &j.name, &j.text, 3).unwrap();
    }
    let mut hses = HsesClient::connect(addr.hses).unwrap();
    let entry = JobName::new(&jobs[0].name).unwrap();
    for r in
        [Request::Servo(Switch::On), Request::SelectJob { job: entry, line: 0 }, Request::StartJob]
    {
        assert_eq!(hses.call(r, Duration::from_secs(2)).unwrap(), ReplyBody::Done);
    }
    let mut weld = WeldDriver::connect(addr.modbus).unwrap();
    // The script's master waits up to 1 s of host time a call (20 ms by default, which a
    // loaded machine exceeds now and then): the recorder is under test, not this client.
    weld.timeout = Duration::from_secs(1);
    let mut cycles = 0u64;
    let started = clock.elapsed_s();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut next_status = 0.0;
    loop {
        assert!(Instant::now() < deadline, "the job did not end");
        let t = clock.elapsed_s() - started;
        let want = (5.0..7.0).contains(&t);
        if want != weld.weld_start() {
            weld.command(want, 211, 0);
        }
        weld.cycle(0).unwrap();
        cycles += 1;
        if t > next_status {
            next_status = t + 0.5;
            let ReplyBody::Status(s) =
                hses.call(Request::ReadStatus, Duration::from_secs(2)).unwrap()
            else {
                panic!("no status")
            };
            if t > 8.0 && !s.running() {
                break;
            }
        }
        std::thread::sleep(Duration::from_micros(300));
    }
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, Ordering::SeqCst);
    let report = recorder.join().unwrap().unwrap();
    let cell_report = handle.stop().unwrap();

    // The devices: every Modbus write is the script's, every HSES command is the script's
    // (the recorder read: function 4 and status requests).
    assert_eq!(
        cell_report.modbus_writes, cycles,
        "Modbus writes: the script's {cycles} cycles only"
    );
    assert!(
        cell_report.modbus_reads as f64 > 0.9 * 100.0 * report.seconds,
        "{} reads",
        cell_report.modbus_reads
    );
    assert_eq!(cell_report.hses_commands, 3, "servo, select, start: the script's");
    // The log: the job's feedback, the weld states, its boundaries and the arc.
    assert!(waam_schemas::log::check(&report.path).unwrap().ok);
    let log = LogReader::open(&report.path).unwrap();
    let joints: Vec<JointState> = log.read_rows(TimeRange::ALL).unwrap();
    let weld_rows: Vec<WeldState> = log.read_rows(TimeRange::ALL).unwrap();
    let span = |a: i64, b: i64| (b - a) as f64 * 1e-9;
    let js = span(joints[0].t_ns, joints.last().unwrap().t_ns);
    assert!(
        ((joints.len() - 1) as f64 / js / 250.0 - 1.0).abs() < 0.02,
        "{} joint rows in {js} s",
        joints.len()
    );
    assert!(joints.iter().any(|j| j.status_flags & 0x08 != 0), "the job ran");
    assert!(weld_rows.iter().any(|w| w.current_a > 50.0), "the arc burned");
    let events: Vec<RunEvent> = log.read_rows(TimeRange::ALL).unwrap();
    let count = |k: RunEventKind| events.iter().filter(|e| e.kind == k).count();
    assert_eq!(
        (count(RunEventKind::LayerStart), count(RunEventKind::LayerEnd)),
        (1, 1),
        "{events:?}"
    );
    assert_eq!((count(RunEventKind::ArcOn), count(RunEventKind::ArcOff)), (1, 1), "{events:?}");
    let on = events.iter().find(|e| e.kind == RunEventKind::ArcOn).unwrap();
    let off = events.iter().find(|e| e.kind == RunEventKind::ArcOff).unwrap();
    let arc_s = span(on.t_ns, off.t_ns);
    // The script commands from its own loop on the host: its lateness, in cell time, too.
    let slack = waam_ingest::virtual_cell::timer_slack_ms(cell.cell.clock_speed) * 1e-3;
    assert!(
        (arc_s - 2.0).abs() < 0.15 + slack,
        "arc for {arc_s} s (2 s commanded, less the ignition)"
    );
    assert!(
        log.read_rows::<WeldCommand>(TimeRange::ALL).unwrap().is_empty(),
        "no command recorded"
    );
}
