//! ABB RAPID emitter (REFERENCE.md §5): one program module per robot task, generated from the
//! universal motion primitives of [`super::model`], plus [`check`], a structural checker of
//! RAPID module text.
//!
//! # Layout
//!
//! Robot groups become tasks `T_ROB1`, `T_ROB2`, ... in program order; every station group is
//! an external-axis unit of the FIRST robot's task (its joints fill `eax_a`, `eax_b`, ... in
//! program order, in degrees; the unused slots, and all slots of the other tasks, are `9E9`).
//! Each module reads:
//!
//! ```text
//! MODULE NAME
//!     ! header comments: source program, task, groups, units, tool, signals
//!     PERS tooldata tool12 := [TRUE,[[0,0,0],[1,0,0,0]],[0.001,[0,0,0.001],[1,0,0,0],0,0,0]];
//!     PERS tasks task_list{2} := [["T_ROB1"],["T_ROB2"]];     (only when tasks synchronise)
//!     VAR syncident sync1;                                      (one per sync point)
//!     CONST jointtarget jt1 := [[j1,..,j6],[e1,..,e6]];
//!     CONST robtarget p1 := [[x,y,z],[q1,q2,q3,q4],[cf1,cf4,cf6,cfx],[e1,..,e6]];
//!     CONST speeddata sp1 := [v_tcp,500,5000,v_reax];
//!
//!     PROC main()
//!         ConfL \Off;
//!         ConfJ \Off;
//!         MoveAbsJ jt1, sp1, fine, tool12;
//!         ...
//!     ENDPROC
//! ENDMODULE
//! ```
//!
//! Data are numbered per module in order of first use and deduplicated by value (two program
//! points that print the same share one name). Angles are degrees (4 decimals), lengths mm
//! (3 decimals), quaternions 6 decimals; trailing zeros are dropped.
//!
//! # Judgement calls
//!
//! - **Module name**: the program name with every character other than an ASCII letter, digit
//!   or `_` replaced by `_`, prefixed with `P` when it does not start with a letter (`WAAM` when
//!   empty), cut to 32 characters, and suffixed `_MOD` when it would clash with a RAPID
//!   reserved word or a name this emitter declares. Every task gets a module of the same name
//!   ([`RapidModule::task`] tells them apart); case is kept (RAPID ignores it).
//! - **Tool**: `tool<n>` from the group's tool number, `torch` when it has none, declared with
//!   `tool0`'s data (identity `tframe`, `tool0`'s load). The real TCP lives in the controller's
//!   tool data: calibrate it there (a `PERS` keeps its current value), or delete the
//!   declaration when another module of the task already declares that tool.
//! - **Configuration**: `ConfL \Off; ConfJ \Off;` opens `main`, since our targets come from our
//!   own IK. Robtargets converted from joints carry `cf1`, `cf4`, `cf6` = `floor(q / 90°)` of
//!   joints 1, 4 and 6 and `cfx = 0`; Pose targets carry `[0,0,0,0]`.
//! - **Targets**: moveJ to joints is `MoveAbsJ`, moveJ to a pose `MoveJ`; moveL and moveC take
//!   robtargets, converted from joints with [`Forward::base_from_tcp`]. Robtargets are written
//!   in `wobj0`: they are base-frame poses, right where the controller's base frame of that
//!   robot is its world frame (the default for a single robot; a MultiMove cell whose robot
//!   bases are placed in the controller's world needs a `Forward` that returns world poses).
//! - **Holding groups**: a group that does not move in an instruction but must be written
//!   (the robot of the first task when only a station moves, a station while the robot moves,
//!   a robot in a synchronised move it takes no part in) repeats its last target; before its
//!   first target it uses the first target it ever gets; a group that never gets one is an
//!   error. A robot that only holds its place is written with `MoveAbsJ` (joint target) or
//!   `MoveJ` (pose).
//! - **Speeds**: `[v_tcp, 500, 5000, v_reax]`, one `speeddata` per distinct value. A robot's
//!   linear speed is `v_tcp` in mm/s. RAPID has no joint-percent speed: a robot's joint percent
//!   is written as `v_tcp = 1000 mm/s × pct / 100` (so 100 % is RAPID's `v1000`), which caps
//!   the TCP speed of the joint move, not the joint speeds. A station's joint percent becomes
//!   `v_reax = pct / 100 × min(velocity limit of its joints)` in deg/s (the most restrictive of
//!   the stations that move). Components that no moving group sets take `v1000`'s values
//!   (`v_tcp` 1000 mm/s, `v_reax` 1000 deg/s). Stations must have joint-percent speeds.
//! - **Zones**: blend 0 → `fine`, 1..8 → `z1`, `z5`, `z10`, `z15`, `z20`, `z30`, `z40`, `z50`
//!   (ABB's predefined zones in increasing order, as INFORM `PL` grows).
//! - **Circle point**: the external axes of a `MoveC` circle point are the stations' own via
//!   values when they move circularly too, else the joint-space midpoint of their start and end.
//!   A station can only move circularly together with its task's robot.
//! - **Synchronisation**: a run of consecutive moves in which two or more tasks take part is
//!   wrapped in `SyncMoveOn syncK, task_list;` ... `SyncMoveOff syncK;` (all robot tasks, every
//!   move with `\ID:=<instruction index + 1>`). Outside such runs moves are independent; when the
//!   task that acts alone changes, both tasks meet at `WaitSyncTask \InPos, syncK, task_list;`
//!   so the program order between robots is kept. The controller turns the move before a
//!   sync instruction into a stop point as needed.
//! - **Arc**: no ArcWare instructions (`ArcL` needs seamdata/welddata that the model does not
//!   carry). Arc on is `SetGO goWeldJob, <job>; SetDO doArcOn, 1;`, arc set `SetGO goWeldJob,
//!   <job>;`, arc off `SetDO doArcOn, 0;`, all in the first robot's task (the torch robot).
//!   `doArcOn` and `goWeldJob` are cell-specific signal names that must be configured on the
//!   controller. A signal is set when the program pointer reaches it: after a `fine` point
//!   that is when the robot stands there, after a zone point somewhat before. A wire-feed
//!   setting resolves to job `round(ipm / 10) + RapidOptions::job_offset`.
//! - **Comments**: `! text`; control and non-ASCII characters become spaces and `?`. Comments
//!   go to every task.
//! - **Errors** name the instruction by its index in [`Program::instructions`] (from 0, as
//!   the INFORM emitter does).

use std::fmt::Write as _;

use waam_schemas::weld_job::WeldJob;

use super::model::{
    Forward, Group, GroupKind, GroupMove, Instruction, MoveKind, Program, Speed, Target,
    WeldSetting,
};

/// Options of [`emit`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RapidOptions {
    /// The material's weld-job offset: a [`WeldSetting::FeedIpm`] of `f` inches per minute
    /// selects job `round(f / 10) + job_offset`. Without it a wire-feed setting is an error.
    pub job_offset: Option<u32>,
}

/// One generated RAPID program module and the task it is loaded into.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RapidModule {
    /// Controller task (`T_ROB1`, `T_ROB2`, ...).
    pub task: String,
    /// Module name (the `MODULE` line).
    pub name: String,
    /// The module text, `MODULE` to `ENDMODULE`, `\n` line ends.
    pub text: String,
}

