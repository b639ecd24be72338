//! The virtual DX200's motion core: an interpreter of INFORM jobs (as parsed and converted by
//! `waam_pipeline::program::inform`) that moves the cell's 14 axes on the simulation clock.
//!
//! Semantics (what our emitter means and the real controller does for these instructions):
//! - Every group of an instruction starts together and arrives together; the move lasts as
//!   long as its slowest group: a joint move at `VJ` % takes `max_j |Δq_j| / (VJ/100 · q̇max_j)`,
//!   a linear move at `V` takes `|Δp| / V` (TCP in the robot's base frame), a coordinated move
//!   (`SMOVL`, [`Speed::Relative`]) takes `|Δp| / V` measured in the plate frame of the station
//!   it moves with. Groups without a speed of their own (a station riding on a robot's line,
//!   a `+MOVJ EC` without `VJ`) follow the others' duration.
//! - Interpolation at constant speed (no acceleration ramps yet): joints linearly; a linear
//!   move's TCP pose linearly (slerp for the rotation) in the base frame; a coordinated move's
//!   TCP linearly in the plate frame while the station's joints move linearly, so the wire tip
//!   runs on the straight chord relative to the part; a circle through its via point.
//! - `ARCON`/`ARCSET`/`ARCOF` are events for the weld source, taking no time.
//! - `TIMER T=t` stands still for `t`; `DOUT OT#(n)` switches output n at once; `PULSE OT#(n)
//!   T=t` switches it on and the program goes on, the output going off `t` later (on the
//!   controller's clock, job or no job); `WAIT IN#(n)=ON [T=t]` holds the job at its line until
//!   input n is on, or `t` has passed. The signals live in the controller's [`Io`], not in a
//!   job: they keep their state from job to job.
//! - `PSTART JOB:x SUBn` ([`Instruction::StartTask`]) runs job `x` on parallel task `n` beside
//!   the job that started it, moving the groups its own moves name (a group is moved by one
//!   task at a time: anything else is a fault); `PWAIT SUBn` holds until it has ended, and the
//!   master's `END` waits for every task it started. Tasks keep time to the step.
//!
//! - Tools: a robot's linear and circular moves interpolate, and its Cartesian targets place,
//!   the TCP of the tool its positions were taught with (`///TOOL n` of the position list, from
//!   [`Interpreter::with_source`]): the cell's tool when `n` is the group's tool number (or
//!   the job names none), else the flange: the cell knows one tool file per robot, and any
//!   other is taken as unset (*assumed*: an unset DX200 tool file is all zero; a cell whose
//!   other tool files are set moves those lines on another TCP). `V=` is that TCP's speed.
//!   A joint move to pulse targets does not depend on the tool.
//! - Cartesian targets (`///POSTYPE ROBOT`/`BASE`, [`Target::Pose`]) run through IK: of the
//!   solutions of the manipulator type the position's `///RCONF` gives (flip, upper/lower
//!   arm, front/rear, R/T/S beyond 180 degrees; see `manipulator_type`), the one nearest to
//!   where the arm is; a target the arm reaches only in other types is refused naming them.
//!
//! Job line and step: the feedback reports the index of the program instruction being
//! executed (from 1) as the line and the number of motion instructions started as the step.

use nalgebra::{Translation3, UnitQuaternion};
use std::collections::{BTreeMap, BTreeSet};
use waam_pipeline::kin::{Arm, CellKinematics, Iso, Joints6};

use waam_pipeline::program::inform::SourceLine;
use waam_pipeline::program::model::{
    GroupKind, Instruction, MAX_IO, MoveKind, Program, Speed, Target, WeldSetting,
};

use crate::error::{Error, Result};

/// The 14 axes of the reference cell (rad).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Axes {
    pub welder: Joints6,
    pub positioner: [f64; 2],
    pub monitor: Joints6,
}

/// What the controller does besides moving: for the weld source and the log.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerEvent {
    ArcOn {
        job: u32,
    },
    ArcSet {
        job: u32,
    },
    ArcOff,
    /// A general-purpose output changed.
    Output {
        output: u16,
        on: bool,
    },
    /// The job ran to its end.
    Finished,
}

/// The controller's general-purpose signals (numbered from 1 to [`MAX_IO`]) and the clock
/// that ends pulses.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Io {
    now_s: f64,
    outputs: BTreeSet<u16>,
    inputs: BTreeSet<u16>,
    /// Pulsed outputs and when they go off.
    pulse_off_s: BTreeMap<u16, f64>,
}

impl Io {
    pub fn output(&self, n: u16) -> bool {
        self.outputs.contains(&n)
    }

    pub fn input(&self, n: u16) -> bool {
        self.inputs.contains(&n)
    }

    /// Sets input `n` (what the cell's wiring, or a host over the network, drives).
    pub fn set_input(&mut self, n: u16, on: bool) {
        if n == 0 || n > MAX_IO {
            return;
        }
        if on {
            self.inputs.insert(n);
        } else {
            self.inputs.remove(&n);
        }
    }

    /// The 8 signals from `first` (a multiple of 8 plus 1) as a byte, lowest number in bit 0.
    pub fn output_byte(&self, first: u16) -> u8 {
        byte_of(&self.outputs, first)
    }

