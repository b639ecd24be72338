//! Programs from real plans of the blade and the cup: the INFORM jobs parse back with our
//! parser to the planned motion (pulses exactly, speeds after quantisation), their speeds
//! reproduce the relative travel speed by forward kinematics of the parsed pulses, long
//! layers page under the line limit, and the RAPID and TP programs pass their structural
//! checks.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use waam_pipeline::kin::CellKinematics;
use waam_pipeline::parts::{Part, Revolution};
use waam_pipeline::plan::stage::{PlanContext, PlanFile, read_plan, write_plan};
use waam_pipeline::plan::{PlanConfig, plan};
use waam_pipeline::program::from_plan::cell_groups;
use waam_pipeline::program::model::{Instruction, Program, Speed, Target};
use waam_pipeline::program::stage::{
    Dialect, ProgramOptions, generate, layer_programs, program_base_name,
};
use waam_pipeline::program::{fanuc, inform, rapid, script};
use waam_pipeline::slice::{Layer, SliceConfig, slice_mesh, slice_revolution};
use waam_schemas::config::{CellConfig, MaterialTable};

fn plan_file(name: &str, layers: &[Layer], max_layers: Option<usize>) -> PlanFile {
    let cell = CellConfig::reference();
    let materials = MaterialTable::reference();
    let cfg = PlanConfig { max_layers, ..PlanConfig::default() };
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
    read_plan(&path).unwrap()
}

fn blade() -> Vec<Layer> {
    slice_mesh(
        &Part::Blade.mesh(),
        "blade",
        &SliceConfig { h_mm: 0.2, ..SliceConfig::default() },
        &mut |_| {},
    )
    .unwrap()
    .layers
}

fn cup() -> Vec<Layer> {
    slice_revolution(Revolution::Cup, "cup", &SliceConfig::default(), &mut |_| {}).unwrap().layers
}

fn joints(t: &Target) -> &[f64] {
    match t {
        Target::Joints(q) => q,
        Target::Pose { .. } => panic!("plans give joint targets"),
    }
}

/// Per weld move of a parsed program: the relative speed (part frame, by FK of the parsed
/// pulses) under both timing models: coordinated (the SMOVL V is relative) and uncoordinated
/// (each group at its own speed, the slowest sets the duration).
fn speed_errors(
    kin: &CellKinematics,
    uncoordinated: &Program,
    parsed: &Program,
    v_r: f64,
) -> (f64, f64, usize) {
    let (mut worst_coord, mut worst_base, mut n) = (0.0f64, 0.0f64, 0);
    let mut prev: Option<(Vec<f64>, Vec<f64>)> = None;
    let mut arc = false;
    for (ins_u, ins_p) in uncoordinated.instructions.iter().zip(&parsed.instructions) {
        match (ins_u, ins_p) {
            (Instruction::ArcOn(_), _) => arc = true,
            (Instruction::ArcOff, _) => arc = false,
            (Instruction::Move { moves: mu, .. }, Instruction::Move { moves: mp, .. }) => {
                let q1 = joints(&mp[0].target).to_vec();
                let qs = joints(&mp[1].target).to_vec();
                if let (true, Some((p1, ps))) = (arc, &prev) {
                    let tip = |r: &[f64], s: &[f64]| kin.tip_in_plate(r, &[s[0], s[1]]);
                    let d_rel = (tip(&q1, &qs) - tip(p1, ps)).norm();
                    // Coordinated: SMOVL V is the speed relative to the part.
                    let Speed::Relative { mm_per_s, .. } = mp[0].speed else {
                        panic!("weld moves are coordinated: {:?}", mp[0].speed)
                    };
                    worst_coord = worst_coord.max((mm_per_s / v_r - 1.0).abs());
                    // Uncoordinated: the base-frame speed of the robot and the station's VJ.
                    let w0 = kin.welder.world_from_tcp(p1).translation.vector;
                    let w1 = kin.welder.world_from_tcp(&q1).translation.vector;
                    let Speed::Linear { mm_per_s: v } = mu[0].speed else { panic!() };
                    let Speed::Joint { percent } = mu[1].speed else { panic!() };
                    let t_robot = (w1 - w0).norm() / v;
                    let t_station = (0..2)
                        .map(|j| {
                            (qs[j] - ps[j]).abs()
                                / (percent / 100.0 * kin.positioner.chain.velocity_rad_per_s[j])
                        })
                        .fold(0.0, f64::max);
                    let rel = d_rel / t_robot.max(t_station);
                    worst_base = worst_base.max((rel / v_r - 1.0).abs());
                    n += 1;
                }
                prev = Some((q1, qs));
            }
            _ => {}
        }
    }
    (worst_coord, worst_base, n)
}

