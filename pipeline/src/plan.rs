//! The plan stage (REFERENCE.md §4): from dense slices, a placement and the cell to
//! coordinated motion of the welding robot, the positioner and the monitoring robot.
//!
//! Per printed layer the planner takes the dense slice at the layer's height, resamples each
//! segment into waypoints every `waypoint_spacing_mm` (evenly: a segment of length L gets
//! ceil(L / d) intervals), turns the positioner so each waypoint's increment direction points
//! along world +z ([`gravity`]), places the torch's wire tip on the waypoint pointing along
//! gravity, solves the welding robot's joints (the IK branch nearest the previous joints),
//! aims the IR camera of the monitoring robot at the tip, and sets speeds so the tip moves
//! relative to the part at the travel speed v_r: per move of relative length d, duration
//! `d / v_r`, robot speed `v_1 = d_1 / (d / v_r)`, and joint speeds (VJ, % of max) that make
//! the positioner and the monitor arrive together with the robot. Open segments get a
//! lead-in and lead-out along their end tangents (arc off) and every segment is reached by a
//! hop: up, across (joint move), down.
//!
//! Every waypoint is checked: reachable, joints within limits, joint speeds within limits;
//! failures name the layer, segment and waypoint.

pub mod gravity;
pub mod placement;
pub mod stage;

use nalgebra::{Point3, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use waam_schemas::config::{CellConfig, Material};

use crate::error::{Error, Result};
use crate::kin::{CellKinematics, Iso, Joints2, Joints6};
use crate::slice::{Layer, Segment};
use crate::vec3::{Vec3, v3};
pub use placement::{Placement, PlacementConfig, place};

/// `[plan]`: the planner's settings (units in the names; defaults from REFERENCE.md §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanConfig {
    /// Spacing of waypoints along a layer in the part frame (d_r).
    pub waypoint_spacing_mm: f64,
    /// Relative travel speed v_r; the material's nominal speed when absent.
    pub travel_speed_mm_per_s: Option<f64>,
    /// Printed layer height; when absent, the material's fitted height model at the travel
    /// speed and feed (its mean layer height if it has no fit).
    pub layer_height_mm: Option<f64>,
    /// Wire feed; the material's nominal feed when absent.
    pub feed_ipm: Option<f64>,
    /// Print at most this many layers (all that the slices hold when absent).
    pub max_layers: Option<usize>,
    /// The dense slices to print, in order (the tracker's choices in a closed-loop print);
    /// when absent, one every layer height (`pick_layers`).
    pub slices: Option<Vec<usize>>,
    /// Extension of open segments along their end tangents, travelled with the arc off.
    pub lead_in_mm: f64,
    pub lead_out_mm: f64,
    /// Hop height between segments (world +z).
    pub hop_mm: f64,
    /// Speed of hops and lead-ins' descents (moveL).
    pub hop_speed_mm_per_s: f64,
    /// Joint speed of the moves across between segments (moveJ, % of max).
    pub traverse_percent: f64,
    /// Reverse every other layer's open segments (back-and-forth printing).
    pub alternate_direction: bool,
    /// Tilt below which a waypoint is in the positioner's singular zone, where the turntable
    /// angle is interpolated instead of solved (REFERENCE.md: 3°).
    pub singular_tilt_rad: f64,
    /// Share of the turntable's speed limit it may use to turn across a singular zone.
    pub singular_turn_share: f64,
    /// Fixed extra positioner tilt (the research code's optional 15°); 0 = exact alignment.
    pub tilt_offset_rad: f64,
    /// Torch lead (push, > 0) or lag (drag, < 0) angle in the travel direction (rad).
    pub lead_angle_rad: f64,
    /// Turn the torch about gravity so its y axis follows the travel direction; otherwise the
    /// torch keeps one orientation in the world, its x axis towards the welding robot's base.
    pub follow_travel: bool,
    /// Aim the monitoring robot's camera at the torch (when the cell has one).
    pub monitor: bool,
    /// Where the camera first looks from: the horizontal direction from the work towards the
    /// monitoring robot's base turned by this angle (rad); the planner turns it further when
    /// the robot cannot reach.
    pub monitor_azimuth_offset_rad: f64,
    /// Where the plan starts from: the welding robot's joints (picks the first IK branch).
    pub welder_home_rad: [f64; 6],
    /// The monitoring robot's joints to start from.
    pub monitor_home_rad: [f64; 6],
    pub placement: PlacementConfig,
}