/// Why a program cannot be written as RAPID. Instructions are named by their index in
/// [`Program::instructions`] (from 0).
#[derive(Debug, thiserror::Error)]
pub enum RapidError {
    /// An instruction RAPID is not written for here.
    #[error("instruction {instruction}: {message}")]
    Unsupported { instruction: usize, message: String },
    /// No robot group, so no task to put the program in.
    #[error("the program has no robot group; every RAPID module belongs to a robot task")]
    NoRobot,
    /// A robot group without 6 joints.
    #[error("group {group} has {dof} joints; a RAPID robot has 6")]
    RobotDof { group: String, dof: usize },
    /// The stations have more joints than a task has external axes.
    #[error(
        "the station groups have {axes} joints in all; the first robot's task has 6 external axes"
    )]
    TooManyExternalAxes { axes: usize },
    /// A group's description is unusable (e.g. velocity limits).
    #[error("group {group}: {problem}")]
    Group { group: String, problem: String },
    /// A move instruction that moves no group.
    #[error("instruction {instruction}: a move with no group")]
    EmptyMove { instruction: usize },
    /// A group index outside [`Program::groups`].
    #[error(
        "instruction {instruction}: group index {index} is out of range (the program has {count} groups)"
    )]
    UnknownGroup { instruction: usize, index: usize, count: usize },
    /// The same group twice in one move.
    #[error("instruction {instruction}: group {group} appears twice in one move")]
    RepeatedGroup { instruction: usize, group: String },
    /// A joint target with the wrong number of values.
    #[error("instruction {instruction}: group {group} has {got} joint values, expected {expected}")]
    JointCount { instruction: usize, group: String, expected: usize, got: usize },
    /// A station given a Cartesian target.
    #[error(
        "instruction {instruction}: group {group} has a Pose target; stations take joint targets"
    )]
    StationPose { instruction: usize, group: String },
    /// NaN or infinity in a target.
    #[error("instruction {instruction}: group {group} has a non-finite target value")]
    NonFinite { instruction: usize, group: String },
    /// A quaternion that cannot be normalised.
    #[error("instruction {instruction}: group {group} has a zero-length rotation quaternion")]
    BadRotation { instruction: usize, group: String },
    /// The forward kinematics gave no pose for a joint target that needs a robtarget.
    #[error(
        "instruction {instruction}: forward kinematics gives no pose for group {group}, needed for a robtarget"
    )]
    Forward { instruction: usize, group: String },
    /// A speed out of range or of the wrong kind.
    #[error("instruction {instruction}: group {group} speed {speed}: {problem}")]
    Speed { instruction: usize, group: String, speed: String, problem: &'static str },
    /// A station moving circularly without its robot doing so.
    #[error(
        "instruction {instruction}: station {group} moves circularly, which RAPID can only write when robot {robot} moves circularly in the same instruction"
    )]
    StationCircular { instruction: usize, group: String, robot: String },
    /// A blending level above 8.
    #[error("instruction {instruction}: blend {blend} is out of range 0..=8")]
    Blend { instruction: usize, blend: u8 },
    /// A wire-feed setting without a job offset.
    #[error(
        "instruction {instruction}: wire feed {ipm} ipm needs RapidOptions::job_offset to select a weld job"
    )]
    NoJobOffset { instruction: usize, ipm: f64 },
    /// A wire-feed setting that gives no valid job number.
    #[error(
        "instruction {instruction}: wire feed {ipm} ipm gives no valid weld job (offset {offset})"
    )]
    Feed { instruction: usize, ipm: f64, offset: u32 },
    /// A group must hold its position but the program never gives it one.
    #[error(
        "instruction {instruction}: group {group} must hold its position, but the program never gives it a target"
    )]
    NoTarget { instruction: usize, group: String },
}

/// ABB's predefined zones for blend levels 0..=8.
const ZONES: [&str; 9] = ["fine", "z1", "z5", "z10", "z15", "z20", "z30", "z40", "z50"];
/// `tool0`'s data: identity tframe, 1 g load at the flange.
const TOOL0_DATA: &str = "[TRUE,[[0,0,0],[1,0,0,0]],[0.001,[0,0,0.001],[1,0,0,0],0,0,0]]";
/// Digital output that switches the arc (cell-specific, configured on the controller).
const ARC_ON_SIGNAL: &str = "doArcOn";
/// Group output that selects the weld job (cell-specific, configured on the controller).
const WELD_JOB_SIGNAL: &str = "goWeldJob";
/// General-purpose output n is the signal `do_<n>`, input n `di_<n>` (configured on the
/// controller under these names).
const IO_OUT_PREFIX: &str = "do_";
const IO_IN_PREFIX: &str = "di_";
/// The `\TimeFlag` of a `WaitDI` with a time limit.
const TIME_FLAG: &str = "waam_timed_out";
/// `speeddata` components: reorientation (deg/s) and linear external axes (mm/s).
const V_ORI: f64 = 500.0;
const V_LEAX: f64 = 5000.0;
/// `v1000`'s TCP and rotational-external-axis speeds, for components no moving group sets.
const DEFAULT_V_TCP: f64 = 1000.0;
const DEFAULT_V_REAX: f64 = 1000.0;
/// TCP speed (mm/s) that 100 % joint speed of a robot maps to.
const V_TCP_PER_100_PERCENT: f64 = 1000.0;
/// External axes of a RAPID task.
const EXTERNAL_AXES: usize = 6;
/// Longest RAPID identifier.
const MAX_NAME: usize = 32;

/// Writes `program` as one RAPID module per robot task (see the module documentation for the
/// layout). `fk` turns joint targets of linear and circular moves into robtargets.
pub fn emit(
    program: &Program,
    fk: &dyn Forward,
    options: &RapidOptions,
) -> Result<Vec<RapidModule>, RapidError> {
    // Targets are base-frame robtargets, so coordinated speeds are written base-frame.
    let program = &program.uncoordinated();
    let layout = Layout::new(program)?;
    validate(program, &layout)?;
    let mut emitter = Emitter::new(program, fk, options, &layout);
    emitter.run()?;
    let name = module_name(&program.name);
    Ok(emitter
        .tasks
        .iter()
        .enumerate()
        .map(|(index, task)| RapidModule {
            task: task.name.clone(),
            name: name.clone(),
            text: task.render(index, &name, program, &emitter),
        })
        .collect())
}

/// The RAPID module name for a program name (see the module documentation).
pub fn module_name(name: &str) -> String {
    let mut out: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    if out.is_empty() {
        out = "WAAM".to_string();
    } else if !out.starts_with(|c: char| c.is_ascii_alphabetic()) {
        out.insert(0, 'P');
    }
    out.truncate(MAX_NAME);
    if clashes(&out) {
        out.truncate(MAX_NAME - 4);
        out.push_str("_MOD");
    }
    out
}

/// Whether a module name would clash with a reserved word or a name the emitter declares.
fn clashes(name: &str) -> bool {
    const RESERVED: &str = "ALIAS AND BACKWARD CASE CONNECT CONST DEFAULT DIV DO ELSE ELSEIF ENDFOR ENDFUNC ENDIF \
         ENDMODULE ENDPROC ENDRECORD ENDTEST ENDTRAP ENDWHILE ERROR EXIT FALSE FOR FROM FUNC \
         GOTO IF INOUT LOCAL MOD MODULE NOSTEPIN NOT NOVIEW OR PERS PROC RAISE READONLY RECORD \
         RETRY RETURN STEP SYSMODULE TEST THEN TO TRAP TRUE TRYNEXT UNDO VAR VIEWONLY WHILE WITH XOR";
    const OURS: &str = "MAIN TORCH TASK_LIST TOOL0 WAAM_TIMED_OUT";
    let upper = name.to_ascii_uppercase();
    if RESERVED.split_whitespace().chain(OURS.split_whitespace()).any(|w| w == upper) {
        return true;
    }
    ["JT", "SP", "SYNC", "TOOL", "P", "DO_", "DI_"].iter().any(|prefix| {
        upper
            .strip_prefix(prefix)
            .is_some_and(|rest| !rest.is_empty() && rest.chars().all(|c| c.is_ascii_digit()))
    })
}

/// Which group goes where.
struct Layout {
    /// Robot group indices, one task each.
    robots: Vec<usize>,
    /// Station group indices and their first external-axis slot (first task).
    stations: Vec<(usize, usize)>,
    /// Task of each group (stations: 0).
    task_of: Vec<usize>,
}

impl Layout {
    fn new(program: &Program) -> Result<Self, RapidError> {
        let mut robots = Vec::new();
        let mut stations = Vec::new();
        let mut axes = 0;
        for (index, group) in program.groups.iter().enumerate() {
            match group.kind {
                GroupKind::Robot => {
                    if group.dof != 6 {
                        return Err(RapidError::RobotDof {
                            group: group.name.clone(),
                            dof: group.dof,
                        });
                    }
                    robots.push(index);
                }
                GroupKind::Station => {
                    stations.push((index, axes));
                    axes += group.dof;
                }
            }
        }
        if robots.is_empty() {
            return Err(RapidError::NoRobot);
        }
        if axes > EXTERNAL_AXES {
            return Err(RapidError::TooManyExternalAxes { axes });
        }
        let task_of = program
            .groups
            .iter()
            .enumerate()
            .map(|(index, _)| robots.iter().position(|&r| r == index).unwrap_or(0))
            .collect();
        Ok(Layout { robots, stations, task_of })
    }
}