    pub fn input_byte(&self, first: u16) -> u8 {
        byte_of(&self.inputs, first)
    }

    fn set_output(&mut self, n: u16, on: bool, events: &mut Vec<ControllerEvent>) {
        let changed = if on { self.outputs.insert(n) } else { self.outputs.remove(&n) };
        if changed {
            events.push(ControllerEvent::Output { output: n, on });
        }
    }

    /// Advances the clock by `dt_s`, ending the pulses that are due.
    pub fn tick(&mut self, dt_s: f64) -> Vec<ControllerEvent> {
        self.now_s += dt_s;
        let mut events = Vec::new();
        let due: Vec<u16> = self
            .pulse_off_s
            .iter()
            .filter(|(_, t)| **t <= self.now_s + 1e-9)
            .map(|(n, _)| *n)
            .collect();
        for n in due {
            self.pulse_off_s.remove(&n);
            self.set_output(n, false, &mut events);
        }
        events
    }
}

fn byte_of(set: &BTreeSet<u16>, first: u16) -> u8 {
    (0..8u16).filter(|b| set.contains(&(first + b))).fold(0u8, |acc, b| acc | (1 << b))
}

/// What holds the job at its line besides a move.
#[derive(Debug, Clone)]
enum Hold {
    /// `TIMER`: this much longer.
    Timer { left_s: f64 },
    /// `WAIT IN#(n)`: until the input is `on`, at most `left_s` more when given.
    Input { input: u16, on: bool, left_s: Option<f64> },
    /// `PWAIT SUBn`: until parallel task `task` has ended.
    Task { task: u8 },
    /// `ARCON` (`on`) or `ARCOF` with arc confirmation: until the arc-established input is
    /// `on`, at most `left_s` more, then the job stops with an arc-start alarm (no arc) or an
    /// arc-end one (a source that does not put its arc out, a wire stuck in the pool).
    Arc { input: u16, on: bool, left_s: f64 },
}

/// Arc confirmation: the input that says the arc is established; `ARCON` waits for it to come
/// on (the arc struck) and `ARCOF` for it to go off (the arc out), each at most `timeout_s`.
/// In between, the input off for `shortage_s` is an arc shortage: the arc lost mid-bead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcStartConfirmation {
    pub input: u16,
    pub timeout_s: f64,
    pub shortage_s: f64,
}

/// A job running on a parallel task (`PSTART`): its interpreter and the groups it moves.
#[derive(Debug)]
struct Task {
    it: Box<Interpreter>,
    moves: BTreeSet<usize>,
}

/// Which mechanism a program group drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mech {
    Welder,
    Positioner,
    Monitor,
}

#[derive(Debug, Clone)]
enum Part {
    Joint {
        mech: Mech,
        from: Vec<f64>,
        to: Vec<f64>,
    },
    /// `from`/`to`: the job tool's TCP in the base frame; `tool_from_tcp` turns it into the
    /// cell's TCP for IK.
    Linear {
        mech: Mech,
        from: Iso,
        to: Iso,
        tool_from_tcp: Iso,
    },
    /// The job tool's TCP in the plate frame, with the station's joint part interpolated
    /// alongside.
    Coordinated {
        mech: Mech,
        from: Iso,
        to: Iso,
        tool_from_tcp: Iso,
    },
    Circular {
        mech: Mech,
        centre: nalgebra::Vector3<f64>,
        u: nalgebra::Vector3<f64>,
        v: nalgebra::Vector3<f64>,
        radius: f64,
        sweep: f64,
        from: UnitQuaternion<f64>,
        to: UnitQuaternion<f64>,
        tool_from_tcp: Iso,
    },
}

#[derive(Debug, Clone)]
struct ActiveMove {
    duration_s: f64,
    elapsed_s: f64,
    parts: Vec<Part>,
}

/// The interpreter of one program.
#[derive(Debug)]
pub struct Interpreter {
    kin: CellKinematics,
    program: Program,
    mechs: Vec<Mech>,
    pc: usize,
    active: Option<ActiveMove>,
    hold: Option<Hold>,
    axes: Axes,
    step: u32,
    finished: bool,
    scratch: Vec<Joints6>,
    /// Parallel tasks running, by task number.
    tasks: BTreeMap<u8, Task>,
    /// Where each instruction comes from, for the messages (when known).
    source: Vec<SourceLine>,
    /// Where a parallel task's fault lies (its own job's line).
    task_fault: Option<SourceLine>,
    /// Whether `ARCON` waits for the arc (none: it goes on at once).
    arc_start: Option<ArcStartConfirmation>,
    /// Between a confirmed `ARCON` and its `ARCOF` (the arc must burn): how long the
    /// arc-established input has been off.
    arc_lost_s: Option<f64>,
    /// Started again after a hold mid-bead: how much longer it waits for the arc to strike
    /// again before it moves (the arc restart), at most the arc start's timeout.
    restarting_s: Option<f64>,
    /// Of the last [`Self::advance`]: how long a move of this job (or a parallel one) ran.
    moving_s: f64,
    tasks_moving_s: f64,
}