impl Default for PlanConfig {
    fn default() -> Self {
        PlanConfig {
            waypoint_spacing_mm: 5.0,
            travel_speed_mm_per_s: None,
            layer_height_mm: None,
            feed_ipm: None,
            max_layers: None,
            slices: None,
            lead_in_mm: 10.0,
            lead_out_mm: 10.0,
            hop_mm: 40.0,
            hop_speed_mm_per_s: 50.0,
            traverse_percent: 10.0,
            alternate_direction: true,
            singular_tilt_rad: 3f64.to_radians(),
            singular_turn_share: 0.8,
            tilt_offset_rad: 0.0,
            lead_angle_rad: 0.0,
            follow_travel: false,
            monitor: true,
            monitor_azimuth_offset_rad: std::f64::consts::FRAC_PI_2,
            welder_home_rad: [0.0, 0.0, 0.0, 0.0, -0.8, 0.0],
            monitor_home_rad: [0.0, 0.3, 0.0, 0.0, -0.5, 0.0],
            placement: PlacementConfig::default(),
        }
    }
}

impl PlanConfig {
    /// Checks every field; errors name it.
    pub fn validate(&self) -> Result<()> {
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(field, format!("must be > 0, got {v}")))
            }
        };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(Error::config(field, format!("must be >= 0, got {v}")))
            }
        };
        positive("waypoint_spacing_mm", self.waypoint_spacing_mm)?;
        if let Some(v) = self.travel_speed_mm_per_s {
            positive("travel_speed_mm_per_s", v)?;
        }
        if let Some(v) = self.layer_height_mm {
            positive("layer_height_mm", v)?;
        }
        if let Some(v) = self.feed_ipm {
            positive("feed_ipm", v)?;
        }
        non_negative("lead_in_mm", self.lead_in_mm)?;
        non_negative("lead_out_mm", self.lead_out_mm)?;
        non_negative("hop_mm", self.hop_mm)?;
        positive("hop_speed_mm_per_s", self.hop_speed_mm_per_s)?;
        if !(self.traverse_percent > 0.0 && self.traverse_percent <= 100.0) {
            return Err(Error::config(
                "traverse_percent",
                format!("must be in (0, 100], got {}", self.traverse_percent),
            ));
        }
        if !(self.singular_tilt_rad >= 0.0 && self.singular_tilt_rad < 0.5) {
            return Err(Error::config(
                "singular_tilt_rad",
                format!("must be in [0, 0.5) rad, got {}", self.singular_tilt_rad),
            ));
        }
        if !(self.singular_turn_share > 0.0 && self.singular_turn_share <= 1.0) {
            return Err(Error::config(
                "singular_turn_share",
                format!("must be in (0, 1], got {}", self.singular_turn_share),
            ));
        }
        if self.lead_angle_rad.is_nan() || self.lead_angle_rad.abs() >= 0.8 {
            return Err(Error::config(
                "lead_angle_rad",
                format!("{} rad is beyond ±45°", self.lead_angle_rad),
            ));
        }
        Ok(())
    }

    /// sha256 of the canonical JSON of the config: recorded with the stage's outputs.
    pub fn hash(&self) -> String {
        use sha2::Digest;
        hex::encode(sha2::Sha256::digest(serde_json::to_vec(self).unwrap_or_default()))
    }
}

pub use waam_schemas::rows::WaypointKind;

/// One planned waypoint: where every mechanism is and how it gets there from the previous one.
#[derive(Debug, Clone, PartialEq)]
pub struct Waypoint {
    pub kind: WaypointKind,
    pub segment: u32,
    /// Index along the segment's weld path (the lead-in and lead-out extend it).
    pub index: u32,
    /// The wire tip's target in the part frame (mm).
    pub tip_in_part: Vec3,
    /// The increment direction at the tip (part frame).
    pub increment_in_part: Vec3,
    pub welder_q: Joints6,
    pub positioner_q: Joints2,
    pub monitor_q: Option<Joints6>,
    pub world_from_tip: Iso,
    /// Inside the positioner's singular zone, or a corner's (the turntable angle is
    /// interpolated, and the increment direction is not exactly vertical).
    pub singular: bool,
    /// Duration of the move from the previous waypoint (s).
    pub duration_s: f64,
    /// The welding robot's commanded TCP speed for that move (mm/s; for a traverse, 0).
    pub welder_speed_mm_per_s: f64,
    /// Joint speeds (% of max) of the positioner and the monitor (and of the welder on a traverse).
    pub positioner_percent: f64,
    pub monitor_percent: f64,
    pub welder_percent: f64,
}

/// One printed layer.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerMotion {
    /// Printed layer index from 0.
    pub layer: u32,
    /// The dense slice it prints.
    pub slice_layer: u32,
    pub height_mm: f64,
    pub waypoints: Vec<Waypoint>,
}

