//! The virtual controller runs our INFORM jobs: the wire tip, from forward kinematics of the
//! interpreted axes sampled at the 250 Hz feedback rate, follows the planned path within
//! 0.5 mm while the arc burns, at the planned relative speed, for the cup and the blade.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use waam_ingest::sim::controller::{Axes, ControllerEvent, Interpreter, Io};
use waam_pipeline::kin::{CellKinematics, Iso};
use waam_pipeline::parts::{Part, Revolution};
use waam_pipeline::plan::stage::{PlanContext, read_plan, write_plan};
use waam_pipeline::plan::{PlanConfig, WaypointKind, plan};
use waam_pipeline::program::from_plan::cell_groups;
use waam_pipeline::program::inform;
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate};
use waam_pipeline::slice::{Layer, SliceConfig, slice_mesh, slice_revolution};
use waam_schemas::config::{CellConfig, MaterialTable};

fn polyline_distance(poly: &[Vector3<f64>], p: &Vector3<f64>) -> f64 {
    poly.windows(2)
        .map(|w| {
            let ab = w[1] - w[0];
            let u = if ab.norm_squared() > 0.0 {
                ((p - w[0]).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (w[0] + ab * u - p).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

fn run(name: &str, layers: &[Layer], max_layers: usize) {
    let cell = CellConfig::reference();
    let materials = MaterialTable::reference();
    let cfg = PlanConfig { max_layers: Some(max_layers), ..PlanConfig::default() };
    let motion = plan(layers, &cell, materials.get("ER4043").unwrap(), &cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.mcap");
    let ctx = PlanContext {
        part: name,
        material: "ER4043",
        cell: &cell,
        materials: &materials,
        config: &cfg,
        prior_stages: &[],
    };
    write_plan(&path, layers, &motion, &ctx).unwrap();
    let pf = read_plan(&path).unwrap();
    let jobs = generate(
        &pf,
        &ProgramOptions {
            dialect: Dialect::Inform,
            date: "2026-12-13 12:00:00".into(),
            ..Default::default()
        },
    )
    .unwrap();
    let kin = CellKinematics::from_config(&cell).unwrap();
    let groups = cell_groups(&cell, true).unwrap();
    let t = &pf.placement.plate_from_part_translation_mm;
    let r = &pf.placement.plate_from_part_rotation_wxyz;
    let plate_from_part = Iso::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(r[0], r[1], r[2], r[3])),
    );
    let mut axes =
        Axes { welder: cfg.welder_home_rad, positioner: [0.0, 0.0], monitor: cfg.monitor_home_rad };
    let dt = 0.004;
    let (mut worst, mut samples) = (0.0f64, 0usize);
    for (rows, job) in pf.layers.iter().zip(&jobs) {
        let program = inform::to_program(&inform::parse(&job.text).unwrap(), &groups).unwrap();
        let mut it = Interpreter::new(kin.clone(), program, axes).unwrap();
        let mut io = Io::default();
        // The planned weld path of the layer (part frame), from its first weld point.
        let poly: Vec<Vector3<f64>> = rows
            .iter()
            .filter(|w| w.kind.is_weld())
            .map(|w| Vector3::new(w.tip_mm[0], w.tip_mm[1], w.tip_mm[2]))
            .collect();
        let planned_arc_s: f64 =
            rows.iter().filter(|w| w.kind == WaypointKind::Weld).map(|w| w.duration_s).sum();
        let (mut arc, mut arc_ticks, mut arc_length, mut last) =
            (false, 0usize, 0.0, None::<Vector3<f64>>);
        let mut ticks = 0;
        while !it.finished() {
            let events = it.advance(dt, &mut io).unwrap();
            io.tick(dt);
            let a = it.axes();
            let tip_plate = kin.tip_in_plate(&a.welder, &a.positioner);
            let tip = (plate_from_part.inverse() * Point3::from(tip_plate)).coords;
            if arc {
                arc_ticks += 1;
                let d = polyline_distance(&poly, &tip);
                worst = worst.max(d);
                samples += 1;
                if let Some(l) = last {
                    arc_length += (tip - l).norm();
                }
                last = Some(tip);
            }
            for e in events {
                match e {
                    ControllerEvent::ArcOn { job } => {
                        assert_eq!(job, 211);
                        arc = true;
                        last = Some(tip);
                    }
                    ControllerEvent::ArcOff => arc = false,
                    _ => {}
                }
            }
            ticks += 1;
            assert!(ticks < 10_000_000, "runaway job");
        }
        let arc_s = arc_ticks as f64 * dt;
        assert!(
            (arc_s - planned_arc_s).abs() < 0.01 * planned_arc_s + 2.0 * dt,
            "{name} layer {}: arc {arc_s:.3} s vs planned {planned_arc_s:.3} s",
            rows[0].layer
        );
        let v = arc_length / arc_s;
        assert!((v / 9.0 - 1.0).abs() < 0.02, "{name}: relative speed {v:.3} mm/s");
        axes = *it.axes();
    }
    eprintln!(
        "{name}: {samples} arc-on samples at 250 Hz, worst distance from the planned path {worst:.4} mm"
    );
    assert!(samples > 1000);
    assert!(worst < 0.5, "{name}: the tip leaves the planned path by {worst} mm");
}

#[test]
fn the_tip_follows_the_planned_cup_path() {
    let layers = slice_revolution(Revolution::Cup, "cup", &SliceConfig::default(), &mut |_| {})
        .unwrap()
        .layers;
    run("cup", &layers, 3);
}

#[test]
fn the_tip_follows_the_planned_blade_path() {
    let cfg = SliceConfig { h_mm: 0.2, ..SliceConfig::default() };
    let layers = slice_mesh(&Part::Blade.mesh(), "blade", &cfg, &mut |_| {}).unwrap().layers;
    run("blade", &layers, 3);
}