impl Interpreter {
    /// Prepares `program` to run from `axes`. Program groups are matched to the cell's
    /// mechanisms by name (the welder, positioner and monitor mounts of `cell.toml`).
    pub fn new(kin: CellKinematics, program: Program, axes: Axes) -> Result<Self> {
        let mechs = program
            .groups
            .iter()
            .map(|g| {
                if g.name == kin.welder.chain.name {
                    Ok(Mech::Welder)
                } else if g.name == kin.positioner.chain.name {
                    Ok(Mech::Positioner)
                } else if kin.monitor.as_ref().is_some_and(|m| m.chain.name == g.name) {
                    Ok(Mech::Monitor)
                } else {
                    Err(Error::Device {
                        device: "dx200".into(),
                        message: format!(
                            "job {}: group {} is not a mechanism of this cell",
                            program.name, g.name
                        ),
                    })
                }
            })
            .collect::<Result<Vec<_>>>()?;
        for (g, m) in program.groups.iter().zip(&mechs) {
            let want = if *m == Mech::Positioner { GroupKind::Station } else { GroupKind::Robot };
            if g.kind != want {
                return Err(Error::Device {
                    device: "dx200".into(),
                    message: format!("job {}: group {} has the wrong kind", program.name, g.name),
                });
            }
        }
        Ok(Interpreter {
            kin,
            program,
            mechs,
            pc: 0,
            active: None,
            hold: None,
            axes,
            step: 0,
            finished: false,
            scratch: Vec::with_capacity(32),
            tasks: BTreeMap::new(),
            source: Vec::new(),
            task_fault: None,
            arc_start: None,
            arc_lost_s: None,
            restarting_s: None,
            moving_s: 0.0,
            tasks_moving_s: 0.0,
        })
    }

    /// The interpreter whose messages name the source line of each instruction (as
    /// [`waam_pipeline::program::inform::link_with_lines`] gives them) instead of its index.
    pub fn with_source(mut self, source: Vec<SourceLine>) -> Self {
        self.source = source;
        self
    }

    /// The interpreter whose `ARCON` holds the job until `arc` confirms the arc (its input on)
    /// and whose `ARCOF` holds it until the arc is out (the input off), so the torch neither
    /// leaves a bead's start before the arc burns nor its end while it still does; either
    /// stops the job with an alarm after `arc.timeout_s`. Parallel jobs it starts confirm alike.
    pub fn with_arc_start_confirmation(mut self, arc: ArcStartConfirmation) -> Self {
        self.arc_start = Some(arc);
        self
    }

    /// The source of the instruction being executed, when known.
    pub fn source_line(&self) -> Option<&SourceLine> {
        self.source.get(self.pc)
    }

    /// After [`Self::advance`] failed: the source line at fault, in the job it lies in (a
    /// parallel task's own line when the task failed), when known.
    pub fn fault_source(&self) -> Option<&SourceLine> {
        self.task_fault.as_ref().or_else(|| self.source_line())
    }

    pub fn axes(&self) -> &Axes {
        &self.axes
    }

    /// The instruction being executed (from 1), for the feedback's job line.
    pub fn line(&self) -> usize {
        self.pc + 1
    }

    /// How many instructions the program has.
    pub fn instructions(&self) -> usize {
        self.program.instructions.len()
    }

    /// Motion instructions started so far.
    pub fn step_count(&self) -> u32 {
        self.step
    }

    pub fn finished(&self) -> bool {
        self.finished
    }

    fn arm(&self, mech: Mech) -> &Arm {
        match mech {
            Mech::Monitor => self.kin.monitor.as_ref().unwrap_or(&self.kin.welder),
            _ => &self.kin.welder,
        }
    }

    fn joints_of(&self, mech: Mech) -> Vec<f64> {
        match mech {
            Mech::Welder => self.axes.welder.to_vec(),
            Mech::Positioner => self.axes.positioner.to_vec(),
            Mech::Monitor => self.axes.monitor.to_vec(),
        }
    }

    fn set_joints(&mut self, mech: Mech, q: &[f64]) {
        match mech {
            Mech::Welder => self.axes.welder.copy_from_slice(q),
            Mech::Positioner => self.axes.positioner.copy_from_slice(q),
            Mech::Monitor => self.axes.monitor.copy_from_slice(q),
        }
    }

    fn fault(&self, message: String) -> Error {
        Error::Device {
            device: "dx200".into(),
            message: match self.source_line() {
                Some(at) => format!("job {} line {}: {message}", at.job, at.line),
                None => format!("job {} instruction {}: {message}", self.program.name, self.line()),
            },
        }
    }