/// The whole plan.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionPlan {
    pub placement: Placement,
    pub travel_speed_mm_per_s: f64,
    pub layer_height_mm: f64,
    pub feed_ipm: f64,
    /// Weld-source job for the feed (material job offset + feed / 10).
    pub weld_job: u32,
    pub layers: Vec<LayerMotion>,
    pub config_hash: String,
}

impl MotionPlan {
    pub fn waypoints(&self) -> usize {
        self.layers.iter().map(|l| l.waypoints.len()).sum()
    }

    /// Waypoints inside the positioner's singular zone.
    pub fn singular_waypoints(&self) -> usize {
        self.layers.iter().flat_map(|l| &l.waypoints).filter(|w| w.singular).count()
    }
}

/// Why a plan failed, with where.
fn failure(layer: u32, segment: u32, index: usize, what: impl std::fmt::Display) -> Error {
    Error::Stage {
        stage: "plan",
        message: format!("layer {layer}, segment {segment}, waypoint {index}: {what}"),
    }
}

/// A point of a path to plan through (part frame).
#[derive(Debug, Clone, Copy)]
struct PathPoint {
    p: Vec3,
    a: Vec3,
    t: Vec3,
    kind: WaypointKind,
    index: u32,
}

/// The printed layer height: the configured one, else the bead the wire lays at the travel
/// speed and feed (the material's fitted height model, REFERENCE.md §7, or its mean layer
/// height when it has no fit).
pub fn layer_height_mm(material: &Material, cfg: &PlanConfig) -> f64 {
    let v_r = cfg.travel_speed_mm_per_s.unwrap_or(material.travel_speed_mm_per_s);
    let feed = cfg.feed_ipm.unwrap_or(material.feed_ipm);
    cfg.layer_height_mm.unwrap_or_else(|| {
        material.height_fit(feed).map_or(material.mean_layer_height_mm, |f| f.layer_height_mm(v_r))
    })
}

/// Plans every printed layer of `layers` (the dense slices).
pub fn plan(
    layers: &[Layer],
    cell: &CellConfig,
    material: &Material,
    cfg: &PlanConfig,
) -> Result<MotionPlan> {
    Ok(plan_from(layers, cell, material, cfg, 0, None)?.0)
}

/// What the planner carries from one printed layer to the next: the robots' last joints
/// and the camera's viewing azimuth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerState {
    welder_q: Joints6,
    monitor_q: Joints6,
    positioner_q: Joints2,
    monitor_azimuth: f64,
}

/// Plans the printed layers from the `from`-th on, continuing from `state`, the planner's
/// state after the layers before it (`None`: from home): the same layers as [`plan`] of all
/// of them, without planning the earlier ones again (the closed loop adds one layer at a
/// time). The plan holds the layers from `from`; the states are those after each of them.
pub fn plan_from(
    layers: &[Layer],
    cell: &CellConfig,
    material: &Material,
    cfg: &PlanConfig,
    from: usize,
    state: Option<PlannerState>,
) -> Result<(MotionPlan, Vec<PlannerState>)> {
    let mut planner = LayerPlanner::new(cell, material, cfg, place(layers, &cfg.placement))?;
    let picks = match &cfg.slices {
        Some(s) => {
            if let Some(bad) = s.iter().find(|i| **i >= layers.len()) {
                return Err(Error::config(
                    "slices",
                    format!("slice {bad} asked for, the slices hold {}", layers.len()),
                ));
            }
            s.clone()
        }
        None => pick_layers(layers, planner.layer_height_mm, cfg.max_layers),
    };
    if picks.is_empty() {
        return Err(Error::Stage {
            stage: "plan",
            message: format!(
                "the slices reach no printed layer: layer height {} mm, slices up to {:.3} mm",
                planner.layer_height_mm,
                layers.last().map_or(0.0, |l| l.height_mm)
            ),
        });
    }
    planner.resume(from, state);
    let mut out = Vec::with_capacity(picks.len());
    let mut states = Vec::with_capacity(picks.len());
    for &slice_index in picks.iter().skip(from) {
        out.push(planner.plan_layer(slice_index, &layers[slice_index], None)?);
        states.extend(planner.state());
    }
    let plan = MotionPlan {
        placement: planner.placement,
        travel_speed_mm_per_s: planner.travel_speed_mm_per_s,
        layer_height_mm: planner.layer_height_mm,
        feed_ipm: planner.feed_ipm,
        weld_job: planner.weld_job,
        layers: out,
        config_hash: cfg.hash(),
    };
    Ok((plan, states))
}

