//! FANUC teach-pendant (TP) emitter (REFERENCE.md §5): one ASCII `.LS` program generated from
//! the universal motion primitives of [`super::model`], plus [`check`], a structural checker
//! of `.LS` text.
//!
//! # Layout
//!
//! ```text
//! /PROG  NAME
//! /ATTR
//! OWNER        = MNEDITOR;
//! COMMENT        = "";
//! PROG_SIZE    = <bytes of /MN../END>;
//! CREATE        = DATE 23-09-07  TIME 14:54:00;
//! MODIFIED    = DATE 23-09-07  TIME 14:54:00;
//! FILE_NAME    = ;
//! VERSION        = 0;
//! LINE_COUNT    = <numbered /MN lines>;
//! MEMORY_SIZE    = <bytes of /MN../END>;
//! PROTECT        = READ_WRITE;
//! TCD:  STACK_SIZE    = 0, ... PAUSE_REQUEST    = 0;
//! DEFAULT_GROUP    = 1,1,1,*,*;
//! /MN
//!    1:  ! approach ;
//!    2:J P[1] 10% FINE    ;
//!    3:  Arc Start[215] ;
//!    4:L P[2] 8mm/sec CNT25    ;
//!    5:C P[3]    
//!     :  P[4] 8mm/sec FINE    ;
//!    6:  Arc End[215] ;
//! /POS
//! P[1]{
//!    GP1:
//!     UF : 0, UT : 12,
//!     J1=     0.000 deg,    J2=     0.000 deg,    J3=     0.000 deg,
//!     J4=     0.000 deg,    J5=   -90.000 deg,    J6=     0.000 deg
//!    GP2:
//!     UF : 0, UT : 12,
//!     J1=     0.000 deg,    J2=     0.000 deg
//! };
//! /END
//! ```
//!
//! The wide gaps in `/ATTR` and `/POS` are tabs, as the controller writes them. `GPn` is
//! group `n - 1` of [`Program::groups`]; `DEFAULT_GROUP` has a `1` for each program
//! group, padded with `*` to five entries. Positions are numbered `P[1]`.. in order of use
//! (a circular line's via point before its end point); values have 3 decimals.
//!
//! # Judgement calls
//!
//! - **Name**: the program name upper-cased, every character other than a letter, digit or `_`
//!   replaced by `_`, prefixed with `P` when it does not start with a letter (`WAAM` when
//!   empty), cut to 36 characters.
//! - **Attributes**: the pipeline never reads the clock: `CREATE` and `MODIFIED` come from
//!   [`FanucOptions::timestamp`] (`YYYY-MM-DD hh:mm:ss`, `T` also accepted; without it
//!   `DATE 00-01-01  TIME 00:00:00`). `PROG_SIZE` and `MEMORY_SIZE` are informative (the
//!   controller recomputes them on load): both are the byte length of the text from `/MN` to
//!   `/END`. No `/APPL` section: ArcTool uses its default weld equipment.
//! - **Lines**: one TP line has one motion type and one speed, so the line takes the master's
//!   (the first move's) type and speed; the other groups arrive with it. A robot that moves `J`
//!   beside a master moving `L` (the planner's monitoring robot) or the other way round is
//!   written with the master's type: same end points, another path in between (a small
//!   difference for the short steps of a weld path). A circular move needs a circular master,
//!   and every robot that moves in a circular line needs its own via (errors otherwise); a
//!   station's own type is not written (its axes are joint-interpolated).
//! - **Speeds**: joint percent → `n%` rounded to a whole percent in 1..=100; linear → whole
//!   `mm/sec`, rounded to the nearest and at least 1 (TP takes integers); a `J` line may carry
//!   a linear speed (`J P[1] 50mm/sec`), an `L` or `C` line cannot carry a percentage (error).
//!   Stations must have joint-percent speeds.
//! - **Blending**: 0 → `FINE`, n → `CNT<round(n × 100 / 8)>` (1 → `CNT13`, 8 → `CNT100`).
//! - **Positions**: every group of the program appears in every `P[]`. A group that does not
//!   move repeats its last target; before its first target it takes the first target it ever
//!   gets (it moves there with the first line); a group that never gets a target is an error.
//!   In a circular line's via point, a group without its own via (a station, or a group that
//!   holds) takes the joint-space midpoint of its start and end. Joint targets use the joint
//!   representation (`J1= .. deg`; values as given, so the cell kinematics must use the
//!   controller's joint convention, e.g. FANUC's J2/J3 coupling). Pose targets use
//!   `CONFIG : 'N U T, 0, 0, 0'` (fixed: prefer joint targets where the configuration
//!   matters) and `W, P, R` fixed XYZ angles, `R = Rz(r) Ry(p) Rx(w)`, in `UF : 0` (world: the
//!   robot's base frame when its world frame is not moved).
//! - **Tools**: robots write `UT : <tool number>` (a robot without one is an error; the number
//!   is written as given, most controllers take 1..10); stations write the first robot's tool
//!   number, as the pendant records the active tool in every group (1 without a robot).
//! - **Arc** (ArcTool): arc on → `Arc Start[job]`; arc set → another `Arc Start[job]`, which
//!   ArcTool takes as a schedule change while the arc burns; arc off → `Arc End[job]` with the
//!   job of the running weld (an arc off with no arc on is an error). A wire-feed setting
//!   resolves to job `round(ipm / 10) + FanucOptions::job_offset`.
//! - **Comments**: `  ! text ;`, word-wrapped into lines of at most 30 characters (a TP remark
//!   holds 32 with the leading space); `;` becomes `,`, control and non-ASCII characters become spaces
//!   and `?`.
//! - **Errors** name the instruction by its index in [`Program::instructions`] (from 0, as
//!   the INFORM emitter does).

use std::fmt::Write as _;

use waam_schemas::weld_job::WeldJob;