    /// The joints that put an arm's TCP on a Cartesian target (in its base frame): of the IK
    /// solutions of the manipulator type the target gives (its `///RCONF`; every solution
    /// when it gives none), the one nearest to where the arm is.
    fn solve(&mut self, mech: Mech, target: &Target, tool_from_tcp: &Iso) -> Result<Vec<f64>> {
        let Target::Pose { translation_mm: t, rotation_wxyz: r, config } = target else {
            return Err(self.fault("expected a Cartesian target".into()));
        };
        if mech == Mech::Positioner {
            return Err(self.fault("a station takes joint targets only".into()));
        }
        let base_from_tcp = Iso::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r[0], r[1], r[2], r[3])),
        );
        let want: Option<[i32; 6]> = config.map(|c| c.rconf());
        let base_from_tcp = base_from_tcp * tool_from_tcp;
        let current: Joints6 = match mech {
            Mech::Monitor => self.axes.monitor,
            _ => self.axes.welder,
        };
        let mut all = std::mem::take(&mut self.scratch);
        let arm = self.arm(mech);
        arm.solve(&(arm.chain.world_from_base * base_from_tcp), &current, &mut all);
        let tcp = base_from_tcp.translation.vector;
        let fits = |q: &Joints6| want.is_none_or(|w| manipulator_type(arm, q, &tcp) == w);
        let step =
            |q: &Joints6| q.iter().zip(&current).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        let chosen =
            all.iter().filter(|q| fits(q)).min_by(|a, b| step(a).total_cmp(&step(b))).copied();
        let types: BTreeSet<[i32; 6]> =
            all.iter().map(|q| manipulator_type(arm, q, &tcp)).collect();
        let name = arm.chain.name.clone();
        self.scratch = all;
        match (chosen, want) {
            (Some(q), _) => Ok(q.to_vec()),
            (None, Some(w)) if !types.is_empty() => Err(self.fault(format!(
                "{name} reaches the Cartesian target ({:.1}, {:.1}, {:.1}) mm, but not as ///RCONF {} asks (it can as {})",
                t[0],
                t[1],
                t[2],
                flags(&w),
                types.iter().map(flags).collect::<Vec<_>>().join(" or ")
            ))),
            (None, _) => Err(self.fault(format!(
                "{name} cannot reach the Cartesian target ({:.1}, {:.1}, {:.1}) mm",
                t[0], t[1], t[2]
            ))),
        }
    }

    /// The IK solution for an arm's TCP at `base_from_tcp` nearest to where the arm is.
    fn nearest(&mut self, mech: Mech, base_from_tcp: &Iso) -> Option<Joints6> {
        let world_from_tcp = self.arm(mech).chain.world_from_base * base_from_tcp;
        let current: Joints6 = match mech {
            Mech::Monitor => self.axes.monitor,
            _ => self.axes.welder,
        };
        let mut scratch = std::mem::take(&mut self.scratch);
        let solved = self.arm(mech).nearest(&world_from_tcp, &current, &mut scratch);
        self.scratch = scratch;
        solved
    }

    /// The TCP of an arm in its base frame at joints `q`.
    fn base_from_tcp(&self, mech: Mech, q: &[f64]) -> Iso {
        let arm = self.arm(mech);
        arm.chain.fk(q) * arm.flange_from_tcp
    }

    /// The pose of the cell's TCP in the frame of the TCP that group `group`'s move of the
    /// current instruction uses (identity for the cell's own tool; see the module docs).
    fn tool_from_tcp(&self, group: usize, mech: Mech) -> Result<Iso> {
        let Some(&(_, tool)) =
            self.source_line().and_then(|s| s.tools.iter().find(|(g, _)| *g == group))
        else {
            return Ok(Iso::identity());
        };
        Ok(match self.program.groups[group].tool_number {
            None => Iso::identity(),
            Some(own) if own == tool => Iso::identity(),
            // Another tool file: the cell knows only its own; taken as unset, the flange.
            Some(_) => self.arm(mech).flange_from_tcp,
        })
    }

    /// Sets up the move of instruction `moves` from the current axes.
    fn start_move(
        &mut self,
        moves: &[waam_pipeline::program::model::GroupMove],
    ) -> Result<ActiveMove> {
        let coordinated = moves.iter().any(|m| matches!(m.speed, Speed::Relative { .. }));
        let station_target = moves.iter().find(|m| self.mechs[m.group] == Mech::Positioner);
        let positioner = self.kin.positioner.clone();
        let plate_from_world = |q: &[f64; 2]| positioner.world_from_plate(q).inverse();
        let mut parts = Vec::with_capacity(moves.len());
        let mut duration: f64 = 0.0;
        for m in moves {
            let mech = self.mechs[m.group];
            let group = self.program.groups[m.group].clone();
            // Only a TCP path or a Cartesian target depends on the tool.
            let tool_matters = mech != Mech::Positioner
                && (m.kind != MoveKind::J || matches!(m.target, Target::Pose { .. }));
            let tool_from_tcp =
                if tool_matters { self.tool_from_tcp(m.group, mech)? } else { Iso::identity() };
            // The job tool's TCP at joints q.
            let base_from_tool =
                |this: &Self, q: &[f64]| this.base_from_tcp(mech, q) * tool_from_tcp.inverse();
            let from_q = self.joints_of(mech);
            let to_q = match &m.target {
                Target::Joints(q) if q.len() == group.dof => q.clone(),
                Target::Joints(q) => {
                    return Err(self.fault(format!(
                        "group {}: {} joint values for {} axes",
                        group.name,
                        q.len(),
                        group.dof
                    )));
                }
                Target::Pose { .. } => self.solve(mech, &m.target, &tool_from_tcp)?,
            };
            match (&m.kind, mech) {
                (MoveKind::J, _) | (_, Mech::Positioner) => {
                    if let Speed::Joint { percent } = m.speed {
                        let limits = match mech {
                            Mech::Positioner => &self.kin.positioner.chain.velocity_rad_per_s,
                            _ => &self.arm(mech).chain.velocity_rad_per_s,
                        };
                        // Followers of a coordinated move take the robot's pace.
                        if !(coordinated && mech == Mech::Positioner) {
                            let t = from_q
                                .iter()
                                .zip(&to_q)
                                .zip(limits)
                                .map(|((a, b), w)| (b - a).abs() / (percent.max(0.01) / 100.0 * w))
                                .fold(0.0, f64::max);
                            duration = duration.max(t);
                        }
                    }
                    parts.push(Part::Joint { mech, from: from_q, to: to_q });
                }
                (MoveKind::L, _) => {
                    let (from, to, v) = match m.speed {
                        Speed::Relative { mm_per_s, .. } => {
                            let Some(st) = station_target else {
                                return Err(self.fault(format!(
                                    "group {}: a coordinated move without a station",
                                    group.name
                                )));
                            };
                            let Target::Joints(sq) = &st.target else {
                                return Err(self.fault("station target".into()));
                            };
                            let s_from = self.axes.positioner;
                            let s_to = [sq[0], sq[1]];
                            let wb = self.arm(mech).chain.world_from_base;
                            let from =
                                plate_from_world(&s_from) * wb * base_from_tool(self, &from_q);
                            let to = plate_from_world(&s_to) * wb * base_from_tool(self, &to_q);
                            (from, to, mm_per_s)
                        }
                        Speed::Linear { mm_per_s } => {
                            (base_from_tool(self, &from_q), base_from_tool(self, &to_q), mm_per_s)
                        }
                        Speed::Joint { .. } => {
                            return Err(
                                self.fault(format!("group {}: a linear move needs V", group.name))
                            );
                        }
                    };
                    let d = (to.translation.vector - from.translation.vector).norm();
                    duration = duration.max(d / v.max(0.1));
                    parts.push(if matches!(m.speed, Speed::Relative { .. }) {
                        Part::Coordinated { mech, from, to, tool_from_tcp }
                    } else {
                        Part::Linear { mech, from, to, tool_from_tcp }
                    });
                }
                (MoveKind::C { via }, _) => {
                    let vq = match via {
                        Target::Joints(q) => q.clone(),
                        Target::Pose { .. } => self.solve(mech, via, &tool_from_tcp)?,
                    };
                    let vq = &vq;
                    let v = match m.speed {
                        Speed::Linear { mm_per_s } | Speed::Relative { mm_per_s, .. } => mm_per_s,
                        Speed::Joint { .. } => {
                            return Err(self
                                .fault(format!("group {}: a circular move needs V", group.name)));
                        }
                    };
                    let (a, b, c) = (
                        base_from_tool(self, &from_q),
                        base_from_tool(self, vq),
                        base_from_tool(self, &to_q),
                    );
                    let part = circle(mech, &a, &b, &c, tool_from_tcp).ok_or_else(|| {
                        self.fault("the three points of a circle are collinear".into())
                    })?;
                    if let Part::Circular { radius, sweep, .. } = &part {
                        duration = duration.max(radius * sweep.abs() / v.max(0.1));
                    }
                    parts.push(part);
                }
            }
        }
        Ok(ActiveMove { duration_s: duration, elapsed_s: 0.0, parts })
    }

    /// Places every part at fraction `u` of the move.
    fn apply(&mut self, mv: &ActiveMove, u: f64) -> Result<()> {
        // Joint parts first: a coordinated robot needs the station's pose at u.
        for p in &mv.parts {
            if let Part::Joint { mech, from, to } = p {
                let q: Vec<f64> = from.iter().zip(to).map(|(a, b)| a + (b - a) * u).collect();
                self.set_joints(*mech, &q);
            }
        }
        for p in &mv.parts {
            let (mech, base_from_tool, tool_from_tcp) = match p {
                Part::Joint { .. } => continue,
                Part::Linear { mech, from, to, tool_from_tcp } => {
                    (*mech, lerp_iso(from, to, u), tool_from_tcp)
                }
                Part::Coordinated { mech, from, to, tool_from_tcp } => {
                    let plate_from_tcp = lerp_iso(from, to, u);
                    let world_from_plate =
                        self.kin.positioner.world_from_plate(&self.axes.positioner);
                    (
                        *mech,
                        self.arm(*mech).chain.world_from_base.inverse()
                            * world_from_plate
                            * plate_from_tcp,
                        tool_from_tcp,
                    )
                }
                Part::Circular {
                    mech,
                    centre,
                    u: eu,
                    v: ev,
                    radius,
                    sweep,
                    from,
                    to,
                    tool_from_tcp,
                } => {
                    let a = sweep * u;
                    let pos = centre + (eu * a.cos() + ev * a.sin()) * *radius;
                    (
                        *mech,
                        Iso::from_parts(Translation3::from(pos), from.slerp(to, u)),
                        tool_from_tcp,
                    )
                }
            };
            let base_from_tcp = base_from_tool * tool_from_tcp;
            let q = self.nearest(mech, &base_from_tcp).ok_or_else(|| {
                let t = (self.arm(mech).chain.world_from_base * base_from_tcp).translation.vector;
                self.fault(format!(
                    "{} cannot reach ({:.1}, {:.1}, {:.1}) mm on its path",
                    self.arm(mech).chain.name,
                    t.x,
                    t.y,
                    t.z
                ))
            })?;
            self.set_joints(mech, &q);
        }
        Ok(())
    }

    /// Of the last [`Self::advance`]: how long the job's moves ran (s; the longest of its own
    /// and its parallel jobs'). The rest of the step the arms stood (at a `TIMER`, a `WAIT`, an
    /// `ARCON` waiting for its arc, the job's end): what a weld laid then is a dwell's.
    pub fn moving_s(&self) -> f64 {
        self.moving_s.max(self.tasks_moving_s)
    }

    /// After `ARCON` (`on`) or `ARCOF`: with arc confirmation, the job holds at the line until
    /// the arc-established input is `on`; without, it goes on.
    fn confirm_arc(&mut self, on: bool) {
        match self.arc_start {
            Some(a) => {
                self.hold = Some(Hold::Arc { input: a.input, on, left_s: a.timeout_s.max(0.0) })
            }
            None => self.pc += 1,
        }
    }

    /// The job moves again after a hold (or a stop) of the controller. Held mid-bead (its
    /// arc put out), it stands until the arc-established input is on again, as at its
    /// `ARCON` (the arc restart), so that the torch does not leave a gap where the arc is not
    /// yet burning; no arc within the arc start's timeout is an alarm.
    pub fn resume(&mut self) {
        if self.arc_lost_s.is_some()
            && let Some(a) = self.arc_start
        {
            self.restarting_s = Some(a.timeout_s.max(0.0));
        }
        for t in self.tasks.values_mut() {
            t.it.resume();
        }
    }

    /// Whether the job stands at a `TIMER` or `WAIT` line.
    pub fn waiting(&self) -> bool {
        self.hold.is_some()
    }

    /// Runs the program for `dt_s` of simulation time with the controller's signals `io`
    /// (whose clock stands at the start of the step; the caller ticks it); returns what
    /// happened besides motion.
    pub fn advance(&mut self, dt_s: f64, io: &mut Io) -> Result<Vec<ControllerEvent>> {
        let mut events = Vec::new();
        self.moving_s = 0.0;
        self.tasks_moving_s = 0.0;
        // The arc restart after a hold mid-bead: nothing moves till the arc burns again.
        if let (Some(left), Some(a)) = (self.restarting_s, self.arc_start) {
            if io.input(a.input) {
                self.restarting_s = None;
                self.arc_lost_s = Some(0.0);
            } else if dt_s >= left - 1e-9 {
                return Err(self.fault(format!(
                    "arc restart failure: no arc established (IN#({}) off) within {:.2} s of the restart",
                    a.input, a.timeout_s
                )));
            } else {
                self.restarting_s = Some(left - dt_s);
                return Ok(events);
            }
        }
        self.advance_tasks(dt_s, io, &mut events)?;
        // Arc shortage: the arc lost while the job welds (its input as the step begins).
        if let (Some(lost), Some(a)) = (self.arc_lost_s, self.arc_start) {
            let lost = if io.input(a.input) { 0.0 } else { lost + dt_s };
            if lost >= a.shortage_s - 1e-9 {
                return Err(self.fault(format!(
                    "arc shortage: the arc was lost while welding (IN#({}) off for {:.2} s)",
                    a.input, a.shortage_s
                )));
            }
            self.arc_lost_s = Some(lost);
        }
        let mut budget = dt_s;
        while !self.finished {
            if let Some(h) = self.hold.take() {
                match h {
                    Hold::Task { task } => {
                        if self.tasks.contains_key(&task) {
                            self.hold = Some(Hold::Task { task });
                            return Ok(events);
                        }
                    }
                    Hold::Timer { left_s } => {
                        if budget < left_s {
                            self.hold = Some(Hold::Timer { left_s: left_s - budget });
                            return Ok(events);
                        }
                        budget -= left_s;
                    }
                    Hold::Arc { input, on, left_s } => {
                        if io.input(input) == on && on {
                            self.arc_lost_s = Some(0.0);
                        }
                        if io.input(input) != on {
                            if budget >= left_s {
                                let timeout = self.arc_start.map_or(0.0, |a| a.timeout_s);
                                return Err(self.fault(if on {
                                    format!("ARCON: arc start failure, no arc established (IN#({input}) off) within {timeout:.2} s")
                                } else {
                                    format!("ARCOF: arc end failure, the arc still established (IN#({input}) on) after {timeout:.2} s")
                                }));
                            }
                            self.hold = Some(Hold::Arc { input, on, left_s: left_s - budget });
                            return Ok(events);
                        }
                    }
                    Hold::Input { input, on, left_s } => {
                        if io.input(input) != on {
                            match left_s {
                                Some(left) if budget >= left => budget -= left,
                                Some(left) => {
                                    let left_s = Some(left - budget);
                                    self.hold = Some(Hold::Input { input, on, left_s });
                                    return Ok(events);
                                }
                                None => {
                                    self.hold = Some(Hold::Input { input, on, left_s });
                                    return Ok(events);
                                }
                            }
                        }
                    }
                }
                self.pc += 1;
                continue;
            }
            if let Some(mut mv) = self.active.take() {
                let left = mv.duration_s - mv.elapsed_s;
                if budget < left {
                    self.moving_s += budget;
                    mv.elapsed_s += budget;
                    let u = mv.elapsed_s / mv.duration_s;
                    self.apply(&mv, u)?;
                    self.active = Some(mv);
                    return Ok(events);
                }
                budget -= left;
                self.moving_s += left;
                self.apply(&mv, 1.0)?;
                self.pc += 1;
                continue;
            }
            let Some(ins) = self.program.instructions.get(self.pc).cloned() else {
                // The job's END waits for the jobs it started (assumed: a master job ends
                // after its parallel jobs).
                if !self.tasks.is_empty() {
                    return Ok(events);
                }
                self.finished = true;
                events.push(ControllerEvent::Finished);
                break;
            };
            match ins {
                Instruction::Move { moves, .. } => {
                    if let Some((task, m)) = moves.iter().find_map(|m| {
                        self.tasks
                            .iter()
                            .find(|(_, t)| t.moves.contains(&m.group))
                            .map(|(n, _)| (*n, m.group))
                    }) {
                        return Err(self.fault(format!(
                            "group {} is moved by the job on SUB{task}",
                            self.program.groups[m].name
                        )));
                    }
                    self.step += 1;
                    let mv = self.start_move(&moves)?;
                    if mv.duration_s <= 0.0 {
                        self.apply(&mv, 1.0)?;
                        self.pc += 1;
                    } else {
                        self.active = Some(mv);
                    }
                }
                Instruction::ArcOn(w) => {
                    events.push(ControllerEvent::ArcOn { job: job(w)? });
                    self.confirm_arc(true);
                }
                Instruction::ArcSet(w) => {
                    events.push(ControllerEvent::ArcSet { job: job(w)? });
                    self.pc += 1;
                }
                Instruction::ArcOff => {
                    self.arc_lost_s = None;
                    events.push(ControllerEvent::ArcOff);
                    self.confirm_arc(false);
                }
                Instruction::Comment(_) => self.pc += 1,
                Instruction::Wait { seconds } => {
                    self.hold = Some(Hold::Timer { left_s: seconds.max(0.0) })
                }
                Instruction::SetOutput { output, on } => {
                    io.set_output(output, on, &mut events);
                    self.pc += 1;
                }
                Instruction::Pulse { output, seconds } => {
                    io.set_output(output, true, &mut events);
                    // Stamped where in this step the line runs.
                    let at = io.now_s + (dt_s - budget);
                    io.pulse_off_s.insert(output, at + seconds.max(0.0));
                    self.pc += 1;
                }
                Instruction::WaitInput { input, on, timeout_s } => {
                    self.hold = Some(Hold::Input { input, on, left_s: timeout_s })
                }
                Instruction::StartTask { task, program } => {
                    if self.tasks.contains_key(&task) {
                        return Err(self.fault(format!("SUB{task} is still running")));
                    }
                    let moves = program.moved_groups();
                    if let Some((other, g)) = self
                        .tasks
                        .iter()
                        .find_map(|(n, t)| t.moves.intersection(&moves).next().map(|g| (*n, *g)))
                    {
                        return Err(self.fault(format!(
                            "job {} on SUB{task} moves group {}, which the job on SUB{other} moves",
                            program.name, self.program.groups[g].name
                        )));
                    }
                    // Its messages name its own job's lines.
                    let source = self.source_line().map(|s| s.task.clone()).unwrap_or_default();
                    let mut it = Interpreter::new(self.kin.clone(), *program, self.axes)
                        .map_err(|e| self.fault(format!("PSTART: {e}")))?
                        .with_source(source);
                    it.arc_start = self.arc_start;
                    self.tasks.insert(task, Task { it: Box::new(it), moves });
                    self.pc += 1;
                }
                Instruction::WaitTask { task } => self.hold = Some(Hold::Task { task }),
            }
        }
        Ok(events)
    }
}