/// The planner resumed layer by layer, as the closed loop prints: the cell's kinematics,
/// the part's placement and the configuration made once, and the planner's state carried
/// from each printed layer to the next. Each layer costs the same however many came before
/// it (`cargo bench -p waam-pipeline --bench plan`), and the layers are those [`plan`] gives
/// for the same slices all at once.
#[derive(Debug)]
pub struct LayerPlanner {
    kin: CellKinematics,
    /// The IR camera's aim (all the planner needs of the cell besides its kinematics).
    cell: CellConfig,
    cfg: PlanConfig,
    pub placement: Placement,
    /// The plan's travel speed, layer height, feed and weld job.
    pub travel_speed_mm_per_s: f64,
    pub layer_height_mm: f64,
    pub feed_ipm: f64,
    pub weld_job: u32,
    /// The printed layers so far and the state after the last (`None`: at home).
    printed: usize,
    state: Option<PlannerState>,
}

impl LayerPlanner {
    /// The planner at home, before the first layer, of a part placed by `placement`.
    pub fn new(
        cell: &CellConfig,
        material: &Material,
        cfg: &PlanConfig,
        placement: Placement,
    ) -> Result<Self> {
        cfg.validate()?;
        let feed_ipm = cfg.feed_ipm.unwrap_or(material.feed_ipm);
        Ok(LayerPlanner {
            kin: CellKinematics::from_config(cell)?,
            cell: cell.clone(),
            cfg: PlanConfig { slices: None, ..cfg.clone() },
            placement,
            travel_speed_mm_per_s: cfg
                .travel_speed_mm_per_s
                .unwrap_or(material.travel_speed_mm_per_s),
            layer_height_mm: layer_height_mm(material, cfg),
            feed_ipm,
            weld_job: material.job_number(feed_ipm),
            printed: 0,
            state: None,
        })
    }

    /// The printed layers planned so far.
    pub fn printed(&self) -> usize {
        self.printed
    }

    /// The planner's state after the last layer planned (`None` before the first).
    pub fn state(&self) -> Option<PlannerState> {
        self.state
    }

    /// Goes on from `printed` layers, the last of them leaving the planner in `state` (as
    /// [`LayerPlanner::state`] gave it then; `None`: at home).
    pub fn resume(&mut self, printed: usize, state: Option<PlannerState>) {
        (self.printed, self.state) = (printed, state);
    }

    /// Plans the next printed layer on dense slice `slice_index` (`layer`), at `speed` if
    /// given (the tracker's travel speed; else the plan's).
    pub fn plan_layer(
        &mut self,
        slice_index: usize,
        layer: &Layer,
        speed: Option<f64>,
    ) -> Result<LayerMotion> {
        let printed = self.printed;
        let v_r = speed.unwrap_or(self.travel_speed_mm_per_s);
        let mut planner = Planner::new(&self.kin, &self.cell, &self.placement, &self.cfg, v_r);
        if let Some(st) = self.state {
            planner.set_state(st);
        }
        let reverse = self.cfg.alternate_direction && printed % 2 == 1;
        let mut waypoints = Vec::new();
        for (si, seg) in layer.segments.iter().enumerate() {
            let path = planner.path(seg, reverse);
            planner.plan_segment(printed as u32, si as u32, &path, &mut waypoints)?;
        }
        self.state = Some(planner.state());
        self.printed += 1;
        Ok(LayerMotion {
            layer: printed as u32,
            slice_layer: slice_index as u32,
            height_mm: layer.height_mm,
            waypoints,
        })
    }
}

/// The dense slice of each printed layer: printed layer i lies at height (i + 1) dh, the top
/// of its bead; the slice with the nearest height is taken (dense slices are 0.1 mm apart).
pub fn pick_layers(layers: &[Layer], dh: f64, max: Option<usize>) -> Vec<usize> {
    let heights: Vec<f64> = layers.iter().map(|l| l.height_mm).collect();
    pick_heights(&heights, &|i| layers[i].segments.iter().any(|s| s.len() >= 2), dh, max)
}

/// [`pick_layers`] from the slices' heights and whether slice i has a segment to print (2
/// points or more): the slices themselves need not be in memory.
pub fn pick_heights(
    heights: &[f64],
    printable: &dyn Fn(usize) -> bool,
    dh: f64,
    max: Option<usize>,
) -> Vec<usize> {
    let top = heights.last().copied().unwrap_or(0.0);
    let mut out = Vec::new();
    let mut k = 1usize;
    while (k as f64) * dh <= top + 1e-9 && max.is_none_or(|m| out.len() < m) {
        let target = k as f64 * dh;
        let best = (0..heights.len())
            .min_by(|&a, &b| (heights[a] - target).abs().total_cmp(&(heights[b] - target).abs()));
        if let Some(b) = best
            && printable(b)
        {
            out.push(b);
        }
        k += 1;
    }
    out
}

