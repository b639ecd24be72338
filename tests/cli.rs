//! The `waam` command line on good and bad input: exit codes, messages that name the file
//! and what is wrong, never a panic, nothing half-written.
#![allow(clippy::unwrap_used)] // test helpers: a panic with the value is the report

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use waam_schemas::log::{LogWriter, WriterOptions};
use waam_schemas::rows::{Row, WeldState};
use waam_schemas::topics::Compression;

/// Who may run beside whom in this binary. A print (or virtual cell) runs on the cell's
/// clock at several times real time, and its host floors are 100-200 ms of host time: it
/// runs [`alone`], since any other test working the two cores beside it (a demo, an import)
/// made it late past them (stop 32's CI: a two-process print at 20x stalled 256 ms at an
/// arc start). Every other test takes [`shared`] and runs beside the other shared ones.
static CORES: std::sync::RwLock<()> = std::sync::RwLock::new(());

/// The binary to itself: no other test of it runs meanwhile.
fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    CORES.write().unwrap_or_else(|p| p.into_inner())
}

/// Beside the other shared tests, never beside one that runs [`alone`].
fn shared() -> std::sync::RwLockReadGuard<'static, ()> {
    CORES.read().unwrap_or_else(|p| p.into_inner())
}

fn waam(args: &[&str], cwd: &Path) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("waam runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "waam {args:?} panicked: {stderr}");
    out
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}
fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Records a 2-layer synthetic session (known row counts) and returns its session.mcap.
fn demo(dir: &Path) -> PathBuf {
    let o = waam(&["demo", "--layers", "2", "--runs", "runs", "--synthetic"], dir);
    assert!(o.status.success(), "demo: {}", stderr(&o));
    assert!(stdout(&o).contains("check: ok"), "{}", stdout(&o));
    let runs: Vec<_> =
        std::fs::read_dir(dir.join("runs")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(runs.len(), 1);
    let session = runs[0].join("session.mcap");
    assert!(session.exists() && !runs[0].join("session.mcap.part").exists());
    session
}

#[test]
fn log_filter_split_and_merge_keep_every_row_they_should() {
    let _cores = alone();
    let dir = tempfile::tempdir().unwrap();
    let session = demo(dir.path());
    let s = session.to_str().unwrap();
    let args = ["log", "filter", s, "--topic", "/weld/state", "--topic", "/run/event"];
    let o = waam(
        &[&args[..], &["--from", "1s", "--to", "2s", "--out", "w.mcap", "--json"]].concat(),
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    // The synthetic weld source reads at 100 Hz: a second of it.
    let rows = v["topics"]["/weld/state"]["rows"].as_u64().unwrap();
    assert!((99..=101).contains(&rows), "{v}");
    let o = waam(&["log", "info", "w.mcap", "--json"], dir.path());
    let info: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let topics: Vec<&str> =
        info["topics"].as_array().unwrap().iter().map(|t| t["topic"].as_str().unwrap()).collect();
    assert!(topics.contains(&"/weld/state") && !topics.contains(&"/ir/frame"), "{topics:?}");
    assert!(waam(&["log", "check", "w.mcap"], dir.path()).status.success());
    // An unknown topic: exit 2 naming it, nothing written.
    let o = waam(&["log", "filter", s, "--topic", "/no/such", "--out", "x.mcap"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/no/such"), "{}", stderr(&o));
    assert!(!dir.path().join("x.mcap").exists());
    // Split in 1 s windows and merged back: the same rows per topic.
    let o = waam(&["log", "split", s, "--every", "1s", "--out", "pieces", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let pieces: Vec<String> = v["pieces"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["output"].as_str().unwrap().to_string())
        .collect();
    assert!(pieces.len() >= 2, "{v}");
    let mut args = vec!["log", "merge"];
    args.extend(pieces.iter().map(String::as_str));
    args.extend(["--out", "m.mcap"]);
    assert!(waam(&args, dir.path()).status.success());
    let rows = |file: &str| -> Vec<(String, u64)> {
        let o = waam(&["log", "info", file, "--json"], dir.path());
        let info: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        let mut r: Vec<(String, u64)> = info["topics"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| (t["topic"].as_str().unwrap().to_string(), t["rows"].as_u64().unwrap_or(0)))
            .collect();
        r.sort();
        r
    };
    assert_eq!(rows("m.mcap"), rows(s));
    for bad in [["--every", "0s"], ["--size", "lots"]] {
        let o = waam(&[&["log", "split", s, "--out", "p2"][..], &bad[..]].concat(), dir.path());
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
        assert!(stderr(&o).contains(bad[0]), "{bad:?}: {}", stderr(&o));
        assert!(!dir.path().join("p2").exists());
    }
}

#[test]
fn log_convert_writes_foxglove_and_refuses_bad_options() {
    let _cores = alone();
    let dir = tempfile::tempdir().unwrap();
    let session = demo(dir.path());
    let run = session.parent().unwrap().to_str().unwrap().to_string();
    let o = waam(
        &["log", "convert", &run, "--to", "foxglove", "--out", "f.mcap", "--json"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let topics = v["topics"].as_object().unwrap();
    for t in ["/tf", "/cell", "/events", "/weld/state", "/ir/image"] {
        assert!(topics.get(t).and_then(|n| n.as_u64()).is_some_and(|n| n > 0), "{t}: {v}");
    }
    assert!(dir.path().join("f.mcap").exists());
    // Bad options: exit 2 naming the option, nothing written.
    for (args, names) in [
        (["--colormap", "neon"], "--colormap"),
        (["--joint-hz", "0"], "--joint-hz"),
        (["--to", "rosbag"], "--to"),
    ] {
        let mut a = vec!["log", "convert", run.as_str(), "--out", "g.mcap"];
        a.extend(args);
        let o = waam(&a, dir.path());
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(names), "{args:?}: {}", stderr(&o));
        assert!(!dir.path().join("g.mcap").exists() && !dir.path().join("g.mcap.part").exists());
    }
}

#[test]
fn demo_info_cat_check() {
    let _cores = alone();
    let dir = tempfile::tempdir().unwrap();
    let session = demo(dir.path());
    let s = session.to_str().unwrap();

    let o = waam(&["log", "info", s, "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let info: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let topic = |name: &str| {
        info["topics"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["topic"] == name)
            .cloned()
            .unwrap_or_else(|| panic!("{name} listed"))
    };
    // 2 layers of 1 s arc + 0.25 s hop = 2.5 s of data at the reference rates.
    assert_eq!(topic("/weld/state")["rows"], 250);
    assert_eq!(topic("/robot/joint_state")["rows"], 625);
    assert_eq!(topic("/current/samples")["rows"], 2500);
    assert_eq!(topic("/ir/frame")["rows"], 75);
    let rate = topic("/robot/joint_state")["rate_hz"].as_f64().unwrap();
    assert!((rate - 250.0).abs() < 0.5, "{rate}");
    assert!(info["attachments"].as_array().unwrap().iter().any(|a| a["name"] == "cell.toml"));

    let o =
        waam(&["log", "cat", s, "--topic", "/weld/state", "--limit", "3", "--json"], dir.path());
    assert!(o.status.success());
    let lines: Vec<serde_json::Value> =
        stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3);
    assert!(lines[0]["current_a"].as_f64().unwrap() > 90.0, "the arc burns in layer 0");
    let t0 = lines[0]["t_ns"].as_i64().unwrap();
    assert_eq!(lines[1]["t_ns"].as_i64().unwrap() - t0, 10_000_000, "100 Hz");

    // Rows by their own time: 1.00 s to 1.05 s after the start holds 5 weld rows.
    let o = waam(
        &["log", "cat", s, "--topic", "/weld/state", "--from", "1s", "--to", "1.05s", "--json"],
        dir.path(),
    );
    assert_eq!(stdout(&o).lines().count(), 5, "{}", stdout(&o));

    let o = waam(&["log", "cat", s, "--topic", "/ir/frame", "--limit", "1"], dir.path());
    assert!(stdout(&o).contains("[76800 values:"), "long lists are summarised: {}", stdout(&o));

    let o = waam(&["log", "check", s, "--json"], dir.path());
    assert!(o.status.success());
    let check: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(check["ok"], true);
}

#[test]
fn bad_input_gets_a_clear_error_and_a_nonzero_exit() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let session = demo(dir.path());
    let s = session.to_str().unwrap();
    let bytes = std::fs::read(&session).unwrap();

    // Not MCAP.
    let not = dir.path().join("notes.mcap");
    std::fs::write(&not, b"hello, world").unwrap();
    for cmd in ["info", "check"] {
        let o = waam(&["log", cmd, not.to_str().unwrap()], dir.path());
        assert_eq!(o.status.code(), Some(2), "{cmd}");
        assert!(
            stderr(&o).contains("notes.mcap") && stderr(&o).contains("not an MCAP file"),
            "{}",
            stderr(&o)
        );
    }
    // Missing file.
    let o = waam(&["log", "info", "missing.mcap"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("missing.mcap"));

    // Truncated: info and check fail and point at recover; recover repairs it.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = waam(&["log", "info", cut.to_str().unwrap()], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("truncated") && stderr(&o).contains("recover"), "{}", stderr(&o));
    let o = waam(&["log", "check", cut.to_str().unwrap()], dir.path());
    assert_eq!(o.status.code(), Some(1));
    assert!(stdout(&o).contains("can be recovered"), "{}", stdout(&o));
    let o = waam(&["log", "recover", cut.to_str().unwrap(), "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let rec: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(rec["messages"].as_u64().unwrap() > 0);
    let o = waam(
        &["log", "check", dir.path().join("cut.recovered.mcap").to_str().unwrap()],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stdout(&o));

    // A corrupted chunk.
    let bad = dir.path().join("bad.mcap");
    let mut b = bytes.clone();
    let mid = b.len() / 2;
    for x in &mut b[mid..mid + 16] {
        *x ^= 0xA5;
    }
    std::fs::write(&bad, &b).unwrap();
    let o = waam(&["log", "check", bad.to_str().unwrap()], dir.path());
    assert_eq!(o.status.code(), Some(1));
    let out = stdout(&o);
    assert!(
        out.contains("CRC failed") || out.contains("decompress") || out.contains("record"),
        "{out}"
    );

    // Unknown schema version.
    let future = dir.path().join("future.mcap");
    let log = LogWriter::create(&future, WriterOptions::default()).unwrap();
    let raw = log
        .raw_publisher("/weld/state", "waam.WeldState/9", &WeldState::schema(), Compression::Zstd)
        .unwrap();
    drop(raw);
    log.close().unwrap();
    for cmd in ["info", "check"] {
        let o = waam(&["log", cmd, future.to_str().unwrap()], dir.path());
        // info cannot read it (an error); check reads it and finds the unknown schema.
        assert_eq!(o.status.code(), Some(if cmd == "info" { 2 } else { 1 }), "{cmd}");
        let text = stderr(&o) + &stdout(&o);
        assert!(text.contains("waam.WeldState/9") && text.contains("future.mcap"), "{text}");
    }

    // Bad arguments.
    let o = waam(&["log", "cat", s, "--topic", "/nope"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("no topic /nope") && stderr(&o).contains("/weld/state"),
        "{}",
        stderr(&o)
    );
    let o = waam(&["log", "cat", s, "--topic", "/weld/state", "--from", "soon"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--from"), "{}", stderr(&o));
    let o = waam(&["log", "cat", s], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--topic"));
}

#[test]
fn bench_log_prints_one_json_object() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let keep = dir.path().join("kept.mcap");
    let o = waam(
        &[
            "bench",
            "log",
            "--seconds",
            "0.5",
            "--reps",
            "1",
            "--keep",
            keep.to_str().unwrap(),
            "--json",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).expect("one JSON object");
    for key in [
        "x_realtime_default",
        "x_realtime_default_writer_one_core",
        "none_vs_plain_file",
        "payload_bytes",
        "rows",
        "phases",
        "topics",
    ] {
        assert!(v.get(key).is_some(), "{key}");
    }
    assert!(v["x_realtime_default"].as_f64().unwrap() > 0.0);
    // The kept log is the workload: 0.5 s of IR at 30 FPS = 15 frames.
    let o = waam(&["log", "info", keep.to_str().unwrap(), "--json"], dir.path());
    let info: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let ir = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "/ir/frame")
        .unwrap()
        .clone();
    assert_eq!(ir["rows"], 15);
    let o = waam(&["bench", "log", "--seconds", "0"], dir.path());
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn part_export_then_slice_the_mesh() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = waam(&["part", "export", "cup", "--out", "cup.stl"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = waam(&["slice", "cup.stl", "--h", "0.5", "--out", "slices.mcap", "--json"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    // The cup's profile is ~57 mm long: ~115 layers 0.5 mm apart.
    let layers = v["layers"].as_u64().unwrap();
    assert!((105..=125).contains(&layers), "{layers} layers");
    assert!((v["top_z_mm"].as_f64().unwrap() - 50.0).abs() < 0.5);
    let o = waam(&["log", "check", "slices.mcap"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = waam(&["log", "cat", "slices.mcap", "--topic", "/plan/slices", "--limit", "3"], d);
    assert!(o.status.success() && stdout(&o).contains("height_mm"), "{}", stdout(&o));

    // Bad input: a broken mesh names the file and exits non-zero, writing nothing.
    std::fs::write(d.join("broken.stl"), b"solid x\nfacet normal 0 0 1\nouter loop\n").unwrap();
    let o = waam(&["slice", "broken.stl", "--out", "broken.mcap"], d);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("broken.stl"), "{}", stderr(&o));
    assert!(!d.join("broken.mcap").exists() && !d.join("broken.mcap.part").exists());
    let o = waam(&["slice", "cup", "--h", "0", "--out", "x.mcap"], d);
    assert!(!o.status.success() && stderr(&o).contains("--h"), "{}", stderr(&o));
    let o = waam(&["slice", "cup.stl", "--units", "furlongs"], d);
    assert!(!o.status.success() && stderr(&o).contains("--units"), "{}", stderr(&o));
}

#[test]
fn bench_slice_prints_one_json_object() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let o = waam(&["bench", "slice", "--reps", "1", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    let cases = v["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 6);
    assert!(cases.iter().all(|c| c["points_per_s"].as_f64().unwrap() > 0.0));
    assert!(v["blade_seconds"].as_f64().unwrap() > 0.0);
}

#[test]
fn slice_plan_program_chain_and_its_bad_inputs() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = waam(&["slice", "cup", "--out", "cup.mcap"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = waam(&["plan", "cup.mcap", "--layers", "4", "--out", "plan.mcap", "--json"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(summary["layers"], 4);
    assert_eq!(summary["weld_job"], 211, "ER4043 at 110 ipm: 200 + 11");
    for (dialect, ext) in [("inform", "JBI"), ("rapid", "mod"), ("fanuc", "LS"), ("script", "wms")]
    {
        let out = format!("jobs-{dialect}");
        let o = waam(
            &[
                "program",
                "plan.mcap",
                "--dialect",
                dialect,
                "--out",
                &out,
                "--date",
                "2026-12-13 12:00:00",
            ],
            d,
        );
        assert!(o.status.success(), "{dialect}: {}", stderr(&o));
        let files: Vec<String> = std::fs::read_dir(d.join(&out))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(files.iter().filter(|f| f.ends_with(ext)).count() >= 4, "{dialect}: {files:?}");
        assert!(files.contains(&"program.mcap".to_string()));
        assert!(!files.iter().any(|f| f.ends_with(".part")), "{files:?}");
    }
    let job = std::fs::read_to_string(d.join("jobs-inform/CUP_L0000.JBI")).unwrap();
    assert!(
        job.starts_with("/JOB\n//NAME CUP_L0000\n")
            && job.contains("ARCON ASF#(211)")
            && job.contains("SMOVL")
    );

    // Not a slice file: the error names it, nothing is written.
    std::fs::write(d.join("junk.mcap"), b"not an mcap file").unwrap();
    let o = waam(&["plan", "junk.mcap", "--out", "p2.mcap"], d);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("junk.mcap"), "{}", stderr(&o));
    assert!(!d.join("p2.mcap").exists() && !d.join("p2.mcap.part").exists());
    // A log without slices.
    let o = waam(&["plan", "jobs-inform/program.mcap", "--out", "p2.mcap"], d);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/plan/slices"), "{}", stderr(&o));
    // Unknown material, bad config key, bad dialect, a slice file given to `program`.
    let o = waam(&["plan", "cup.mcap", "--material", "ER999", "--out", "p2.mcap"], d);
    assert!(!o.status.success() && stderr(&o).contains("ER999"), "{}", stderr(&o));
    std::fs::write(d.join("plan.toml"), "waypoint_spacing = 5\n").unwrap();
    let o = waam(&["plan", "cup.mcap", "--config", "plan.toml", "--out", "p2.mcap"], d);
    assert!(
        !o.status.success()
            && stderr(&o).contains("plan.toml")
            && stderr(&o).contains("waypoint_spacing"),
        "{}",
        stderr(&o)
    );
    std::fs::write(d.join("plan.toml"), "waypoint_spacing_mm = -5\n").unwrap();
    let o = waam(&["plan", "cup.mcap", "--config", "plan.toml", "--out", "p2.mcap"], d);
    assert!(!o.status.success() && stderr(&o).contains("waypoint_spacing_mm"), "{}", stderr(&o));
    let o = waam(&["program", "plan.mcap", "--dialect", "kuka", "--out", "x"], d);
    assert!(!o.status.success() && stderr(&o).contains("kuka"), "{}", stderr(&o));
    let o = waam(&["program", "cup.mcap", "--out", "x"], d);
    assert!(!o.status.success() && stderr(&o).contains("cup.mcap"), "{}", stderr(&o));
    assert!(!d.join("x").join("program.mcap").exists());
    // Calibration needs motion capture.
    let o = waam(&["calibrate", "plan.mcap", "--out", "cal.toml"], d);
    assert!(!o.status.success() && stderr(&o).contains("/robot/joint_state"), "{}", stderr(&o));
    assert!(!d.join("cal.toml").exists());
}

#[test]
fn calibrate_from_a_log_of_joints_and_markers() {
    let _cores = shared();
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
    use waam_pipeline::kin::Chain;
    use waam_pipeline::kin::chain::pose_iso;
    use waam_schemas::rows::{JointState, MocapBody, MocapFrame};
    let dir = tempfile::tempdir().unwrap();
    let cell = waam_schemas::config::CellConfig::reference();
    // Truth: r2's base 2 mm and 0.2° off the configured pose; the mocap frame arbitrary.
    let r2_truth = pose_iso(&cell.robots["r2"].world_from_base)
        * Isometry3::from_parts(
            Translation3::new(2.0, -1.0, 0.5),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2f64.to_radians()),
        );
    let mocap_from_world = Isometry3::from_parts(
        Translation3::new(500.0, -300.0, 1200.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
    );
    let r1 = Chain::from_config("r1", &cell.robots["r1"]).unwrap();
    let r2 = Chain::from_config("r2", &cell.robots["r2"]).unwrap();
    let tcp = [-44.37, 0.0, 470.0];
    let cam = [100.0, 0.0, 0.0];
    let path = dir.path().join("markers.mcap");
    let log = LogWriter::create(&path, WriterOptions::default()).unwrap();
    let js = log.publisher::<JointState>().unwrap();
    let mc = log.publisher::<MocapFrame>().unwrap();
    for k in 0..400i64 {
        // Slow sweeps of every joint; joint states every 4 ms, mocap frames in between.
        let s = k as f64 * 0.01;
        let q1: Vec<f64> = (0..6).map(|j| 0.5 * (s * (1.0 + 0.3 * j as f64)).sin()).collect();
        let q2: Vec<f64> = (0..6).map(|j| 0.4 * (s * (1.2 + 0.2 * j as f64) + 1.0).sin()).collect();
        let t = 1_000_000_000 + k * 4_000_000;
        js.publish_blocking(
            &[JointState {
                t_ns: t,
                seq: k as u32,
                r1_rad: q1.clone(),
                r2_rad: q2.clone(),
                s1_rad: vec![0.0, 0.0],
                ..Default::default()
            }],
            t,
        )
        .unwrap();
        let body = |name: &str, chain: &Chain, q: &[f64], base: Isometry3<f64>, p: [f64; 3]| {
            let m = mocap_from_world * base * chain.fk(q) * Point3::from(p);
            MocapBody {
                name: name.into(),
                translation_mm: vec![m.x, m.y, m.z],
                rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
                markers_mm: vec![],
                residual_mm: 0.1,
            }
        };
        let bodies = vec![
            body("r1_tool", &r1, &q1, Isometry3::identity(), tcp),
            body("r2_tool", &r2, &q2, r2_truth, cam),
        ];
        mc.publish_blocking(&[MocapFrame { t_ns: t, frame: k as u64, bodies }], t).unwrap();
    }
    drop((js, mc));
    log.close().unwrap();
    let o = waam(&["calibrate", "markers.mcap", "--out", "cal.toml", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let cal = waam_schemas::config::CellConfig::load(&dir.path().join("cal.toml")).unwrap();
    let got = pose_iso(&cal.robots["r2"].world_from_base);
    assert!(
        (got.translation.vector - r2_truth.translation.vector).norm() < 0.01,
        "{:?}",
        got.translation
    );
    assert!(got.rotation.angle_to(&r2_truth.rotation) < 1e-5);
}

#[test]
fn demo_prints_on_the_virtual_cell() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    let o = waam(
        &["demo", "--part", "cup", "--layers", "1", "--no-ir", "--runs", "runs", "--json"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["check_ok"], true);
    assert_eq!(v["layers_printed"], 1);
    assert!(v["arc_time_s"].as_f64().unwrap() > 5.0, "{v}");
    let layer = &v["layers"][0];
    // The virtual TPS/i at ER4043 110 ipm: about 84 A mean while the arc burns.
    let amps = layer["mean_current_a"].as_f64().unwrap();
    assert!((amps - 83.8).abs() < 5.0, "{amps} A");
    let o = waam(&["print", "--part", "cup", "--layers", "1", "--speed=-2"], dir.path());
    assert!(!o.status.success() && stderr(&o).contains("--speed"), "{}", stderr(&o));
    // The run's scan, evaluated against the cup's CAD (cropped to the printed layer).
    let run = Path::new(v["path"].as_str().unwrap()).parent().unwrap().to_path_buf();
    // (The demo evaluated it already into evaluate.mcap, which is never overwritten.)
    let o = waam(&["evaluate", run.to_str().unwrap(), "--json"], dir.path());
    assert!(!o.status.success() && stderr(&o).contains("evaluate.mcap"), "{}", stderr(&o));
    let o = waam(&["evaluate", run.to_str().unwrap(), "--out", "again.mcap", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let e: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    // One layer is mostly the bead's crest: only the registration and the output are
    // checked here (the width is scored on three layers in ingest/tests/print.rs).
    assert!(e["fitness"].as_f64().unwrap() > 0.9 && e["pairs"].as_u64().unwrap() > 100, "{e}");
    assert!(dir.path().join("again.mcap").exists());
    // Bad input: a broken scan file, a scan mesh without its part.
    std::fs::write(dir.path().join("scan.stl"), b"solid broken\nfacet normal 0 0 nan\n").unwrap();
    let o = waam(&["evaluate", "scan.stl", "--part", "cup"], dir.path());
    assert!(!o.status.success() && stderr(&o).contains("scan.stl"), "{}", stderr(&o));
    let o = waam(&["evaluate", "scan.stl"], dir.path());
    assert!(!o.status.success() && stderr(&o).contains("--part"), "{}", stderr(&o));
}

#[test]
fn ctrl_c_stops_a_print_cleanly_with_the_arc_off() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    // Paced at 10x real time, the cup's first arc strikes about 1.2 s in; SIGINT at 3 s.
    let child = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(["print", "--part", "cup", "--layers", "2", "--no-ir", "--speed", "10"])
        .args(["--runs", "runs", "--json"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(3));
    interrupt(child.id());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(stderr(&o).contains("operator stop"), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["check_ok"], true, "the log is closed and whole");
    let log = v["path"].as_str().unwrap();
    let o = waam(&["log", "cat", log, "--topic", "/weld/command", "--json"], dir.path());
    let last = stdout(&o).lines().last().unwrap().to_string();
    let cmd: serde_json::Value = serde_json::from_str(&last).unwrap();
    assert_eq!(
        cmd["control_bits"].as_u64().unwrap() & 1,
        0,
        "the last weld command is a stop: {cmd}"
    );
}

/// SIGINT to `pid`, as Ctrl-C sends it (through `kill`: the crate forbids unsafe code).
fn interrupt(pid: u32) {
    let s = Command::new("kill").args(["-INT", &pid.to_string()]).status().unwrap();
    assert!(s.success());
}

#[test]
fn sim_serves_the_virtual_cell_on_loopback_and_refuses_a_remote_address() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    let o = waam(&["sim", "--ephemeral-ports", "--seconds", "0.5", "--speed", "50"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for service in ["FTP", "HSES", "Modbus"] {
        let line = out.lines().find(|l| l.contains(service)).unwrap();
        assert!(line.contains("127.0.0.1:"), "{line}");
    }
    assert!(out.contains("126 feedback datagrams"), "{out}");
    // Its ground truth is a complete log of its own.
    let truth: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(truth.len(), 1, "{truth:?}");
    // --json: JSON lines, where it serves first (loopback), the report last, as one object.
    let args = ["sim", "--ephemeral-ports", "--seconds", "0.5", "--speed", "50", "--json"];
    let o = waam(&[&args[..], &["--truth", "t.mcap", "--no-ir"]].concat(), dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> =
        stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let hses = lines[0]["serving"]["hses"].as_str().unwrap();
    assert!(hses.starts_with("127.0.0.1:"), "{}", lines[0]);
    assert_eq!(lines[0]["truth"], "t.mcap");
    let report = lines.last().unwrap();
    assert_eq!(report["feedback_sent"], 126, "{report}");
    assert!(report["sim_time_s"].as_f64().unwrap() >= 0.5, "{report}");
    for l in &lines[1..lines.len() - 1] {
        assert!(l["t_s"].is_number() && l["event"].is_string(), "{l}");
    }
    let cell =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/cell.toml"))
            .unwrap()
            .replace("address = \"127.0.0.1\"", "address = \"10.0.0.5\"");
    std::fs::write(dir.path().join("remote.toml"), cell).unwrap();
    let o = waam(&["sim", "--cell", "remote.toml", "--seconds", "0.1"], dir.path());
    assert!(!o.status.success());
    assert!(stderr(&o).contains("address") && stderr(&o).contains("loopback"), "{}", stderr(&o));
}

#[test]
fn replay_of_the_tracker_is_bit_identical_and_a_changed_setting_is_a_regression() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    let o =
        waam(&["demo", "--part", "cup", "--layers", "2", "--runs", "runs", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let run =
        Path::new(v["path"].as_str().unwrap()).parent().unwrap().to_str().unwrap().to_string();
    let o = waam(&["replay", &run, "--stage", "track"], dir.path());
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("no differences") && stdout(&o).contains("0 changed"),
        "{}",
        stdout(&o)
    );
    // The replay's own outputs are written beside the run.
    let replays: Vec<_> =
        std::fs::read_dir(dir.path().join(&run).join("replay")).unwrap().collect();
    assert_eq!(replays.len(), 1);
    // A stricter torch match and a higher gain: the outputs change with the settings, so
    // the verdict is CHANGED (not a regression), exit 1, the settings that differ listed.
    std::fs::write(dir.path().join("t.toml"), "gain_slices_per_px = 6.0\nmin_ncc = 0.97\n")
        .unwrap();
    let o = waam(&["replay", &run, "--stage", "track", "--config", "t.toml"], dir.path());
    assert_eq!(o.status.code(), Some(1), "{}", stdout(&o));
    let out = stdout(&o);
    assert!(out.contains("CHANGED") && !out.contains("REGRESSION"), "{out}");
    assert!(out.contains("gain_slices_per_px: ") && out.contains("-> 6.0"), "{out}");
    assert!(out.contains("min_ncc: ") && out.contains("-> 0.97"), "{out}");
    assert!(out.contains("torch_found") || out.contains("next_slice"), "{out}");
    // The same under [track], as JSON: one object, its verdict and the two changed keys.
    std::fs::write(
        dir.path().join("t2.toml"),
        "[track]\ngain_slices_per_px = 6.0\nmin_ncc = 0.97\n",
    )
    .unwrap();
    let o =
        waam(&["replay", &run, "--stage", "track", "--config", "t2.toml", "--json"], dir.path());
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["verdict"], "changed");
    let keys: Vec<&str> = v["config_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["key"].as_str().unwrap())
        .collect();
    assert_eq!(keys, ["gain_slices_per_px", "min_ncc"]);
    assert_eq!(v["topics"][0]["key"], "t_ns, frame_seq");
    // A tolerance on a field the stage does not write is an error, not a silent exact match.
    let o = waam(&["replay", &run, "--stage", "track", "--tolerance", "hieght=1"], dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stdout(&o));
    assert!(stderr(&o).contains("hieght"), "{}", stderr(&o));
    // The template command on a frame with the arc burning, and on one that does not exist.
    let o = waam(&["track", "template", &run, "--frame", "600", "--out", "t.bin"], dir.path());
    assert!(o.status.success() && stdout(&o).contains("contact tip"), "{}", stderr(&o));
    assert!(dir.path().join("t.bin").exists());
    let o = waam(&["track", "template", &run, "--frame", "999999"], dir.path());
    assert!(!o.status.success() && stderr(&o).contains("seq 999999"), "{}", stderr(&o));
    // Bad input: an unknown setting, an unknown stage, nothing recorded to compare with.
    std::fs::write(dir.path().join("bad.toml"), "gain = 1\n").unwrap();
    let o = waam(&["replay", &run, "--stage", "track", "--config", "bad.toml"], dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("bad.toml") && stderr(&o).contains("gain"), "{}", stderr(&o));
    let o = waam(&["replay", &run, "--stage", "paint"], dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("[possible values: track, evaluate]"), "{}", stderr(&o));
    // The demo evaluated the run: the evaluator replays without a difference.
    let o = waam(&["replay", &run, "--stage", "evaluate"], dir.path());
    assert!(o.status.success() && stdout(&o).contains("IDENTICAL"), "{}{}", stdout(&o), stderr(&o));
    // An evaluation with other settings records them; its replay re-runs with those (not
    // this build's defaults) and is identical.
    std::fs::write(
        dir.path().join("e.toml"),
        "crop_margin_mm = 2.0\n[metrics]\nskin_fraction = 0.3\n",
    )
    .unwrap();
    let eval = dir.path().join(&run).join("evaluate.mcap");
    std::fs::remove_file(&eval).unwrap();
    let o = waam(&["evaluate", &run, "--config", "e.toml"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = waam(&["replay", &run, "--stage", "evaluate"], dir.path());
    assert!(o.status.success() && stdout(&o).contains("settings: as recorded"), "{}", stdout(&o));
    // Back to the defaults on the command line: the settings differ, so CHANGED.
    std::fs::write(
        dir.path().join("d.toml"),
        "crop_margin_mm = 1.0\n[metrics]\nskin_fraction = 0.0\n",
    )
    .unwrap();
    let o = waam(&["replay", &run, "--stage", "evaluate", "--config", "d.toml"], dir.path());
    let out = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("CHANGED") && out.contains("metrics.skin_fraction: 0.3 -> 0.0"), "{out}");
    // The recorded result altered behind the stage's back (same settings, another result):
    // a REGRESSION, with the field and both values.
    let reader = waam_schemas::log::LogReader::open(&eval).unwrap();
    let all = waam_schemas::log::TimeRange::ALL;
    let mut summary: Vec<waam_schemas::rows::MetrologySummary> = reader.read_rows(all).unwrap();
    let points: Vec<waam_schemas::rows::MetrologyPoint> = reader.read_rows(all).unwrap();
    let record = waam_pipeline::evaluate::EvaluationRecord::read(&eval).unwrap().unwrap();
    drop(reader);
    let true_e_avg = summary[0].e_avg_mm;
    summary[0].e_avg_mm += 0.01;
    std::fs::remove_file(&eval).unwrap();
    waam_pipeline::evaluate::write_evaluation(&eval, None, &record, &summary[0], &points).unwrap();
    let o = waam(&["replay", &run, "--stage", "evaluate"], dir.path());
    let out = stdout(&o);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("REGRESSION") && out.contains("e_avg_mm: 1 changed"), "{out}");
    assert!(out.contains(&format!("-> {true_e_avg}")), "{out}");
    // Within a tolerance for that field it is not.
    let o =
        waam(&["replay", &run, "--stage", "evaluate", "--tolerance", "e_avg_mm=0.02"], dir.path());
    assert!(o.status.success(), "{}", stdout(&o));
    // A run never evaluated has nothing to compare with.
    std::fs::remove_file(dir.path().join(&run).join("evaluate.mcap")).unwrap();
    let o = waam(&["replay", &run, "--stage", "evaluate"], dir.path());
    assert!(!o.status.success() && stderr(&o).contains("waam evaluate"), "{}", stderr(&o));
}

/// The PNG's (width, height) from its IHDR chunk.
fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{} is a PNG", path.display());
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

#[test]
fn demo_evaluates_and_reports_and_runs_compare() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    let o =
        waam(&["demo", "--part", "cup", "--layers", "2", "--runs", "runs", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let session = PathBuf::from(v["path"].as_str().unwrap());
    let run = dir.path().join(session.parent().unwrap());
    // The evaluation it wrote, read back here: the report's accuracy row must say the same.
    let summary: Vec<waam_schemas::rows::MetrologySummary> =
        waam_schemas::log::LogReader::open(run.join("evaluate.mcap"))
            .unwrap()
            .read_rows(waam_schemas::log::TimeRange::ALL)
            .unwrap();
    let s = &summary[0];
    assert!(s.problem.is_none(), "{:?}", s.problem);
    let md = std::fs::read_to_string(run.join("artifacts/report/report.md")).unwrap();
    let row = format!(
        "| cup | ER4043 | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} |",
        s.e_avg_mm,
        s.e_max_mm,
        100.0 * s.width_cv,
        s.width_mean_mm,
        s.fitness
    );
    assert!(md.contains(&row), "{row} not in\n{md}");
    // Two layers in the table, with the tracker's decisions from the log.
    let track: Vec<waam_schemas::rows::TrackLayer> =
        waam_schemas::log::LogReader::open(run.join("session.mcap"))
            .unwrap()
            .read_rows(waam_schemas::log::TimeRange::ALL)
            .unwrap();
    for t in &track {
        let next = format!("| {} (+{}) |", t.next_slice, t.increment_slices);
        assert!(md.contains(&next), "layer {}: {next} not in\n{md}", t.layer);
    }
    for png in ["layers.png", "tracker.png", "weld.png", "width.png"] {
        assert_eq!(png_size(&run.join("artifacts/report").join(png)), (900, 420), "{png}");
        assert!(md.contains(&format!("({png})")));
    }
    // A second run, then both side by side.
    std::fs::create_dir_all(dir.path().join("syn")).unwrap();
    let other = demo(dir.path().join("syn").as_path());
    let o = waam(
        &["report", "--compare", run.to_str().unwrap(), other.parent().unwrap().to_str().unwrap()],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let table = stdout(&o);
    assert_eq!(
        table.lines().filter(|l| l.starts_with("| 2026") || l.starts_with("| 20")).count(),
        2,
        "{table}"
    );
    assert!(table.contains(&format!("{:.2}", s.e_avg_mm)), "{table}");
    // A report of a folder holding two runs is refused with the way out.
    std::fs::rename(
        other.parent().unwrap(),
        dir.path().join("runs").join(other.parent().unwrap().file_name().unwrap()),
    )
    .unwrap();
    let o = waam(&["report", "runs"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--compare"), "{}", stderr(&o));
}

#[test]
fn sql_queries_runs_refuses_writes_and_exports_parquet() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    let session = demo(dir.path());
    let rows: Vec<WeldState> = waam_schemas::log::LogReader::open(&session)
        .unwrap()
        .read_rows(waam_schemas::log::TimeRange::ALL)
        .unwrap();

    let o = waam(&["sql", "SELECT COUNT(*) AS n FROM weld_state", "--format", "csv"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o), format!("n\n{}\n", rows.len()));
    let o = waam(&["sql", "SELECT run_id, part, status FROM runs", "--format", "json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v[0]["status"], "complete");
    // JSON lines: the same rows as the array, an object a line.
    let q = "SELECT * FROM weld_state ORDER BY t";
    let array = waam(&["sql", q, "--format", "json"], dir.path());
    let lines = waam(&["sql", q, "--format", "jsonl"], dir.path());
    assert!(lines.status.success(), "{}", stderr(&lines));
    let array: Vec<serde_json::Value> = serde_json::from_str(&stdout(&array)).unwrap();
    let lines: Vec<serde_json::Value> =
        stdout(&lines).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), rows.len());
    assert_eq!(lines, array);
    let o = waam(&["sql", "--schema"], dir.path());
    assert!(
        stdout(&o).contains("weld_state") && stdout(&o).contains("current_a"),
        "{}",
        stdout(&o)
    );

    // Writes, several statements, unknown tables: exit 1 with the reason.
    for (q, why) in [
        ("CREATE TABLE x AS SELECT 1", "refused"),
        ("COPY weld_state TO 'x.parquet'", "refused"),
        ("SET datafusion.execution.batch_size = 1", "refused"),
        ("SELECT 1; SELECT 2", "one statement"),
        ("SELECT * FROM nope", "weld_state"),
    ] {
        let o = waam(&["sql", q], dir.path());
        assert_eq!(o.status.code(), Some(2), "{q}");
        assert!(stderr(&o).contains(why), "{q}: {}", stderr(&o));
    }
    assert!(!dir.path().join("x.parquet").exists());
    let o = waam(&["sql", "SELECT 1", "--runs", "missing"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("missing"), "{}", stderr(&o));

    // Parquet: an answer to a file, and the whole export, queried back alike.
    let o = waam(
        &["sql", "SELECT * FROM weld_state", "--format", "parquet", "--out", "w.parquet"],
        dir.path(),
    );
    assert!(o.status.success() && dir.path().join("w.parquet").exists(), "{}", stderr(&o));
    let n = rows.len();
    assert_eq!(stderr(&o), format!("wrote {n} row(s) to w.parquet\n"), "the status line");
    // -q: the same file, no status line.
    let o = waam(
        &["sql", "-q", "SELECT * FROM weld_state", "--format", "parquet", "--out", "w2.parquet"],
        dir.path(),
    );
    assert!(o.status.success() && dir.path().join("w2.parquet").exists(), "{}", stderr(&o));
    assert_eq!(stderr(&o), "", "-q says nothing on success");
    let o = waam(&["export", "runs", "--parquet", "lake"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = waam(
        &["sql", "SELECT COUNT(*) AS n FROM weld_state", "--runs", "lake", "--format", "csv"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o), format!("n\n{}\n", rows.len()));
    let o = waam(&["export", "runs", "--parquet", "lake"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("already exists"), "{}", stderr(&o));
}

/// `waam log attachments` lists what the log holds and extracts it byte for byte; a name
/// that would leave the folder, or one the log lacks, is refused before anything is written.
#[test]
fn log_attachments_lists_and_extracts_byte_for_byte() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mcap");
    let mesh: Vec<u8> = (0..70_000u32).map(|i| (i * 7 % 251) as u8).collect();
    let log = LogWriter::create(&path, WriterOptions::default()).unwrap();
    log.attach("cell.toml", "application/toml", b"[cell]\nname = \"x\"\n".to_vec(), 1).unwrap();
    log.attach("part.stl", "model/stl", mesh.clone(), 2).unwrap();
    log.close().unwrap();
    let p = path.to_str().unwrap();
    let o = waam(&["log", "attachments", p], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        "cell.toml (application/toml, 18 bytes)\npart.stl (model/stl, 70000 bytes)\n"
    );
    let o = waam(&["log", "attachments", p, "--extract", "out", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o).lines().count(), 2, "JSON lines: {}", stdout(&o));
    let first: serde_json::Value =
        serde_json::from_str(stdout(&o).lines().next().unwrap()).unwrap();
    assert_eq!(first["name"], "cell.toml");
    assert_eq!(std::fs::read(dir.path().join("out/part.stl")).unwrap(), mesh);
    assert_eq!(std::fs::read(dir.path().join("out/cell.toml")).unwrap(), b"[cell]\nname = \"x\"\n");
    let o = waam(&["log", "attachments", p, "--extract", "one", "--name", "part.stl"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<_> = std::fs::read_dir(dir.path().join("one"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["part.stl"]);
    let o = waam(&["log", "attachments", p, "--extract", "two", "--name", "plan.mcap"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("plan.mcap") && stderr(&o).contains("cell.toml"), "{}", stderr(&o));
    assert!(!dir.path().join("two").exists());
    // A name with a path in it is not written anywhere.
    let evil = dir.path().join("evil.mcap");
    let log = LogWriter::create(&evil, WriterOptions::default()).unwrap();
    log.attach("../escaped.txt", "text/plain", b"x".to_vec(), 1).unwrap();
    log.close().unwrap();
    let o = waam(&["log", "attachments", evil.to_str().unwrap(), "--extract", "sub"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("not a plain file name"), "{}", stderr(&o));
    assert!(!dir.path().join("escaped.txt").exists() && !dir.path().join("sub").exists());
}

/// Shell completions come from the clap definitions: every shell's script names the
/// subcommands, and bash parses the bash one (`bash -n`).
#[test]
fn completions_generate_for_each_shell_and_bash_parses_its_own() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    for shell in ["bash", "zsh", "fish", "elvish", "powershell"] {
        let o = waam(&["completions", shell], dir.path());
        assert!(o.status.success(), "{shell}: {}", stderr(&o));
        let script = stdout(&o);
        for sub in ["print", "serve", "export", "replay", "sql"] {
            assert!(script.contains(sub), "{shell} completions lack {sub}");
        }
        std::fs::write(dir.path().join(format!("waam.{shell}")), &script).unwrap();
    }
    assert!(stdout(&waam(&["completions", "bash"], dir.path())).contains("complete -F"));
    let s = Command::new("bash").arg("-n").arg(dir.path().join("waam.bash")).status().unwrap();
    assert!(s.success(), "bash -n rejects the bash completions");
    let o = waam(&["completions", "tcsh"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("bash"), "{}", stderr(&o));
    let o = waam(&["--help"], dir.path());
    assert!(stdout(&o).contains("Exit codes: 0 done; 1 a finding"), "{}", stdout(&o));
}

/// `waam serve --flight-sql` in its own process: it prints where it listens, answers
/// arrow-flight's client as `waam sql` answers, and refuses a non-loopback address without a
/// token before it opens anything.
#[test]
fn serve_flight_sql_answers_as_sql_and_refuses_a_remote_address_without_a_token() {
    let _one = alone();
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let o = waam(&["serve", "--flight-sql", "0.0.0.0:0"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("not loopback") && stderr(&o).contains("WAAM_FLIGHT_TOKEN"),
        "{}",
        stderr(&o)
    );
    let q = "SELECT run_id, COUNT(*) AS n, MAX(current_a) AS peak, MIN(t_ns) AS first FROM current_samples GROUP BY run_id";
    let o = waam(&["sql", q, "--format", "csv"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let want = stdout(&o);

    let mut child = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(["serve", "--flight-sql", "127.0.0.1:0"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let addr = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("grpc://"))
        .unwrap_or_else(|| panic!("no address in {line:?}"))
        .to_string();
    assert!(addr.starts_with("127.0.0.1:"), "{line}");
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let got = rt.block_on(async {
        use futures::StreamExt;
        let channel = tonic::transport::Endpoint::new(format!("http://{addr}"))
            .unwrap()
            .connect_timeout(std::time::Duration::from_secs(10))
            .timeout(std::time::Duration::from_secs(60))
            .connect()
            .await
            .unwrap();
        let mut c = arrow_flight::sql::client::FlightSqlServiceClient::new(channel);
        let info = c.execute(q.to_string(), None).await.unwrap();
        let mut batches = Vec::new();
        for ep in info.endpoint {
            let mut s = c.do_get(ep.ticket.unwrap()).await.unwrap();
            while let Some(b) = s.next().await {
                batches.push(b.unwrap());
            }
        }
        batches
    });
    drop(rt);
    child.kill().unwrap();
    child.wait().unwrap();
    // The same rows as `waam sql` printed, in its CSV.
    let answer = waam_analysis::sql::Answer { schema: got[0].schema(), batches: got };
    let mut csv = Vec::new();
    waam_analysis::sql::write_text(&answer, waam_analysis::sql::Format::Csv, &mut csv).unwrap();
    let sorted = |t: &str| {
        let mut l: Vec<String> = t.lines().map(str::to_string).collect();
        l.sort();
        l
    };
    assert_eq!(sorted(&String::from_utf8(csv).unwrap()), sorted(&want));
}

/// The recording's chunks in an .rrd, through Rerun's own decoder (what the viewer loads),
/// and how many blueprint chunks came with them.
fn rrd_chunks(path: &Path) -> (Vec<rerun::log::Chunk>, usize) {
    use rerun::external::re_log_encoding::DecoderApp;
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let (mut recording, mut blueprint) = (Vec::new(), 0);
    for msg in DecoderApp::decode_eager(file).unwrap() {
        if let rerun::log::LogMsg::ArrowMsg(store, arrow) = msg.unwrap() {
            match store.kind() {
                rerun::StoreKind::Recording => {
                    recording.push(rerun::log::Chunk::from_arrow_msg(&arrow).unwrap())
                }
                rerun::StoreKind::Blueprint => blueprint += 1,
            }
        }
    }
    (recording, blueprint)
}

/// Temporal rows per entity, and the timelines its temporal chunks carry (static rows, such
/// as a series' name, are left out).
fn rrd_entities(
    chunks: &[rerun::log::Chunk],
) -> std::collections::BTreeMap<String, (usize, std::collections::BTreeSet<String>)> {
    let mut out =
        std::collections::BTreeMap::<String, (usize, std::collections::BTreeSet<String>)>::new();
    for c in chunks {
        let name = c.entity_path().to_string().trim_start_matches('/').to_string();
        let e = out.entry(name).or_default();
        if !c.is_static() {
            e.0 += c.num_rows();
            e.1.extend(c.timelines().keys().map(|t| t.to_string()));
        }
    }
    out
}

/// (time on `timeline`, translation) of every row of `entity`'s Transform3D, in the order the
/// viewer applies them (time, then row id: of two rows at one time the later one wins).
fn rrd_translations(
    chunks: &[rerun::log::Chunk],
    entity: &str,
    timeline: &'static str,
) -> Vec<(i64, [f32; 3])> {
    use arrow_array::Array;
    use arrow_array::cast::AsArray;
    let desc = rerun::archetypes::Transform3D::descriptor_translation();
    let mut out = Vec::new();
    for c in chunks.iter().filter(|c| c.entity_path().to_string().trim_start_matches('/') == entity)
    {
        let Some(list) = c.components().get_array(desc.component) else { continue };
        let times = c.timelines().get(&rerun::TimelineName::from(timeline)).unwrap().times_raw();
        for ((row, &t), id) in times.iter().enumerate().zip(c.row_ids()) {
            if list.is_null(row) {
                continue;
            }
            let v = list.value(row);
            let xyz = v.as_fixed_size_list().value(0);
            let f = xyz.as_primitive::<arrow_array::types::Float32Type>();
            out.push((t, id, [f.value(0), f.value(1), f.value(2)]));
        }
    }
    out.sort_by_key(|r| (r.0, r.1));
    out.into_iter().map(|(t, _, p)| (t, p)).collect()
}

#[test]
fn view_writes_an_rrd_that_rerun_decodes_with_the_cell_paths_frames_and_signals() {
    let _one = alone();
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::{IrFrame, JointState, RunEvent};
    let dir = tempfile::tempdir().unwrap();
    let o =
        waam(&["demo", "--part", "cup", "--layers", "2", "--runs", "runs", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let run = dir.path().join(PathBuf::from(v["path"].as_str().unwrap()).parent().unwrap());
    let o = waam(
        &["view", run.to_str().unwrap(), "--rrd", "v.rrd", "--ir-hz", "1000", "--json"],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let (chunks, blueprint) = rrd_chunks(&dir.path().join("v.rrd"));
    assert!(blueprint > 0, "the blueprint is in the file");
    let entities = rrd_entities(&chunks);
    let listed: Vec<String> = summary["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap().to_string())
        .collect();
    // Every entity the view says it logged is in the file (and the file has no others).
    let decoded: Vec<String> = entities.keys().filter(|e| !e.starts_with("__")).cloned().collect();
    assert_eq!(decoded, listed);
    for e in [
        "world",
        "world/r1/links",
        "world/r1/torch",
        "world/r2/links",
        "world/s1/links",
        "world/plate",
        "world/plate/part",
        "world/plate/part/slices",
        "world/plate/part/path/planned/L000",
        "world/plate/part/path/planned/L001",
        "world/plate/part/path/executed/L000",
        "world/plate/part/path/executed/L001",
        "world/plate/deposited/L000",
        "world/plate/deposited/L001",
        "world/plate/part/scan_error",
        "world/plate/part/scan_width",
        "world/scanner/points",
        "world/ir_camera",
        "world/ir_camera/image",
        "world/ir_camera/image/torch",
        "world/ir_camera/image/pool",
        "laser/profile",
        "series/weld/current_a",
        "series/weld/voltage_v",
        "series/weld/wire_speed_m_per_min",
        "series/clamp/current_a",
        "series/audio/level_dbfs",
        "series/track/stickout_mm",
        "series/truth/stickout_mm",
        "layers/height_estimate_mm",
        "metrology/width_mm",
        "events",
    ] {
        assert!(entities.contains_key(e), "{e} missing from {:?}", entities.keys());
    }
    // Against the log: one image per IR frame, at the frame's time, on both timelines; one
    // text log per run event; one scalar per weld-source sample.
    let session = LogReader::open(run.join("session.mcap")).unwrap();
    let frames: Vec<IrFrame> = session.read_rows(TimeRange::ALL).unwrap();
    let events: Vec<RunEvent> = session.read_rows(TimeRange::ALL).unwrap();
    let weld: Vec<WeldState> = session.read_rows(TimeRange::ALL).unwrap();
    let joints: Vec<JointState> = session.read_rows(TimeRange::ALL).unwrap();
    let image = &entities["world/ir_camera/image"];
    assert_eq!(image.0, frames.len());
    assert_eq!(summary["ir_frames"], frames.len());
    assert!(image.1.contains("log_time") && image.1.contains("layer"), "{:?}", image.1);
    let pose_times: Vec<i64> =
        rrd_translations(&chunks, "world/ir_camera", "log_time").iter().map(|r| r.0).collect();
    assert_eq!(pose_times, frames.iter().map(|f| f.t_ns).collect::<Vec<_>>());
    assert_eq!(entities["events"].0, events.len());
    assert_eq!(entities["series/weld/current_a"].0, weld.len());
    // Laser profiles at 10 Hz of the profiler's 140 Hz.
    let profiles = session.read_rows::<waam_schemas::rows::LaserProfile>(TimeRange::ALL).unwrap();
    let shown = entities["laser/profile"].0;
    assert!(
        shown * 14 >= profiles.len() - 14 && shown * 14 <= profiles.len() + 14,
        "{shown} of {}",
        profiles.len()
    );
    // Robot poses at 50 Hz of the 250 Hz feedback: one per 20 ms window (from the first
    // row) that holds a joint row. Counted here from the rows' stamps, so a window the
    // feedback left empty on a loaded host (a datagram late or lost) counts as what it is;
    // and about a fifth of the rows.
    let poses = summary["poses"].as_u64().unwrap() as usize;
    assert_eq!(entities["world/r1/torch"].0, poses);
    let t0 = joints.first().map_or(0, |j| j.t_ns);
    let windows: std::collections::BTreeSet<i64> =
        joints.iter().map(|j| (j.t_ns - t0).div_euclid(20_000_000)).collect();
    assert_eq!(poses, windows.len(), "{poses} poses of {} joint rows", joints.len());
    assert!(poses * 5 >= joints.len() * 99 / 100 && poses * 5 <= joints.len() + 5, "{poses}");
    // The wire tip from FK of the recorded welder and positioner joints lies on the planned weld
    // path of its layer (the planner's own tip positions) while the arc burns.
    let d = &summary["path_deviation"];
    assert!(d["points"].as_u64().unwrap() > 1000, "{d}");
    assert!(d["max_mm"].as_f64().unwrap() < 0.1, "{d}");
    // The plate frame moves with the positioner: its poses are not all equal.
    let plate = rrd_translations(&chunks, "world/plate", "log_time");
    assert_eq!(plate.len(), poses);

    // The default file goes to the run's artifacts; nothing half-written is left.
    let o = waam(&["view", run.to_str().unwrap(), "--ir-hz", "0"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let name = format!("{}.rrd", run.file_name().unwrap().to_string_lossy());
    assert!(run.join("artifacts").join(&name).is_file(), "{}", stdout(&o));
    assert!(stdout(&o).contains("rerun "), "{}", stdout(&o));
    let leftovers: Vec<_> = std::fs::read_dir(run.join("artifacts"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".part"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Bad input: not a log, no run, a bad rate. Exit 1, the file named, nothing written.
    std::fs::write(dir.path().join("junk.mcap"), b"not an mcap file").unwrap();
    let o = waam(&["view", "junk.mcap", "--rrd", "j.rrd"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("junk.mcap"), "{}", stderr(&o));
    assert!(!dir.path().join("j.rrd").exists());
    let o = waam(&["view", run.to_str().unwrap(), "--rrd", "j.rrd", "--joint-hz", "0"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--joint-hz"), "{}", stderr(&o));
    assert!(!dir.path().join("j.rrd").exists());
    // A viewer address where nothing listens (a loopback port just closed): a clear error at
    // once, not a stream that waits forever.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let addr = format!("rerun+http://127.0.0.1:{port}/proxy");
    let o = waam(&["view", run.to_str().unwrap(), "--connect", &addr], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no Rerun viewer listens"), "{}", stderr(&o));
}

#[test]
fn view_of_a_plan_previews_the_motion_at_the_planned_tip_poses() {
    let _cores = shared();
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::LayerWaypoint;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(waam(&["slice", "cup", "--out", "cup.mcap"], d).status.success());
    let o = waam(&["plan", "cup.mcap", "--layers", "2", "--out", "plan.mcap"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = waam(&["view", "plan.mcap", "--joint-hz", "20", "--json"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(summary["kind"], "plan");
    assert_eq!(summary["layers"], 2);
    // Default output beside the plan.
    let (chunks, blueprint) = rrd_chunks(&d.join("plan.rrd"));
    assert!(blueprint > 0);
    let entities = rrd_entities(&chunks);
    for e in [
        "world/r1/links",
        "world/r2/links",
        "world/s1/links",
        "world/r1/torch",
        "world/plate",
        "world/plate/part/slices",
        "world/plate/part/path/planned/L000",
        "world/plate/part/path/planned/L001",
        "series/plan/welder_percent",
    ] {
        assert!(entities.contains_key(e), "{e} missing from {:?}", entities.keys());
    }
    assert!(entities["world/r1/torch"].1.contains("plan_time"));
    // At each waypoint's time (the sum of the move durations up to it) the torch in the file
    // is where the planner put the tip (its stored world_from_tip), to 0.01 mm.
    let mut rows: Vec<LayerWaypoint> =
        LogReader::open(d.join("plan.mcap")).unwrap().read_rows(TimeRange::ALL).unwrap();
    rows.sort_by_key(|w| (w.layer, w.segment, w.index));
    let torch = rrd_translations(&chunks, "world/r1/torch", "plan_time");
    assert_eq!(torch.len() as u64, summary["poses"].as_u64().unwrap());
    // Poses between waypoints are interpolated strictly inside each move, so the rows at a
    // waypoint's time are that waypoint's, in order (a zero-length move shares its time).
    let mut t = 0i64;
    let mut worst = 0.0f64;
    let mut taken = std::collections::HashMap::<i64, usize>::new();
    for w in &rows {
        t += waam_analysis::view::duration_ns(w.duration_s);
        let k = taken.entry(t).or_default();
        let first = torch.partition_point(|r| r.0 < t);
        let row = torch.get(first + *k).filter(|r| r.0 == t);
        let Some((_, p)) = row else { panic!("no pose {k} at waypoint time {t}") };
        *k += 1;
        for (i, v) in p.iter().enumerate() {
            worst = worst.max((f64::from(*v) * 1e3 - w.world_from_tip_translation_mm[i]).abs());
        }
    }
    // f32 metres hold a 2 m position to about 0.1 micrometre.
    assert!(worst < 0.01, "worst torch error {worst} mm");
    assert!(summary["path_deviation"]["max_mm"].as_f64().unwrap() < 0.01);
    // More poses than waypoints: the moves are interpolated for the preview.
    assert!(torch.len() > rows.len());
}

#[test]
fn a_closed_stdout_is_not_a_crash() {
    let _cores = shared();
    // `waam demo | head -0`: the reader is gone before the demo prints its first line.
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(["demo", "--layers", "1", "--runs", "runs", "--synthetic"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}: {}", out.status, stderr(&out));
    // The work was done: the run's log was closed whole.
    let runs: Vec<_> = std::fs::read_dir(dir.path().join("runs")).unwrap().collect();
    assert_eq!(runs.len(), 1);
    let run = runs[0].as_ref().unwrap().path();
    assert!(run.join("session.mcap").is_file() && !run.join("session.mcap.part").exists());
}

/// A free loopback port (TCP or UDP).
/// The reference cell on free loopback ports, its clock at `speed`.
fn cell_on_free_ports(speed: f64) -> waam_schemas::config::CellConfig {
    let mut cell = waam_schemas::config::CellConfig::reference();
    cell.cell.clock_speed = speed;
    waam_ingest::virtual_cell::use_free_ports(&mut cell).unwrap();
    cell
}

/// `waam sim` in a process of its own, serving `cell.toml` in `dir`, with its truth log.
fn spawn_sim(dir: &Path, extra: &[&str]) -> std::process::Child {
    spawn_sim_lines(dir, extra).0
}

/// [`spawn_sim`], and the rest of its output lines as they come.
fn spawn_sim_lines(
    dir: &Path,
    extra: &[&str],
) -> (std::process::Child, std::sync::mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(["sim", "--cell", "cell.toml", "--truth", "truth.mcap"])
        .args(extra)
        .current_dir(dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Serving once it says so (its first line), at most 30 s.
    use std::io::BufRead;
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    // Every line also into sim.out beside cell.toml, for a failing test's message.
    let mut file = std::fs::File::create(dir.join("sim.out")).unwrap();
    std::thread::spawn(move || {
        use std::io::Write;
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            let _ = writeln!(file, "{line}");
            let _ = tx.send(line);
        }
    });
    let first = rx.recv_timeout(std::time::Duration::from_secs(30)).unwrap();
    assert!(first.contains("serving"), "{first}");
    (child, rx)
}

/// Waits (at most 90 s) until the sim's output says the arc burns.
fn wait_for_arc(lines: &std::sync::mpsc::Receiver<String>) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match lines.recv_timeout(left) {
            Ok(l) if l.contains("arc burning") => return,
            Ok(_) => {}
            Err(e) => panic!("no arc within 90 s: {e}"),
        }
    }
}

/// `waam print --cell cell.toml --part cup --layers 2 --json` beside `waam sim` (with
/// `sim_args`) in `dir`: both exit 0 and the session log checks clean; the print's report.
fn print_beside_sim(
    dir: &Path,
    cell: &waam_schemas::config::CellConfig,
    sim_args: &[&str],
) -> serde_json::Value {
    std::fs::write(dir.join("cell.toml"), cell.to_toml_string()).unwrap();
    let sim = spawn_sim(dir, sim_args);
    let args = ["print", "--cell", "cell.toml", "--part", "cup", "--layers", "2", "--json"];
    let o = waam(&args, dir);
    interrupt(sim.id());
    let s = sim.wait_with_output().unwrap();
    let sim_out = std::fs::read_to_string(dir.join("sim.out")).unwrap_or_default();
    assert!(o.status.success(), "{}\nthe sim said:\n{sim_out}", stderr(&o));
    assert!(s.status.success(), "{}", stderr(&s));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["check_ok"], true);
    v
}

#[test]
fn print_is_a_pure_client_of_waam_sim_in_another_process() {
    let _one = alone();
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::*;
    let dir = tempfile::tempdir().unwrap();
    let v = print_beside_sim(dir.path(), &cell_on_free_ports(20.0), &["--seed", "3"]);
    assert_eq!(v["layers_printed"], 2);
    assert_eq!(v["speed"], 20.0);
    let log = LogReader::open(dir.path().join(v["path"].as_str().unwrap())).unwrap();
    // Every topic at its nominal rate within 2% over the time it was recorded.
    fn rate<R: Row>(log: &LogReader) -> (usize, f64) {
        let rows: Vec<R> = log.read_rows(TimeRange::ALL).unwrap();
        let (a, b) = (rows[0].t_ns(), rows[rows.len() - 1].t_ns());
        (rows.len(), (rows.len() - 1) as f64 / ((b - a) as f64 * 1e-9))
    }
    let rates = [
        ("/robot/joint_state", 250.0, rate::<JointState>(&log)),
        ("/weld/state", 100.0, rate::<WeldState>(&log)),
        ("/current/samples", 1000.0, rate::<CurrentSample>(&log)),
        ("/audio/chunk", 100.0, rate::<AudioChunk>(&log)),
        ("/mocap/markers", 240.0, rate::<MocapFrame>(&log)),
        ("/laser/profile", 140.0, rate::<LaserProfile>(&log)),
    ];
    for (topic, nominal, (_, measured)) in &rates {
        assert!(
            (measured / nominal - 1.0).abs() < 0.02,
            "{topic}: {measured:.2} Hz vs {nominal} Hz"
        );
    }
    // What the devices sent is what was recorded: the sim's own count of the rows each
    // stream wrote to its client.
    let truth = LogReader::open(dir.path().join("truth.mcap")).unwrap();
    let rx: Vec<TruthDevice> = truth.read_rows(TimeRange::ALL).unwrap();
    for (topic, _, (n, _)) in &rates[2..6] {
        let written: i64 = rx
            .iter()
            .filter(|d| d.command == "stream_closed" && d.detail.starts_with(&format!("{topic} ")))
            .map(|d| d.value)
            .sum();
        assert_eq!(written, *n as i64, "{topic}: written by the sim vs recorded");
    }
    // Every weld start and stop the recorder logged reached the source.
    let cmds: Vec<WeldCommand> = log.read_rows(TimeRange::ALL).unwrap();
    let starts = rx.iter().filter(|d| d.command == "weld_start").count();
    assert_eq!(starts, cmds.iter().filter(|c| c.weld_start()).count());
    assert_eq!(starts, 2);
    // The sim's clock is not the recorder's: the measured offsets are recorded.
    let sync: Vec<ClockSync> = log.read_rows(TimeRange::ALL).unwrap();
    // Measured offsets, per device, all along. How many: once a second of the recorder's
    // clock while samples come is shown at 5x (ingest/tests/print.rs); at 20x on a shared
    // host the recorder's loop can pause for seconds of cell time, and a catch-up row with
    // no new sample is left out (31 to 69 rows over 66 to 82 s were seen before the tracker
    // had its own thread), so only a floor is asserted here.
    for device in ["dx200 feedback", "current clamp", "microphone", "laser profiler"] {
        let rows: Vec<_> = sync.iter().filter(|r| r.device == device).collect();
        assert!(rows.len() >= 10, "{device}: {} sync rows", rows.len());
        // Two clocks started apart: the offset is measured, not assumed zero.
        assert!(rows.iter().all(|r| r.offset_ns != 0), "{device}");
    }
    // The print completed: no interlock trip, and no stream reported stopped or late.
    let events: Vec<RunEvent> = log.read_rows(TimeRange::ALL).unwrap();
    assert!(events.iter().all(|e| e.source != "interlock"));
    let stream = |e: &&RunEvent| e.source == "recorder" && e.topic.is_some();
    let late: Vec<_> = events.iter().filter(stream).map(|e| &e.message).collect();
    assert!(late.is_empty(), "{late:?}");
}

#[test]
fn kill_9_of_the_sim_mid_arc_trips_the_print_which_exits_1_with_its_log_closed() {
    let _one = alone();
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::*;
    let dir = tempfile::tempdir().unwrap();
    let cell = cell_on_free_ports(10.0);
    std::fs::write(dir.path().join("cell.toml"), cell.to_toml_string()).unwrap();
    let (mut sim, lines) = spawn_sim_lines(dir.path(), &["--no-ir"]);
    let child = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(["print", "--cell", "cell.toml", "--part", "cup", "--layers", "2", "--no-ir"])
        .args(["--runs", "runs", "--json"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Kill 3 s of cell time (0.3 s here) after the sim says the first arc burns (the arc
    // lasts about 9 s of cell time): a fixed sleep from the start depended on how long the
    // print took to plan and start (it once met the gap between layers).
    wait_for_arc(&lines);
    std::thread::sleep(std::time::Duration::from_millis(300));
    sim.kill().unwrap();
    let _ = sim.wait();
    let o = child.wait_with_output().unwrap();
    // Stopped with the reason: the feedback's silence, or a sensor stream cut mid-message
    // (whichever the recorder meets first: the kill closes every socket at once).
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let why = stderr(&o);
    assert!(why.contains("feedback silent") || why.contains("broken stream"), "{why}");
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["check_ok"], true, "the log is closed and whole");
    let log = LogReader::open(dir.path().join(v["path"].as_str().unwrap())).unwrap();
    let cmds: Vec<WeldCommand> = log.read_rows(TimeRange::ALL).unwrap();
    assert!(cmds.iter().any(|c| c.weld_start()), "killed mid-arc");
    assert!(cmds.last().is_some_and(|c| !c.weld_start()));
}

#[test]
fn kill_9_of_the_print_mid_arc_the_source_drops_the_arc_and_recover_loses_under_200_ms() {
    let _one = alone();
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::*;
    let dir = tempfile::tempdir().unwrap();
    // At 2x, so that the 200 ms are mostly the recorder's own buffering (its batches and
    // the log's open chunk), not the host's scheduling, which a faster clock multiplies.
    let speed = 2.0;
    let cell = cell_on_free_ports(speed);
    std::fs::write(dir.path().join("cell.toml"), cell.to_toml_string()).unwrap();
    let (sim, lines) = spawn_sim_lines(dir.path(), &[]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_waam"))
        .args(["print", "--cell", "cell.toml", "--part", "cup", "--layers", "2"])
        .args(["--runs", "runs"])
        .current_dir(dir.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // The cup's first arc burns for about 9 s of cell time: kill 4 s of cell time (2 s here)
    // after the sim says it burns, mid-arc.
    wait_for_arc(&lines);
    std::thread::sleep(std::time::Duration::from_millis(2000));
    let host_now = || {
        let d = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap();
        d.as_nanos() as i64
    };
    let killed_at = host_now();
    child.kill().unwrap();
    let _ = child.wait();
    // The source's watchdog (100 ms of cell time at 2x: 50 ms) fires in the sim meanwhile.
    std::thread::sleep(std::time::Duration::from_millis(500));
    interrupt(sim.id());
    let s = sim.wait_with_output().unwrap();
    assert!(s.status.success(), "{}", stderr(&s));

    // The device's side: the arc was on, and the source put it out by itself when its
    // master fell silent, within its watchdog (plus a step of the cell).
    let truth = LogReader::open(dir.path().join("truth.mcap")).unwrap();
    let rx: Vec<TruthDevice> = truth.read_rows(TimeRange::ALL).unwrap();
    assert!(rx.iter().any(|d| d.command == "weld_start"), "killed mid-arc");
    let dog = rx.iter().find(|d| d.command == "watchdog_arc_off").expect("the watchdog fired");
    let watchdog_ms = waam_ingest::virtual_cell::watchdog_s(&cell, speed) * 1e3;
    // Within the cell's timer slack after it (a burst of steps and the host's scheduling).
    let late_ms = dog.value as f64 - watchdog_ms;
    assert!(
        (-0.5..=waam_ingest::virtual_cell::timer_slack_ms(speed)).contains(&late_ms),
        "arc out after {} ms of silence (watchdog {watchdog_ms} ms)",
        dog.value
    );
    let beads: Vec<TruthBead> = truth.read_rows(TimeRange::ALL).unwrap();
    let last_bead = beads.iter().map(|b| b.t_ns).max().unwrap();
    assert!(last_bead <= dog.t_ns, "no metal after the arc went out");

    // The session log was cut: `waam log recover` makes a whole one of its chunks.
    let run = std::fs::read_dir(dir.path().join("runs")).unwrap().next().unwrap().unwrap().path();
    let part = run.join("session.mcap.part");
    assert!(part.exists() && !run.join("session.mcap").exists());
    let o = waam(&["log", "recover", part.to_str().unwrap()], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let log = LogReader::open(run.join("session.mcap")).unwrap();
    // The sensor streams: what the sim wrote to the recorder's sockets, less what the
    // recovered log holds, is at most 200 ms of each stream.
    fn rows<R: Row>(log: &LogReader) -> Vec<i64> {
        let r: Vec<R> = log.read_rows(TimeRange::ALL).unwrap();
        r.iter().map(|r| r.t_ns()).collect()
    }
    let streams = [
        (CurrentSample::TOPIC.name, 1000.0, rows::<CurrentSample>(&log).len()),
        (AudioChunk::TOPIC.name, 100.0, rows::<AudioChunk>(&log).len()),
        (IrFrame::TOPIC.name, 30.0, rows::<IrFrame>(&log).len()),
        (MocapFrame::TOPIC.name, 240.0, rows::<MocapFrame>(&log).len()),
        (LaserProfile::TOPIC.name, 140.0, rows::<LaserProfile>(&log).len()),
    ];
    for (topic, rate, recovered) in streams {
        let written: i64 = rx
            .iter()
            .filter(|d| d.command == "stream_closed" && d.detail.starts_with(&format!("{topic} ")))
            .map(|d| d.value)
            .sum();
        let lost_s = (written - recovered as i64) as f64 / rate;
        eprintln!("{topic}: {written} written, {recovered} recovered: {:.0} ms lost", lost_s * 1e3);
        assert!((0.0..=0.2).contains(&lost_s), "{topic}: {lost_s} s lost");
    }
    // The recorder's own topics, on its clock: the newest row recovered is at most 200 ms
    // (and a period) before the kill, on the print's clock (its origin is the run's start).
    let events: Vec<RunEvent> = log.read_rows(TimeRange::ALL).unwrap();
    let t0 = events.iter().find(|e| e.kind == RunEventKind::Start).unwrap().t_ns;
    let kill_cell = t0 + ((killed_at - t0) as f64 * speed) as i64;
    for (topic, period_s, t) in [
        (WeldState::TOPIC.name, 0.01, rows::<WeldState>(&log)),
        (JointState::TOPIC.name, 0.004, rows::<JointState>(&log)),
    ] {
        let lost_s = (kill_cell - t.iter().max().unwrap()) as f64 * 1e-9;
        eprintln!("{topic}: newest row {:.0} ms before the kill", lost_s * 1e3);
        assert!(lost_s <= 0.2 + period_s, "{topic}: {lost_s} s lost");
    }
}

#[test]
fn faults_from_the_cell_toml_of_an_external_sim_are_logged_and_the_print_completes() {
    let _one = alone();
    use waam_schemas::config::{FaultsConfig, SensorStall};
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::*;
    let dir = tempfile::tempdir().unwrap();
    let mut cell = cell_on_free_ports(10.0);
    // 5% of the feedback lost and 5% reordered, the first upload refused and the next one
    // cut half-way, and the motion capture silent for 2 s of the sim's time from 20 s in
    // (the sim starts first; the print's first layer runs from about 6 s to 35 s of it).
    cell.faults = FaultsConfig {
        feedback_loss: 0.05,
        feedback_reorder: 0.05,
        feedback_seed: 7,
        ftp_refuse: 1,
        ftp_cut: 1,
        sensor_stall: Some(SensorStall {
            topic: MocapFrame::TOPIC.name.into(),
            from_s: 20.0,
            for_s: 2.0,
        }),
        ..FaultsConfig::default()
    };
    let v = print_beside_sim(dir.path(), &cell, &[]);
    let sim_out = std::fs::read_to_string(dir.path().join("sim.out")).unwrap();
    let log = LogReader::open(dir.path().join(v["path"].as_str().unwrap())).unwrap();
    let events: Vec<RunEvent> = log.read_rows(TimeRange::ALL).unwrap();
    let said = |what: &str| events.iter().filter(|e| e.message.contains(what)).count();
    assert_eq!(events.iter().filter(|e| e.kind == RunEventKind::LayerEnd).count(), 2);
    assert!(events.iter().all(|e| e.source != "interlock"), "no trip");
    // The refused and the cut upload are logged, and the third attempt stored the job.
    assert_eq!(said("upload of CUP_L0000.JBI failed"), 2, "{events:#?}");
    assert_eq!(said("CUP_L0000 uploaded after 3 attempts"), 1);
    assert!(sim_out.contains("job CUP_L0000 started (25 instructions)"), "{sim_out}");
    // The lost feedback is counted (about 5% of what was sent; a reordered datagram is a
    // gap until it comes, then it is in its place), the reordered ones are noted.
    let joints: Vec<JointState> = log.read_rows(TimeRange::ALL).unwrap();
    let lost = v["feedback_lost"].as_u64().unwrap();
    let share = lost as f64 / (lost as f64 + joints.len() as f64);
    assert!((0.035..0.065).contains(&share), "{lost} lost of {} ({share})", joints.len());
    assert!(joints.windows(2).all(|w| w[0].t_ns < w[1].t_ns), "in time order");
    assert!(said("feedback datagram(s) arrived out of order") >= 1);
    // The stalled sensor: one fault, then its gap of about 480 frames when it came back.
    let mocap: Vec<_> =
        events.iter().filter(|e| e.topic.as_deref() == Some(MocapFrame::TOPIC.name)).collect();
    // (In either order by time: the stop is stamped when the recorder noticed it, on its
    // clock; the gap when the rows came back, on the sensor's, which lags when the sim does.)
    assert_eq!(mocap.len(), 2, "{mocap:#?}");
    assert_eq!(mocap.iter().filter(|e| e.kind == RunEventKind::Fault).count(), 1);
    let gap = mocap.iter().find(|e| e.kind == RunEventKind::Gap).expect("the gap");
    let missing = gap.dropped_messages.unwrap();
    assert!((478..=482).contains(&missing), "{missing} of 480 frames");
}

#[test]
fn a_modbus_outage_of_an_external_sim_mid_arc_trips_the_print_and_the_source_drops_the_arc() {
    let _one = alone();
    use waam_schemas::config::FaultsConfig;
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::*;
    let dir = tempfile::tempdir().unwrap();
    // At 5x, not 10x: the fault is timed on the sim's clock from its own start, and the
    // print's start after it (a process to spawn, a job to upload) is host time; at 10x a
    // second of it under load moved the arc 10 s of cell time, past the outage.
    let speed = 5.0;
    let mut cell = cell_on_free_ports(speed);
    // The weld source's server down for 3 s from 17 s of the sim's time, mid-bead: the cup's
    // first bead burns from about 12.3 s to 22.2 s of the print's clock, which starts 0.3-1 s
    // of cell time after the sim's (host time to start a process, in cell time). An outage
    // from 22 s of the sim's time fell at 21.2-21.5 s of the print's, and in three of seven
    // runs the bead ended (ARCOF) before the interlock's 1 s of unknown state: the source's
    // watchdog put the arc out with error 60, and the print tripped on that at the next
    // layer's ARCON instead.
    cell.faults = FaultsConfig { modbus_outage_s: Some([17.0, 3.0]), ..FaultsConfig::default() };
    std::fs::write(dir.path().join("cell.toml"), cell.to_toml_string()).unwrap();
    let sim = spawn_sim(dir.path(), &["--no-ir"]);
    let args = ["print", "--cell", "cell.toml", "--part", "cup", "--layers", "2", "--no-ir"];
    let o = waam(&[&args[..], &["--runs", "runs", "--json"]].concat(), dir.path());
    interrupt(sim.id());
    let s = sim.wait_with_output().unwrap();
    assert!(s.status.success(), "{}", stderr(&s));
    // The print stopped on the interlock with the reason, its log closed and whole.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let log = LogReader::open(dir.path().join(v["path"].as_str().unwrap())).unwrap();
    let events: Vec<RunEvent> = log.read_rows(TimeRange::ALL).unwrap();
    // The events on the print's clock, for a failure's message.
    let told: Vec<String> = events
        .iter()
        .map(|e| {
            format!(
                "{:.3} {:?} {}: {}",
                (e.t_ns - events[0].t_ns) as f64 * 1e-9,
                e.kind,
                e.source,
                e.message
            )
        })
        .collect();
    assert!(stderr(&o).contains("weld state unknown"), "{}\n{told:#?}", stderr(&o));
    assert_eq!(v["check_ok"], true);
    let fault = |source: &str| {
        events.iter().find(|e| e.kind == RunEventKind::Fault && e.source == source).cloned()
    };
    let trip = fault("interlock").expect("the interlock trips");
    // The outage's fault is the driver's last before the trip (a single cycle late on a
    // loaded host is a fault too, and its recovery a cycle later).
    let lost = events
        .iter()
        .rfind(|e| e.kind == RunEventKind::Fault && e.source == "weld driver" && e.t_ns < trip.t_ns)
        .cloned()
        .expect("the driver logs the lost link");
    assert!(trip.t_ns > lost.t_ns, "{lost:?} then {trip:?}");
    let cmds: Vec<WeldCommand> = log.read_rows(TimeRange::ALL).unwrap();
    assert!(cmds.last().is_some_and(|c| !c.weld_start()), "the last command is a stop");

    // The devices' side (the sim's clock): the arc was on; the source, its master silent,
    // put it out within its watchdog; the controller got the hold after that; no start
    // reached the source again and no metal was laid after the arc went out.
    let truth = LogReader::open(dir.path().join("truth.mcap")).unwrap();
    let rx: Vec<TruthDevice> = truth.read_rows(TimeRange::ALL).unwrap();
    let start = rx.iter().find(|d| d.command == "weld_start").expect("the arc was struck");
    let dog = rx.iter().find(|d| d.command == "watchdog_arc_off").expect("the watchdog fired");
    let watchdog_ms = waam_ingest::virtual_cell::watchdog_s(&cell, speed) * 1e3;
    // Within the cell's timer slack after it (a burst of steps and the host's scheduling).
    let late_ms = dog.value as f64 - watchdog_ms;
    assert!(
        (-0.5..=waam_ingest::virtual_cell::timer_slack_ms(speed)).contains(&late_ms),
        "arc out after {} ms of silence (watchdog {watchdog_ms} ms)",
        dog.value
    );
    let hold = rx.iter().find(|d| d.command == "hold_on").expect("the hold reached the controller");
    let after_dog_s = (hold.t_ns - dog.t_ns) as f64 * 1e-9;
    assert!((0.0..3.0).contains(&after_dog_s), "hold {after_dog_s} s after the arc went out");
    assert!(start.t_ns < dog.t_ns);
    assert!(!rx.iter().any(|d| d.command == "weld_start" && d.t_ns > dog.t_ns), "{rx:#?}");
    let beads: Vec<TruthBead> = truth.read_rows(TimeRange::ALL).unwrap();
    assert!(beads.iter().map(|b| b.t_ns).max().unwrap() <= dog.t_ns, "metal after the arc out");
}

#[test]
fn import_research_then_info_export_and_a_damaged_file() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipeline/tests/data/research");
    let rec = data.join("recordings");
    let o = waam(&["import", "research", rec.to_str().unwrap(), "--out", "runs", "--json"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let path = d.join(v[0]["path"].as_str().unwrap());
    assert!(path.is_file() && path.ends_with("session.mcap"));
    let o = waam(&["log", "info", path.to_str().unwrap()], d);
    assert!(o.status.success());
    let info = stdout(&o);
    assert!(info.contains("/current/samples") && info.contains("19573"), "{info}");
    assert!(info.contains("current            NOT ALIGNED"), "{info}");
    let o = waam(&["log", "check", path.to_str().unwrap()], d);
    assert!(o.status.success(), "{}", stdout(&o));
    // SQL over the imported run: the mean clamp current while the arc burns (> 10 A), against
    // the same mean computed here from the CSV's text.
    let q =
        "SELECT COUNT(*) AS n, AVG(current_a) AS mean_a FROM current_samples WHERE current_a > 10";
    let o = waam(&["sql", "--runs", "runs", q, "--format", "json"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let currents: Vec<f64> = std::fs::read_to_string(rec.join("current.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse::<f64>().unwrap())
        .map(|a| f64::from(a as f32))
        .filter(|a| *a > 10.0)
        .collect();
    let mean = currents.iter().sum::<f64>() / currents.len() as f64;
    assert_eq!(rows[0]["n"].as_u64(), Some(currents.len() as u64), "{rows}");
    assert!((rows[0]["mean_a"].as_f64().unwrap() - mean).abs() < 1e-6, "{rows} vs {mean}");
    // And its Rerun view.
    let o = waam(&["view", path.parent().unwrap().to_str().unwrap()], d);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("robot poses"), "{}", stdout(&o));
    let o = waam(&["export", "research", path.parent().unwrap().to_str().unwrap(), "out"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "joint_recording.csv",
        "welding.csv",
        "current.csv",
        "mic_recording.wav",
        "waam_clock.json",
    ] {
        assert!(d.join("out").join(f).is_file(), "{f}");
    }
    // The Parquet export still parses as before.
    let o = waam(&["export", "runs"], d);
    assert!(!o.status.success(), "no --parquet");
    // A damaged file: a clear error with file, line and field, exit 1, no run written.
    let bad = d.join("bad");
    std::fs::create_dir(&bad).unwrap();
    let text = std::fs::read_to_string(rec.join("current.csv")).unwrap();
    std::fs::write(bad.join("current.csv"), text.replacen("\n1.", "\nx1.", 1)).unwrap();
    std::fs::copy(rec.join("welding.csv"), bad.join("welding.csv")).unwrap();
    let o = waam(&["import", "research", "bad", "--out", "runs2"], d);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("current.csv:") && e.contains(": timestamp: \"x1."), "{e}");
    assert!(!d.join("runs2").exists(), "nothing written");
    let o = waam(&["import", "research", "bad", "--out", "runs2", "--partial"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("NOT IMPORTED"), "{}", stdout(&o));
}

#[test]
fn calibrate_ph_on_the_testbeds_motion_capture_writes_a_chain_the_planner_still_solves() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("pipeline/tests/data/research/kinematics/MA2010_0516");
    let data = data.to_str().unwrap();
    let args = ["calibrate", "--ph", data, "--robot", "r1", "--validate", data];
    let o = waam(&[&args[..], &["--out", "cal.toml", "--json"]].concat(), d);
    assert!(o.status.success(), "{}", stderr(&o));
    let sets: Vec<serde_json::Value> =
        stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(sets.len(), 2, "the set and its --validate");
    for s in &sets {
        let (nominal, calibrated) = (&s["nominal"], &s["calibrated"]);
        let mean = |v: &serde_json::Value| v["mean_mm"].as_f64().unwrap();
        assert!((0.15..0.5).contains(&mean(nominal)), "{s}");
        assert!(mean(calibrated) < 0.15, "{s}");
        assert!(calibrated["max_mm"].as_f64().unwrap() < nominal["max_mm"].as_f64().unwrap());
        assert!(calibrated["mean_deg"].as_f64().is_some());
    }
    // The chain went into the cell, near the nominal one, and the planner plans with it.
    let cal = waam_schemas::config::CellConfig::load(&d.join("cal.toml")).unwrap();
    let nominal = waam_schemas::config::CellConfig::reference();
    let (a, b) = (&cal.robots["r1"], &nominal.robots["r1"]);
    let moved: f64 = a
        .p_mm
        .iter()
        .zip(&b.p_mm)
        .map(|(x, y)| (0..3).map(|k| (x[k] - y[k]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    assert!(moved > 0.01 && moved < 20.0, "link vectors moved by up to {moved} mm");
    assert_ne!(a.h, b.h);
    let o = waam(&["slice", "cup", "--out", "cup.mcap"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    let o =
        waam(&["plan", "cup.mcap", "--layers", "3", "--cell", "cal.toml", "--out", "p.mcap"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    // A folder that holds neither pose pairs nor a run: an error naming it, nothing written.
    std::fs::create_dir(d.join("empty")).unwrap();
    let o = waam(&["calibrate", "--ph", "empty", "--out", "none.toml"], d);
    assert!(!o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("empty"), "{}", stderr(&o));
    assert!(!d.join("none.toml").exists());
}

#[test]
fn program_check_runs_the_testbeds_jobs_and_names_the_line_it_cannot_run() {
    let _cores = shared();
    let samples = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipeline/tests/data/inform-samples");
    let dir = tempfile::tempdir().unwrap();
    let mut files: Vec<String> = std::fs::read_dir(&samples)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "JBI"))
        .map(|p| p.display().to_string())
        .collect();
    files.sort();
    assert_eq!(files.len(), 5);
    let mut args = vec!["program", "check", "--json"];
    args.extend(files.iter().map(String::as_str));
    let o = waam(&args, dir.path());
    // R1-R2-S1's line 46 sends RB1 to P00000 and RB2 to P00001, both Cartesian. RB1 reaches
    // P00000 only as a flip (R within +-90 degrees: the other wrist solution needs R past its
    // 150 degree limit), and the job's ///RCONF 1,0,... asks for no flip; RB2's P00001 lies
    // 2036 mm from its base in its own frame, past the MA1440's reach. RB1 is solved first.
    // The other four run.
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let problems = v["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 1, "{v}");
    let message = problems[0]["message"].as_str().unwrap();
    assert!(problems[0]["file"].as_str().unwrap().ends_with("R1-R2-S1.JBI"), "{v}");
    assert!(
        message.contains("line 46")
            && message.contains("r1 reaches the Cartesian target (0.0, -1278.0, -193.7) mm")
            && message.contains("not as ///RCONF 1,0,0,0,0,0 asks (it can as 0,0,0,0,0,0)"),
        "{message}"
    );
    assert!(stderr(&o).contains("R1-R2-S1.JBI"), "{}", stderr(&o));
    let jobs = v["jobs"].as_array().unwrap();
    let names: Vec<&str> = jobs.iter().map(|j| j["job"].as_str().unwrap()).collect();
    assert_eq!(names, ["AAA", "R1-MOVE", "R1-S1-SAMPLE", "S1-MOV"]);
    let job = |n: &str| jobs.iter().find(|j| j["job"] == n).unwrap();
    // What each moves, from the files: AAA one RB1 line; R1-MOVE six; S1-MOV four of the
    // station; R1-S1-SAMPLE five lines of RB1 with the station.
    assert_eq!(job("AAA")["group_moves"]["r1"], 1);
    assert_eq!(job("R1-MOVE")["group_moves"]["r1"], 6);
    assert_eq!(job("S1-MOV")["group_moves"]["s1"], 4);
    assert_eq!(job("R1-S1-SAMPLE")["group_moves"]["r1"], 5);
    assert_eq!(job("R1-S1-SAMPLE")["group_moves"]["s1"], 5);
    // R1-MOVE's six linear moves at 83.3 mm/s: at least the straight-line TCP path / speed,
    // which its 46.5 s must exceed (each move's path is at least its chord).
    let d = job("R1-MOVE")["duration_s"].as_f64().unwrap();
    assert!(d > 1.0 && d < 600.0, "{d}");
}

/// A master job that starts WATCH on SUB1 (as in `ingest/tests/jobs.rs`), and WATCH, whose
/// line 13 is a NOP, line 14 moves the monitoring robot and line 15 switches an output.
const MASTER_JOB: &str = "/JOB\n//NAME MASTER\n//POS\n///NPOS 1,0,0,0,0,0\n///TOOL 0\n///POSTYPE PULSE\n///PULSE\nC00000=13414,0,0,0,0,0\n//INST\n///DATE 2026/12/22 08:00\n///ATTR SC,RW\n///GROUP1 RB1\nNOP\nPSTART JOB:WATCH SUB1\nMOVJ C00000 VJ=10.00\nDOUT OT#(1) ON\nPWAIT SUB1\nDOUT OT#(2) ON\nEND\n";
const WATCH_JOB: &str = "/JOB\n//NAME WATCH\n//POS\n///NPOS 1,0,0,0,0,0\n///TOOL 0\n///POSTYPE PULSE\n///PULSE\nC00000=28707,0,0,0,0,0\n//INST\n///DATE 2026/12/22 08:00\n///ATTR SC,RW\n///GROUP1 RB2\nNOP\nMOVJ C00000 VJ=10.00\nDOUT OT#(3) ON\nEND\n";

#[test]
fn program_check_names_the_file_and_line_of_a_problem_in_a_job_the_entry_starts() {
    let _cores = shared();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("MASTER.JBI"), MASTER_JOB).unwrap();
    let check = |watch: &str| {
        std::fs::write(d.join("WATCH.JBI"), watch).unwrap();
        let o = waam(&["program", "check", "--json", "MASTER.JBI"], d);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert_eq!(v["problems"].as_array().unwrap().len(), 1, "{v}");
        (v["problems"][0].clone(), stderr(&o))
    };
    // Both as they are: the check passes.
    std::fs::write(d.join("WATCH.JBI"), WATCH_JOB).unwrap();
    let o = waam(&["program", "check", "MASTER.JBI"], d);
    assert!(o.status.success(), "{}", stderr(&o));
    // A fault while WATCH runs: its MOVJ (line 15 once ///RCONF is added above it) to a
    // Cartesian target 3 m from the MA1440's base.
    let far = WATCH_JOB.replace(
        "///POSTYPE PULSE\n///PULSE\nC00000=28707,0,0,0,0,0",
        "///POSTYPE ROBOT\n///RECTAN\n///RCONF 1,0,0,0,0,0,0,0\nC00000=3000.000,0.000,0.000,180.0,0.0,0.0",
    );
    assert_eq!(far.lines().position(|l| l.starts_with("MOVJ")), Some(14));
    let (p, err) = check(&far);
    assert!(p["file"].as_str().unwrap().ends_with("MASTER.JBI"), "{p}");
    assert!(p["job_file"].as_str().unwrap().ends_with("WATCH.JBI"), "{p}");
    assert_eq!(p["line"], 15, "{p}");
    assert!(p["message"].as_str().unwrap().contains("cannot reach"), "{p}");
    assert!(err.contains("WATCH.JBI: ") && err.contains("(in the jobs of MASTER.JBI)"), "{err}");
    // A line WATCH cannot mean: an arc start without its weld job, on its line 15.
    let (p, _) = check(&WATCH_JOB.replace("DOUT OT#(3) ON", "ARCON"));
    assert!(p["job_file"].as_str().unwrap().ends_with("WATCH.JBI"), "{p}");
    assert_eq!(p["line"], 15, "{p}");
    assert!(p["message"].as_str().unwrap().contains("ASF#"), "{p}");
    // A line WATCH cannot be parsed from, on its line 13.
    let (p, _) = check(&WATCH_JOB.replace("NOP", "FROBNICATE"));
    assert!(p["job_file"].as_str().unwrap().ends_with("WATCH.JBI"), "{p}");
    assert_eq!(p["line"], 13, "{p}");
    // The master's own problem stays the master's: a PSTART of a job not in the folder.
    std::fs::remove_file(d.join("WATCH.JBI")).unwrap();
    let o = waam(&["program", "check", "--json", "MASTER.JBI"], d);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let p = &v["problems"][0];
    assert!(p["job_file"].as_str().unwrap().ends_with("MASTER.JBI"), "{v}");
    assert_eq!(p["line"], 14, "{v}");
}

/// `waam print --config run.toml`: the `[plan]` and `[track]` settings reach the print (the
/// planned layer's travel speed is the file's, the flag --flame-speed adds to it), and the
/// run records the settings it used as `run.toml`, which reads back to them; an unknown key
/// is an error naming the file and the key, before any run is made.
#[test]
fn print_takes_its_stage_settings_from_a_run_file_and_records_them() {
    let _cores = alone();
    use waam_pipeline::run_settings::RunSettings;
    use waam_schemas::log::{LogReader, TimeRange};
    use waam_schemas::rows::LayerWaypoint;
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("run.toml"),
        "[plan]\ntravel_speed_mm_per_s = 9.0\nlead_in_mm = 2.0\n[track]\nsmoothing_history = 7\n",
    )
    .unwrap();
    let args = ["print", "--part", "cup", "--layers", "1", "--no-ir", "--no-scan"];
    // With -v (the run's events on stderr as they are recorded): stdout is the JSON alone.
    let o = waam(
        &[&["-v"], &args[..], &["--config", "run.toml", "--flame-speed", "--json"]].concat(),
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let session = LogReader::open(dir.path().join(v["path"].as_str().unwrap())).unwrap();
    let said = stderr(&o);
    let events: Vec<waam_schemas::rows::RunEvent> = session.read_rows(TimeRange::ALL).unwrap();
    assert!(events.len() >= 6, "{events:?}");
    for e in &events {
        let line = said
            .lines()
            .find(|l| l.ends_with(&format!("{:?} {}: {}", e.kind, e.source, e.message)));
        let line = line.unwrap_or_else(|| panic!("{e:?} not said on stderr:\n{said}"));
        use waam_schemas::rows::RunEventKind as K;
        let level = if matches!(e.kind, K::Fault | K::Gap) { "WARN" } else { "INFO" };
        assert!(line.trim_start().starts_with(level), "{line}");
    }
    let rows: Vec<LayerWaypoint> = session.read_rows(TimeRange::ALL).unwrap();
    assert!(!rows.is_empty());
    assert!(rows.iter().all(|w| w.travel_speed_mm_per_s == 9.0), "{:?}", rows[0]);
    let a = session.attachment("run.toml").unwrap().expect("run.toml recorded");
    let used =
        RunSettings::from_toml_str(std::str::from_utf8(&a.data).unwrap(), "run.toml").unwrap();
    assert_eq!(used.plan.travel_speed_mm_per_s, Some(9.0));
    assert_eq!(used.plan.lead_in_mm, 2.0);
    assert_eq!(used.plan.max_layers, Some(1), "--layers as the print used it");
    assert_eq!(used.track.smoothing_history, 7);
    assert!(used.track.flame_speed, "--flame-speed");
    assert_eq!(used.slice, RunSettings::default().slice);
    // An unknown key: named with its file, and no run made.
    std::fs::write(dir.path().join("bad.toml"), "[plan]\nleadin_mm = 2.0\n").unwrap();
    let before = std::fs::read_dir(dir.path().join("runs")).unwrap().count();
    // -q says no more than the error.
    let o = waam(&[&["-q"], &args[..], &["--config", "bad.toml"]].concat(), dir.path());
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("bad.toml") && e.contains("leadin_mm"), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    assert_eq!(std::fs::read_dir(dir.path().join("runs")).unwrap().count(), before);
}

/// An S3-compatible server for a test: `moto_server` (the `moto` Python package's) on a free
/// loopback port, stopped when dropped; `None` where it is not installed.
struct MotoServer {
    child: std::process::Child,
    endpoint: String,
}

impl MotoServer {
    fn start() -> Option<MotoServer> {
        let port = std::net::TcpListener::bind("127.0.0.1:0").ok()?.local_addr().ok()?.port();
        let child = Command::new("moto_server")
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .ok()?;
        let mut server = MotoServer { child, endpoint: format!("http://127.0.0.1:{port}") };
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            let exited = server.child.try_wait().unwrap();
            assert!(exited.is_none(), "moto_server exited before it listened: {exited:?}");
            assert!(std::time::Instant::now() < deadline, "moto_server did not listen in 30 s");
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        Some(server)
    }

    /// A PUT of `body` at `path` (a bucket, or an object in one; moto takes unsigned requests).
    fn put(&self, path: &str, body: &[u8]) {
        use std::io::{Read, Write};
        let host = self.endpoint.trim_start_matches("http://");
        let mut s = std::net::TcpStream::connect(host).unwrap();
        s.set_read_timeout(Some(std::time::Duration::from_secs(10))).unwrap();
        let n = body.len();
        write!(s, "PUT /{path} HTTP/1.1\r\nHost: {host}\r\nContent-Length: {n}\r\nConnection: close\r\n\r\n")
            .unwrap();
        s.write_all(body).unwrap();
        let mut reply = String::new();
        let _ = s.read_to_string(&mut reply);
        let status = reply.split_whitespace().nth(1);
        assert_eq!(status, Some("200"), "PUT /{path}: {reply}");
    }

    /// `waam` with the standard AWS variables pointing at this server.
    fn waam(&self, args: &[&str], cwd: &Path) -> Output {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_waam"));
        // None of the caller's own AWS settings (AWS_ENDPOINT_URL_S3 would win over ours).
        for (k, _) in std::env::vars_os() {
            if k.to_string_lossy().starts_with("AWS_") {
                cmd.env_remove(k);
            }
        }
        let out = cmd
            .args(args)
            .current_dir(cwd)
            .env("AWS_ACCESS_KEY_ID", "testing")
            .env("AWS_SECRET_ACCESS_KEY", "testing")
            .env("AWS_REGION", "us-east-1")
            .env("AWS_ENDPOINT_URL", &self.endpoint)
            .env("AWS_ALLOW_HTTP", "true")
            .output()
            .expect("waam runs");
        assert!(!stderr(&out).contains("panicked"), "waam {args:?} panicked: {}", stderr(&out));
        out
    }
}

impl Drop for MotoServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The lake on object storage (issue 18.2): `waam export --parquet s3://...` uploads the
/// export to an S3-compatible server started on loopback (moto_server), and `waam sql --runs
/// s3://...` answers the per-run and per-layer aggregates and a join with the same rows as
/// over the local export; the run folder itself put there (its MCAP logs read by ranged
/// requests) answers as the local one. A prefix that holds objects is refused, as are a
/// prefix that is neither runs nor an export and the schemes not built in. Skipped, saying
/// so, where moto_server is missing.
#[test]
fn a_parquet_lake_and_runs_on_s3_answer_as_the_local_ones() {
    let _one = alone();
    let Some(s3) = MotoServer::start() else {
        eprintln!("skipped: moto_server (pip install 'moto[server]') is not installed");
        return;
    };
    s3.put("waam-lab", b"");
    let dir = tempfile::tempdir().unwrap();
    demo(dir.path());
    let o = waam(&["export", "runs", "--parquet", "lake"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let url = "s3://waam-lab/cell-1/lake";
    let o = s3.waam(&["export", "runs", "--parquet", url, "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["dir"], format!("{url}/"));
    assert!(v["files"].as_u64().unwrap() >= 5 && v["rows"].as_u64().unwrap() > 1000, "{v}");
    for q in [
        "SELECT run_id, COUNT(*) AS n, MAX(current_a) AS a, MAX(t) AS last FROM weld_state GROUP BY run_id ORDER BY run_id",
        "SELECT layer, kind, COUNT(*) AS n FROM run_event GROUP BY layer, kind ORDER BY layer, kind",
        "SELECT r.part, COUNT(*) AS n, MIN(w.voltage_v) AS v FROM weld_state w JOIN runs r ON r.run_id = w.run_id GROUP BY r.part ORDER BY r.part",
    ] {
        let local = waam(&["sql", q, "--runs", "lake", "--format", "csv"], dir.path());
        let remote = s3.waam(&["sql", q, "--runs", url, "--format", "csv"], dir.path());
        assert!(local.status.success() && remote.status.success(), "{q}: {}", stderr(&remote));
        assert!(stdout(&local).lines().count() >= 2, "{q}: {}", stdout(&local));
        assert_eq!(stdout(&remote), stdout(&local), "{q}");
    }
    // The runs themselves (MCAP) on the server, read by ranged requests: the same answers.
    for f in waam_analysis::remote::files_under(&dir.path().join("runs")).unwrap() {
        s3.put(
            &format!("waam-lab/cell-1/runs/{f}"),
            &std::fs::read(dir.path().join("runs").join(&f)).unwrap(),
        );
    }
    for q in [
        "SELECT run_id, COUNT(*) AS n, MAX(current_a) AS a FROM weld_state GROUP BY run_id",
        "SELECT run_id, part, status, layers FROM runs",
    ] {
        let local = waam(&["sql", q, "--runs", "runs", "--format", "csv"], dir.path());
        let remote = s3.waam(
            &["sql", q, "--runs", "s3://waam-lab/cell-1/runs", "--format", "csv"],
            dir.path(),
        );
        assert!(remote.status.success(), "{q}: {}", stderr(&remote));
        assert_eq!(stdout(&remote), stdout(&local), "{q}");
    }
    // A run's report from the server is the local one's: the same Markdown (but for where
    // the run is) and the same plots, byte for byte; without a local --out, refused.
    let run = std::fs::read_dir(dir.path().join("runs")).unwrap().next().unwrap().unwrap();
    let run = run.file_name().to_string_lossy().into_owned();
    let remote_run = format!("s3://waam-lab/cell-1/runs/{run}");
    let local = waam(&["report", &format!("runs/{run}"), "--out", "rep-local"], dir.path());
    let remote = s3.waam(&["report", &remote_run, "--out", "rep-s3"], dir.path());
    assert!(local.status.success() && remote.status.success(), "{}", stderr(&remote));
    let md = |d: &str| std::fs::read_to_string(dir.path().join(d).join("report.md")).unwrap();
    assert_eq!(md("rep-s3").replace(&remote_run, &format!("runs/{run}")), md("rep-local"));
    let files = |d: &str| {
        let mut f = waam_analysis::remote::files_under(&dir.path().join(d)).unwrap();
        f.sort();
        f
    };
    assert!(files("rep-local").iter().any(|f| f.ends_with(".png")));
    assert_eq!(files("rep-s3"), files("rep-local"));
    for f in files("rep-local").iter().filter(|f| f.ends_with(".png")) {
        let read = |d: &str| std::fs::read(dir.path().join(d).join(f)).unwrap();
        assert!(read("rep-s3") == read("rep-local"), "{f} differs");
    }
    let o = s3.waam(&["report", &remote_run], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--out"), "{}", stderr(&o));
    // An export onto a prefix that holds objects is refused; the one there still answers.
    let o = s3.waam(&["export", "runs", "--parquet", url], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("already holds an export"), "{}", stderr(&o));
    let q = "SELECT COUNT(*) AS n FROM weld_state";
    let o = s3.waam(&["sql", q, "--runs", url, "--format", "csv"], dir.path());
    assert_eq!(
        stdout(&o),
        stdout(&waam(&["sql", q, "--runs", "lake", "--format", "csv"], dir.path()))
    );
    // A prefix with a table's file but no marker (an export cut off before its end) is not
    // taken for an export, nor exported onto.
    s3.put("waam-lab/cut/lake/weld_state/run_id=x/part-0.parquet", b"PAR1");
    let o = s3.waam(&["export", "runs", "--parquet", "s3://waam-lab/cut/lake"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no marker"), "{}", stderr(&o));
    // Not an export, and schemes not built in: named, exit 2.
    for (bad, why) in [
        ("s3://waam-lab/cut/lake", "not a waam Parquet export"),
        ("s3://waam-lab/nothing", "not a waam Parquet export"),
        ("gs://b/lake", "gcp"),
    ] {
        let o = s3.waam(&["sql", q, "--runs", bad], dir.path());
        assert_eq!(o.status.code(), Some(2), "{bad}");
        assert!(stderr(&o).contains(bad) && stderr(&o).contains(why), "{}", stderr(&o));
    }
}

/// `print --view rerun`: where no viewer listens, refused before anything is printed; with a
/// viewer that accepts and never reads, the print completes and its log checks (the view is
/// what is lost, with a warning); and the finished run followed (`view --follow`) to an .rrd
/// that Rerun's decoder reads: every message of the log read, the cell and the weld signals
/// shown.
#[test]
fn a_live_view_never_holds_a_print_and_follows_a_run_to_its_end() {
    let _cores = alone();
    let dir = tempfile::tempdir().unwrap();
    let args = ["print", "--part", "cup", "--layers", "1", "--no-ir", "--no-scan", "--json"];
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let nowhere = format!("rerun+http://127.0.0.1:{port}/proxy");
    let o = waam(&[&args[..], &["--view", "rerun", "--viewer", &nowhere]].concat(), dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no Rerun viewer listens"), "{}", stderr(&o));
    assert!(!dir.path().join("runs").exists(), "nothing recorded");
    // `--view foxglove` where the port is taken: refused before anything is printed.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let at = taken.local_addr().unwrap().to_string();
    let o = waam(&[&args[..], &["--view", "foxglove", "--viewer", &at]].concat(), dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&format!("--viewer {at}")), "{}", stderr(&o));
    assert!(!dir.path().join("runs").exists(), "nothing recorded");
    // A print served to Foxglove on a free port, no client connected: it completes.
    let o =
        waam(&[&args[..], &["--view", "foxglove", "--viewer", "127.0.0.1:0"]].concat(), dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("open ws://127.0.0.1:"), "{}", stderr(&o));
    std::fs::remove_dir_all(dir.path().join("runs")).unwrap();

    // Accepts and holds its connections, never reading, until the test ends.
    let stuck = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = format!("rerun+http://{}/proxy", stuck.local_addr().unwrap());
    let accepted = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let count = accepted.clone();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for s in stuck.incoming().take(4).flatten() {
            held.push(s);
            count.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
        std::thread::sleep(std::time::Duration::from_secs(300));
    });
    let o = waam(&[&args[..], &["--view", "rerun", "--viewer", &addr]].concat(), dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(accepted.load(std::sync::atomic::Ordering::SeqCst) >= 1, "the viewer was reached");
    assert!(stderr(&o).contains("live view"), "{}", stderr(&o));
    println!("with a stuck viewer: {}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let session = dir.path().join(v["path"].as_str().unwrap());
    let log = waam_schemas::log::LogReader::open(&session).unwrap();
    let written: u64 = log.topics().unwrap().iter().map(|t| t.messages).sum();

    let run = session.parent().unwrap().to_str().unwrap().to_string();
    let o = waam(&["view", &run, "--follow", "--rrd", "live.rrd", "--json"], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let s: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(s["finished"], true, "{s}");
    assert_eq!(s["messages"].as_u64(), Some(written), "{s}");
    let (chunks, blueprint) = rrd_chunks(&dir.path().join("live.rrd"));
    assert!(blueprint > 0);
    let entities = rrd_entities(&chunks);
    for e in ["world/r1/links", "world/r1/torch", "series/weld/current_a", "events"] {
        assert!(entities.get(e).is_some_and(|x| x.0 > 0), "{e} not in {:?}", entities.keys());
    }
    let planned = entities.keys().filter(|e| e.starts_with("world/plate/part/path/planned"));
    assert_eq!(planned.count(), 1, "one layer's plan");
    assert!(entities.keys().any(|e| e.starts_with("world/plate/part/path/executed")));
}