/// Checks every instruction before anything is written, so errors come in program order.
fn validate(program: &Program, layout: &Layout) -> Result<(), RapidError> {
    let groups = &program.groups;
    for (i, instruction) in program.instructions.iter().enumerate() {
        let n = i;
        let Instruction::Move { moves, blend } = instruction else { continue };
        if moves.is_empty() {
            return Err(RapidError::EmptyMove { instruction: n });
        }
        if usize::from(*blend) >= ZONES.len() {
            return Err(RapidError::Blend { instruction: n, blend: *blend });
        }
        for (k, m) in moves.iter().enumerate() {
            let group = groups.get(m.group).ok_or(RapidError::UnknownGroup {
                instruction: n,
                index: m.group,
                count: groups.len(),
            })?;
            if moves[..k].iter().any(|other| other.group == m.group) {
                return Err(RapidError::RepeatedGroup {
                    instruction: n,
                    group: group.name.clone(),
                });
            }
            check_target(n, group, &m.target)?;
            if let MoveKind::C { via } = &m.kind {
                check_target(n, group, via)?;
            }
            check_speed(n, group, m.speed)?;
            if group.kind == GroupKind::Station && matches!(m.kind, MoveKind::C { .. }) {
                let robot = layout.robots[0];
                let robot_circular =
                    moves.iter().any(|r| r.group == robot && matches!(r.kind, MoveKind::C { .. }));
                if !robot_circular {
                    return Err(RapidError::StationCircular {
                        instruction: n,
                        group: group.name.clone(),
                        robot: groups[robot].name.clone(),
                    });
                }
            }
        }
    }
    Ok(())
}

fn check_target(n: usize, group: &Group, target: &Target) -> Result<(), RapidError> {
    match target {
        Target::Joints(q) => {
            if q.len() != group.dof {
                return Err(RapidError::JointCount {
                    instruction: n,
                    group: group.name.clone(),
                    expected: group.dof,
                    got: q.len(),
                });
            }
            if !q.iter().all(|v| v.is_finite()) {
                return Err(RapidError::NonFinite { instruction: n, group: group.name.clone() });
            }
        }
        Target::Pose { translation_mm, rotation_wxyz, .. } => {
            if group.kind == GroupKind::Station {
                return Err(RapidError::StationPose { instruction: n, group: group.name.clone() });
            }
            if !translation_mm.iter().chain(rotation_wxyz).all(|v| v.is_finite()) {
                return Err(RapidError::NonFinite { instruction: n, group: group.name.clone() });
            }
            if norm4(rotation_wxyz) < 1e-9 {
                return Err(RapidError::BadRotation { instruction: n, group: group.name.clone() });
            }
        }
    }
    Ok(())
}

fn check_speed(n: usize, group: &Group, speed: Speed) -> Result<(), RapidError> {
    let problem = match speed {
        Speed::Linear { .. } if group.kind == GroupKind::Station => {
            Some("a station's speed must be a joint percentage")
        }
        Speed::Linear { mm_per_s } if !(mm_per_s.is_finite() && mm_per_s > 0.0) => {
            Some("a linear speed must be positive")
        }
        Speed::Joint { percent } if !(percent.is_finite() && percent > 0.0 && percent <= 100.0) => {
            Some("a joint percentage must be in (0, 100]")
        }
        _ => None,
    };
    match problem {
        Some(problem) => Err(RapidError::Speed {
            instruction: n,
            group: group.name.clone(),
            speed: format!("{speed:?}"),
            problem,
        }),
        None => Ok(()),
    }
}

/// The weld job of an arc setting.
fn resolve_job(n: usize, setting: WeldSetting, offset: Option<u32>) -> Result<u32, RapidError> {
    match setting {
        WeldSetting::Job(job) => Ok(job),
        WeldSetting::FeedIpm(ipm) => {
            let offset = offset.ok_or(RapidError::NoJobOffset { instruction: n, ipm })?;
            WeldJob::for_feed(offset, ipm).map(|j| j.0).ok_or(RapidError::Feed {
                instruction: n,
                ipm,
                offset,
            })
        }
    }
}

/// One task's module under construction.
struct Task {
    name: String,
    robot: usize,
    tool: String,
    jointtargets: Vec<(String, String)>,
    robtargets: Vec<(String, String)>,
    speeds: Vec<(String, String)>,
    body: Vec<String>,
    uses_arc: bool,
    uses_io: bool,
    /// A `WaitDI` with `\MaxTime` needs its `\TimeFlag` variable.
    uses_time_flag: bool,
}

impl Task {
    /// The name of the datum with `value` in `list`, declaring it as `<prefix><n>` if new.
    fn intern(list: &mut Vec<(String, String)>, prefix: &str, value: String) -> String {
        if let Some((name, _)) = list.iter().find(|(_, v)| *v == value) {
            return name.clone();
        }
        let name = format!("{prefix}{}", list.len() + 1);
        list.push((name.clone(), value));
        name
    }

    fn render(
        &self,
        index: usize,
        module: &str,
        program: &Program,
        emitter: &Emitter<'_>,
    ) -> String {
        let mut out = String::new();
        let mut line = |indent: usize, text: &str| {
            let _ = writeln!(out, "{:indent$}{text}", "", indent = indent * 4);
        };
        line(0, &format!("MODULE {module}"));
        line(
            1,
            &format!(
                "! Generated by waam from program \"{}\" for task {}.",
                comment_text(&program.name),
                self.name
            ),
        );
        let robot = &program.groups[self.robot];
        let mut units = format!("! Robot group {}", comment_text(&robot.name));
        if index == 0 && !emitter.layout.stations.is_empty() {
            let axes: Vec<String> = emitter
                .layout
                .stations
                .iter()
                .map(|&(s, slot)| {
                    let group = &program.groups[s];
                    let letters: Vec<String> = (0..group.dof)
                        .map(|j| format!("eax_{}", char::from(b'a' + to_u8(slot + j))))
                        .collect();
                    format!("{} = {}", comment_text(&group.name), letters.join(", "))
                })
                .collect();
            let _ = write!(units, "; external axes {}", axes.join("; "));
        }
        units.push_str("; unused external axes 9E9.");
        line(1, &units);
        line(1, "! Angles in degrees, lengths in mm, speeds in mm/s and deg/s.");
        line(
            1,
            &format!(
                "! {}: tool0's data with an identity tframe; the real TCP lives in the controller's tool data.",
                self.tool
            ),
        );
        if self.uses_arc {
            line(
                1,
                &format!(
                    "! {ARC_ON_SIGNAL} and {WELD_JOB_SIGNAL} are cell-specific signals configured on the controller."
                ),
            );
        }
        if self.uses_io {
            line(
                1,
                &format!(
                    "! {IO_OUT_PREFIX}n and {IO_IN_PREFIX}n are general-purpose signal n, configured on the controller."
                ),
            );
        }
        line(1, &format!("PERS tooldata {} := {TOOL0_DATA};", self.tool));
        if self.uses_time_flag {
            line(1, &format!("VAR bool {TIME_FLAG};"));
        }
        if emitter.sync_count > 0 {
            let names: Vec<String> =
                emitter.tasks.iter().map(|t| format!("[\"{}\"]", t.name)).collect();
            line(
                1,
                &format!(
                    "PERS tasks task_list{{{}}} := [{}];",
                    emitter.tasks.len(),
                    names.join(",")
                ),
            );
            for k in 1..=emitter.sync_count {
                line(1, &format!("VAR syncident sync{k};"));
            }
        }
        for (name, value) in &self.jointtargets {
            line(1, &format!("CONST jointtarget {name} := {value};"));
        }
        for (name, value) in &self.robtargets {
            line(1, &format!("CONST robtarget {name} := {value};"));
        }
        for (name, value) in &self.speeds {
            line(1, &format!("CONST speeddata {name} := {value};"));
        }
        line(0, "");
        line(1, "PROC main()");
        line(2, "ConfL \\Off;");
        line(2, "ConfJ \\Off;");
        for statement in &self.body {
            line(2, statement);
        }
        line(1, "ENDPROC");
        line(0, "ENDMODULE");
        out
    }
}