struct Planner<'a> {
    kin: &'a CellKinematics,
    world_from_part: Box<dyn Fn(&Joints2) -> Iso + 'a>,
    plate_from_part: Iso,
    cfg: &'a PlanConfig,
    v_r: f64,
    /// The torch's fixed x axis in the world (horizontal, towards the welder's base).
    torch_x: Vec3,
    /// Current viewing azimuth of the camera (rad, world): where it looks from.
    monitor_azimuth: f64,
    aim_distance_mm: f64,
    aim_tilt_rad: f64,
    zone: gravity::SingularZone,
    welder_q: Joints6,
    monitor_q: Joints6,
    positioner_q: Joints2,
    scratch: Vec<Joints6>,
}

impl<'a> Planner<'a> {
    fn new(
        kin: &'a CellKinematics,
        cell: &CellConfig,
        placement: &Placement,
        cfg: &'a PlanConfig,
        v_r: f64,
    ) -> Self {
        let plate_from_part = placement.plate_from_part;
        let work = kin.positioner.world_from_plate(&[0.0, 0.0]).translation.vector;
        let horizontal_towards = |target: Vec3| {
            let d = target - work;
            v3(d.x, d.y, 0.0).try_normalize(1e-9).unwrap_or_else(Vec3::x)
        };
        let torch_x = horizontal_towards(kin.welder.chain.world_from_base.translation.vector);
        let monitor_dir = kin
            .monitor
            .as_ref()
            .map_or(Vec3::x(), |m| horizontal_towards(m.chain.world_from_base.translation.vector));
        let pos = &kin.positioner;
        Planner {
            kin,
            world_from_part: Box::new(move |q: &Joints2| pos.world_from_plate(q) * plate_from_part),
            plate_from_part,
            cfg,
            v_r,
            torch_x,
            monitor_azimuth: monitor_dir.y.atan2(monitor_dir.x) + cfg.monitor_azimuth_offset_rad,
            aim_distance_mm: cell.devices.ir_camera.aim_distance_mm,
            aim_tilt_rad: cell.devices.ir_camera.aim_tilt_down_rad,
            zone: gravity::SingularZone {
                smooth_rad: cfg.singular_tilt_rad,
                tilt_offset_rad: cfg.tilt_offset_rad,
                max_turn_rad_per_mm: cfg.singular_turn_share
                    * kin.positioner.chain.velocity_rad_per_s.get(1).copied().unwrap_or(1.0)
                    / v_r,
                corner_turn_rad_per_mm: kin
                    .positioner
                    .chain
                    .velocity_rad_per_s
                    .get(1)
                    .copied()
                    .unwrap_or(1.0)
                    / v_r,
            },
            welder_q: cfg.welder_home_rad,
            monitor_q: cfg.monitor_home_rad,
            positioner_q: [0.0, 0.0],
            scratch: Vec::with_capacity(24),
        }
    }

    fn state(&self) -> PlannerState {
        PlannerState {
            welder_q: self.welder_q,
            monitor_q: self.monitor_q,
            positioner_q: self.positioner_q,
            monitor_azimuth: self.monitor_azimuth,
        }
    }

    fn set_state(&mut self, s: PlannerState) {
        (self.welder_q, self.monitor_q, self.positioner_q, self.monitor_azimuth) =
            (s.welder_q, s.monitor_q, s.positioner_q, s.monitor_azimuth);
    }