use super::model::{
    Group, GroupKind, GroupMove, Instruction, MoveKind, Program, Speed, Target, WeldSetting,
};

/// Options of [`emit`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FanucOptions {
    /// The material's weld-job offset: a [`WeldSetting::FeedIpm`] of `f` inches per minute
    /// selects job `round(f / 10) + job_offset`. Without it a wire-feed setting is an error.
    pub job_offset: Option<u32>,
    /// `CREATE`/`MODIFIED` time stamp, `YYYY-MM-DD hh:mm:ss` (or with `T`); `None` writes
    /// `DATE 00-01-01  TIME 00:00:00`.
    pub timestamp: Option<String>,
    /// `COMMENT` attribute: printable ASCII without `"`, cut to 16 characters.
    pub comment: String,
}

/// Why a program cannot be written as a TP program. Instructions are named by their index in
/// [`Program::instructions`] (from 0).
#[derive(Debug, thiserror::Error)]
pub enum FanucError {
    /// An instruction TP has no plain form for here.
    #[error("instruction {instruction}: {message}")]
    Unsupported { instruction: usize, message: String },
    /// More groups than `DEFAULT_GROUP` holds.
    #[error("the program has {count} groups; a TP program has at most 5")]
    TooManyGroups { count: usize },
    /// A robot without a tool number.
    #[error("group {group} has no tool number; TP positions need UT")]
    NoTool { group: String },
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
    /// A speed out of range or of the wrong kind.
    #[error("instruction {instruction}: group {group} speed {speed}: {problem}")]
    Speed { instruction: usize, group: String, speed: String, problem: &'static str },
    /// A linear or circular line with a percentage speed.
    #[error(
        "instruction {instruction}: a TP {kind} line needs a mm/s speed, but its master {group} has {percent} %"
    )]
    LinearPercent { instruction: usize, kind: &'static str, group: String, percent: f64 },
    /// A group whose motion type the line cannot express.
    #[error(
        "instruction {instruction}: group {group} moves {kind} but the master {master} moves {master_kind}; a TP line has one motion type"
    )]
    MixedKinds {
        instruction: usize,
        group: String,
        kind: &'static str,
        master: String,
        master_kind: &'static str,
    },
    /// A blending level above 8.
    #[error("instruction {instruction}: blend {blend} is out of range 0..=8")]
    Blend { instruction: usize, blend: u8 },
    /// A wire-feed setting without a job offset.
    #[error(
        "instruction {instruction}: wire feed {ipm} ipm needs FanucOptions::job_offset to select a weld job"
    )]
    NoJobOffset { instruction: usize, ipm: f64 },
    /// A wire-feed setting that gives no valid job number.
    #[error(
        "instruction {instruction}: wire feed {ipm} ipm gives no valid weld job (offset {offset})"
    )]
    Feed { instruction: usize, ipm: f64, offset: u32 },
    /// An arc off with no arc burning.
    #[error("instruction {instruction}: arc off without a preceding arc on; Arc End needs its job")]
    ArcEndWithoutStart { instruction: usize },
    /// A group must hold its position but the program never gives it one.
    #[error(
        "instruction {instruction}: group {group} must appear in the position, but the program never gives it a target"
    )]
    NoTarget { instruction: usize, group: String },
    /// A malformed time stamp option.
    #[error("time stamp {value:?}: expected YYYY-MM-DD hh:mm:ss")]
    Timestamp { value: String },
}

/// Entries of `DEFAULT_GROUP`.
const MAX_GROUPS: usize = 5;
/// Longest TP program name.
const MAX_NAME: usize = 36;
/// Longest comment chunk (after `! `).
const COMMENT_CHUNK: usize = 30;
/// Longest `COMMENT` attribute.
const MAX_ATTR_COMMENT: usize = 16;

