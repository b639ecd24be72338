//! `cargo bench -p waam-pipeline --bench plan`: the closed loop's planning of one layer
//! (plan and program it: INFORM), at printed layer 10, 100 and 500 of the blade (70 mm,
//! dense slices 0.1 mm apart, planned at a 0.14 mm layer height so that it has 500 layers).
//!
//! - `layer_planner`: a [`LayerPlanner`] resumed from the state after the layers before it,
//!   the slice alone, and a [`Programmer`] made once: what `waam print` does per layer.
//! - `plan_from_baseline`: the same layer the way the closed loop did it before (the
//!   planner built from the cell again, every slice handed over with the pick list, the
//!   programs generated from a plan file whose cell configuration is parsed again), in the
//!   same invocation.
//!
//! The blade's chord narrows from 60 mm at the root to 36 mm at the tip, so a higher layer
//! has fewer waypoints: the benches count waypoints, and a flat cost per layer shows as a
//! flat rate in waypoints per second from layer 10 to 500.

use divan::counter::ItemsCount;
use waam_pipeline::parts::Part;
use waam_pipeline::plan::stage::{PlanFile, waypoint_rows};
use waam_pipeline::plan::{LayerPlanner, PlanConfig, PlannerState, pick_layers, place, plan_from};
use waam_pipeline::program::stage::{ProgramOptions, Programmer, generate};
use waam_pipeline::slice::{Layer, SliceConfig, slice_mesh};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::rows::RunConfig;

fn main() {
    divan::main();
}

const AT: [usize; 3] = [10, 100, 500];

struct Setup {
    layers: Vec<Layer>,
    cell: CellConfig,
    cfg: PlanConfig,
    picks: Vec<usize>,
    /// The planner's state after each printed layer.
    states: Vec<PlannerState>,
    planner: LayerPlanner,
    programmer: Programmer,
    run: RunConfig,
}

fn setup() -> Setup {
    let layers = slice_mesh(&Part::Blade.mesh(), "blade", &SliceConfig::default(), &mut |_| {})
        .expect("the blade slices")
        .layers;
    let cell = CellConfig::reference();
    let materials = MaterialTable::reference();
    let material = materials.get("ER4043").expect("ER4043");
    let cfg = PlanConfig { layer_height_mm: Some(0.14), ..PlanConfig::default() };
    let mut planner = LayerPlanner::new(&cell, material, &cfg, place(&layers, &cfg.placement))
        .expect("a planner");
    let picks = pick_layers(&layers, planner.layer_height_mm, None);
    assert!(picks.len() > AT[2], "{} layers", picks.len());
    let mut states = Vec::new();
    for &s in &picks[..=AT[2]] {
        planner.plan_layer(s, &layers[s], None).expect("a layer");
        states.extend(planner.state());
    }
    let options = ProgramOptions::default();
    let programmer = Programmer::new(&cell, "blade", &options).expect("a programmer");
    let run = RunConfig {
        cell_toml: cell.to_toml_string(),
        materials_toml: materials.to_toml_string(),
        part: "blade".into(),
        material: "ER4043".into(),
        ..RunConfig::default()
    };
    Setup { layers, cell, cfg, picks, states, planner, programmer, run }
}

fn waypoints(s: &Setup, at: usize) -> usize {
    let slice = s.picks[at];
    let mut p = LayerPlanner::new(
        &s.cell,
        MaterialTable::reference().get("ER4043").expect("ER4043"),
        &s.cfg,
        s.planner.placement.clone(),
    )
    .expect("a planner");
    p.resume(at, Some(s.states[at - 1]));
    p.plan_layer(slice, &s.layers[slice], None).expect("a layer").waypoints.len()
}

#[divan::bench(args = AT, sample_count = 10)]
fn layer_planner(b: divan::Bencher<'_, '_>, at: usize) {
    let mut s = setup();
    let n = waypoints(&s, at);
    let slice = s.picks[at];
    let state = s.states[at - 1];
    b.counter(ItemsCount::new(n)).bench_local(|| {
        let Setup { planner, layers, programmer, .. } = &mut s;
        planner.resume(at, Some(state));
        let m = planner.plan_layer(slice, &layers[slice], None).expect("a layer");
        let rows =
            waypoint_rows(&m, planner.travel_speed_mm_per_s, planner.feed_ipm, planner.weld_job);
        programmer.layer(&rows).expect("its jobs").len()
    });
}

#[divan::bench(args = AT, sample_count = 10)]
fn plan_from_baseline(b: divan::Bencher<'_, '_>, at: usize) {
    let s = setup();
    let n = waypoints(&s, at);
    let material = MaterialTable::reference().get("ER4043").expect("ER4043").clone();
    let state = s.states[at - 1];
    let options = ProgramOptions::default();
    b.counter(ItemsCount::new(n)).bench_local(|| {
        let cfg = PlanConfig { slices: Some(s.picks[..=at].to_vec()), ..s.cfg.clone() };
        let (m, _) =
            plan_from(&s.layers, &s.cell, &material, &cfg, at, Some(state)).expect("a layer");
        let rows = waam_pipeline::plan::stage::plan_rows(&m);
        let pf = PlanFile { run: s.run.clone(), placement: Default::default(), layers: rows };
        generate(&pf, &options).expect("its jobs").len()
    });
}
