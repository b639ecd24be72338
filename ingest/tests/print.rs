//! End to end on the virtual cell: print two layers of the cup and check the recorded log
//! against the plan and against what the devices report sending.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use waam_ingest::print::{PrintOptions, print};
use waam_pipeline::kin::{CellKinematics, Iso};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::*;

#[test]
fn a_virtual_print_records_every_stream_at_its_rate_and_follows_the_plan() {
    let dir = tempfile::tempdir().unwrap();
    let cell = CellConfig::reference();
    let opts = PrintOptions {
        part: "cup".into(),
        runs_dir: dir.path().to_path_buf(),
        max_layers: Some(2),
        ..PrintOptions::default()
    };
    let report = print(&opts, &cell, &MaterialTable::reference(), &mut |_| {}).unwrap();
    assert_eq!(report.layers, 2);
    let check = waam_schemas::log::check(&report.path).unwrap();
    assert!(check.ok, "{:?}", check.problems);
    let reader = LogReader::open(&report.path).unwrap();

    // Row counts equal what the devices sent, and the rates are nominal over the whole run.
    let count = |topic: &str| {
        check.topics.iter().find(|t| t.topic == topic).and_then(|t| t.rows).unwrap_or(0)
    };
    for (topic, sent) in &report.sent {
        assert_eq!(count(topic), *sent, "{topic}: recorded rows vs rows sent");
    }
    let span = report.sim_time_s - 1.0; // the scan comes 1 s after the last layer
    for (topic, rate) in [
        ("/robot/joint_state", 250.0),
        ("/weld/state", 100.0),
        ("/current/samples", 1000.0),
        ("/audio/chunk", 100.0),
        ("/ir/frame", 30.0),
        ("/mocap/markers", 240.0),
        ("/clock/sync", 1.0),
    ] {
        let measured = count(topic) as f64 / span;
        assert!(
            (measured / rate - 1.0).abs() < 0.02 + 1.0 / (rate * span),
            "{topic}: {measured:.2} Hz vs {rate} Hz"
        );
    }
    let audio: Vec<AudioChunk> = reader.read_rows(TimeRange::ALL).unwrap();
    let samples: usize = audio.iter().map(|a| a.samples.len()).sum();
    assert!((samples as f64 / span / 44_100.0 - 1.0).abs() < 0.02, "{samples} audio samples");
    // Every job uploaded, a start and a stop per layer, a scan.
    let jobs: Vec<ControllerJob> = reader.read_rows(TimeRange::ALL).unwrap();
    assert_eq!(jobs.len(), 2);
    assert!(jobs.iter().all(|j| j.sha256 == ControllerJob::program_sha256(&j.program)
        && j.program.contains("ARCON ASF#(211)")));
    let cmds: Vec<WeldCommand> = reader.read_rows(TimeRange::ALL).unwrap();
    assert_eq!(cmds.iter().filter(|c| c.weld_start()).count(), 2);
    assert_eq!(cmds.iter().filter(|c| !c.weld_start()).count(), 2);
    assert!(count("/scan/frame") >= 1);

    // The torch path from the recorded joints follows the recorded plan within 0.5 mm while
    // the arc burns.
    let kin = CellKinematics::from_config(&cell).unwrap();
    let placement: Vec<PartPlacement> = reader.read_rows(TimeRange::ALL).unwrap();
    let (t, r) =
        (&placement[0].plate_from_part_translation_mm, &placement[0].plate_from_part_rotation_wxyz);
    let plate_from_part = Iso::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(r[0], r[1], r[2], r[3])),
    );
    let plan: Vec<LayerWaypoint> = reader.read_rows(TimeRange::ALL).unwrap();
    let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL).unwrap();
    let mut arcs = Vec::new();
    let mut on = None;
    for e in &events {
        match e.kind {
            RunEventKind::ArcOn => on = Some((e.t_ns, e.layer.unwrap_or(-1))),
            RunEventKind::ArcOff => arcs.push((on.take().unwrap(), e.t_ns)),
            _ => {}
        }
    }
    assert_eq!(arcs.len(), 2);
    let joints: Vec<JointState> = reader.read_rows(TimeRange::ALL).unwrap();
    let mut worst = 0.0f64;
    let mut n = 0;
    for ((start, layer), end) in &arcs {
        let poly: Vec<Vector3<f64>> = plan
            .iter()
            .filter(|w| w.layer as i32 == *layer && (w.kind == "weld" || w.kind == "weld_start"))
            .map(|w| Vector3::new(w.tip_mm[0], w.tip_mm[1], w.tip_mm[2]))
            .collect();
        for j in joints.iter().filter(|j| j.t_ns > *start && j.t_ns < *end) {
            let tip_plate = kin.tip_in_plate(&j.r1_rad, &[j.s1_rad[0], j.s1_rad[1]]);
            let tip = (plate_from_part.inverse() * Point3::from(tip_plate)).coords;
            let d = poly
                .windows(2)
                .map(|w| {
                    let ab = w[1] - w[0];
                    let u = ((tip - w[0]).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                    (w[0] + ab * u - tip).norm()
                })
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
            n += 1;
        }
    }
    eprintln!(
        "{n} arc-on joint samples; worst distance from the plan {worst:.3} mm; {:.1}x real time",
        report.sim_time_s / report.wall_time_s
    );
    assert!(n > 2000);
    assert!(worst < 0.5, "the recorded torch path leaves the plan by {worst} mm");
    // The world model deposited beads of the fitted height (heat flattens them a little).
    for h in &report.true_layer_heights_mm {
        assert!(*h > 1.4 && *h < 1.7, "true layer height {h} mm");
    }
}