/// Writes `program` as one TP `.LS` program (see the module documentation for the layout).
pub fn emit(program: &Program, options: &FanucOptions) -> Result<String, FanucError> {
    // TP coordinated motion needs the multi-group option: speeds are written base-frame.
    let program = &program.uncoordinated();
    let groups = &program.groups;
    if groups.len() > MAX_GROUPS {
        return Err(FanucError::TooManyGroups { count: groups.len() });
    }
    validate(program)?;
    let stamp = timestamp(options.timestamp.as_deref())?;

    let mut first: Vec<Option<Target>> = vec![None; groups.len()];
    for instruction in &program.instructions {
        if let Instruction::Move { moves, .. } = instruction {
            for m in moves {
                if first[m.group].is_none() {
                    first[m.group] = Some(m.target.clone());
                }
            }
        }
    }
    let station_tool =
        groups.iter().find(|g| g.kind == GroupKind::Robot).and_then(|g| g.tool_number).unwrap_or(1);
    let tools: Vec<u8> = groups
        .iter()
        .map(|g| match g.kind {
            GroupKind::Robot => g.tool_number.unwrap_or(0),
            GroupKind::Station => station_tool,
        })
        .collect();

    let mut mn: Vec<String> = Vec::new();
    let mut pos = String::new();
    let mut points = 0usize;
    let mut current: Vec<Option<Target>> = vec![None; groups.len()];
    let mut arc_job: Option<u32> = None;
    for (i, instruction) in program.instructions.iter().enumerate() {
        let n = i;
        match instruction {
            Instruction::Comment(text) => {
                for chunk in wrap(&comment_text(text), COMMENT_CHUNK) {
                    mn.push(format!("  ! {chunk} ;"));
                }
            }
            Instruction::ArcOn(setting) | Instruction::ArcSet(setting) => {
                let job = resolve_job(n, *setting, options.job_offset)?;
                arc_job = Some(job);
                mn.push(format!("  Arc Start[{job}] ;"));
            }
            Instruction::ArcOff => {
                let job =
                    arc_job.take().ok_or(FanucError::ArcEndWithoutStart { instruction: n })?;
                mn.push(format!("  Arc End[{job}] ;"));
            }
            Instruction::Wait { seconds } => mn.push(format!("  WAIT {seconds:.2}(sec) ;")),
            Instruction::SetOutput { output, on } => {
                mn.push(format!("  DO[{output}]={} ;", if *on { "ON" } else { "OFF" }))
            }
            Instruction::Pulse { output, seconds } => {
                mn.push(format!("  DO[{output}]=PULSE,{seconds:.1}sec ;"))
            }
            Instruction::StartTask { task, program } => {
                return Err(FanucError::Unsupported {
                    instruction: n,
                    message: format!(
                        "job {} on parallel task {task}: TP's RUN starts a program without a way to wait for its end; this writer does not generate it",
                        program.name
                    ),
                });
            }
            Instruction::WaitTask { task } => {
                return Err(FanucError::Unsupported {
                    instruction: n,
                    message: format!(
                        "the wait for parallel task {task}: TP has no such instruction"
                    ),
                });
            }
            Instruction::WaitInput { input, on, timeout_s } => {
                if timeout_s.is_some() {
                    return Err(FanucError::Unsupported {
                        instruction: n,
                        message: format!(
                            "WAIT DI[{input}] with a time limit needs a TIMEOUT label and $WAITTMOUT; write it without one"
                        ),
                    });
                }
                mn.push(format!("  WAIT DI[{input}]={} ;", if *on { "ON" } else { "OFF" }));
            }
            Instruction::Move { moves, blend } => {
                let master = &moves[0];
                let speed = speed_text(n, &groups[master.group], master)?;
                let zone = if *blend == 0 {
                    "FINE".to_string()
                } else {
                    format!("CNT{}", (f64::from(*blend) * 100.0 / 8.0).round())
                };
                let mut ends = Vec::with_capacity(groups.len());
                for g in 0..groups.len() {
                    let end =
                        match moves.iter().find(|m| m.group == g) {
                            Some(m) => m.target.clone(),
                            None => current[g].clone().or_else(|| first[g].clone()).ok_or_else(
                                || FanucError::NoTarget {
                                    instruction: n,
                                    group: groups[g].name.clone(),
                                },
                            )?,
                        };
                    ends.push(end);
                }
                if let MoveKind::C { .. } = master.kind {
                    let vias: Vec<Target> = ends
                        .iter()
                        .enumerate()
                        .map(|(g, end)| match moves.iter().find(|m| m.group == g) {
                            Some(GroupMove { kind: MoveKind::C { via }, .. }) => via.clone(),
                            _ => midpoint(current[g].as_ref().unwrap_or(end), end),
                        })
                        .collect();
                    points += 1;
                    let via_point = points;
                    position(&mut pos, via_point, &tools, &vias);
                    points += 1;
                    position(&mut pos, points, &tools, &ends);
                    mn.push(format!(
                        "C P[{via_point}]    \n    :  P[{points}] {speed} {zone}    ;"
                    ));
                } else {
                    points += 1;
                    position(&mut pos, points, &tools, &ends);
                    let letter = if master.kind == MoveKind::J { "J" } else { "L" };
                    mn.push(format!("{letter} P[{points}] {speed} {zone}    ;"));
                }
                for m in moves {
                    current[m.group] = Some(m.target.clone());
                }
            }
        }
    }

    let mut body = String::from("/MN\n");
    for (k, line) in mn.iter().enumerate() {
        let _ = writeln!(body, "{:>4}:{line}", k + 1);
    }
    body.push_str("/POS\n");
    body.push_str(&pos);
    body.push_str("/END\n");

    let default_group: Vec<&str> =
        (0..MAX_GROUPS).map(|g| if g < groups.len() { "1" } else { "*" }).collect();
    let comment: String = options
        .comment
        .chars()
        .filter(|c| (c.is_ascii_graphic() || *c == ' ') && *c != '"')
        .take(MAX_ATTR_COMMENT)
        .collect();
    let size = body.len();
    let mut out = String::new();
    let _ = writeln!(out, "/PROG  {}", program_name(&program.name));
    out.push_str("/ATTR\n");
    out.push_str("OWNER\t\t= MNEDITOR;\n");
    let _ = writeln!(out, "COMMENT\t\t= \"{comment}\";");
    let _ = writeln!(out, "PROG_SIZE\t= {size};");
    let _ = writeln!(out, "CREATE\t\t= {stamp};");
    let _ = writeln!(out, "MODIFIED\t= {stamp};");
    out.push_str("FILE_NAME\t= ;\n");
    out.push_str("VERSION\t\t= 0;\n");
    let _ = writeln!(out, "LINE_COUNT\t= {};", mn.len());
    let _ = writeln!(out, "MEMORY_SIZE\t= {size};");
    out.push_str("PROTECT\t\t= READ_WRITE;\n");
    out.push_str("TCD:  STACK_SIZE\t= 0,\n");
    out.push_str("      TASK_PRIORITY\t= 50,\n");
    out.push_str("      TIME_SLICE\t= 0,\n");
    out.push_str("      BUSY_LAMP_OFF\t= 0,\n");
    out.push_str("      ABORT_REQUEST\t= 0,\n");
    out.push_str("      PAUSE_REQUEST\t= 0;\n");
    let _ = writeln!(out, "DEFAULT_GROUP\t= {};", default_group.join(","));
    out.push_str(&body);
    Ok(out)
}

/// The TP program name for a program name (see the module documentation).
pub fn program_name(name: &str) -> String {
    let mut out: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '_' { c.to_ascii_uppercase() } else { '_' })
        .collect();
    if out.is_empty() {
        out = "WAAM".to_string();
    } else if !out.starts_with(|c: char| c.is_ascii_alphabetic()) {
        out.insert(0, 'P');
    }
    out.truncate(MAX_NAME);
    out
}

