//! The emitted INFORM jobs against a forward kinematics written here from the numbers of
//! REFERENCE.md §2 alone (no code of the planner's kinematics): the wire tip of every motion
//! the arc burns on, computed from the job's own pulses, lies on the dense slice its layer
//! prints, within 0.1 mm. Only the cell's placement data (the positioner's base pose, the
//! part's placement on the plate) is read from the plan, as a controller would be told it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;

use nalgebra::{Matrix3, Quaternion, Rotation3, Unit, UnitQuaternion, Vector3};
use waam_pipeline::parts::Revolution;
use waam_pipeline::plan::stage::{PlanContext, read_plan, write_plan};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::stage::{Dialect, ProgramOptions, generate};
use waam_pipeline::slice::{Layer, SliceConfig, slice_revolution};
use waam_schemas::config::{CellConfig, MaterialTable};

type V = Vector3<f64>;

// REFERENCE.md §2, MA2010-A0.
const MA2010_H: [[f64; 3]; 6] =
    [[0., 0., 1.], [0., 1., 0.], [0., -1., 0.], [-1., 0., 0.], [0., -1., 0.], [-1., 0., 0.]];
const MA2010_P: [[f64; 3]; 7] = [
    [0., 0., 0.],
    [150., 0., 0.],
    [0., 0., 760.],
    [1082., 0., 200.],
    [0., 0., 0.],
    [0., 0., 0.],
    [100., 0., 0.],
];
const MA2010_PPD: [f64; 6] =
    [1341.380023, 1907.674052, 1592.888923, 1022.862207, 980.2392898, 454.754161];
/// Flange orientation at the zero pose (w, x, y, z), as published (normalised when used).
#[allow(clippy::approx_constant)]
const MA2010_FLANGE_WXYZ: [f64; 4] = [0.0, 0.7071, 0.0, 0.7071];
/// The torch TCP on the flange, and the stick-out along tool z.
const TORCH_R: [[f64; 3]; 3] = [[-0.927, 0.0, -0.375], [0.0, -1.0, 0.0], [-0.375, 0.0, 0.927]];
const TORCH_P: [f64; 3] = [-44.37, 0.0, 470.0];
const STICKOUT_MM: f64 = 15.0;
// D500B.
const D500B_H: [[f64; 3]; 2] = [[0., -1., 0.], [0., 0., -1.]];
const D500B_P: [[f64; 3]; 3] = [[0., 0., 380.], [0., 0., 150.], [0., 0., 0.]];
const D500B_PPD: [f64; 2] = [1994.296925, 1376.711214];
/// The plate: 50 mm along the turntable axis above its last frame.
const PLATE_MM: f64 = 50.0;

/// Product of exponentials: the last frame's rotation and origin at joints `q` (rad).
fn poe(h: &[[f64; 3]], p: &[[f64; 3]], q: &[f64]) -> (Matrix3<f64>, V) {
    let mut r = Matrix3::identity();
    let mut x = V::from(p[0]);
    for i in 0..h.len() {
        r *= Rotation3::from_axis_angle(&Unit::new_normalize(V::from(h[i])), q[i]).matrix();
        x += r * V::from(p[i + 1]);
    }
    (r, x)
}

fn rad(pulses: &[i64], ppd: &[f64]) -> Vec<f64> {
    pulses.iter().zip(ppd).map(|(&n, k)| (n as f64 / k).to_radians()).collect()
}

fn quat(wxyz: &[f64]) -> Matrix3<f64> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    *UnitQuaternion::from_quaternion(q).to_rotation_matrix().matrix()
}

/// The wire tip in the welder's base frame (the world) at pulses `c`.
fn tip(c: &[i64]) -> V {
    let (r, x) = poe(&MA2010_H, &MA2010_P, &rad(c, &MA2010_PPD));
    let flange = r * quat(&MA2010_FLANGE_WXYZ);
    let torch = Matrix3::from_fn(|i, j| TORCH_R[i][j]);
    x + flange * (V::from(TORCH_P) + torch * V::new(0.0, 0.0, STICKOUT_MM))
}

/// A point of the world in the plate's frame, the positioner at pulses `ec`.
fn plate_from_world(ec: &[i64], base_r: &Matrix3<f64>, base_p: &V, p: &V) -> V {
    let (r, x) = poe(&D500B_H, &D500B_P, &rad(ec, &D500B_PPD));
    let (r, x) = (base_r * r, base_p + base_r * (x + r * V::new(0.0, 0.0, PLATE_MM)));
    r.transpose() * (p - x)
}

/// Position variables of a job's header (`C00003=…`, `EC00001=…`).
fn positions(text: &str) -> HashMap<String, Vec<i64>> {
    text.lines()
        .filter_map(|l| {
            let (name, values) = l.split_once('=')?;
            let digits = name.trim_start_matches("EC").trim_start_matches('C');
            (name.starts_with('C') || name.starts_with("EC"))
                .then_some(())
                .filter(|()| !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()))?;
            Some((name.to_string(), values.split(',').map(|v| v.trim().parse().unwrap()).collect()))
        })
        .collect()
}