#[test]
fn inform_jobs_parse_back_to_the_planned_motion_and_speeds() {
    let cell = CellConfig::reference();
    let kin = CellKinematics::from_config(&cell).unwrap();
    for (name, layers) in [("blade", blade()), ("cup", cup())] {
        let pf = plan_file(name, &layers, None);
        let v_r = pf.layers[0][0].travel_speed_mm_per_s;
        let programs = layer_programs(&pf, &cell, true).unwrap();
        let texts = generate(
            &pf,
            &ProgramOptions {
                dialect: Dialect::Inform,
                date: "2026-12-13 12:00:00".into(),
                ..Default::default()
            },
        )
        .unwrap();
        let groups = cell_groups(&cell, true).unwrap();
        let (mut coord, mut base, mut moves, mut pulses_checked) = (0.0f64, 0.0f64, 0, 0);
        for ((layer, program), rows) in programs.iter().zip(&pf.layers) {
            let jobs: Vec<_> = texts.iter().filter(|t| t.layer == *layer).collect();
            assert_eq!(jobs.len(), 1, "{name} layer {layer}: one job (no paging needed)");
            assert!(jobs[0].lines <= 2000);
            let parsed = inform::parse(&jobs[0].text)
                .unwrap_or_else(|e| panic!("{name} layer {layer}: {e}"));
            let back = inform::to_program(&parsed, &groups).unwrap();
            // Pulses: every waypoint's joints, exactly as the planned radians round to pulses.
            let moves_back: Vec<_> = back
                .instructions
                .iter()
                .filter_map(|i| match i {
                    Instruction::Move { moves, .. } => Some(moves),
                    _ => None,
                })
                .collect();
            assert_eq!(moves_back.len(), rows.len(), "{name} layer {layer}: a move per waypoint");
            for (m, w) in moves_back.iter().zip(rows) {
                let pulses = |chain: &waam_pipeline::kin::Chain, q: &[f64]| chain.to_pulses(q);
                assert_eq!(
                    pulses(&kin.welder.chain, joints(&m[0].target)),
                    pulses(&kin.welder.chain, &w.welder_q_rad)
                );
                assert_eq!(
                    pulses(&kin.positioner.chain, joints(&m[1].target)),
                    pulses(&kin.positioner.chain, &w.positioner_q_rad)
                );
                assert_eq!(
                    pulses(&kin.monitor.as_ref().unwrap().chain, joints(&m[2].target)),
                    pulses(&kin.monitor.as_ref().unwrap().chain, &w.monitor_q_rad)
                );
                pulses_checked += 1;
            }
            let (c, b, n) = speed_errors(&kin, &program.uncoordinated(), &back, v_r);
            coord = coord.max(c);
            base = base.max(b);
            moves += n;
        }
        eprintln!(
            "{name}: {pulses_checked} waypoints, {moves} weld moves; relative speed error coordinated {:.3}%, uncoordinated {:.3}%",
            100.0 * coord,
            100.0 * base
        );
        assert!(moves > 300, "{name}: {moves} weld moves");
        assert!(coord < 0.01, "{name}: coordinated speed off by {:.2}%", 100.0 * coord);
        assert!(base < 0.01, "{name}: uncoordinated speeds off by {:.2}%", 100.0 * base);
    }
}

#[test]
fn long_layers_page_under_the_line_limit_and_link_back() {
    let cell = CellConfig::reference();
    let pf = plan_file("blade", &blade(), Some(3));
    let opts = ProgramOptions {
        dialect: Dialect::Inform,
        date: "2026-12-13 12:00:00".into(),
        max_lines: 100,
        ..Default::default()
    };
    let texts = generate(&pf, &opts).unwrap();
    let groups = cell_groups(&cell, true).unwrap();
    let programs = layer_programs(&pf, &cell, true).unwrap();
    for (layer, program) in &programs {
        let jobs: Vec<_> = texts.iter().filter(|t| t.layer == *layer).collect();
        assert!(
            jobs.len() >= 3,
            "layer {layer}: a 100-line limit pages the layer ({} jobs)",
            jobs.len()
        );
        for j in &jobs {
            assert!(j.lines <= 100, "{}: {} lines", j.name, j.lines);
        }
        let parsed: Vec<_> = jobs.iter().map(|j| inform::parse(&j.text).unwrap()).collect();
        let linked = inform::link(&parsed, &program.name, &groups).unwrap();
        let count = |p: &Program| {
            p.instructions.iter().filter(|i| matches!(i, Instruction::Move { .. })).count()
        };
        assert_eq!(count(&linked), count(program));
        let arcs = |p: &Program| {
            p.instructions
                .iter()
                .filter(|i| matches!(i, Instruction::ArcOn(_) | Instruction::ArcOff))
                .count()
        };
        assert_eq!(arcs(&linked), arcs(program));
    }
}