/// Checks every instruction before anything is written, so errors come in program order.
fn validate(program: &Program) -> Result<(), FanucError> {
    let groups = &program.groups;
    let mut any_move = false;
    for (i, instruction) in program.instructions.iter().enumerate() {
        let n = i;
        let Instruction::Move { moves, blend } = instruction else { continue };
        any_move = true;
        let Some(master) = moves.first() else {
            return Err(FanucError::EmptyMove { instruction: n });
        };
        if *blend > 8 {
            return Err(FanucError::Blend { instruction: n, blend: *blend });
        }
        for (k, m) in moves.iter().enumerate() {
            let group = groups.get(m.group).ok_or(FanucError::UnknownGroup {
                instruction: n,
                index: m.group,
                count: groups.len(),
            })?;
            if moves[..k].iter().any(|other| other.group == m.group) {
                return Err(FanucError::RepeatedGroup {
                    instruction: n,
                    group: group.name.clone(),
                });
            }
            check_target(n, group, &m.target)?;
            if let MoveKind::C { via } = &m.kind {
                check_target(n, group, via)?;
            }
            check_speed(n, group, m.speed)?;
        }
        let master_kind = kind_name(&master.kind);
        for m in &moves[1..] {
            let group = &groups[m.group];
            let kind = kind_name(&m.kind);
            // A circular move needs a circular line; a robot in a circular line needs its own
            // via. Joint and linear moves beside a master of the other type take its type.
            let mismatch = (kind == "C" && master_kind != "C")
                || (group.kind == GroupKind::Robot && master_kind == "C" && kind != "C");
            if mismatch {
                return Err(FanucError::MixedKinds {
                    instruction: n,
                    group: group.name.clone(),
                    kind,
                    master: groups[master.group].name.clone(),
                    master_kind,
                });
            }
        }
    }
    if any_move {
        for group in groups {
            if group.kind == GroupKind::Robot && group.tool_number.is_none() {
                return Err(FanucError::NoTool { group: group.name.clone() });
            }
        }
    }
    Ok(())
}

fn kind_name(kind: &MoveKind) -> &'static str {
    match kind {
        MoveKind::J => "J",
        MoveKind::L => "L",
        MoveKind::C { .. } => "C",
    }
}

fn check_target(n: usize, group: &Group, target: &Target) -> Result<(), FanucError> {
    match target {
        Target::Joints(q) => {
            if q.len() != group.dof {
                return Err(FanucError::JointCount {
                    instruction: n,
                    group: group.name.clone(),
                    expected: group.dof,
                    got: q.len(),
                });
            }
            if !q.iter().all(|v| v.is_finite()) {
                return Err(FanucError::NonFinite { instruction: n, group: group.name.clone() });
            }
        }
        Target::Pose { translation_mm, rotation_wxyz, .. } => {
            if group.kind == GroupKind::Station {
                return Err(FanucError::StationPose { instruction: n, group: group.name.clone() });
            }
            if !translation_mm.iter().chain(rotation_wxyz).all(|v| v.is_finite()) {
                return Err(FanucError::NonFinite { instruction: n, group: group.name.clone() });
            }
            if rotation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt() < 1e-9 {
                return Err(FanucError::BadRotation { instruction: n, group: group.name.clone() });
            }
        }
    }
    Ok(())
}

fn check_speed(n: usize, group: &Group, speed: Speed) -> Result<(), FanucError> {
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
        Some(problem) => Err(FanucError::Speed {
            instruction: n,
            group: group.name.clone(),
            speed: format!("{speed:?}"),
            problem,
        }),
        None => Ok(()),
    }
}

/// The speed of a line from its master move.
fn speed_text(n: usize, group: &Group, master: &GroupMove) -> Result<String, FanucError> {
    match (master.speed, &master.kind) {
        (Speed::Joint { percent }, MoveKind::J) => {
            Ok(format!("{}%", percent.round().clamp(1.0, 100.0)))
        }
        (Speed::Joint { percent }, kind) => Err(FanucError::LinearPercent {
            instruction: n,
            kind: kind_name(kind),
            group: group.name.clone(),
            percent,
        }),
        (Speed::Linear { mm_per_s } | Speed::Relative { mm_per_s, .. }, _) => {
            Ok(format!("{}mm/sec", mm_per_s.round().max(1.0)))
        }
    }
}

/// The weld job of an arc setting.
fn resolve_job(n: usize, setting: WeldSetting, offset: Option<u32>) -> Result<u32, FanucError> {
    match setting {
        WeldSetting::Job(job) => Ok(job),
        WeldSetting::FeedIpm(ipm) => {
            let offset = offset.ok_or(FanucError::NoJobOffset { instruction: n, ipm })?;
            WeldJob::for_feed(offset, ipm).map(|j| j.0).ok_or(FanucError::Feed {
                instruction: n,
                ipm,
                offset,
            })
        }
    }
}

/// `DATE yy-mm-dd  TIME hh:mm:ss` from `YYYY-MM-DD hh:mm:ss`.
fn timestamp(value: Option<&str>) -> Result<String, FanucError> {
    let Some(value) = value else {
        return Ok("DATE 00-01-01  TIME 00:00:00".to_string());
    };
    let bad = || FanucError::Timestamp { value: value.to_string() };
    let b = value.as_bytes();
    let shape_ok = b.len() == 19
        && b.iter().enumerate().all(|(i, c)| match i {
            4 | 7 => *c == b'-',
            10 => *c == b' ' || *c == b'T',
            13 | 16 => *c == b':',
            _ => c.is_ascii_digit(),
        });
    if !shape_ok {
        return Err(bad());
    }
    let field = |range: std::ops::Range<usize>| value[range].parse::<u32>().map_err(|_| bad());
    let (month, day, hour, minute, second) =
        (field(5..7)?, field(8..10)?, field(11..13)?, field(14..16)?, field(17..19)?);
    if !(1..=12).contains(&month)
        || !(1..=31).contains(&day)
        || hour > 23
        || minute > 59
        || second > 59
    {
        return Err(bad());
    }
    Ok(format!(
        "DATE {}-{}-{}  TIME {}:{}:{}",
        &value[2..4],
        &value[5..7],
        &value[8..10],
        &value[11..13],
        &value[14..16],
        &value[17..19]
    ))
}

