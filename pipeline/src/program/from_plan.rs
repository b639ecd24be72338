//! The program stage's first half: a planned layer (`/plan/layer_motion` rows) to the
//! universal motion primitives, one [`Program`] per printed layer.
//!
//! Per waypoint: a traverse is a joint move of every group at the traverse speed; every other
//! waypoint is a linear move of the welding robot synchronised with joint moves of the
//! positioner and the monitoring robot. The arc is struck on arriving at `weld_start` and put
//! out after the last `weld` waypoint.
//!
//! Along the path (lead-in, weld, lead-out) the welding robot's speed is
//! [`Speed::Relative`]: the travel speed relative to the part, for coordinated motion (INFORM
//! `SMOVL`), together with the base-frame speed for dialects written without coordination.
//!
//! Speeds are quantised here, to INFORM's resolution (V 0.1 mm/s, VJ 0.01 %), the coarsest of
//! the dialects whose coordinated moves we verify. A synchronised move lasts as long as its
//! slowest group; the group whose speed quantises with the smallest relative error leads
//! (rounded to nearest) and the others are rounded up, so they never lag: the move's duration
//! is the leader's, within half a quantum of the planned one.

use waam_schemas::config::CellConfig;
use waam_schemas::rows::LayerWaypoint;

use super::model::{
    Group, GroupKind, GroupMove, Instruction, MoveKind, Program, Speed, Target, WeldSetting,
};
use crate::error::{Error, Result};
use crate::plan::WaypointKind;

/// INFORM's speed resolutions.
pub const V_QUANTUM_MM_PER_S: f64 = 0.1;
pub const VJ_QUANTUM_PERCENT: f64 = 0.01;

/// The motion groups of a cell: welder, positioner and (when `monitor`) the monitoring robot.
pub fn cell_groups(cell: &CellConfig, monitor: bool) -> Result<Vec<Group>> {
    let mount = |tool: &str| {
        cell.tools
            .get(tool)
            .map(|t| t.mount.clone())
            .ok_or_else(|| Error::config(format!("tools.{tool}"), "missing"))
    };
    let mut names =
        vec![(mount("torch")?, GroupKind::Robot), (mount("plate")?, GroupKind::Station)];
    if monitor {
        names.push((mount("ir_camera")?, GroupKind::Robot));
    }
    names
        .into_iter()
        .map(|(name, kind)| {
            let r = cell
                .robots
                .get(&name)
                .ok_or_else(|| Error::config(format!("robots.{name}"), "missing"))?;
            Ok(Group {
                name,
                kind,
                dof: r.dof,
                tool_number: if kind == GroupKind::Robot { r.tool_number } else { None },
                pulses_per_deg: r.pulses_per_deg.clone(),
                velocity_limits_rad_per_s: r.velocity_limits_rad_per_s.clone(),
            })
        })
        .collect()
}

/// Speeds of one synchronised move, quantised so the move lasts `duration_s`.
fn quantised(
    welder_mm: f64,
    station_pct: f64,
    monitor_pct: f64,
    duration_s: f64,
) -> (f64, f64, f64) {
    let v = if duration_s > 0.0 { welder_mm / duration_s } else { 0.0 };
    // Relative half-quantum error of each group as leader (infinite when it barely moves).
    let err = |x: f64, q: f64| if x >= q { 0.5 * q / x } else { f64::INFINITY };
    let candidates = [
        err(v, V_QUANTUM_MM_PER_S),
        err(station_pct, VJ_QUANTUM_PERCENT),
        err(monitor_pct, VJ_QUANTUM_PERCENT),
    ];
    let leader = (0..3).min_by(|&a, &b| candidates[a].total_cmp(&candidates[b])).unwrap_or(0);
    let round = |x: f64, q: f64, lead: bool| {
        let steps = if lead { (x / q).round() } else { (x / q - 1e-9).ceil() };
        (steps.max(1.0) * q).min(if q == VJ_QUANTUM_PERCENT { 100.0 } else { f64::INFINITY })
    };
    // The leader's quantised speed stretches or shrinks the move; the others follow its duration.
    let scale = match leader {
        0 => v / round(v, V_QUANTUM_MM_PER_S, true),
        1 => station_pct / round(station_pct, VJ_QUANTUM_PERCENT, true),
        _ => monitor_pct / round(monitor_pct, VJ_QUANTUM_PERCENT, true),
    };
    let scale = if scale.is_finite() && scale > 0.0 { scale } else { 1.0 };
    (
        round(v / scale, V_QUANTUM_MM_PER_S, leader == 0),
        round(station_pct / scale, VJ_QUANTUM_PERCENT, leader == 1),
        round(monitor_pct / scale, VJ_QUANTUM_PERCENT, leader == 2),
    )
}