#[test]
fn names_are_sanitised_and_rapid_and_tp_programs_are_well_formed() {
    assert_eq!(program_base_name("parts/my part-1.stl"), "MY_PART_1");
    assert_eq!(program_base_name("3d.stl"), "P3D");
    let pf = plan_file("my blade-v2.stl", &blade(), Some(4));
    for dialect in [Dialect::Inform, Dialect::Rapid, Dialect::Fanuc] {
        let texts = generate(
            &pf,
            &ProgramOptions { dialect, date: "2026-12-13 12:00:00".into(), ..Default::default() },
        )
        .unwrap();
        assert!(!texts.is_empty());
        for t in &texts {
            assert!(
                t.name.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_'),
                "{dialect:?}: name {:?}",
                t.name
            );
            match dialect {
                Dialect::Inform => {
                    inform::parse(&t.text).unwrap();
                    assert!(t.name.starts_with("MY_BLADE_V2_L000"));
                }
                Dialect::Rapid => {
                    rapid::check(&t.text).unwrap_or_else(|e| panic!("{}: {e}", t.file_name))
                }
                Dialect::Fanuc => {
                    fanuc::check(&t.text).unwrap_or_else(|e| panic!("{}: {e}", t.file_name))
                }
                Dialect::Script => {
                    let programs = layer_programs(&pf, &CellConfig::reference(), true).unwrap();
                    let original = &programs.iter().find(|(l, _)| *l == t.layer).unwrap().1;
                    assert_eq!(
                        &script::parse(&t.text).unwrap(),
                        original,
                        "the motion script round-trips"
                    );
                }
            }
        }
    }
    // A RAPID layer program has a module per robot task: welder and monitor.
    let rapid =
        generate(&pf, &ProgramOptions { dialect: Dialect::Rapid, ..Default::default() }).unwrap();
    assert_eq!(rapid.iter().filter(|t| t.layer == 0).count(), 2);
}

/// The closed loop's way: the layers planned one at a time by a [`LayerPlanner`] (each slice
/// alone, as a spilled slice file gives it) and programmed one at a time by a [`Programmer`]
/// (the cell parsed once) are, waypoint for waypoint and byte for byte, the plan file of all
/// the layers and the programs `generate` makes of it, in every dialect; and a planner
/// resumed from a state it gave goes on as if it had never stopped.
#[test]
fn layers_planned_and_programmed_one_at_a_time_are_the_whole_plans_and_programs() {
    use waam_pipeline::plan::stage::waypoint_rows;
    use waam_pipeline::plan::{LayerPlanner, pick_layers, place};
    use waam_pipeline::program::stage::Programmer;
    let layers = blade();
    let whole = plan_file("blade", &layers, Some(6));
    let cell = CellConfig::reference();
    let materials = MaterialTable::reference();
    let material = materials.get("ER4043").unwrap();
    let cfg = PlanConfig { max_layers: Some(6), ..PlanConfig::default() };
    let mut planner =
        LayerPlanner::new(&cell, material, &cfg, place(&layers, &cfg.placement)).unwrap();
    let picks = pick_layers(&layers, planner.layer_height_mm, cfg.max_layers);
    assert_eq!(picks.len(), 6);
    let mut rows = Vec::new();
    let mut states = Vec::new();
    for &slice in &picks {
        let motion = planner.plan_layer(slice, &layers[slice], None).unwrap();
        rows.push(waypoint_rows(
            &motion,
            planner.travel_speed_mm_per_s,
            planner.feed_ipm,
            planner.weld_job,
        ));
        states.push(planner.state());
    }
    assert_eq!(planner.printed(), 6);
    assert_eq!(rows, whole.layers);
    // Resumed after layer 2 from the state it had then: layers 3 on again, the same.
    planner.resume(3, states[2]);
    for (k, &slice) in picks.iter().enumerate().skip(3) {
        let motion = planner.plan_layer(slice, &layers[slice], None).unwrap();
        let again = waypoint_rows(
            &motion,
            planner.travel_speed_mm_per_s,
            planner.feed_ipm,
            planner.weld_job,
        );
        assert_eq!(again, rows[k], "layer {k} resumed");
    }
    for dialect in [Dialect::Inform, Dialect::Rapid, Dialect::Fanuc, Dialect::Script] {
        let options = ProgramOptions { dialect, ..ProgramOptions::default() };
        let all = generate(&whole, &options).unwrap();
        let programmer = Programmer::new(&cell, "blade", &options).unwrap();
        let one_by_one: Vec<_> = rows.iter().flat_map(|r| programmer.layer(r).unwrap()).collect();
        assert!(all.len() >= 6, "{dialect:?}: {} programs", all.len());
        assert_eq!(one_by_one, all, "{dialect:?}");
    }
}