/// A group's via position when it has no via of its own: the joint-space midpoint.
fn midpoint(start: &Target, end: &Target) -> Target {
    match (start, end) {
        (Target::Joints(a), Target::Joints(b)) if a.len() == b.len() => {
            Target::Joints(a.iter().zip(b).map(|(x, y)| 0.5 * (x + y)).collect())
        }
        _ => end.clone(),
    }
}

/// `x` with 3 decimals, never `-0.000`.
fn f3(x: f64) -> String {
    let s = format!("{x:.3}");
    if s == "-0.000" { "0.000".to_string() } else { s }
}

/// Appends the `P[k]` block of all groups.
fn position(out: &mut String, k: usize, tools: &[u8], targets: &[Target]) {
    let _ = writeln!(out, "P[{k}]{{");
    for (g, target) in targets.iter().enumerate() {
        let _ = writeln!(out, "   GP{}:", g + 1);
        let _ = write!(out, "\tUF : 0, UT : {},", tools[g]);
        match target {
            Target::Joints(q) => {
                out.push('\n');
                let items: Vec<String> = q
                    .iter()
                    .enumerate()
                    .map(|(j, v)| format!("J{}={:>10} deg", j + 1, f3(v.to_degrees())))
                    .collect();
                let rows: Vec<String> = items.chunks(3).map(|row| row.join(",\t")).collect();
                let _ = writeln!(out, "\t{}", rows.join(",\n\t"));
            }
            Target::Pose { translation_mm: t, rotation_wxyz: r, .. } => {
                let [w, p, rr] = wpr_deg(r);
                let _ = writeln!(out, "\t\tCONFIG : 'N U T, 0, 0, 0',");
                let _ = writeln!(
                    out,
                    "\tX ={:>10}  mm,\tY ={:>10}  mm,\tZ ={:>10}  mm,",
                    f3(t[0]),
                    f3(t[1]),
                    f3(t[2])
                );
                let _ = writeln!(
                    out,
                    "\tW ={:>10} deg,\tP ={:>10} deg,\tR ={:>10} deg",
                    f3(w),
                    f3(p),
                    f3(rr)
                );
            }
        }
    }
    out.push_str("};\n");
}

/// FANUC W, P, R (deg) of a quaternion (w, x, y, z): `R = Rz(r) Ry(p) Rx(w)`.
fn wpr_deg(q: &[f64; 4]) -> [f64; 3] {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [qw, qx, qy, qz] = q.map(|v| v / norm);
    let m00 = 1.0 - 2.0 * (qy * qy + qz * qz);
    let m01 = 2.0 * (qx * qy - qw * qz);
    let m10 = 2.0 * (qx * qy + qw * qz);
    let m11 = 1.0 - 2.0 * (qx * qx + qz * qz);
    let m20 = 2.0 * (qx * qz - qw * qy);
    let m21 = 2.0 * (qy * qz + qw * qx);
    let m22 = 1.0 - 2.0 * (qx * qx + qy * qy);
    let cos_p = m00.hypot(m10);
    let p = (-m20).atan2(cos_p);
    let (w, r) =
        if cos_p > 1e-9 { (m21.atan2(m22), m10.atan2(m00)) } else { (0.0, (-m01).atan2(m11)) };
    [w.to_degrees(), p.to_degrees(), r.to_degrees()]
}

/// Words greedily packed into lines of at most `width` characters (longer words are cut);
/// always at least one line.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        let chars: Vec<char> = word.chars().collect();
        for piece in chars.chunks(width) {
            let piece: String = piece.iter().collect();
            if !line.is_empty() && line.len() + 1 + piece.len() > width {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.push_str(&piece);
        }
    }
    if !line.is_empty() || lines.is_empty() {
        lines.push(line);
    }
    lines
}

/// Comment text: printable ASCII, no `;`.
fn comment_text(text: &str) -> String {
    text.chars()
        .map(|c| match c {
            ';' => ',',
            c if c.is_ascii_control() => ' ',
            c if c.is_ascii() => c,
            c if c.is_control() => ' ',
            _ => '?',
        })
        .collect()
}