    /// The segment resampled into waypoints every d_r (evenly), with lead-in/out for open paths.
    fn path(&self, seg: &Segment, reverse: bool) -> Vec<PathPoint> {
        let n = seg.len();
        let order: Vec<usize> =
            if reverse && !seg.closed { (0..n).rev().collect() } else { (0..n).collect() };
        let sign = if reverse && !seg.closed { -1.0 } else { 1.0 };
        let mut pts: Vec<(Vec3, Vec3, Vec3)> = order
            .iter()
            .map(|&i| (seg.points[i], seg.increments[i], seg.tangents[i] * sign))
            .collect();
        if seg.closed
            && let Some(&first) = pts.first()
        {
            pts.push(first);
        }
        let mut s = vec![0.0];
        for w in pts.windows(2) {
            s.push(s.last().copied().unwrap_or(0.0) + (w[1].0 - w[0].0).norm());
        }
        let length = s.last().copied().unwrap_or(0.0);
        let intervals = ((length / self.cfg.waypoint_spacing_mm).ceil() as usize).max(1);
        let mut out = Vec::with_capacity(intervals + 3);
        let mut j = 0;
        for k in 0..=intervals {
            let target = length * k as f64 / intervals as f64;
            while j + 2 < s.len() && s[j + 1] < target {
                j += 1;
            }
            let j1 = (j + 1).min(pts.len() - 1);
            let span = s[j1] - s[j];
            let u = if span > 0.0 { ((target - s[j]) / span).clamp(0.0, 1.0) } else { 0.0 };
            let (p0, a0, t0) = pts[j];
            let (p1, a1, t1) = pts[j1];
            out.push(PathPoint {
                p: p0 + (p1 - p0) * u,
                a: (a0 + (a1 - a0) * u).normalize(),
                t: (t0 + (t1 - t0) * u).try_normalize(1e-12).unwrap_or(t0),
                kind: if k == 0 { WaypointKind::WeldStart } else { WaypointKind::Weld },
                index: k as u32,
            });
        }
        if !seg.closed && out.len() >= 2 {
            let first = out[0];
            let last = out[out.len() - 1];
            if self.cfg.lead_in_mm > 0.0 {
                let lead = PathPoint {
                    p: first.p - first.t * self.cfg.lead_in_mm,
                    kind: WaypointKind::LeadIn,
                    ..first
                };
                out.insert(0, lead);
            }
            if self.cfg.lead_out_mm > 0.0 {
                out.push(PathPoint {
                    p: last.p + last.t * self.cfg.lead_out_mm,
                    kind: WaypointKind::LeadOut,
                    ..last
                });
            }
        }
        out
    }

    /// The torch (wire tip) pose in the world at a tip position and travel direction.
    fn torch_pose(&self, tip: &Vec3, travel_world: &Vec3) -> Iso {
        let down = -Vec3::z();
        let horizontal_travel = v3(travel_world.x, travel_world.y, 0.0).try_normalize(1e-9);
        let (x, mut z) = match (self.cfg.follow_travel, horizontal_travel) {
            // y along travel: x = y × z.
            (true, Some(t)) => (t.cross(&down), down),
            _ => (self.torch_x, down),
        };
        let mut x = x;
        if self.cfg.lead_angle_rad != 0.0
            && let Some(t) = horizontal_travel
        {
            // Tilt the wire towards the travel direction (push) about t × z.
            let axis = nalgebra::Unit::new_normalize(t.cross(&Vec3::z()));
            let r = Rotation3::from_axis_angle(&axis, self.cfg.lead_angle_rad);
            z = r * z;
            x = r * x;
        }
        let x = (x - z * z.dot(&x)).normalize();
        let y = z.cross(&x);
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        Iso::from_parts(Translation3::from(*tip), UnitQuaternion::from_rotation_matrix(&r))
    }

    /// The camera pose that looks at `tip` from the configured distance and downward tilt,
    /// from the horizontal direction at `azimuth` (rad, world).
    fn camera_pose(&self, tip: &Vec3, azimuth: f64) -> Iso {
        let (s, c) = self.aim_tilt_rad.sin_cos();
        let dir = v3(azimuth.cos(), azimuth.sin(), 0.0);
        let eye = tip + (dir * c + Vec3::z() * s) * self.aim_distance_mm;
        let z = (tip - eye).normalize();
        let x = z.cross(&Vec3::z()).try_normalize(1e-9).unwrap_or_else(Vec3::y);
        let y = z.cross(&x);
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
        Iso::from_parts(Translation3::from(eye), UnitQuaternion::from_rotation_matrix(&r))
    }

    fn solve_welder(&mut self, pose: &Iso, layer: u32, seg: u32, index: usize) -> Result<Joints6> {
        self.kin.welder.nearest(pose, &self.welder_q, &mut self.scratch).ok_or_else(|| {
            let t = pose.translation.vector;
            failure(layer, seg, index, format!(
                "the welding robot ({}) cannot reach the torch pose at ({:.1}, {:.1}, {:.1}) mm within its joint limits",
                self.kin.welder.chain.name, t.x, t.y, t.z
            ))
        })
    }