impl Interpreter {
    /// Runs the parallel tasks for `dt_s` (from where the master's axes are: each task sees
    /// the groups it does not move where the others put them), copies the groups they move
    /// back, and drops the tasks that ended. A task started during a step runs from the next
    /// one, and a `PWAIT` sees a task's end at the step it ends in: parallel jobs keep time
    /// to the step.
    fn advance_tasks(
        &mut self,
        dt_s: f64,
        io: &mut Io,
        events: &mut Vec<ControllerEvent>,
    ) -> Result<()> {
        if self.tasks.is_empty() {
            return Ok(());
        }
        let mut tasks = std::mem::take(&mut self.tasks);
        let mechs = self.mechs.clone();
        let mut result = Ok(());
        for task in tasks.values_mut() {
            for (g, m) in mechs.iter().enumerate() {
                if !task.moves.contains(&g) {
                    task.it.set_joints(*m, &self.joints_of(*m));
                }
            }
            match task.it.advance(dt_s, io) {
                Ok(e) => {
                    self.tasks_moving_s = self.tasks_moving_s.max(task.it.moving_s());
                    events.extend(e.into_iter().filter(|e| *e != ControllerEvent::Finished))
                }
                Err(e) => {
                    self.task_fault = task.it.fault_source().cloned();
                    result = Err(e);
                    break;
                }
            }
            for (g, m) in mechs.iter().enumerate() {
                if task.moves.contains(&g) {
                    self.set_joints(*m, &task.it.joints_of(*m));
                }
            }
        }
        tasks.retain(|_, t| !t.it.finished());
        self.tasks = tasks;
        result
    }
}