/// The (robot 1, station) position names of every motion while the arc burns, in order;
/// `welding` carries from one job of a layer to the next.
fn weld_moves(text: &str, welding: &mut bool) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let inst = text.split_once("//INST").map_or("", |(_, b)| b);
    for line in inst.lines().map(str::trim) {
        if line.starts_with("ARCON") {
            *welding = true;
        } else if line.starts_with("ARCOF") {
            *welding = false;
        } else if *welding && line.split_whitespace().next().is_some_and(|w| w.contains("MOV")) {
            let tokens: Vec<&str> = line.split_whitespace().collect();
            let is_var = |t: &&&str, p: &str| {
                t.strip_prefix(p)
                    .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
            };
            let c = tokens.iter().find(|t| is_var(t, "C")).expect("a robot position");
            let ec = tokens.iter().find(|t| is_var(t, "EC")).expect("a station position");
            out.push((c.to_string(), ec.to_string()));
        }
    }
    out
}

fn polyline_distance(layer: &Layer, p: &V) -> f64 {
    let mut best = f64::INFINITY;
    for seg in &layer.segments {
        let n = seg.points.len();
        let edges = if seg.closed { n } else { n.saturating_sub(1) };
        for i in 0..edges {
            let (a, b) = (seg.points[i], seg.points[(i + 1) % n]);
            let ab = b - a;
            let u = if ab.norm_squared() > 0.0 {
                ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            best = best.min((a + ab * u - p).norm());
        }
    }
    best
}

#[test]
fn the_wire_tip_of_the_emitted_pulses_lies_on_the_slices_by_an_independent_fk() {
    let cell = CellConfig::reference();
    // The reference numbers are the cell's: what this test assumes is what the planner used.
    let r1 = &cell.robots["r1"];
    assert_eq!(r1.pulses_per_deg, MA2010_PPD.to_vec());
    assert_eq!(cell.tools["torch"].flange_from_tcp.rotation, TORCH_R);
    assert_eq!(cell.tools["torch"].stickout_mm, Some(STICKOUT_MM));
    assert!(cell.robots["s1"].flange_rotation_wxyz.is_none_or(|q| q == [1.0, 0.0, 0.0, 0.0]));
    let materials = MaterialTable::reference();
    let layers = slice_revolution(Revolution::Cup, "cup", &SliceConfig::default(), &mut |_| {})
        .unwrap()
        .layers;
    let cfg = PlanConfig { max_layers: Some(4), ..PlanConfig::default() };
    let motion = plan(&layers, &cell, materials.get("ER4043").unwrap(), &cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.mcap");
    let ctx = PlanContext {
        part: "cup",
        material: "ER4043",
        cell: &cell,
        materials: &materials,
        config: &cfg,
        prior_stages: &[],
    };
    write_plan(&path, &layers, &motion, &ctx).unwrap();
    let pf = read_plan(&path).unwrap();
    let opts = ProgramOptions {
        dialect: Dialect::Inform,
        date: "2026-12-17 12:00:00".into(),
        ..Default::default()
    };
    let jobs = generate(&pf, &opts).unwrap();
    // Placement data: the positioner's base in the world, the part on the plate.
    let base = &cell.robots["s1"].world_from_base;
    let (base_r, base_p) = (quat(&base.rotation_wxyz), V::from(base.translation_mm));
    let pl = &pf.placement;
    let part_r = quat(&pl.plate_from_part_rotation_wxyz);
    let part_p = V::new(
        pl.plate_from_part_translation_mm[0],
        pl.plate_from_part_translation_mm[1],
        pl.plate_from_part_translation_mm[2],
    );
    let mut worst = 0.0f64;
    let mut checked = 0;
    for rows in &pf.layers {
        let layer = rows[0].layer;
        let slice = &layers[rows[0].slice_layer as usize];
        let mut welding = false;
        for job in jobs.iter().filter(|j| j.layer == layer) {
            let pos = positions(&job.text);
            for (c, ec) in weld_moves(&job.text, &mut welding) {
                let world = tip(&pos[&c]);
                let plate = plate_from_world(&pos[&ec], &base_r, &base_p, &world);
                let part = part_r.transpose() * (plate - part_p);
                let d = polyline_distance(slice, &part);
                assert!(
                    d < 0.1,
                    "layer {layer}, {} {c} {ec}: tip {d:.3} mm off the slice",
                    job.name
                );
                worst = worst.max(d);
                checked += 1;
            }
        }
    }
    eprintln!(
        "{checked} weld targets of 4 cup layers: the tip at most {worst:.4} mm off the slice"
    );
    assert!(checked > 60, "{checked} weld targets");
}