    /// The monitoring robot's joints aiming the camera at `tip`. The viewing azimuth is free:
    /// the previous one is kept when reachable, otherwise the nearest reachable one in steps
    /// of 2.5° either side (so the view moves only when it must).
    fn solve_monitor(
        &mut self,
        tip: &Vec3,
        layer: u32,
        seg: u32,
        index: usize,
    ) -> Result<Option<Joints6>> {
        let Some(m) = self.kin.monitor.as_ref().filter(|_| self.cfg.monitor) else {
            return Ok(None);
        };
        let step = 2.5f64.to_radians();
        for k in 0..=144 {
            let offset =
                if k % 2 == 1 { (k / 2 + 1) as f64 * step } else { -((k / 2) as f64) * step };
            let azimuth = self.monitor_azimuth + offset;
            let pose = self.camera_pose(tip, azimuth);
            if let Some(q) = m.nearest(&pose, &self.monitor_q, &mut self.scratch) {
                self.monitor_azimuth = azimuth;
                return Ok(Some(q));
            }
        }
        Err(failure(
            layer,
            seg,
            index,
            format!(
                "the monitoring robot ({}) cannot aim the camera at the torch at ({:.1}, {:.1}, {:.1}) mm from {:.0} mm at any azimuth",
                m.chain.name, tip.x, tip.y, tip.z, self.aim_distance_mm
            ),
        ))
    }

    /// Plans one segment: hop to it, weld it, retract.
    fn plan_segment(
        &mut self,
        layer: u32,
        seg: u32,
        path: &[PathPoint],
        out: &mut Vec<Waypoint>,
    ) -> Result<()> {
        if path.len() < 2 {
            return Ok(());
        }
        let dirs: Vec<Vec3> = path.iter().map(|p| self.plate_from_part.rotation * p.a).collect();
        let mut s_mm = Vec::with_capacity(path.len());
        let mut acc = 0.0;
        for (i, p) in path.iter().enumerate() {
            if i > 0 {
                acc += (p.p - path[i - 1].p).norm();
            }
            s_mm.push(acc);
        }
        let aligned = gravity::align_path(
            &self.kin.positioner,
            &dirs,
            &s_mm,
            self.positioner_q[1],
            &self.zone,
        );
        for (i, q) in aligned.q.iter().enumerate() {
            if let Some((j, v)) = self.kin.positioner.chain.limit_violation(q) {
                let c = &self.kin.positioner.chain;
                return Err(failure(
                    layer,
                    seg,
                    i,
                    format!(
                        "the positioner ({}) would need joint {} at {:.1}° to align the increment direction, outside its limits [{:.1}°, {:.1}°]",
                        c.name,
                        j + 1,
                        v.to_degrees(),
                        c.lower_rad[j].to_degrees(),
                        c.upper_rad[j].to_degrees()
                    ),
                ));
            }
        }
        // Above the start: traverse (joint move) then descend.
        let first_q = aligned.q[0];
        let world_from_part = (self.world_from_part)(&first_q);
        let start_tip = world_from_part * Point3::from(path[0].p);
        let travel0 = world_from_part.rotation * path[0].t;
        let above = start_tip.coords + Vec3::z() * self.cfg.hop_mm;
        let pose = self.torch_pose(&above, &travel0);
        self.push_hop(
            WaypointKind::Traverse,
            layer,
            seg,
            &path[0],
            first_q,
            pose,
            aligned.singular[0],
            out,
        )?;
        let pose = self.torch_pose(&start_tip.coords, &travel0);
        // Without a lead-in the descent ends where the weld starts: the arc is struck there.
        let descend = if path[0].kind == WaypointKind::WeldStart {
            WaypointKind::WeldStart
        } else {
            WaypointKind::Descend
        };
        self.push_hop(descend, layer, seg, &path[0], first_q, pose, aligned.singular[0], out)?;
        for (i, pp) in path.iter().enumerate().skip(1) {
            let q_s = aligned.q[i];
            let world_from_part = (self.world_from_part)(&q_s);
            let tip = (world_from_part * Point3::from(pp.p)).coords;
            let pose = self.torch_pose(&tip, &(world_from_part.rotation * pp.t));
            let welder_q = self.solve_welder(&pose, layer, seg, i)?;
            let monitor_q = self.solve_monitor(&tip, layer, seg, i)?;
            let prev = out.last().ok_or_else(|| failure(layer, seg, i, "no previous waypoint"))?;
            let d_rel = (pp.p - path[i - 1].p).norm();
            let duration = d_rel / self.v_r;
            let d_1 = (tip - prev.world_from_tip.translation.vector).norm();
            let positioner_percent = percent(
                &self.kin.positioner.chain.velocity_rad_per_s,
                &prev.positioner_q,
                &q_s,
                duration,
            );
            let monitor_percent = match (monitor_q, prev.monitor_q) {
                (Some(m), Some(pm)) => self
                    .kin
                    .monitor
                    .as_ref()
                    .map_or(0.0, |mm| percent(&mm.chain.velocity_rad_per_s, &pm, &m, duration)),
                _ => 0.0,
            };
            let welder_percent = percent(
                &self.kin.welder.chain.velocity_rad_per_s,
                &prev.welder_q,
                &welder_q,
                duration,
            );
            for (who, pct) in [
                ("welding robot", welder_percent),
                ("positioner", positioner_percent),
                ("monitoring robot", monitor_percent),
            ] {
                if pct > 100.0 {
                    return Err(failure(
                        layer,
                        seg,
                        i,
                        format!(
                            "the {who} would need {pct:.0}% of its joint speed limit to keep {:.1} mm/s relative speed",
                            self.v_r
                        ),
                    ));
                }
            }
            out.push(Waypoint {
                kind: pp.kind,
                segment: seg,
                index: pp.index,
                tip_in_part: pp.p,
                increment_in_part: pp.a,
                welder_q,
                positioner_q: q_s,
                monitor_q,
                world_from_tip: pose,
                singular: aligned.singular[i],
                duration_s: duration,
                welder_speed_mm_per_s: d_1 / duration,
                positioner_percent,
                monitor_percent,
                welder_percent,
            });
            self.welder_q = welder_q;
            if let Some(m) = monitor_q {
                self.monitor_q = m;
            }
            self.positioner_q = q_s;
        }
        // Retract straight up.
        let last = path[path.len() - 1];
        let q_s = self.positioner_q;
        let world_from_part = (self.world_from_part)(&q_s);
        let tip = (world_from_part * Point3::from(last.p)).coords + Vec3::z() * self.cfg.hop_mm;
        let pose = self.torch_pose(&tip, &(world_from_part.rotation * last.t));
        let singular = out.last().is_some_and(|w| w.singular);
        self.push_hop(WaypointKind::Retract, layer, seg, &last, q_s, pose, singular, out)
    }