/// Checks the structure of one `.LS` text: `/PROG`, `/ATTR`, `/MN`, `/POS`, `/END` present
/// once each and in this order (other sections, like `/APPL`, only between `/ATTR` and `/MN`),
/// a valid program name, `/MN` lines numbered 1..n consecutively (a line that does not end
/// with `;` continues on `:` lines), `LINE_COUNT` = n, every `P[k]` used in `/MN` defined in
/// `/POS` and every one defined there used, no `P[k]` defined twice, and every position
/// holding exactly the groups that `DEFAULT_GROUP` enables. The message names the problem.
pub fn check(text: &str) -> Result<(), String> {
    const REQUIRED: [&str; 5] = ["/PROG", "/ATTR", "/MN", "/POS", "/END"];
    let lines: Vec<&str> = text.lines().collect();
    let mut sections: Vec<(&str, usize)> = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        if line.starts_with('/') {
            sections.push((line.split_whitespace().next().unwrap_or(""), i));
        }
    }
    let mut next = 0;
    for &(tag, i) in &sections {
        if next < REQUIRED.len() && tag == REQUIRED[next] {
            next += 1;
        } else if REQUIRED.contains(&tag) {
            return Err(format!("line {}: {tag} out of order or repeated", i + 1));
        } else if next != 2 {
            return Err(format!("line {}: section {tag} outside /ATTR../MN", i + 1));
        }
    }
    if next < REQUIRED.len() {
        return Err(format!("section {} missing", REQUIRED[next]));
    }
    let start = |tag: &str| sections.iter().find(|(t, _)| *t == tag).map_or(0, |&(_, i)| i);
    let (prog, attr, mn, pos, end) =
        (start("/PROG"), start("/ATTR"), start("/MN"), start("/POS"), start("/END"));
    if lines[..prog].iter().any(|l| !l.trim().is_empty()) {
        return Err("text before /PROG".to_string());
    }
    if lines[end + 1..].iter().any(|l| !l.trim().is_empty()) {
        return Err("text after /END".to_string());
    }
    let name = lines[prog].split_whitespace().nth(1).unwrap_or("");
    if !(name.starts_with(|c: char| c.is_ascii_uppercase())
        && name.len() <= MAX_NAME
        && name.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_'))
    {
        return Err(format!("/PROG name {name:?} is not a TP name"));
    }

    let attr_end = sections.iter().find(|(_, i)| *i > attr).map_or(mn, |&(_, i)| i);
    let attribute = |key: &str| {
        lines[attr + 1..attr_end].iter().find_map(|l| {
            let (k, v) = l.split_once('=')?;
            (k.trim() == key).then(|| v.trim().trim_end_matches(';').trim().to_string())
        })
    };
    let line_count: usize = attribute("LINE_COUNT")
        .ok_or("/ATTR has no LINE_COUNT")?
        .parse()
        .map_err(|_| "LINE_COUNT is not a number".to_string())?;
    let enabled: Option<Vec<usize>> = attribute("DEFAULT_GROUP").map(|v| {
        v.split(',').enumerate().filter(|(_, f)| f.trim() == "1").map(|(g, _)| g + 1).collect()
    });

    let mut numbered = 0usize;
    let mut open = false;
    let mut used: Vec<(usize, usize)> = Vec::new();
    for (i, line) in lines.iter().enumerate().take(pos).skip(mn + 1) {
        let line_no = i + 1;
        let trimmed = line.trim_start();
        if trimmed.trim().is_empty() {
            continue;
        }
        let digits: String = trimmed.chars().take_while(char::is_ascii_digit).collect();
        let content = if !digits.is_empty() && trimmed[digits.len()..].starts_with(':') {
            if open {
                return Err(format!("line {line_no}: /MN line {numbered} has no closing ';'"));
            }
            numbered += 1;
            if digits.parse::<usize>().ok() != Some(numbered) {
                return Err(format!(
                    "line {line_no}: /MN line numbered {digits}, expected {numbered}"
                ));
            }
            &trimmed[digits.len() + 1..]
        } else if let Some(rest) = trimmed.strip_prefix(':') {
            if !open {
                return Err(format!("line {line_no}: continuation ':' line without an open line"));
            }
            rest
        } else {
            return Err(format!("line {line_no}: unnumbered line in /MN"));
        };
        open = !content.trim_end().ends_with(';');
        let statement = content.trim_start();
        if statement.starts_with('!') || statement.starts_with("//") {
            continue;
        }
        for k in position_refs(content) {
            used.push((k, line_no));
        }
    }
    if open {
        return Err(format!("/MN line {numbered} has no closing ';'"));
    }
    if line_count != numbered {
        return Err(format!("LINE_COUNT is {line_count} but /MN has {numbered} numbered lines"));
    }

    let mut defined: Vec<(usize, usize)> = Vec::new();
    let mut block: Option<(usize, Vec<usize>)> = None;
    for (i, line) in lines.iter().enumerate().take(end).skip(pos + 1) {
        let line_no = i + 1;
        let trimmed = line.trim();
        if let Some(rest) = trimmed.strip_prefix("P[") {
            if block.is_some() {
                return Err(format!("line {line_no}: position starts before the last one ended"));
            }
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            let k: usize =
                digits.parse().map_err(|_| format!("line {line_no}: bad position {trimmed:?}"))?;
            if !trimmed.ends_with('{') {
                return Err(format!("line {line_no}: P[{k}] does not open with '{{'"));
            }
            if let Some(&(_, first)) = defined.iter().find(|(d, _)| *d == k) {
                return Err(format!(
                    "line {line_no}: P[{k}] defined twice (first on line {first})"
                ));
            }
            defined.push((k, line_no));
            block = Some((k, Vec::new()));
        } else if let Some(gp) = trimmed.strip_prefix("GP").and_then(|r| r.strip_suffix(':')) {
            let Some((_, gps)) = block.as_mut() else {
                return Err(format!("line {line_no}: group data outside a position"));
            };
            gps.push(gp.parse().map_err(|_| format!("line {line_no}: bad group {trimmed:?}"))?);
        } else if trimmed == "};" {
            let Some((k, gps)) = block.take() else {
                return Err(format!("line {line_no}: '}};' outside a position"));
            };
            if let Some(enabled) = &enabled
                && gps != *enabled
            {
                return Err(format!(
                    "P[{k}] holds groups {gps:?} but DEFAULT_GROUP enables {enabled:?}"
                ));
            }
        }
    }
    if let Some((k, _)) = block {
        return Err(format!("P[{k}] is not closed with '}};'"));
    }
    for &(k, line_no) in &used {
        if !defined.iter().any(|(d, _)| *d == k) {
            return Err(format!("line {line_no}: P[{k}] is used in /MN but not defined in /POS"));
        }
    }
    for &(k, line_no) in &defined {
        if !used.iter().any(|(u, _)| *u == k) {
            return Err(format!("line {line_no}: P[{k}] is defined in /POS but never used in /MN"));
        }
    }
    Ok(())
}