/// The program of one printed layer. `rows` are the layer's waypoints in order.
pub fn layer_program(name: &str, groups: &[Group], rows: &[LayerWaypoint]) -> Result<Program> {
    let bad = |i: usize, what: String| Error::Stage {
        stage: "program",
        message: format!("{name}: waypoint {i}: {what}"),
    };
    let monitor = groups.len() > 2;
    let mut instructions = Vec::with_capacity(rows.len() + 8);
    if let Some(first) = rows.first() {
        // INFORM comments hold 32 characters.
        instructions.push(Instruction::Comment(format!(
            "layer {} slice {} h {:.2}mm",
            first.layer, first.slice_layer, first.height_mm
        )));
        instructions.push(Instruction::Comment(format!(
            "{} mm/s {} ipm job {}",
            first.travel_speed_mm_per_s, first.feed_ipm, first.weld_job
        )));
    }
    let mut arc = false;
    for (i, w) in rows.iter().enumerate() {
        let kind = w.kind;
        if w.welder_q_rad.len() != groups[0].dof || w.positioner_q_rad.len() != groups[1].dof {
            return Err(bad(i, "joint vectors do not match the cell's groups".into()));
        }
        if monitor && w.monitor_q_rad.len() != groups[2].dof {
            return Err(bad(i, "the plan has no monitoring-robot joints".into()));
        }
        if arc && kind != WaypointKind::Weld {
            instructions.push(Instruction::ArcOff);
            arc = false;
        }
        let joints = |q: &[f64]| Target::Joints(q.to_vec());
        // (welder kind and speed, positioner %, monitor %)
        let (welder_kind, welder_speed, s_pct, m_pct) = if kind == WaypointKind::Traverse
            || w.duration_s <= 0.0
        {
            let pct = w.welder_percent.max(w.positioner_percent).clamp(VJ_QUANTUM_PERCENT, 100.0);
            let pct = (pct / VJ_QUANTUM_PERCENT).round() * VJ_QUANTUM_PERCENT;
            (MoveKind::J, Speed::Joint { percent: pct }, pct, pct)
        } else {
            let (v, s_pct, m_pct) = quantised(
                w.welder_speed_mm_per_s * w.duration_s,
                w.positioner_percent,
                w.monitor_percent,
                w.duration_s,
            );
            // When the positioner moves, the robot is its slave: coordinated motion at the
            // speed relative to the part (from the tip targets in the part frame), with the
            // base-frame speed for dialects without coordination.
            let prev = i.checked_sub(1).map(|k| &rows[k]);
            let positioner_moves = prev.is_some_and(|p| p.positioner_q_rad != w.positioner_q_rad);
            let speed = match prev {
                Some(p) if positioner_moves && p.tip_mm.len() == 3 && w.tip_mm.len() == 3 => {
                    let d: f64 = p
                        .tip_mm
                        .iter()
                        .zip(&w.tip_mm)
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum::<f64>()
                        .sqrt();
                    let relative = ((d / w.duration_s) / V_QUANTUM_MM_PER_S).round().max(1.0)
                        * V_QUANTUM_MM_PER_S;
                    Speed::Relative { mm_per_s: relative, base_mm_per_s: v }
                }
                _ => Speed::Linear { mm_per_s: v },
            };
            (MoveKind::L, speed, s_pct, m_pct)
        };
        let mut moves = vec![
            GroupMove {
                group: 0,
                kind: welder_kind,
                target: joints(&w.welder_q_rad),
                speed: welder_speed,
            },
            GroupMove {
                group: 1,
                kind: MoveKind::J,
                target: joints(&w.positioner_q_rad),
                speed: Speed::Joint { percent: s_pct },
            },
        ];
        if monitor {
            moves.push(GroupMove {
                group: 2,
                kind: MoveKind::J,
                target: joints(&w.monitor_q_rad),
                speed: Speed::Joint { percent: m_pct },
            });
        }
        instructions.push(Instruction::Move { moves, blend: 0 });
        if kind == WaypointKind::WeldStart {
            instructions.push(Instruction::ArcOn(WeldSetting::Job(w.weld_job)));
            arc = true;
        }
    }
    if arc {
        instructions.push(Instruction::ArcOff);
    }
    Ok(Program { name: name.to_string(), groups: groups.to_vec(), instructions })
}