    /// A non-welding move (traverse, descend, retract) to `pose` with the positioner at `q_s`.
    #[allow(clippy::too_many_arguments)]
    fn push_hop(
        &mut self,
        kind: WaypointKind,
        layer: u32,
        seg: u32,
        at: &PathPoint,
        q_s: Joints2,
        pose: Iso,
        singular: bool,
        out: &mut Vec<Waypoint>,
    ) -> Result<()> {
        let index = out.len();
        let welder_q = self.solve_welder(&pose, layer, seg, index)?;
        let tip = pose.translation.vector;
        let monitor_q = self.solve_monitor(&tip, layer, seg, index)?;
        let (duration, speed, w_pct) = match (kind, out.last()) {
            (WaypointKind::Traverse, _) | (_, None) => (0.0, 0.0, self.cfg.traverse_percent),
            (_, Some(prev)) => {
                let d = (tip - prev.world_from_tip.translation.vector).norm();
                (d / self.cfg.hop_speed_mm_per_s, self.cfg.hop_speed_mm_per_s, 0.0)
            }
        };
        let (p_pct, m_pct) = if kind == WaypointKind::Traverse || duration == 0.0 {
            (self.cfg.traverse_percent, self.cfg.traverse_percent)
        } else {
            let prev = out.last();
            let p = prev.map_or(0.0, |w| {
                percent(
                    &self.kin.positioner.chain.velocity_rad_per_s,
                    &w.positioner_q,
                    &q_s,
                    duration,
                )
            });
            let m = match (prev.and_then(|w| w.monitor_q), monitor_q, self.kin.monitor.as_ref()) {
                (Some(a), Some(b), Some(mm)) => {
                    percent(&mm.chain.velocity_rad_per_s, &a, &b, duration)
                }
                _ => 0.0,
            };
            (p.min(100.0), m.min(100.0))
        };
        let part_from_world = (self.world_from_part)(&q_s).inverse();
        out.push(Waypoint {
            kind,
            segment: seg,
            index: at.index,
            tip_in_part: (part_from_world * Point3::from(tip)).coords,
            increment_in_part: at.a,
            welder_q,
            positioner_q: q_s,
            monitor_q,
            world_from_tip: pose,
            singular,
            duration_s: duration,
            welder_speed_mm_per_s: speed,
            positioner_percent: p_pct,
            monitor_percent: m_pct,
            welder_percent: w_pct,
        });
        self.welder_q = welder_q;
        if let Some(m) = monitor_q {
            self.monitor_q = m;
        }
        self.positioner_q = q_s;
        Ok(())
    }
}

/// The joint speed (% of the limits) that moves `from` to `to` in `duration` seconds: the
/// most loaded joint sets it.
pub fn percent(limits: &[f64], from: &[f64], to: &[f64], duration: f64) -> f64 {
    if duration <= 0.0 {
        return 0.0;
    }
    from.iter()
        .zip(to)
        .zip(limits)
        .map(|((a, b), vmax)| 100.0 * (b - a).abs() / duration / vmax)
        .fold(0.0, f64::max)
}
