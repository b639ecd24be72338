//! The tracker on virtual-cell prints, scored against the truth log it never sees.
#![allow(clippy::unwrap_used)]

use waam_ingest::print::{PrintOptions, print};
use waam_pipeline::track::{TorchTemplate, TrackConfig, Tracker};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::*;

/// Tracks every frame of a recorded print: (frame rows, arc-on flags, truth stick-out at
/// each frame).
fn track_print(
    part: &str,
    material: &str,
    layers: usize,
) -> (Vec<TrackFrame>, Vec<bool>, Vec<Option<f64>>) {
    let dir = tempfile::tempdir().unwrap();
    let opts = PrintOptions {
        part: part.into(),
        material: material.into(),
        runs_dir: dir.path().to_path_buf(),
        max_layers: Some(layers),
        ..PrintOptions::default()
    };
    let cell = CellConfig::reference();
    let report = print(&opts, &cell, &MaterialTable::reference(), &mut |_| {}).unwrap();
    let reader = LogReader::open(&report.path).unwrap();
    let frames: Vec<IrFrame> = reader.read_rows(TimeRange::ALL).unwrap();
    let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL).unwrap();
    let arc_at = |t: i64| {
        events
            .iter()
            .rfind(|e| e.t_ns <= t && matches!(e.kind, RunEventKind::ArcOn | RunEventKind::ArcOff))
            .is_some_and(|e| e.kind == RunEventKind::ArcOn)
    };
    let truth = LogReader::open(report.path.with_file_name("truth.mcap")).unwrap();
    let stick: Vec<TruthStickout> = truth.read_rows(TimeRange::ALL).unwrap();
    // The reference frame: one second into the first arc.
    let first_arc = events.iter().find(|e| e.kind == RunEventKind::ArcOn).unwrap().t_ns;
    let reference = frames.iter().find(|f| f.t_ns > first_arc + 1_000_000_000).unwrap();
    let cfg = TrackConfig::default();
    let template = TorchTemplate::from_frame(reference, &cfg).unwrap();
    let mut tracker = Tracker::new(cfg, cell.devices.ir_camera.clone(), template);
    let mut rows = Vec::new();
    let mut arcs = Vec::new();
    let mut truths = Vec::new();
    for f in &frames {
        let arc = arc_at(f.t_ns);
        rows.push(tracker.frame(f, 0, arc));
        arcs.push(arc);
        let i = stick.partition_point(|s| s.t_ns < f.t_ns);
        truths.push(
            stick.get(i).filter(|s| (s.t_ns - f.t_ns).abs() < 8_000_000).map(|s| s.stickout_mm),
        );
    }
    (rows, arcs, truths)
}

#[test]
fn the_tracker_finds_the_torch_and_measures_the_stickout_against_the_truth() {
    for (part, material) in [("cup", "ER4043"), ("blade", "ER70S-6")] {
        let (rows, arcs, truths) = track_print(part, material, 2);
        let on: Vec<usize> = (0..rows.len()).filter(|i| arcs[*i] && truths[*i].is_some()).collect();
        let found = on.iter().filter(|i| rows[**i].torch_found).count();
        let signed: Vec<f64> = on
            .iter()
            .filter(|i| rows[**i].torch_found && rows[**i].pool_found)
            .map(|i| rows[*i].stickout_mm - truths[*i].unwrap())
            .collect();
        let bias = signed.iter().sum::<f64>() / signed.len() as f64;
        let mut errs: Vec<f64> = signed.iter().map(|e| e.abs()).collect();
        errs.sort_by(f64::total_cmp);
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let max = errs.last().copied().unwrap_or(0.0);
        let p99 = errs[(errs.len() * 99 / 100).min(errs.len() - 1)];
        println!(
            "{part} {material}: torch found in {found} of {} arc-on frames ({:.2}%), stick-out error mean {mean:.3} mm (bias {bias:+.3}), 99th percentile {p99:.3} mm, max {max:.3} mm over {} frames",
            on.len(),
            100.0 * found as f64 / on.len() as f64,
            errs.len()
        );
        assert!(found as f64 >= 0.99 * on.len() as f64);
        assert!(errs.len() as f64 >= 0.85 * on.len() as f64, "pool found in {} frames", errs.len());
        assert!(mean < 1.0 && p99 < 3.0, "{mean} {p99}");
    }
}