/// Small index to `u8` (external-axis letters: at most 6).
fn to_u8(value: usize) -> u8 {
    u8::try_from(value).unwrap_or(u8::MAX)
}

/// Walks the program once, filling every task.
struct Emitter<'a> {
    program: &'a Program,
    fk: &'a dyn Forward,
    options: &'a RapidOptions,
    layout: &'a Layout,
    tasks: Vec<Task>,
    /// Last target of each group.
    current: Vec<Option<Target>>,
    /// First target of each group in the program.
    first: Vec<Option<Target>>,
    /// Sync points declared so far (`sync1` ..).
    sync_count: usize,
    in_sync: bool,
    /// The task that last acted alone since the last sync point.
    last_solo: Option<usize>,
}

impl<'a> Emitter<'a> {
    fn new(
        program: &'a Program,
        fk: &'a dyn Forward,
        options: &'a RapidOptions,
        layout: &'a Layout,
    ) -> Self {
        let tasks = layout
            .robots
            .iter()
            .enumerate()
            .map(|(k, &robot)| Task {
                name: format!("T_ROB{}", k + 1),
                robot,
                tool: match program.groups[robot].tool_number {
                    Some(n) => format!("tool{n}"),
                    None => "torch".to_string(),
                },
                jointtargets: Vec::new(),
                robtargets: Vec::new(),
                speeds: Vec::new(),
                body: Vec::new(),
                uses_arc: false,
                uses_io: false,
                uses_time_flag: false,
            })
            .collect();
        let mut first = vec![None; program.groups.len()];
        for instruction in &program.instructions {
            if let Instruction::Move { moves, .. } = instruction {
                for m in moves {
                    if first[m.group].is_none() {
                        first[m.group] = Some(m.target.clone());
                    }
                }
            }
        }
        Emitter {
            program,
            fk,
            options,
            layout,
            tasks,
            current: vec![None; program.groups.len()],
            first,
            sync_count: 0,
            in_sync: false,
            last_solo: None,
        }
    }

    fn run(&mut self) -> Result<(), RapidError> {
        for (i, instruction) in self.program.instructions.iter().enumerate() {
            let n = i;
            match instruction {
                Instruction::Comment(text) => {
                    let statement = format!("! {}", comment_text(text));
                    for task in &mut self.tasks {
                        task.body.push(statement.clone());
                    }
                }
                Instruction::ArcOn(setting) => {
                    let job = resolve_job(n, *setting, self.options.job_offset)?;
                    self.solo(0);
                    let task = &mut self.tasks[0];
                    task.uses_arc = true;
                    task.body.push(format!("SetGO {WELD_JOB_SIGNAL}, {job};"));
                    task.body.push(format!("SetDO {ARC_ON_SIGNAL}, 1;"));
                }
                Instruction::ArcSet(setting) => {
                    let job = resolve_job(n, *setting, self.options.job_offset)?;
                    self.solo(0);
                    let task = &mut self.tasks[0];
                    task.uses_arc = true;
                    task.body.push(format!("SetGO {WELD_JOB_SIGNAL}, {job};"));
                }
                Instruction::ArcOff => {
                    self.solo(0);
                    let task = &mut self.tasks[0];
                    task.uses_arc = true;
                    task.body.push(format!("SetDO {ARC_ON_SIGNAL}, 0;"));
                }
                Instruction::Move { moves, blend } => self.motion(n, moves, *blend)?,
                Instruction::Wait { seconds } => {
                    self.solo(0);
                    self.tasks[0].body.push(format!("WaitTime \\InPos, {};", num(*seconds, 3)));
                }
                Instruction::SetOutput { output, on } => {
                    self.solo(0);
                    let task = &mut self.tasks[0];
                    task.uses_io = true;
                    task.body.push(format!("SetDO {IO_OUT_PREFIX}{output}, {};", u8::from(*on)));
                }
                Instruction::Pulse { output, seconds } => {
                    self.solo(0);
                    let task = &mut self.tasks[0];
                    task.uses_io = true;
                    task.body.push(format!(
                        "PulseDO \\PLength:={}, {IO_OUT_PREFIX}{output};",
                        num(*seconds, 3)
                    ));
                }
                Instruction::StartTask { task, program } => {
                    return Err(RapidError::Unsupported {
                        instruction: n,
                        message: format!(
                            "job {} on parallel task {task}: RAPID runs parallel work as motion tasks of their own, which this writer does not generate",
                            program.name
                        ),
                    });
                }
                Instruction::WaitTask { task } => {
                    return Err(RapidError::Unsupported {
                        instruction: n,
                        message: format!(
                            "the wait for parallel task {task}: RAPID has no such instruction in one task"
                        ),
                    });
                }
                Instruction::WaitInput { input, on, timeout_s } => {
                    self.solo(0);
                    let task = &mut self.tasks[0];
                    task.uses_io = true;
                    let wait = format!("WaitDI {IO_IN_PREFIX}{input}, {}", u8::from(*on));
                    task.body.push(match timeout_s {
                        None => format!("{wait};"),
                        Some(t) => {
                            // INFORM's `WAIT ... T=` goes on after the time: so does a
                            // `\TimeFlag` (without it RAPID raises ERR_WAIT_MAXTIME).
                            task.uses_time_flag = true;
                            format!(
                                "{wait} \\MaxTime:={} \\TimeFlag:={TIME_FLAG};",
                                num(t.max(0.001), 3)
                            )
                        }
                    });
                }
            }
        }
        if self.in_sync {
            self.all(|k| format!("SyncMoveOff sync{k};"));
            self.in_sync = false;
        }
        Ok(())
    }

    /// Declares a new sync point and writes `statement(k)` in every task.
    fn all(&mut self, statement: impl Fn(usize) -> String) {
        self.sync_count += 1;
        let text = statement(self.sync_count);
        for task in &mut self.tasks {
            task.body.push(text.clone());
        }
    }

    /// Task `task` acts alone next (outside a synchronised run): keep the program order.
    fn solo(&mut self, task: usize) {
        if self.in_sync || self.tasks.len() < 2 {
            return;
        }
        if self.last_solo.is_some_and(|last| last != task) {
            self.all(|k| format!("WaitSyncTask \\InPos, sync{k}, task_list;"));
        }
        self.last_solo = Some(task);
    }

    fn motion(&mut self, n: usize, moves: &[GroupMove], blend: u8) -> Result<(), RapidError> {
        let mut taking_part: Vec<usize> =
            moves.iter().map(|m| self.layout.task_of[m.group]).collect();
        taking_part.sort_unstable();
        taking_part.dedup();
        let writers: Vec<usize> = if taking_part.len() >= 2 {
            if !self.in_sync {
                self.all(|k| format!("SyncMoveOn sync{k}, task_list;"));
                self.in_sync = true;
                self.last_solo = None;
            }
            (0..self.tasks.len()).collect()
        } else {
            if self.in_sync {
                self.all(|k| format!("SyncMoveOff sync{k};"));
                self.in_sync = false;
            }
            self.solo(taking_part[0]);
            taking_part
        };
        let zone = ZONES[usize::from(blend)];
        let id = if self.in_sync { format!("\\ID:={}", n + 1) } else { String::new() };
        let mut statements = Vec::with_capacity(writers.len());
        for &t in &writers {
            statements.push((t, self.task_move(n, t, moves, zone, &id)?));
        }
        for (t, statement) in statements {
            self.tasks[t].body.push(statement);
        }
        for m in moves {
            self.current[m.group] = Some(m.target.clone());
        }
        Ok(())
    }

    /// Where group `g` is at the end of this instruction.
    fn end_of(&self, n: usize, g: usize, moves: &[GroupMove]) -> Result<Target, RapidError> {
        if let Some(m) = moves.iter().find(|m| m.group == g) {
            return Ok(m.target.clone());
        }
        self.held(n, g)
    }

    /// Where a group that does not move stays.
    fn held(&self, n: usize, g: usize) -> Result<Target, RapidError> {
        self.current[g].clone().or_else(|| self.first[g].clone()).ok_or_else(|| {
            RapidError::NoTarget { instruction: n, group: self.program.groups[g].name.clone() }
        })
    }