fn job(w: WeldSetting) -> Result<u32> {
    match w {
        WeldSetting::Job(j) => Ok(j),
        WeldSetting::FeedIpm(f) => Err(Error::Device {
            device: "dx200".into(),
            message: format!("ARCON with a feed rate ({f} ipm) needs a job number"),
        }),
    }
}

fn lerp_iso(a: &Iso, b: &Iso, u: f64) -> Iso {
    let t = a.translation.vector + (b.translation.vector - a.translation.vector) * u;
    Iso::from_parts(Translation3::from(t), a.rotation.slerp(&b.rotation, u))
}

/// The circle through the TCP positions of `a`, `b`, `c` (in that order).
fn circle(mech: Mech, a: &Iso, b: &Iso, c: &Iso, tool_from_tcp: Iso) -> Option<Part> {
    let (pa, pb, pc) = (a.translation.vector, b.translation.vector, c.translation.vector);
    let (ab, ac) = (pb - pa, pc - pa);
    let n = ab.cross(&ac);
    if n.norm() < 1e-9 {
        return None;
    }
    // Circumcentre.
    let centre = pa
        + (n.cross(&ab) * ac.norm_squared() + ac.cross(&n) * ab.norm_squared())
            / (2.0 * n.norm_squared());
    let radius = (pa - centre).norm();
    let u = (pa - centre) / radius;
    let v = n.normalize().cross(&u);
    let angle = |p: &nalgebra::Vector3<f64>| {
        let d = p - centre;
        d.dot(&v).atan2(d.dot(&u)).rem_euclid(std::f64::consts::TAU)
    };
    // n = ab × ac orients the circle so that a → b → c runs counter-clockwise about it:
    // the sweep is c's angle from a.
    let sweep = angle(&pc);
    Some(Part::Circular {
        mech,
        centre,
        u,
        v,
        radius,
        sweep,
        from: a.rotation,
        to: c.rotation,
        tool_from_tcp,
    })
}

