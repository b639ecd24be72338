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
//!
//! Job line and step: the feedback reports the index of the program instruction being
//! executed (from 1) as the line and the number of motion instructions started as the step.

use nalgebra::{Translation3, UnitQuaternion};
use waam_pipeline::kin::{Arm, CellKinematics, Iso, Joints6};
use waam_pipeline::program::model::{
    GroupKind, Instruction, MoveKind, Program, Speed, Target, WeldSetting,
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
    /// The job ran to its end.
    Finished,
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
    Linear {
        mech: Mech,
        from: Iso,
        to: Iso,
    },
    /// TCP in the plate frame, with the station's joint part interpolated alongside.
    Coordinated {
        mech: Mech,
        from: Iso,
        to: Iso,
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
    axes: Axes,
    step: u32,
    finished: bool,
    scratch: Vec<Joints6>,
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
            axes,
            step: 0,
            finished: false,
            scratch: Vec::with_capacity(32),
        })
    }

    pub fn axes(&self) -> &Axes {
        &self.axes
    }

    /// The instruction being executed (from 1), for the feedback's job line.
    pub fn line(&self) -> usize {
        self.pc + 1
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
            message: format!("job {} line {}: {message}", self.program.name, self.line()),
        }
    }

    /// The TCP of an arm in its base frame at joints `q`.
    fn base_from_tcp(&self, mech: Mech, q: &[f64]) -> Iso {
        let arm = self.arm(mech);
        arm.chain.fk(q) * arm.flange_from_tcp
    }

    /// Sets up the move of instruction `moves` from the current axes.
    fn start_move(
        &mut self,
        moves: &[waam_pipeline::program::model::GroupMove],
    ) -> Result<ActiveMove> {
        let coordinated = moves.iter().any(|m| matches!(m.speed, Speed::Relative { .. }));
        let station_target = moves.iter().find(|m| self.mechs[m.group] == Mech::Positioner);
        let plate_from_world = |q: &[f64; 2]| self.kin.positioner.world_from_plate(q).inverse();
        let mut parts = Vec::with_capacity(moves.len());
        let mut duration: f64 = 0.0;
        for m in moves {
            let mech = self.mechs[m.group];
            let group = &self.program.groups[m.group];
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
                Target::Pose { .. } => {
                    return Err(self.fault(format!(
                        "group {}: Cartesian targets are not executed yet",
                        group.name
                    )));
                }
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
                                plate_from_world(&s_from) * wb * self.base_from_tcp(mech, &from_q);
                            let to = plate_from_world(&s_to) * wb * self.base_from_tcp(mech, &to_q);
                            (from, to, mm_per_s)
                        }
                        Speed::Linear { mm_per_s } => (
                            self.base_from_tcp(mech, &from_q),
                            self.base_from_tcp(mech, &to_q),
                            mm_per_s,
                        ),
                        Speed::Joint { .. } => {
                            return Err(
                                self.fault(format!("group {}: a linear move needs V", group.name))
                            );
                        }
                    };
                    let d = (to.translation.vector - from.translation.vector).norm();
                    duration = duration.max(d / v.max(0.1));
                    parts.push(if matches!(m.speed, Speed::Relative { .. }) {
                        Part::Coordinated { mech, from, to }
                    } else {
                        Part::Linear { mech, from, to }
                    });
                }
                (MoveKind::C { via }, _) => {
                    let Target::Joints(vq) = via else {
                        return Err(self.fault("Cartesian via points are not executed yet".into()));
                    };
                    let v = match m.speed {
                        Speed::Linear { mm_per_s } | Speed::Relative { mm_per_s, .. } => mm_per_s,
                        Speed::Joint { .. } => {
                            return Err(self
                                .fault(format!("group {}: a circular move needs V", group.name)));
                        }
                    };
                    let (a, b, c) = (
                        self.base_from_tcp(mech, &from_q),
                        self.base_from_tcp(mech, vq),
                        self.base_from_tcp(mech, &to_q),
                    );
                    let part = circle(mech, &a, &b, &c).ok_or_else(|| {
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
            let (mech, base_from_tcp) = match p {
                Part::Joint { .. } => continue,
                Part::Linear { mech, from, to } => (*mech, lerp_iso(from, to, u)),
                Part::Coordinated { mech, from, to } => {
                    let plate_from_tcp = lerp_iso(from, to, u);
                    let world_from_plate =
                        self.kin.positioner.world_from_plate(&self.axes.positioner);
                    (
                        *mech,
                        self.arm(*mech).chain.world_from_base.inverse()
                            * world_from_plate
                            * plate_from_tcp,
                    )
                }
                Part::Circular { mech, centre, u: eu, v: ev, radius, sweep, from, to } => {
                    let a = sweep * u;
                    let pos = centre + (eu * a.cos() + ev * a.sin()) * *radius;
                    (*mech, Iso::from_parts(Translation3::from(pos), from.slerp(to, u)))
                }
            };
            let world_from_tcp = self.arm(mech).chain.world_from_base * base_from_tcp;
            let current: Joints6 = match mech {
                Mech::Monitor => self.axes.monitor,
                _ => self.axes.welder,
            };
            let mut scratch = std::mem::take(&mut self.scratch);
            let solved = self.arm(mech).nearest(&world_from_tcp, &current, &mut scratch);
            self.scratch = scratch;
            let q = solved.ok_or_else(|| {
                let t = world_from_tcp.translation.vector;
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

    /// Runs the program for `dt_s` of simulation time; returns what happened besides motion.
    pub fn advance(&mut self, dt_s: f64) -> Result<Vec<ControllerEvent>> {
        let mut events = Vec::new();
        let mut budget = dt_s;
        while !self.finished {
            if let Some(mut mv) = self.active.take() {
                let left = mv.duration_s - mv.elapsed_s;
                if budget < left {
                    mv.elapsed_s += budget;
                    let u = mv.elapsed_s / mv.duration_s;
                    self.apply(&mv, u)?;
                    self.active = Some(mv);
                    return Ok(events);
                }
                budget -= left;
                self.apply(&mv, 1.0)?;
                self.pc += 1;
                continue;
            }
            let Some(ins) = self.program.instructions.get(self.pc).cloned() else {
                self.finished = true;
                events.push(ControllerEvent::Finished);
                break;
            };
            match ins {
                Instruction::Move { moves, .. } => {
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
                    self.pc += 1;
                }
                Instruction::ArcSet(w) => {
                    events.push(ControllerEvent::ArcSet { job: job(w)? });
                    self.pc += 1;
                }
                Instruction::ArcOff => {
                    events.push(ControllerEvent::ArcOff);
                    self.pc += 1;
                }
                Instruction::Comment(_) => self.pc += 1,
            }
        }
        Ok(events)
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
fn circle(mech: Mech, a: &Iso, b: &Iso, c: &Iso) -> Option<Part> {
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
    Some(Part::Circular { mech, centre, u, v, radius, sweep, from: a.rotation, to: c.rotation })
}