    /// External-axis values (text) of task `t` at the end of the move, or at the circle point.
    fn extax(
        &self,
        n: usize,
        t: usize,
        moves: &[GroupMove],
        circle_point: bool,
    ) -> Result<String, RapidError> {
        let mut values = vec!["9E9".to_string(); EXTERNAL_AXES];
        if t == 0 {
            for &(s, slot) in &self.layout.stations {
                let end = joints(&self.end_of(n, s, moves)?);
                let q = if circle_point {
                    match moves.iter().find(|m| m.group == s).map(|m| &m.kind) {
                        Some(MoveKind::C { via }) => joints(via),
                        _ => {
                            let start = self.current[s].as_ref().map_or(end.clone(), joints);
                            start.iter().zip(&end).map(|(a, b)| 0.5 * (a + b)).collect()
                        }
                    }
                } else {
                    end
                };
                for (j, value) in q.iter().enumerate() {
                    values[slot + j] = num(value.to_degrees(), 4);
                }
            }
        }
        Ok(format!("[{}]", values.join(",")))
    }

    fn robtarget(
        &self,
        n: usize,
        group: usize,
        target: &Target,
        extax: &str,
    ) -> Result<String, RapidError> {
        let name = || self.program.groups[group].name.clone();
        let (translation, rotation, conf) = match target {
            Target::Joints(q) => {
                let (t, r) = self
                    .fk
                    .base_from_tcp(group, q)
                    .ok_or_else(|| RapidError::Forward { instruction: n, group: name() })?;
                let quadrant = |v: f64| (v / std::f64::consts::FRAC_PI_2).floor();
                (t, r, [quadrant(q[0]), quadrant(q[3]), quadrant(q[5]), 0.0])
            }
            Target::Pose { translation_mm, rotation_wxyz, .. } => {
                (*translation_mm, *rotation_wxyz, [0.0; 4])
            }
        };
        let norm = norm4(&rotation);
        if !translation.iter().chain(&rotation).all(|v| v.is_finite()) {
            return Err(RapidError::NonFinite { instruction: n, group: name() });
        }
        if norm < 1e-9 {
            return Err(RapidError::BadRotation { instruction: n, group: name() });
        }
        let t: Vec<String> = translation.iter().map(|v| num(*v, 3)).collect();
        let r: Vec<String> = rotation.iter().map(|v| num(v / norm, 6)).collect();
        let c: Vec<String> = conf.iter().map(|v| num(*v, 0)).collect();
        Ok(format!("[[{}],[{}],[{}],{extax}]", t.join(","), r.join(","), c.join(",")))
    }

    fn speeddata(&self, t: usize, moves: &[GroupMove]) -> String {
        let robot = self.tasks[t].robot;
        let v_tcp = match moves.iter().find(|m| m.group == robot).map(|m| m.speed) {
            Some(Speed::Linear { mm_per_s } | Speed::Relative { mm_per_s, .. }) => mm_per_s,
            Some(Speed::Joint { percent }) => V_TCP_PER_100_PERCENT * percent / 100.0,
            None => DEFAULT_V_TCP,
        };
        let mut v_reax: Option<f64> = None;
        if t == 0 {
            for &(s, _) in &self.layout.stations {
                if let Some(Speed::Joint { percent }) =
                    moves.iter().find(|m| m.group == s).map(|m| m.speed)
                {
                    let limit = self.program.groups[s]
                        .velocity_limits_rad_per_s
                        .iter()
                        .fold(f64::INFINITY, |a, &b| a.min(b))
                        .to_degrees();
                    let v = percent / 100.0 * limit;
                    v_reax = Some(v_reax.map_or(v, |w| w.min(v)));
                }
            }
        }
        let v_reax = v_reax.unwrap_or(DEFAULT_V_REAX);
        format!("[{},{},{},{}]", num(v_tcp, 3), num(V_ORI, 3), num(V_LEAX, 3), num(v_reax, 3))
    }

    /// The move statement of task `t`, declaring its data.
    fn task_move(
        &mut self,
        n: usize,
        t: usize,
        moves: &[GroupMove],
        zone: &str,
        id: &str,
    ) -> Result<String, RapidError> {
        if t == 0 {
            self.check_station_limits(moves)?;
        }
        let robot = self.tasks[t].robot;
        let robot_move = moves.iter().find(|m| m.group == robot);
        let target = self.end_of(n, robot, moves)?;
        let extax = self.extax(n, t, moves, false)?;
        let speed = self.speeddata(t, moves);
        let kind = robot_move.map(|m| &m.kind);
        let (instruction, points) = match (kind, &target) {
            (Some(MoveKind::J) | None, Target::Joints(q)) => {
                let robax: Vec<String> = q.iter().map(|v| num(v.to_degrees(), 4)).collect();
                let value = format!("[[{}],{extax}]", robax.join(","));
                let name = Task::intern(&mut self.tasks[t].jointtargets, "jt", value);
                ("MoveAbsJ", name)
            }
            (Some(MoveKind::J) | None, Target::Pose { .. }) => {
                let value = self.robtarget(n, robot, &target, &extax)?;
                ("MoveJ", Task::intern(&mut self.tasks[t].robtargets, "p", value))
            }
            (Some(MoveKind::L), _) => {
                let value = self.robtarget(n, robot, &target, &extax)?;
                ("MoveL", Task::intern(&mut self.tasks[t].robtargets, "p", value))
            }
            (Some(MoveKind::C { via }), _) => {
                let via_extax = self.extax(n, t, moves, true)?;
                let via_value = self.robtarget(n, robot, via, &via_extax)?;
                let value = self.robtarget(n, robot, &target, &extax)?;
                let task = &mut self.tasks[t];
                let via_name = Task::intern(&mut task.robtargets, "p", via_value);
                let name = Task::intern(&mut task.robtargets, "p", value);
                ("MoveC", format!("{via_name}, {name}"))
            }
        };
        let task = &mut self.tasks[t];
        let speed = Task::intern(&mut task.speeds, "sp", speed);
        Ok(format!("{instruction} {points}{id}, {speed}, {zone}, {};", task.tool))
    }

    /// Velocity limits of the stations that move with a joint percentage.
    fn check_station_limits(&self, moves: &[GroupMove]) -> Result<(), RapidError> {
        for &(s, _) in &self.layout.stations {
            if moves.iter().any(|m| m.group == s) {
                let group = &self.program.groups[s];
                let limits = &group.velocity_limits_rad_per_s;
                if limits.len() != group.dof || !limits.iter().all(|v| v.is_finite() && *v > 0.0) {
                    return Err(RapidError::Group {
                        group: group.name.clone(),
                        problem: format!(
                            "velocity limits {limits:?} must be {} positive values (rad/s)",
                            group.dof
                        ),
                    });
                }
            }
        }
        Ok(())
    }
}

/// The joint values of a station target (validated: stations only take joints).
fn joints(target: &Target) -> Vec<f64> {
    match target {
        Target::Joints(q) => q.clone(),
        Target::Pose { .. } => Vec::new(),
    }
}