/// `l,m,n,o,p,q` of a `///RCONF`.
fn flags(f: &[i32; 6]) -> String {
    f.iter().map(i32::to_string).collect::<Vec<_>>().join(",")
}

/// The manipulator type of joints `q` of `arm` with its TCP at `tcp` (base frame, mm), as
/// `///RCONF` writes it (the DX100 and NX100 manuals, "Manipulator Types"):
/// - flip (0) / no flip (1): the R axis (joint 4) within (-90, 90] degrees (turns aside), or
///   not;
/// - upper arm (0) / lower arm (1): the U axis (the elbow) on the side of the line from the L
///   axis to the wrist centre where it is at the zero pose, or on the other;
/// - front (0) / rear (1): the TCP ahead of the S axis (on the side the arm reaches to at the
///   zero pose, turned by S), or behind it;
/// - R, T, S less than 180 degrees either way (0), or more (1).
fn manipulator_type(arm: &Arm, q: &Joints6, tcp: &waam_pipeline::vec3::Vec3) -> [i32; 6] {
    use nalgebra::{Rotation3, Unit};
    use waam_pipeline::vec3::Vec3;
    let c = &arm.chain;
    // Joint origins (base frame) at joints `q`: S, L, U, R, B (the wrist centre), T, flange;
    // and the turn of the S axis.
    let origins = |q: &[f64]| -> (Vec<Vec3>, Rotation3<f64>) {
        let mut r = Rotation3::identity();
        let mut o = c.p[0];
        let mut out = vec![o];
        let mut r1 = r;
        for (i, (h, a)) in c.h.iter().zip(q).enumerate() {
            r *= Rotation3::from_axis_angle(&Unit::new_normalize(*h), *a);
            if i == 0 {
                r1 = r;
            }
            o += r * c.p[i + 1];
            out.push(o);
        }
        (out, r1)
    };
    let elbow_side = |o: &[Vec3], r1: &Rotation3<f64>| {
        (o[2] - o[1]).cross(&(o[4] - o[1])).dot(&(r1 * c.h[1])).signum()
    };
    let (home, _) = origins(&[0.0; 6]);
    let (now, r1) = origins(q);
    let upper = elbow_side(&now, &r1) == elbow_side(&home, &Rotation3::identity());
    let axis = c.h[0].normalize();
    let reach = home[4] - c.p[0];
    let ahead = r1 * (reach - axis * reach.dot(&axis));
    let front = (tcp - c.p[0]).dot(&ahead) >= 0.0;
    let deg = |x: f64| x.to_degrees();
    let r = deg(q[3]) - 360.0 * (deg(q[3]) / 360.0).round();
    let flip = r > -90.0 && r <= 90.0;
    let big = |x: f64| i32::from(deg(x).abs() >= 180.0);
    [i32::from(!flip), i32::from(!upper), i32::from(!front), big(q[3]), big(q[5]), big(q[0])]
}