/// The `k` of every `P[k]` / `P[k:comment]` in a statement (not `PR[k]`).
fn position_refs(content: &str) -> Vec<usize> {
    let mut refs = Vec::new();
    let bytes = content.as_bytes();
    for (i, _) in content.match_indices("P[") {
        if i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_') {
            continue;
        }
        let digits: String = content[i + 2..].chars().take_while(char::is_ascii_digit).collect();
        if let Ok(k) = digits.parse() {
            refs.push(k);
        }
    }
    refs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::program::test_support::{groups, j, lin, mv, pct};

    /// moveJ, moveLs with the station, a moveC, arc on/set/off, comments, both robots.
    fn small_program() -> Program {
        let r1_home = [0.0, 0.0, 0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0];
        let r2_home = [0.5, 0.1, -0.2, 0.0, 0.3, 0.0];
        Program {
            name: "small wall-1".into(),
            groups: groups(),
            instructions: vec![
                Instruction::Comment("approach the part; then weld one layer".into()),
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
                                translation_mm: [1200.0, -35.5, 410.25],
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
                    blend: 1,
                },
                Instruction::Comment("done".into()),
            ],
        }
    }

    fn options() -> FanucOptions {
        FanucOptions {
            job_offset: Some(200),
            timestamp: Some("2023-09-07 14:54:00".into()),
            comment: "WAAM test".into(),
        }
    }

    fn emit_small() -> String {
        emit(&small_program(), &options()).unwrap()
    }

    #[test]
    fn snapshot() {
        let text = emit_small();
        insta::with_settings!({prepend_module_to_snapshot => false}, {
            insta::assert_snapshot!("fanuc_small", text);
        });
    }

    #[test]
    fn deterministic() {
        assert_eq!(emit_small(), emit_small());
    }

    #[test]
    fn layout() {
        let text = emit_small();
        assert!(text.starts_with("/PROG  SMALL_WALL_1\n/ATTR\n"), "{text}");
        assert!(text.contains("CREATE\t\t= DATE 23-09-07  TIME 14:54:00;"));
        assert!(text.contains("DEFAULT_GROUP\t= 1,1,1,*,*;"));
        assert!(text.contains("LINE_COUNT\t= 13;"), "{text}");
        assert!(
            text.contains("   1:  ! approach the part, then weld ;\n   2:  ! one layer ;"),
            "{text}"
        );
        assert!(text.contains("   3:J P[1] 10% FINE    ;"), "{text}");
        assert!(text.contains("   5:L P[3] 50mm/sec FINE    ;"), "{text}");
        assert!(text.contains("   7:L P[4] 8mm/sec CNT25    ;"), "{text}");
        assert!(text.contains("   8:C P[5]    \n    :  P[6] 8mm/sec FINE    ;"), "{text}");
        assert!(text.contains("  12:J P[8] 25% CNT13    ;"), "{text}");
        assert!(text.ends_with("};\n/END\n"));
        let body = &text[text.find("/MN").unwrap()..];
        assert!(text.contains(&format!("PROG_SIZE\t= {};", body.len())));
    }

    #[test]
    fn checker_accepts_generated_text() {
        check(&emit_small()).unwrap();
    }

    #[test]
    fn checker_rejects_broken_copies() {
        let text = emit_small();
        let err = check(&text.replace("LINE_COUNT\t= 13;", "LINE_COUNT\t= 12;")).unwrap_err();
        assert_eq!(err, "LINE_COUNT is 12 but /MN has 13 numbered lines");

        let start = text.find("P[6]{").unwrap();
        let end = start + text[start..].find("};\n").unwrap() + 3;
        let broken = format!("{}{}", &text[..start], &text[end..]);
        let err = check(&broken).unwrap_err();
        assert!(err.contains("P[6] is used in /MN but not defined in /POS"), "{err}");

        let err = check(&text.replace("   4:", "   5:")).unwrap_err();
        assert!(err.contains("numbered 5, expected 4"), "{err}");

        let err = check(&text.replace("/POS\n", "")).unwrap_err();
        assert!(err.contains("/POS missing") || err.contains("out of order"), "{err}");

        let err = check(&text.replace("   3:J P[1] 10% FINE    ;", "   3:  ! gone ;")).unwrap_err();
        assert!(err.contains("P[1] is defined in /POS but never used in /MN"), "{err}");

        let err = check(&text.replacen("   GP3:", "   GP4:", 1)).unwrap_err();
        assert!(err.contains("DEFAULT_GROUP enables [1, 2, 3]"), "{err}");
    }

    #[test]
    fn joint_degrees_and_held_groups() {
        let text = emit_small();
        // P[1]: r1 home (joint 5 = -pi/2), station at 0, r2 at its first target (0.5 rad).
        let p1 = &text[text.find("P[1]{").unwrap()..text.find("P[2]{").unwrap()];
        assert!(p1.contains("J4=     0.000 deg,\tJ5=   -90.000 deg,\tJ6=     0.000 deg"), "{p1}");
        assert!(p1.contains("   GP3:\n\tUF : 0, UT : 2,\n\tJ1=    28.648 deg,"), "{p1}");
        // Stations carry the first robot's tool.
        assert!(
            p1.contains("   GP2:\n\tUF : 0, UT : 12,\n\tJ1=     0.000 deg,\tJ2=     0.000 deg\n")
        );
        // Via of the circle: the station midway between (-0.5, 0.25) and (-0.5, 0.5) rad.
        let p5 = &text[text.find("P[5]{").unwrap()..text.find("P[6]{").unwrap()];
        assert!(p5.contains("J1=   -28.648 deg,\tJ2=    21.486 deg"), "{p5}");
    }

    #[test]
    fn pose_and_wpr() {
        let text = emit_small();
        let p7 = &text[text.find("P[7]{").unwrap()..text.find("P[8]{").unwrap()];
        assert!(p7.contains("UF : 0, UT : 12,\t\tCONFIG : 'N U T, 0, 0, 0',"), "{p7}");
        assert!(p7.contains("X =  1200.000  mm,\tY =   -35.500  mm,\tZ =   410.250  mm,"), "{p7}");
        // (0, 1, 0, 0): 180 deg about x.
        assert!(p7.contains("W =   180.000 deg,\tP =     0.000 deg,\tR =     0.000 deg"), "{p7}");
        // Rz(30) Ry(20) Rx(10) back to (10, 20, 30).
        let h = |deg: f64| deg.to_radians() / 2.0;
        let (cw, sw, cp, sp, cr, sr) = (
            h(10.0).cos(),
            h(10.0).sin(),
            h(20.0).cos(),
            h(20.0).sin(),
            h(30.0).cos(),
            h(30.0).sin(),
        );
        let q = [
            cr * cp * cw + sr * sp * sw,
            cr * cp * sw - sr * sp * cw,
            cr * sp * cw + sr * cp * sw,
            sr * cp * cw - cr * sp * sw,
        ];
        let [w, p, r] = wpr_deg(&q);
        assert!((w - 10.0).abs() < 1e-9 && (p - 20.0).abs() < 1e-9 && (r - 30.0).abs() < 1e-9);
        // Gimbal lock: p = 90 deg.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let [w, p, _] = wpr_deg(&[s, 0.0, s, 0.0]);
        assert!(w.abs() < 1e-9 && (p - 90.0).abs() < 1e-6);
    }

    #[test]
    fn speeds() {
        let text = emit_small();
        // 8.4 mm/s -> 8mm/sec.
        assert!(text.contains("  10:L P[7] 8mm/sec FINE    ;"), "{text}");
        let mut program = small_program();
        program.instructions[3] = Instruction::Move {
            moves: vec![mv(0, MoveKind::L, j(&[0.1, 0.2, 0.3, 0.0, -1.2, 0.0]), lin(0.3))],
            blend: 0,
        };
        program.instructions[2] =
            Instruction::Move { moves: vec![mv(2, MoveKind::J, j(&[0.0; 6]), pct(0.2))], blend: 0 };
        let text = emit(&program, &options()).unwrap();
        assert!(text.contains("L P[3] 1mm/sec FINE"), "{text}");
        assert!(text.contains("J P[2] 1% FINE"), "{text}");

        program.instructions[3] = Instruction::Move {
            moves: vec![mv(0, MoveKind::L, j(&[0.1, 0.2, 0.3, 0.0, -1.2, 0.0]), pct(30.0))],
            blend: 0,
        };
        let err = emit(&program, &options()).unwrap_err().to_string();
        assert_eq!(
            err,
            "instruction 3: a TP L line needs a mm/s speed, but its master r1 has 30 %"
        );
    }

    #[test]
    fn arc_jobs() {
        let text = emit_small();
        assert!(text.contains("   6:  Arc Start[215] ;"), "{text}");
        // 150 ipm -> round(15) + 200.
        assert!(text.contains("   9:  Arc Start[215] ;"), "{text}");
        assert!(text.contains("  11:  Arc End[215] ;"), "{text}");
        let mut o = options();
        o.job_offset = Some(100);
        assert!(emit(&small_program(), &o).unwrap().contains("   9:  Arc Start[115] ;"));
        let err = emit(&small_program(), &FanucOptions::default()).unwrap_err().to_string();
        assert_eq!(
            err,
            "instruction 7: wire feed 150 ipm needs FanucOptions::job_offset to select a weld job"
        );
        let mut program = small_program();
        program.instructions.insert(0, Instruction::ArcOff);
        let err = emit(&program, &options()).unwrap_err().to_string();
        assert_eq!(err, "instruction 0: arc off without a preceding arc on; Arc End needs its job");
    }

    #[test]
    fn errors() {
        let mut program = small_program();
        program.instructions[5] = Instruction::Move {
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
        let err = emit(&program, &options()).unwrap_err().to_string();
        assert_eq!(err, "instruction 5: group s1 has a Pose target; stations take joint targets");

        // The planner's shape: r1 L + s1 J + r2 J is one L line.
        let mut program = small_program();
        program.instructions[10] = Instruction::Move {
            moves: vec![
                mv(0, MoveKind::L, j(&[0.0; 6]), lin(8.0)),
                mv(1, MoveKind::J, j(&[0.0; 2]), pct(25.0)),
                mv(2, MoveKind::J, j(&[0.0; 6]), pct(25.0)),
            ],
            blend: 0,
        };
        let text = emit(&program, &options()).unwrap();
        assert!(text.contains("  12:L P[8] 8mm/sec FINE    ;"), "{text}");
        check(&text).unwrap();

        program.instructions[10] = Instruction::Move {
            moves: vec![
                mv(0, MoveKind::C { via: j(&[0.1; 6]) }, j(&[0.0; 6]), lin(8.0)),
                mv(2, MoveKind::L, j(&[0.0; 6]), lin(8.0)),
            ],
            blend: 0,
        };
        let err = emit(&program, &options()).unwrap_err().to_string();
        assert_eq!(
            err,
            "instruction 10: group r2 moves L but the master r1 moves C; a TP line has one motion type"
        );

        let mut program = small_program();
        program.groups[2].tool_number = None;
        let err = emit(&program, &options()).unwrap_err().to_string();
        assert_eq!(err, "group r2 has no tool number; TP positions need UT");

        let mut program = small_program();
        program.instructions.retain(|i| match i {
            Instruction::Move { moves, .. } => moves.iter().all(|m| m.group != 2),
            _ => true,
        });
        let err = emit(&program, &options()).unwrap_err().to_string();
        assert_eq!(
            err,
            "instruction 1: group r2 must appear in the position, but the program never gives it a target"
        );

        let mut o = options();
        o.timestamp = Some("2023-13-07 14:54:00".into());
        let err = emit(&small_program(), &o).unwrap_err().to_string();
        assert_eq!(err, "time stamp \"2023-13-07 14:54:00\": expected YYYY-MM-DD hh:mm:ss");
    }

    #[test]
    fn names() {
        assert_eq!(program_name("small wall-1"), "SMALL_WALL_1");
        assert_eq!(program_name("3d"), "P3D");
        assert_eq!(program_name(""), "WAAM");
        assert_eq!(program_name(&"a".repeat(50)).len(), 36);
    }
}