fn norm4(q: &[f64; 4]) -> f64 {
    q.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// `x` with at most `decimals` decimals, trailing zeros dropped, never `-0`.
fn num(x: f64, decimals: usize) -> String {
    let s = format!("{x:.decimals$}");
    let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { &s };
    if s == "-0" { "0".to_string() } else { s.to_string() }
}

/// Comment text: printable ASCII only.
fn comment_text(text: &str) -> String {
    text.chars()
        .map(|c| match c {
            c if c.is_ascii_control() => ' ',
            c if c.is_ascii() => c,
            c if c.is_control() => ' ',
            _ => '?',
        })
        .collect()
}

/// Checks the structure of one RAPID module text (or several in a row): `MODULE`/`ENDMODULE`
/// and `PROC`/`ENDPROC` balanced and not nested, every robtarget, jointtarget, speeddata,
/// syncident and task list that a statement names declared with that type (speeddata may also
/// be a predefined `v<n>` or `vmax`), every declared robtarget, jointtarget, speeddata and
/// syncident used, `SyncMoveOn`/`SyncMoveOff` balanced within a `PROC`,
/// and `\ID` on exactly the moves inside synchronised runs. The message names the line.
pub fn check(text: &str) -> Result<(), String> {
    let mut declared: Vec<Declared> = Vec::new();
    let mut used: Vec<(String, String, usize)> = Vec::new();
    let mut in_module = false;
    let mut in_proc = false;
    let mut modules = 0;
    let mut sync_open: Option<usize> = None;
    let mut pending = String::new();
    let mut pending_line = 0;
    for (index, raw) in text.lines().enumerate() {
        let line_no = index + 1;
        let code = strip_comment(raw).trim();
        if code.is_empty() {
            continue;
        }
        let first = code.split_whitespace().next().unwrap_or("").to_ascii_uppercase();
        let header = if first == "LOCAL" {
            code.split_whitespace().nth(1).unwrap_or("").to_ascii_uppercase()
        } else {
            first.clone()
        };
        if pending.is_empty() {
            match header.as_str() {
                "MODULE" => {
                    if in_module {
                        return Err(format!("line {line_no}: MODULE inside a module"));
                    }
                    in_module = true;
                    modules += 1;
                    continue;
                }
                "ENDMODULE" => {
                    if !in_module {
                        return Err(format!("line {line_no}: ENDMODULE without MODULE"));
                    }
                    if in_proc {
                        return Err(format!(
                            "line {line_no}: ENDMODULE inside a PROC (ENDPROC missing)"
                        ));
                    }
                    in_module = false;
                    continue;
                }
                "PROC" => {
                    if !in_module {
                        return Err(format!("line {line_no}: PROC outside a module"));
                    }
                    if in_proc {
                        return Err(format!(
                            "line {line_no}: PROC inside a PROC (ENDPROC missing)"
                        ));
                    }
                    in_proc = true;
                    continue;
                }
                "ENDPROC" => {
                    if !in_proc {
                        return Err(format!("line {line_no}: ENDPROC without PROC"));
                    }
                    if let Some(open) = sync_open {
                        return Err(format!(
                            "line {line_no}: ENDPROC while the SyncMoveOn of line {open} is still on"
                        ));
                    }
                    in_proc = false;
                    continue;
                }
                _ => {}
            }
            pending_line = line_no;
        }
        if !in_module {
            return Err(format!("line {line_no}: statement outside a module"));
        }
        pending.push_str(code);
        pending.push(' ');
        if !code.ends_with(';') {
            continue;
        }
        let statement = std::mem::take(&mut pending);
        let statement = statement.trim().trim_end_matches(';').trim();
        let line_no = pending_line;
        if let Some(d) = declaration(statement) {
            if declared.iter().any(|o| o.name.eq_ignore_ascii_case(&d.name)) {
                return Err(format!("line {line_no}: {} is declared twice", d.name));
            }
            declared.push(Declared { line: line_no, ..d });
            continue;
        }
        if !in_proc {
            return Err(format!("line {line_no}: statement outside a PROC: {statement}"));
        }
        let (word, rest) = statement.split_once(char::is_whitespace).unwrap_or((statement, ""));
        let args = split_args(rest);
        match word.to_ascii_uppercase().as_str() {
            "SYNCMOVEON" => {
                if let Some(open) = sync_open {
                    return Err(format!(
                        "line {line_no}: SyncMoveOn while the SyncMoveOn of line {open} is still on"
                    ));
                }
                sync_open = Some(line_no);
                if let Some(id) = args.first() {
                    used.push(("syncident".into(), base_name(id), line_no));
                }
                if let Some(list) = args.get(1) {
                    used.push(("tasks".into(), base_name(list), line_no));
                }
            }
            "SYNCMOVEOFF" => {
                if sync_open.take().is_none() {
                    return Err(format!("line {line_no}: SyncMoveOff without SyncMoveOn"));
                }
                if let Some(id) = args.first() {
                    used.push(("syncident".into(), base_name(id), line_no));
                }
            }
            "WAITSYNCTASK" => {
                let positional: Vec<&String> =
                    args.iter().filter(|a| !a.starts_with('\\')).collect();
                if let Some(id) = positional.first() {
                    used.push(("syncident".into(), base_name(id), line_no));
                }
                if let Some(list) = positional.get(1) {
                    used.push(("tasks".into(), base_name(list), line_no));
                }
            }
            "MOVEABSJ" | "MOVEJ" | "MOVEL" | "MOVEC" => {
                let positional: Vec<&String> =
                    args.iter().filter(|a| !a.starts_with('\\')).collect();
                let circular = word.eq_ignore_ascii_case("MoveC");
                let targets = if circular { 2 } else { 1 };
                if positional.len() < targets + 3 {
                    return Err(format!("line {line_no}: {word} needs {} arguments", targets + 3));
                }
                let kind =
                    if word.eq_ignore_ascii_case("MoveAbsJ") { "jointtarget" } else { "robtarget" };
                for target in &positional[..targets] {
                    let name = base_name(target);
                    if is_identifier(&name) {
                        used.push((kind.into(), name, line_no));
                    }
                }
                let speed = base_name(positional[targets]);
                if is_identifier(&speed) && !is_predefined_speed(&speed) {
                    used.push(("speeddata".into(), speed, line_no));
                }
                let has_id = positional[targets - 1].to_ascii_uppercase().contains("\\ID:=");
                match (sync_open, has_id) {
                    (Some(open), false) => {
                        return Err(format!(
                            "line {line_no}: {word} inside the synchronised run of line {open} has no \\ID"
                        ));
                    }
                    (None, true) => {
                        return Err(format!(
                            "line {line_no}: {word} has \\ID outside a synchronised run"
                        ));
                    }
                    _ => {}
                }
            }
            _ => {}
        }
    }
    if !pending.is_empty() {
        return Err(format!("line {pending_line}: statement without a closing ';'"));
    }
    if in_proc {
        return Err("the text ends inside a PROC (ENDPROC missing)".to_string());
    }
    if in_module {
        return Err("the text ends inside a module (ENDMODULE missing)".to_string());
    }
    if modules == 0 {
        return Err("no MODULE".to_string());
    }
    for (kind, name, line) in &used {
        match declared.iter().find(|d| d.name.eq_ignore_ascii_case(name)) {
            None => return Err(format!("line {line}: {kind} {name} is used but not declared")),
            Some(d) if d.kind != *kind => {
                return Err(format!(
                    "line {line}: {name} is used as a {kind} but declared as a {} on line {}",
                    d.kind, d.line
                ));
            }
            Some(_) => {}
        }
    }
    for d in &declared {
        let checked = ["robtarget", "jointtarget", "speeddata", "syncident"];
        if checked.contains(&d.kind.as_str())
            && !used.iter().any(|(_, name, _)| name.eq_ignore_ascii_case(&d.name))
        {
            return Err(format!(
                "line {}: {} {} is declared but never used",
                d.line, d.kind, d.name
            ));
        }
    }
    Ok(())
}

/// A data declaration seen by [`check`].
#[derive(Debug)]
struct Declared {
    kind: String,
    name: String,
    line: usize,
}

/// `[LOCAL|TASK] CONST|PERS|VAR <type> <name> ...` without the `;`.
fn declaration(statement: &str) -> Option<Declared> {
    let mut words = statement.split_whitespace().peekable();
    while words
        .peek()
        .is_some_and(|w| w.eq_ignore_ascii_case("LOCAL") || w.eq_ignore_ascii_case("TASK"))
    {
        words.next();
    }
    let storage = words.next()?;
    if !["CONST", "PERS", "VAR"].iter().any(|s| storage.eq_ignore_ascii_case(s)) {
        return None;
    }
    let kind = words.next()?.to_ascii_lowercase();
    let name: String =
        words.next()?.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
    Some(Declared { kind, name, line: 0 })
}

/// The code part of a line (without a `!` comment outside strings).
fn strip_comment(line: &str) -> &str {
    let mut in_string = false;
    for (i, c) in line.char_indices() {
        match c {
            '"' => in_string = !in_string,
            '!' if !in_string => return &line[..i],
            _ => {}
        }
    }
    line
}

/// Arguments split on top-level commas, trimmed.
fn split_args(rest: &str) -> Vec<String> {
    let mut args = Vec::new();
    let mut depth = 0i32;
    let mut in_string = false;
    let mut current = String::new();
    for c in rest.chars() {
        match c {
            '"' => in_string = !in_string,
            '[' | '(' | '{' if !in_string => depth += 1,
            ']' | ')' | '}' if !in_string => depth -= 1,
            ',' if !in_string && depth == 0 => {
                args.push(current.trim().to_string());
                current.clear();
                continue;
            }
            _ => {}
        }
        current.push(c);
    }
    if !current.trim().is_empty() {
        args.push(current.trim().to_string());
    }
    args
}

/// An argument without its trailing optional arguments (`p1\ID:=3` -> `p1`).
fn base_name(arg: &str) -> String {
    arg.split('\\').next().unwrap_or("").trim().to_string()
}

fn is_identifier(name: &str) -> bool {
    name.starts_with(|c: char| c.is_ascii_alphabetic())
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// `v5` .. `v7000`, `vmax` and the like: RAPID's predefined speeddata.
fn is_predefined_speed(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower == "vmax"
        || lower
            .strip_prefix('v')
            .is_some_and(|rest| !rest.is_empty() && rest.chars().all(|c| c.is_ascii_digit()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::program::test_support::{groups, j, lin, mv, pct};

    /// Translation = first three joints x 100 mm, rotation about z by joint 6.
    struct TestFk;

    impl Forward for TestFk {
        fn base_from_tcp(&self, group: usize, joints: &[f64]) -> Option<([f64; 3], [f64; 4])> {
            if group == 1 || joints.len() != 6 {
                return None;
            }
            let half = joints[5] / 2.0;
            Some((
                [joints[0] * 100.0, joints[1] * 100.0, joints[2] * 100.0],
                [half.cos(), 0.0, 0.0, half.sin()],
            ))
        }
    }

    /// moveJ, moveLs with the station, a moveC, arc on/set/off, comments, both robots.
    fn small_program() -> Program {
        let r1_home = [0.0, 0.0, 0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0];
        let r2_home = [0.5, 0.1, -0.2, 0.0, 0.3, 0.0];
        Program {
            name: "small wall-1".into(),
            groups: groups(),
            instructions: vec![
                Instruction::Comment("approach the part".into()),
                Instruction::Move {
                    moves: vec![
                        mv(0, MoveKind::J, j(&r1_home), pct(10.0)),
                        mv(1, MoveKind::J, j(&[0.0, 0.0]), pct(10.0)),
                    ],
                    blend: 0,
                },
                Instruction::Move {
                    moves: vec![mv(2, MoveKind::J, j(&r2_home), pct(20.0))],
                    blend: 0,
                },
                Instruction::Move {
                    moves: vec![mv(0, MoveKind::L, j(&[0.1, 0.2, 0.3, 0.0, -1.2, 0.0]), lin(50.0))],
                    blend: 0,
                },
                Instruction::ArcOn(WeldSetting::Job(215)),
                Instruction::Move {
                    moves: vec![
                        mv(0, MoveKind::L, j(&[0.2, 0.2, 0.3, 0.0, -1.2, 0.1]), lin(8.0)),
                        mv(1, MoveKind::J, j(&[-0.5, 0.25]), pct(5.0)),
                    ],
                    blend: 2,
                },
                Instruction::Move {
                    moves: vec![
                        mv(
                            0,
                            MoveKind::C { via: j(&[0.3, 0.25, 0.3, 0.0, -1.2, 0.2]) },
                            j(&[0.4, 0.2, 0.3, 0.0, -1.2, 0.3]),
                            lin(8.0),
                        ),
                        mv(1, MoveKind::J, j(&[-0.5, 0.5]), pct(5.0)),
                    ],
                    blend: 0,
                },
                Instruction::ArcSet(WeldSetting::FeedIpm(150.0)),
                Instruction::Move {
                    moves: vec![
                        mv(
                            0,
                            MoveKind::L,
                            Target::Pose {
                                translation_mm: [40.0, 20.0, 35.0],
                                rotation_wxyz: [0.0, 1.0, 0.0, 0.0],
                                config: None,
                            },
                            lin(8.4),
                        ),
                        mv(2, MoveKind::L, j(&[0.5, 0.2, -0.2, 0.0, 0.3, 0.0]), lin(8.4)),
                    ],
                    blend: 0,
                },
                Instruction::ArcOff,
                Instruction::Move {
                    moves: vec![
                        mv(0, MoveKind::J, j(&r1_home), pct(25.0)),
                        mv(2, MoveKind::J, j(&r2_home), pct(25.0)),
                        mv(1, MoveKind::J, j(&[0.0, 0.0]), pct(25.0)),
                    ],
                    blend: 8,
                },
                Instruction::Comment("done".into()),
            ],
        }
    }

    fn options() -> RapidOptions {
        RapidOptions { job_offset: Some(200) }
    }

    fn emit_small() -> Vec<RapidModule> {
        emit(&small_program(), &TestFk, &options()).unwrap()
    }

    #[test]
    fn snapshots() {
        let modules = emit_small();
        assert_eq!(modules.len(), 2);
        assert_eq!(modules[0].task, "T_ROB1");
        assert_eq!(modules[1].task, "T_ROB2");
        assert_eq!(modules[0].name, "small_wall_1");
        insta::with_settings!({prepend_module_to_snapshot => false}, {
            insta::assert_snapshot!("rapid_small_t_rob1", modules[0].text);
            insta::assert_snapshot!("rapid_small_t_rob2", modules[1].text);
        });
    }

    #[test]
    fn deterministic() {
        assert_eq!(emit_small(), emit_small());
    }

    #[test]
    fn checker_accepts_generated_modules() {
        for module in emit_small() {
            check(&module.text).unwrap();
        }
    }

    #[test]
    fn checker_rejects_missing_endproc() {
        let text = emit_small()[0].text.replace("    ENDPROC\n", "");
        let err = check(&text).unwrap_err();
        assert!(err.contains("ENDPROC missing"), "{err}");
    }

    #[test]
    fn checker_rejects_undeclared_target() {
        let text: String = emit_small()[0]
            .text
            .lines()
            .filter(|l| !l.contains("CONST jointtarget jt1 "))
            .map(|l| format!("{l}\n"))
            .collect();
        let err = check(&text).unwrap_err();
        assert!(err.contains("jointtarget jt1 is used but not declared"), "{err}");
    }

    #[test]
    fn checker_rejects_unused_speed_and_unbalanced_sync() {
        let text = emit_small()[0]
            .text
            .replace("PROC main()", "CONST speeddata spare := [1,500,5000,1000];\n    PROC main()");
        let err = check(&text).unwrap_err();
        assert!(err.contains("speeddata spare is declared but never used"), "{err}");

        let modules = emit_small();
        let text = &modules[1].text;
        let last_off = text.rfind("SyncMoveOff").unwrap();
        let end = last_off + text[last_off..].find('\n').unwrap() + 1;
        let broken = format!("{}{}", &text[..last_off], &text[end..]);
        let err = check(&broken).unwrap_err();
        assert!(err.contains("still on"), "{err}");

        let err = check(&text.replace("MoveAbsJ jt1\\ID:=11", "MoveAbsJ jt1")).unwrap_err();
        assert!(err.contains("has no \\ID"), "{err}");
    }

    #[test]
    fn joint_degrees_and_speeds() {
        let t1 = &emit_small()[0].text;
        // r1 home: joint 5 = -pi/2 rad = -90 deg; station at 0.
        assert!(
            t1.contains("CONST jointtarget jt1 := [[0,0,0,0,-90,0],[0,0,9E9,9E9,9E9,9E9]];"),
            "{t1}"
        );
        // Station (-0.5, 0.25) rad -> -28.6479, 14.3239 deg in eax_a, eax_b.
        assert!(t1.contains(",[-28.6479,14.3239,9E9,9E9,9E9,9E9]]"), "{t1}");
        // 10 % robot + 10 % station: v_tcp 100, v_reax 0.1 x 1.4 rad/s = 8.0214 deg/s.
        assert!(t1.contains("CONST speeddata sp1 := [100,500,5000,8.021];"), "{t1}");
        // 8 mm/s with the station at 5 %: v_reax 4.011.
        assert!(t1.contains(":= [8,500,5000,4.011];"), "{t1}");
        // Linear 50 mm/s alone: v_reax stays v1000's.
        assert!(t1.contains(":= [50,500,5000,1000];"), "{t1}");
        // Blend 2 -> z5, blend 8 -> z50.
        assert!(t1.contains(", z5, tool12;") && t1.contains(", z50, tool12;"), "{t1}");
        // Two [8,...] uses, one declaration.
        assert_eq!(t1.matches(":= [8,500,5000,4.011];").count(), 1);
    }

    #[test]
    fn robtargets_from_forward_kinematics() {
        let t1 = &emit_small()[0].text;
        // Joints (0.1, 0.2, 0.3, 0, -1.2, 0): translation (10, 20, 30), identity rotation,
        // cf1 = floor(0.1 / 90deg) = 0, cf6 = 0.
        assert!(t1.contains("[[10,20,30],[1,0,0,0],[0,0,0,0],[0,0,9E9,9E9,9E9,9E9]]"), "{t1}");
        // The pose target maps directly, with the station held at its last value (-0.5, 0.5).
        assert!(t1.contains("[[40,20,35],[0,1,0,0],[0,0,0,0],[-28.6479,28.6479,9E9,9E9,9E9,9E9]]"));
        // MoveC circle point carries the station's midpoint (-0.5, 0.375 rad).
        assert!(t1.contains(",[-28.6479,21.4859,9E9,9E9,9E9,9E9]]"), "{t1}");
        assert!(t1.contains("MoveC p3, p4, sp3, fine, tool12;"), "{t1}");
        // Negative joint 1 gives cf1 = -1.
        let mut program = small_program();
        program.instructions[3] = Instruction::Move {
            moves: vec![mv(0, MoveKind::L, j(&[-0.1, 0.2, 0.3, 1.6, -1.2, -3.0]), lin(50.0))],
            blend: 0,
        };
        let t1 = &emit(&program, &TestFk, &options()).unwrap()[0].text;
        assert!(t1.contains("[[-10,20,30],[0.070737,0,0,-0.997495],[-1,1,-2,0]"), "{t1}");
    }

    #[test]
    fn synchronisation() {
        let modules = emit_small();
        let t1 = &modules[0].text;
        let t2 = &modules[1].text;
        for t in [t1, t2] {
            assert!(t.contains("PERS tasks task_list{2} := [[\"T_ROB1\"],[\"T_ROB2\"]];"));
            // r1 alone, then r2 alone, then r1 (arc, moves): two waits, then one sync run.
            assert!(t.contains("WaitSyncTask \\InPos, sync1, task_list;"));
            assert!(t.contains("WaitSyncTask \\InPos, sync2, task_list;"));
            assert!(t.contains("SyncMoveOn sync3, task_list;"));
            assert!(t.contains("SyncMoveOff sync4;"));
            assert!(t.contains("VAR syncident sync4;"));
        }
        assert!(t1.contains("MoveL p5\\ID:=9, sp4, fine, tool12;"), "{t1}");
        assert!(t2.contains("MoveL p1\\ID:=9, sp2, fine, tool2;"), "{t2}");
        assert!(t2.contains("MoveAbsJ jt1\\ID:=11, sp3, z50, tool2;"), "{t2}");
        // Arc instructions only in the torch robot's task.
        assert!(t1.contains("SetGO goWeldJob, 215;") && !t2.contains("SetGO"));
    }

    #[test]
    fn planner_shape_is_one_sync_run() {
        // from_plan's weld waypoints: r1 L + s1 J + r2 J, every instruction.
        let mut program = small_program();
        program.instructions = (0..3)
            .map(|k| {
                let x = f64::from(k) * 0.01;
                Instruction::Move {
                    moves: vec![
                        mv(0, MoveKind::L, j(&[x, 0.2, 0.3, 0.0, -1.2, 0.0]), lin(8.0)),
                        mv(1, MoveKind::J, j(&[x, 0.0]), pct(3.0)),
                        mv(2, MoveKind::J, j(&[0.5, x, -0.2, 0.0, 0.3, 0.0]), pct(2.0)),
                    ],
                    blend: 0,
                }
            })
            .collect();
        let modules = emit(&program, &TestFk, &options()).unwrap();
        for module in &modules {
            check(&module.text).unwrap();
            assert_eq!(module.text.matches("SyncMoveOn").count(), 1);
            assert!(!module.text.contains("WaitSyncTask"));
        }
        assert!(modules[0].text.contains("MoveL p3\\ID:=3, sp1, fine, tool12;"));
        assert!(modules[1].text.contains("MoveAbsJ jt3\\ID:=3, sp1, fine, tool2;"));
        // r2 at 2 %: v_tcp 20 mm/s.
        assert!(modules[1].text.contains("CONST speeddata sp1 := [20,500,5000,1000];"));
    }

    #[test]
    fn single_robot_has_no_sync() {
        let mut program = small_program();
        program.groups.truncate(2);
        program.instructions.retain(|i| match i {
            Instruction::Move { moves, .. } => moves.iter().all(|m| m.group < 2),
            _ => true,
        });
        let modules = emit(&program, &TestFk, &options()).unwrap();
        assert_eq!(modules.len(), 1);
        let text = &modules[0].text;
        assert!(!text.contains("Sync") && !text.contains("task_list"), "{text}");
        check(text).unwrap();
    }

    #[test]
    fn feed_resolves_to_job() {
        let t1 = &emit_small()[0].text;
        // 150 ipm -> round(15) + 200 = 215.
        assert_eq!(t1.matches("SetGO goWeldJob, 215;").count(), 2);
        assert_eq!(resolve_job(1, WeldSetting::FeedIpm(154.9), Some(100)).unwrap(), 115);
        let err = emit(&small_program(), &TestFk, &RapidOptions::default()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "instruction 7: wire feed 150 ipm needs RapidOptions::job_offset to select a weld job"
        );
    }

    #[test]
    fn errors() {
        let mut program = small_program();
        program.instructions[1] = Instruction::Move {
            moves: vec![mv(
                1,
                MoveKind::J,
                Target::Pose {
                    translation_mm: [0.0; 3],
                    rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
                    config: None,
                },
                pct(10.0),
            )],
            blend: 0,
        };
        let err = emit(&program, &TestFk, &options()).unwrap_err();
        assert_eq!(
            err.to_string(),
            "instruction 1: group s1 has a Pose target; stations take joint targets"
        );

        let mut program = small_program();
        program.instructions[3] =
            Instruction::Move { moves: vec![mv(0, MoveKind::L, j(&[0.0; 5]), lin(8.0))], blend: 9 };
        let err = emit(&program, &TestFk, &options()).unwrap_err().to_string();
        assert_eq!(err, "instruction 3: blend 9 is out of range 0..=8");

        let mut program = small_program();
        program.instructions[3] =
            Instruction::Move { moves: vec![mv(0, MoveKind::L, j(&[0.0; 5]), lin(8.0))], blend: 0 };
        let err = emit(&program, &TestFk, &options()).unwrap_err().to_string();
        assert_eq!(err, "instruction 3: group r1 has 5 joint values, expected 6");

        let mut program = small_program();
        program.instructions[3] = Instruction::Move {
            moves: vec![mv(1, MoveKind::J, j(&[0.0, 0.0]), lin(8.0))],
            blend: 0,
        };
        let err = emit(&program, &TestFk, &options()).unwrap_err().to_string();
        assert!(err.starts_with("instruction 3: group s1 speed Linear"), "{err}");

        let mut program = small_program();
        program.groups[0].dof = 7;
        let err = emit(&program, &TestFk, &options()).unwrap_err().to_string();
        assert_eq!(err, "group r1 has 7 joints; a RAPID robot has 6");
    }

    #[test]
    fn names() {
        assert_eq!(module_name("small wall-1"), "small_wall_1");
        assert_eq!(module_name("3d part"), "P3d_part");
        assert_eq!(module_name(""), "WAAM");
        assert_eq!(module_name("main"), "main_MOD");
        assert_eq!(module_name("p12"), "p12_MOD");
        assert_eq!(module_name(&"x".repeat(40)).len(), 32);
        assert_eq!(num(-0.00001, 3), "0");
        assert_eq!(num(12.50, 3), "12.5");
    }
}
