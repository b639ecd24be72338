//! Yaskawa INFORM (`.JBI`) emitter and parser for the universal motion primitives of
//! [`super::model`] (REFERENCE.md §5), as the DX200 controllers of the cell run them.
//!
//! # Emitting ([`emit`])
//!
//! * **Groups.** Robots become `RB1`, `RB2` in program order, the station `ST1`. Layouts:
//!   one group (`///GROUP1 RB1` or `///GROUP1 ST1`); robot + station (`///GROUP1 RB1` /
//!   `///GROUP2 ST1`, lines `MOVL C00002 V=11.0  +MOVJ EC00002 VJ=0.78`); two robots
//!   (`///GROUP1 RB1` / `///GROUP2 RB2`); robot + station + robot (`///GROUP1 RB1,ST1` /
//!   `///GROUP2 RB2`, lines `MOVL C00004 EC00002 V=11.0  +MOVL C00005 V=11.0`: the station
//!   rides on the master robot's part and has no speed of its own). Other layouts are an
//!   error. INFORM's master is always `GROUP1`, so the parts of a line are written in layout
//!   order (`RB1`, `ST1`, `RB2`) whatever the order of the moves in [`Instruction::Move`].
//! * **Positions.** Joint targets become pulse variables, pulses = round(deg × pulses per
//!   degree) per joint ([`Group::pulses_per_deg`]): `C%05d` for robots, `EC%05d` for the
//!   station, under `///POSTYPE PULSE` / `///PULSE`. Cartesian [`Target::Pose`] targets become
//!   `P%05d` under `///POSTYPE ROBOT` / `///RECTAN`: x, y, z in mm with three decimals, then
//!   Rx, Ry, Rz in degrees with four decimals in Yaskawa's convention R = Rz(Rz)·Ry(Ry)·Rx(Rx)
//!   (fixed axes X, then Y, then Z; see [`pose_to_yaskawa`]). Each carries its target's
//!   manipulator type ([`ArmConfig`]): a `///RCONF l,m,n,o,p,q,0,…` line before the first
//!   position and wherever the type changes; a target without one is written as
//!   [`DEFAULT_CONFIG`]. A parsed Cartesian position's `///RCONF` becomes its target's type.
//!   `///NPOS nC,nBC,nEC,nP,nBP,nEX` counts them. Every job numbers its variables from 0.
//! * **Tools.** Each position carries the tool in effect (`///TOOL n`): the robot's
//!   [`Group::tool_number`] (0 when unset); station positions carry `RB1`'s tool. A `///TOOL`
//!   line is written before the first position and wherever the tool changes, so two robots
//!   with different tools alternate as in the testbed's `R1-R2-S1.JBI`.
//! * **Speeds.** `V` is mm/s with one decimal and a floor of 0.1; `VJ` is percent with two
//!   decimals, clamped to 0.01..100 ([`quantize_linear_speed`], [`quantize_joint_speed`]).
//!   `MOVJ` takes a joint speed and `MOVL`/`MOVC` a linear one: on the first part of a line a
//!   mismatch is an error, on a `+` part the speed is left out (the part then follows the
//!   master's timing, as `+MOVJ EC00003` in the testbed's `R1-S1-SAMPLE.JBI`). A station's
//!   own part is always `MOVJ` (it has no TCP). `PL=n` is written on the first part, only
//!   when the blend is above 0 (0..8).
//! * **Circles.** INFORM's `MOVC` needs three consecutive points, so a move with any
//!   [`MoveKind::C`] becomes three lines: `MOVC` to the previous target again (the start),
//!   `MOVC` to the via point, `MOVC` to the target. The other groups of that move get the
//!   same three lines with their previous target, their joint-space (or, for poses,
//!   translation/quaternion) midpoint, and their target. A circle needs a previous target.
//! * **Groups that do not move.** A part is written only for the groups that move, except
//!   that `GROUP1` must lead every line: when its groups do not move, its robot is held at
//!   its previous target with the first moving group's speed (an error when it has none).
//! * **Arc.** `ArcOn(Job(n))` → `ARCON ASF#(n)`, `ArcSet` → `ARCSET ASF#(n)`, `ArcOff` →
//!   `ARCOF`. [`WeldSetting::FeedIpm`]`(f)` becomes job round(f / 10) +
//!   [`InformOptions::job_offset`] (an error without the offset).
//! * **Comments.** `Comment(s)` → `'s`. The pendant shows at most 32 characters of a comment,
//!   so longer text is split over several comment lines; characters outside printable ASCII
//!   become `?`.
//! * **Header.** `/JOB`, `//NAME`, `//POS` … , `//INST`, `///DATE` (from
//!   [`InformOptions::date`]: the pipeline never reads the clock), `///ATTR SC,RW`, the group
//!   lines, `NOP`, the body, `END`. Lines end with `\n`; the text ends with `END\n`.
//! * **Names.** [`sanitize_job_name`]: upper case, anything but `A-Z`, `0-9`, `_` becomes `_`,
//!   at most 32 characters.
//! * **Pages.** A job holds at most [`InformOptions::max_lines`] lines, counting every line of
//!   the file. A program that does not fit becomes pages `NAME_001`, `NAME_002`, … (the name
//!   cut to 28 characters so that page names fit 32), each a complete standalone job with its
//!   own position variables, plus a master job `NAME` (same groups, no positions) that runs
//!   them in order with `CALL JOB:NAME_001` lines; [`emit`] returns the master first. A page is
//!   filled greedily and broken right after the last `ARCOF` that lies in the second half of
//!   the page, otherwise between any two instructions (an instruction, e.g. the three lines of
//!   a circle, is never split). When a break falls inside a weld the page after it carries no
//!   new `ARCON`: the arc stays on across the `CALL` (the DX200's arc state belongs to the
//!   robot, not to the job), so the bead continues. The first motion of a page is written as
//!   in the program: nothing is inserted, and a circle that opens a page starts with the last
//!   target of the page before.
//!
//! # Parsing ([`parse`], [`to_program`], [`link`])
//!
//! [`parse`] reads one `.JBI` into a typed [`ParsedJob`]. It accepts CRLF or LF line ends,
//! trailing and repeated whitespace, blank lines, and job names with `-`. Supported:
//!
//! * header: `/JOB`, `//NAME`, `//POS` (optional), `///NPOS`, `///TOOL`, `///POSTYPE`
//!   (`PULSE`, `ROBOT`, `BASE`, `USER`), `///PULSE`, `///RECTAN`, `///RCONF`, `///USER`, the
//!   position variables `C`, `BC`, `EC`, `P`, `BP`, `EX` (pulses or Cartesian, per the current
//!   `///POSTYPE`), `//INST`, `///DATE`, `///ATTR`, `///GROUPn`; other `///` lines of the
//!   instruction header are kept verbatim in [`ParsedJob::attributes`];
//! * instructions: `NOP`, `END`, the motions `MOVJ`, `MOVL`, `MOVC`, `MOVS`, `IMOV`, `SMOVJ`,
//!   `SMOVL`, `SMOVC`, `SMOVS` (parts joined by `+`, tags `V=`, `VJ=`, `VR=`, `VE=`, `PL=`,
//!   `ACC=`, `DEC=`, `NWAIT`, `FPT`, `BF`, `RF`, `TF`, `UF#(n)`), `ARCON [ASF#(n)]`,
//!   `ARCSET [ASF#(n)]`, `ARCOF`, `CALL JOB:name`, `'comment`, `TIMER T=s`,
//!   `DOUT OT#(n) ON|OFF`, `PULSE OT#(n) [T=s]` and `WAIT IN#(n)=ON|OFF [T=s]` (general-purpose
//!   signals only), `PSTART JOB:name SUBn` and `PWAIT SUBn` (n in 1..=[`MAX_SUBTASK`]).
//!   Anything else is an error naming its line and column.
//!
//! Position references with fewer digits mean the same variable: `P000` is `P00000`. The
//! parser checks that `///NPOS` matches the variables, that every referenced variable exists
//! and belongs to a group of its line's part, that no variable is defined twice, and that the
//! pulse counts fit (6 or 7 for robots, 1..6 for stations and bases, the same for every
//! position of one group). [`to_program`] then checks them against each [`Group`]'s axes.
//!
//! [`to_program`] turns a job back into a [`Program`] (pulses → rad), for comparisons and for
//! the virtual controller; [`link`] does the same for a master job, following its `CALL`s.
//! `SMOVx` count as `MOVx`; `MOVS` and `IMOV` cannot be converted. A `+` part without a speed
//! takes the first part's speed, and a station riding on a robot's part (`MOVL C… EC…`) moves
//! with kind [`MoveKind::J`] at its robot's speed. `MOVC` lines are taken in threes (start,
//! via, end, as [`emit`] writes them): the start becomes a move of its own (`MOVC` → `L`) only
//! when it differs from where the groups are. `P`/`BP` positions must be in the `ROBOT` or
//! `BASE` frame (taken as the robot's base frame). `TIMER`, `DOUT`, `PULSE` and `WAIT` become
//! [`Instruction::Wait`], [`Instruction::SetOutput`], [`Instruction::Pulse`] and
//! [`Instruction::WaitInput`]; [`link`] turns `PSTART JOB:x SUBn` into
//! [`Instruction::StartTask`] carrying job `x` converted as a program of its own (same groups),
//! and `PWAIT SUBn` into [`Instruction::WaitTask`]. [`link_with_lines`] also gives, per move,
//! the `///TOOL` its robots' positions were taught with ([`SourceLine::tools`]); the
//! program itself does not carry tools. [`emit`] writes a started program as a job of its
//! own after the master's (with only the groups it moves).

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;

use waam_schemas::weld_job::WeldJob;

use super::model::{
    ArmConfig, Group, GroupKind, GroupMove, Instruction, MAX_IO, MoveKind, Program, Speed, Target,
    WeldSetting,
};

/// The length of a `PULSE` without `T=` (s; *assumed*: the DX200 INFORM manual's default).
pub const DEFAULT_PULSE_S: f64 = 0.3;
/// The most lines a DX200 job page holds (REFERENCE.md §5).
pub const DEFAULT_MAX_LINES: usize = 2000;
/// The longest job name the controller accepts.
pub const MAX_JOB_NAME_LEN: usize = 32;
/// The longest comment the pendant shows; longer comments are split.
pub const MAX_COMMENT_LEN: usize = 32;
/// The manipulator type the emitter writes (`///RCONF 1,0,0,…`) for a Cartesian target that
/// names none: what the testbed's own job generator writes for every position
/// (`R1-R2-S1.JBI`, `../shared/data/inform-samples`).
pub const DEFAULT_CONFIG: ArmConfig =
    ArmConfig { no_flip: true, lower_arm: false, rear: false, beyond_180: [false; 3] };
/// How many flags a DX200 `///RCONF` line holds (the six of [`ArmConfig`], then the flags of
/// redundant and external axes, written 0).
const RCONF_FLAGS: usize = 24;

/// The `///RCONF` line of `config`.
fn rconf_line(config: &ArmConfig) -> String {
    let mut flags: Vec<String> = config.rconf().iter().map(i32::to_string).collect();
    flags.resize(RCONF_FLAGS, "0".to_string());
    format!("///RCONF {}", flags.join(","))
}
/// Page names are `NAME_001` …: the suffix takes four characters.
const PAGE_SUFFIX_LEN: usize = 4;
/// Page numbers have three digits.
const MAX_PAGES: usize = 999;
/// How deep [`link`] follows nested `CALL`s.
const MAX_CALL_DEPTH: usize = 16;
/// The instructions [`parse`] knows, for error messages.
const SUPPORTED: &str = "NOP, END, MOVJ, MOVL, MOVC, MOVS, IMOV, SMOVJ, SMOVL, SMOVC, SMOVS, \
                         ARCON, ARCSET, ARCOF, CALL, TIMER, DOUT, PULSE, WAIT or a ' comment";

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// What went wrong emitting, parsing or converting a job. Parser errors carry the 1-based line
/// and column and say what was expected and what was found.
#[derive(Debug, thiserror::Error)]
pub enum InformError {
    /// The text does not follow the INFORM grammar here.
    #[error("line {line}, column {column}: expected {expected}, found {found}")]
    Syntax { line: usize, column: usize, expected: String, found: String },
    /// An instruction the parser does not know.
    #[error("line {line}, column {column}: unknown instruction `{found}`; expected {expected}",
        expected = SUPPORTED)]
    UnknownInstruction { line: usize, column: usize, found: String },
    /// `///NPOS` disagrees with the position variables (line and column of the count).
    #[error("line {line}, column {column}: NPOS says {declared} {kind} positions, found {found}")]
    NposMismatch { line: usize, column: usize, kind: VarKind, declared: usize, found: usize },
    /// A motion refers to a position variable that `//POS` does not define.
    #[error(
        "line {line}, column {column}: unknown position variable {name}; expected one defined in //POS"
    )]
    UnknownVariable { line: usize, column: usize, name: String },
    /// A position variable is defined twice.
    #[error(
        "line {line}, column {column}: position variable {name} is defined again (first on line {first})"
    )]
    DuplicateVariable { line: usize, column: usize, name: String, first: usize },
    /// A position variable has the wrong number of values (line of its definition).
    #[error("line {line}, column {column}: {name} has {found} values, expected {expected}")]
    ValueCount { line: usize, column: usize, name: String, expected: String, found: usize },
    /// A job name in the text is not a valid job name.
    #[error(
        "line {line}, column {column}: invalid job name `{found}`; expected 1 to 32 characters A-Z, 0-9, `_` or `-`"
    )]
    BadJobName { line: usize, column: usize, found: String },
    /// Well-formed text that cannot mean anything (a group mismatch, a lone `MOVC`, …).
    #[error("line {line}, column {column}: {message}")]
    Invalid { line: usize, column: usize, message: String },
    /// A program name that sanitises to nothing.
    #[error("invalid job name {name:?}: {reason}")]
    InvalidName { name: String, reason: String },
    /// A bad [`InformOptions`] field.
    #[error("invalid InformOptions::{option}: expected {expected}, found {found:?}")]
    InvalidOption { option: &'static str, expected: &'static str, found: String },
    /// The program's groups have no INFORM layout.
    #[error("unsupported group layout: {0}")]
    Layout(String),
    /// Instruction `index` of the program cannot be written.
    #[error("instruction {index}: {message}")]
    Instruction { index: usize, message: String },
    /// A wire-feed setting without [`InformOptions::job_offset`].
    #[error(
        "instruction {index}: WeldSetting::FeedIpm({ipm}) needs InformOptions::job_offset to pick the weld job"
    )]
    MissingJobOffset { index: usize, ipm: f64 },
    /// The program cannot be split into pages within the limits.
    #[error("paging: {0}")]
    Paging(String),
    /// A job asked for by name (by [`link`]) is missing.
    #[error("job {name}: {message}")]
    Job { name: String, message: String },
    /// An error in a job that the entry job calls or starts (by [`link`]): `line` and
    /// `column` are that job's own.
    #[error("job {job}: {source}")]
    InJob {
        job: String,
        #[source]
        source: Box<InformError>,
    },
}

impl InformError {
    /// The 1-based source line of a parser or conversion error (a virtual controller reports
    /// it as the failing job line); `None` for emitter errors.
    pub fn line(&self) -> Option<usize> {
        match self {
            Self::Syntax { line, .. }
            | Self::UnknownInstruction { line, .. }
            | Self::NposMismatch { line, .. }
            | Self::UnknownVariable { line, .. }
            | Self::DuplicateVariable { line, .. }
            | Self::ValueCount { line, .. }
            | Self::BadJobName { line, .. }
            | Self::Invalid { line, .. } => Some(*line),
            Self::InJob { source, .. } => source.line(),
            _ => None,
        }
    }

    /// The job a [`link`] error lies in, when it is not the entry job.
    pub fn job(&self) -> Option<&str> {
        match self {
            Self::InJob { job, .. } => Some(job),
            _ => None,
        }
    }

    /// The 1-based column of a parser or conversion error.
    pub fn column(&self) -> Option<usize> {
        match self {
            Self::Syntax { column, .. }
            | Self::UnknownInstruction { column, .. }
            | Self::NposMismatch { column, .. }
            | Self::UnknownVariable { column, .. }
            | Self::DuplicateVariable { column, .. }
            | Self::ValueCount { column, .. }
            | Self::BadJobName { column, .. }
            | Self::Invalid { column, .. } => Some(*column),
            Self::InJob { source, .. } => source.column(),
            _ => None,
        }
    }
}

type Result<T, E = InformError> = std::result::Result<T, E>;

// ---------------------------------------------------------------------------------------------
// Options and output
// ---------------------------------------------------------------------------------------------

/// How [`emit`] writes jobs.
#[derive(Debug, Clone, PartialEq)]
pub struct InformOptions {
    /// The `///DATE` value, `yyyy/mm/dd hh:mm` (e.g. `"2026/12/13 14:54"`); passed in so that
    /// output never depends on the clock.
    pub date: String,
    /// The most lines one job may have, counting every line of the file.
    pub max_lines: usize,
    /// The weld-job offset of the material: [`WeldSetting::FeedIpm`]`(f)` becomes job
    /// round(f / 10) + offset.
    pub job_offset: Option<u32>,
}

impl Default for InformOptions {
    /// Date `2000/01/01 00:00`, [`DEFAULT_MAX_LINES`], no job offset.
    fn default() -> Self {
        Self {
            date: "2000/01/01 00:00".to_string(),
            max_lines: DEFAULT_MAX_LINES,
            job_offset: None,
        }
    }
}

/// One emitted job: its name (also the file stem) and its text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Job {
    /// The job name, as in `//NAME`.
    pub name: String,
    /// The whole `.JBI` text, lines ending with `\n`.
    pub text: String,
}

impl Job {
    /// The file name the controller expects: `NAME.JBI`.
    pub fn file_name(&self) -> String {
        format!("{}.JBI", self.name)
    }
}

/// The `V` value INFORM stores for a linear speed: one decimal, at least 0.1 mm/s.
pub fn quantize_linear_speed(mm_per_s: f64) -> f64 {
    ((mm_per_s * 10.0).round() / 10.0).max(0.1)
}

/// The `VJ` value INFORM stores for a joint speed: two decimals, within 0.01..100 %.
pub fn quantize_joint_speed(percent: f64) -> f64 {
    ((percent * 100.0).round() / 100.0).clamp(0.01, 100.0)
}

/// A controller-safe job name: surrounding whitespace trimmed, ASCII letters upper-cased,
/// digits and `_` kept, every other character replaced by `_`, cut to 32 characters.
/// An empty (or all-whitespace) name is an error.
pub fn sanitize_job_name(name: &str) -> Result<String> {
    let trimmed = name.trim();
    if trimmed.is_empty() {
        return Err(InformError::InvalidName {
            name: name.to_string(),
            reason: "the name is empty".to_string(),
        });
    }
    Ok(trimmed
        .chars()
        .take(MAX_JOB_NAME_LEN)
        .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_uppercase() } else { '_' })
        .collect())
}

/// Whether `name` is a job name as the parser accepts it (1..32 of `A-Z`, `0-9`, `_`, `-`).
fn valid_job_name(name: &str) -> bool {
    (1..=MAX_JOB_NAME_LEN).contains(&name.chars().count())
        && name
            .chars()
            .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_' || c == '-')
}

/// Whether `date` is `yyyy/mm/dd hh:mm` with plausible fields.
fn valid_date(date: &str) -> bool {
    let b = date.as_bytes();
    if b.len() != 16 {
        return false;
    }
    let shape = b.iter().enumerate().all(|(i, &c)| match i {
        4 | 7 => c == b'/',
        10 => c == b' ',
        13 => c == b':',
        _ => c.is_ascii_digit(),
    });
    let num = |r: Range<usize>| date.get(r).and_then(|s| s.parse::<u32>().ok()).unwrap_or(99);
    shape
        && (1..=12).contains(&num(5..7))
        && (1..=31).contains(&num(8..10))
        && num(11..13) <= 23
        && num(14..16) <= 59
}

// ---------------------------------------------------------------------------------------------
// Cartesian conversion
// ---------------------------------------------------------------------------------------------

/// A pose as Yaskawa writes it: `[x, y, z]` in mm, then `[Rx, Ry, Rz]` in degrees with
/// R = Rz(Rz)·Ry(Ry)·Rx(Rx) (rotate about the fixed X axis, then Y, then Z). Ry lies in
/// -90..90; at Ry = ±90 (gimbal lock) Rx is 0. `None` for a non-finite pose or a zero
/// quaternion. The quaternion is (w, x, y, z) and need not be normalised.
pub fn pose_to_yaskawa(translation_mm: [f64; 3], rotation_wxyz: [f64; 4]) -> Option<[f64; 6]> {
    let [w, x, y, z] = rotation_wxyz;
    let n = (w * w + x * x + y * y + z * z).sqrt();
    if !n.is_finite() || n < 1e-12 || translation_mm.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (w, x, y, z) = (w / n, x / n, y / n, z / n);
    let r00 = 1.0 - 2.0 * (y * y + z * z);
    let r01 = 2.0 * (x * y - w * z);
    let r10 = 2.0 * (x * y + w * z);
    let r11 = 1.0 - 2.0 * (x * x + z * z);
    let r20 = 2.0 * (x * z - w * y);
    let r21 = 2.0 * (y * z + w * x);
    let r22 = 1.0 - 2.0 * (x * x + y * y);
    let cos_ry = (r00 * r00 + r10 * r10).sqrt();
    let ry = (-r20).atan2(cos_ry);
    let (rx, rz) =
        if cos_ry > 1e-9 { (r21.atan2(r22), r10.atan2(r00)) } else { (0.0, (-r01).atan2(r11)) };
    let [tx, ty, tz] = translation_mm;
    Some([tx, ty, tz, rx.to_degrees(), ry.to_degrees(), rz.to_degrees()])
}

/// The inverse of [`pose_to_yaskawa`]: translation (mm) and unit quaternion (w, x, y, z, with
/// w >= 0) of `[x, y, z, Rx, Ry, Rz]` (mm, degrees, R = Rz·Ry·Rx).
pub fn yaskawa_to_pose(values: [f64; 6]) -> ([f64; 3], [f64; 4]) {
    let [x, y, z, rx, ry, rz] = values;
    let half = |deg: f64| deg.to_radians() / 2.0;
    let (a, b, c) = (half(rx), half(ry), half(rz));
    let qx = [a.cos(), a.sin(), 0.0, 0.0];
    let qy = [b.cos(), 0.0, b.sin(), 0.0];
    let qz = [c.cos(), 0.0, 0.0, c.sin()];
    let mut q = quat_mul(quat_mul(qz, qy), qx);
    if q[0] < 0.0 {
        q = q.map(|v| -v);
    }
    ([x, y, z], q)
}

/// Hamilton product p·q of (w, x, y, z) quaternions.
fn quat_mul(p: [f64; 4], q: [f64; 4]) -> [f64; 4] {
    [
        p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
        p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
        p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
        p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
    ]
}

/// `v` with `decimals` decimals, never `-0.000`.
fn fmt_fixed(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_string(),
        _ => s,
    }
}

/// Encoder pulses of joint values (rad): round(deg × pulses per degree) per joint.
fn to_pulses(group: &Group, joints: &[f64]) -> Result<Vec<i64>, String> {
    if joints.len() != group.dof || group.pulses_per_deg.len() != group.dof {
        return Err(format!(
            "{} joint values and {} pulse scales for {} axes",
            joints.len(),
            group.pulses_per_deg.len(),
            group.dof
        ));
    }
    joints
        .iter()
        .zip(&group.pulses_per_deg)
        .map(|(&rad, &scale)| {
            let p = (rad.to_degrees() * scale).round();
            if p.is_finite() && p.abs() <= f64::from(i32::MAX) {
                Ok(p as i64)
            } else {
                Err(format!("joint value {rad} rad is not a pulse count (scale {scale})"))
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The parsed job
// ---------------------------------------------------------------------------------------------

/// The kind of a position variable, in `///NPOS` order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum VarKind {
    /// Robot position (`C00000`).
    C,
    /// Base-axis position (`BC00000`).
    Bc,
    /// Station position (`EC00000`).
    Ec,
    /// Robot position variable (`P00000`, also referenced as `P000`).
    P,
    /// Base position variable (`BP00000`).
    Bp,
    /// Station position variable (`EX00000`).
    Ex,
}

impl VarKind {
    /// All kinds in `///NPOS` order.
    pub const ALL: [VarKind; 6] =
        [VarKind::C, VarKind::Bc, VarKind::Ec, VarKind::P, VarKind::Bp, VarKind::Ex];

    /// The name prefix: `C`, `BC`, `EC`, `P`, `BP`, `EX`.
    pub fn prefix(self) -> &'static str {
        match self {
            VarKind::C => "C",
            VarKind::Bc => "BC",
            VarKind::Ec => "EC",
            VarKind::P => "P",
            VarKind::Bp => "BP",
            VarKind::Ex => "EX",
        }
    }

    /// The kind of control group a variable of this kind belongs to.
    pub fn group_kind(self) -> ControlGroupKind {
        match self {
            VarKind::C | VarKind::P => ControlGroupKind::Robot,
            VarKind::Bc | VarKind::Bp => ControlGroupKind::Base,
            VarKind::Ec | VarKind::Ex => ControlGroupKind::Station,
        }
    }
}

impl fmt::Display for VarKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.prefix())
    }
}

/// A position variable's name: kind and number. Displays as `C00003`; `P000` and `P00000`
/// are the same variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct VarRef {
    /// Which kind of variable.
    pub kind: VarKind,
    /// Its number (`C00003` → 3).
    pub index: u32,
}

impl VarRef {
    /// Parses `C00003`, `EC2`, `P000` … (a prefix and 1 to 5 digits).
    pub fn parse(s: &str) -> Option<VarRef> {
        // Two-letter prefixes first: `BC` must not read as `B` + `C`.
        const PREFIXES: [(&str, VarKind); 6] = [
            ("BC", VarKind::Bc),
            ("BP", VarKind::Bp),
            ("EC", VarKind::Ec),
            ("EX", VarKind::Ex),
            ("C", VarKind::C),
            ("P", VarKind::P),
        ];
        let (kind, digits) =
            PREFIXES.iter().find_map(|&(p, k)| s.strip_prefix(p).map(|rest| (k, rest)))?;
        if !(1..=5).contains(&digits.len()) || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        Some(VarRef { kind, index: digits.parse().ok()? })
    }
}

impl fmt::Display for VarRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{:05}", self.kind.prefix(), self.index)
    }
}

/// The kind of an INFORM control group.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ControlGroupKind {
    /// `RBn`.
    Robot,
    /// `BSn` (base axes).
    Base,
    /// `STn`.
    Station,
}

/// An INFORM control group such as `RB1` or `ST1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ControlGroup {
    /// Robot, base or station.
    pub kind: ControlGroupKind,
    /// 1-based number (`RB2` → 2).
    pub number: u8,
}

impl ControlGroup {
    /// Parses `RB1`, `BS1`, `ST1` ….
    pub fn parse(s: &str) -> Option<ControlGroup> {
        let (kind, digits) = if let Some(d) = s.strip_prefix("RB") {
            (ControlGroupKind::Robot, d)
        } else if let Some(d) = s.strip_prefix("BS") {
            (ControlGroupKind::Base, d)
        } else {
            (ControlGroupKind::Station, s.strip_prefix("ST")?)
        };
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let number: u8 = digits.parse().ok()?;
        (number >= 1).then_some(ControlGroup { kind, number })
    }
}

impl fmt::Display for ControlGroup {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let prefix = match self.kind {
            ControlGroupKind::Robot => "RB",
            ControlGroupKind::Base => "BS",
            ControlGroupKind::Station => "ST",
        };
        write!(f, "{prefix}{}", self.number)
    }
}

/// The frame of Cartesian position data (`///POSTYPE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// `///POSTYPE ROBOT`: the robot's own base frame.
    Robot,
    /// `///POSTYPE BASE`: the base frame (the robot frame when there is no base axis).
    Base,
    /// `///POSTYPE USER` with `///USER n`.
    User(u32),
}

/// The value of a position variable.
#[derive(Debug, Clone, PartialEq)]
pub enum PositionValue {
    /// Encoder pulses, one per axis (`///POSTYPE PULSE`).
    Pulse(Vec<i64>),
    /// x, y, z (mm) and Rx, Ry, Rz (degrees, R = Rz·Ry·Rx) (`///RECTAN`).
    Cartesian {
        /// The `///POSTYPE` frame.
        frame: Frame,
        /// The `///RCONF` flags in effect (empty when none was given).
        rconf: Vec<i32>,
        /// x, y, z (mm), Rx, Ry, Rz (degrees).
        values: [f64; 6],
    },
}

/// One position variable of `//POS`.
#[derive(Debug, Clone, PartialEq)]
pub struct PositionVar {
    /// Its name.
    pub var: VarRef,
    /// The `///TOOL` in effect (`None` before any `///TOOL` line).
    pub tool: Option<u8>,
    /// Pulses or Cartesian values.
    pub value: PositionValue,
    /// Source line of the definition.
    pub line: usize,
    /// Source column where the values start.
    pub column: usize,
}

/// The `///NPOS` counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Npos {
    /// Robot positions `C`.
    pub c: usize,
    /// Base positions `BC`.
    pub bc: usize,
    /// Station positions `EC`.
    pub ec: usize,
    /// Robot position variables `P`.
    pub p: usize,
    /// Base position variables `BP`.
    pub bp: usize,
    /// Station position variables `EX`.
    pub ex: usize,
}

impl Npos {
    /// The count of one kind.
    pub fn get(&self, kind: VarKind) -> usize {
        match kind {
            VarKind::C => self.c,
            VarKind::Bc => self.bc,
            VarKind::Ec => self.ec,
            VarKind::P => self.p,
            VarKind::Bp => self.bp,
            VarKind::Ex => self.ex,
        }
    }

    fn slot(&mut self, kind: VarKind) -> &mut usize {
        match kind {
            VarKind::C => &mut self.c,
            VarKind::Bc => &mut self.bc,
            VarKind::Ec => &mut self.ec,
            VarKind::P => &mut self.p,
            VarKind::Bp => &mut self.bp,
            VarKind::Ex => &mut self.ex,
        }
    }
}

/// One `///GROUPn` line: the control groups of slot n (1-based n = index + 1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GroupLine {
    /// Source line.
    pub line: usize,
    /// The control groups, as listed (`RB1,ST1`).
    pub members: Vec<ControlGroup>,
}

/// A motion instruction mnemonic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// Joint interpolation.
    MovJ,
    /// Linear interpolation.
    MovL,
    /// Circular interpolation (three consecutive points).
    MovC,
    /// Spline.
    MovS,
    /// Incremental move.
    IMov,
    /// `SMOVx`: the `MOVx` of a synchronised (coordinated) slave.
    SMovJ,
    /// Synchronised `MOVL`.
    SMovL,
    /// Synchronised `MOVC`.
    SMovC,
    /// Synchronised `MOVS`.
    SMovS,
}

impl Motion {
    /// Every motion the parser knows.
    pub const ALL: [Motion; 9] = [
        Motion::MovJ,
        Motion::MovL,
        Motion::MovC,
        Motion::MovS,
        Motion::IMov,
        Motion::SMovJ,
        Motion::SMovL,
        Motion::SMovC,
        Motion::SMovS,
    ];

    /// The INFORM mnemonic (`MOVJ`, …).
    pub fn mnemonic(self) -> &'static str {
        match self {
            Motion::MovJ => "MOVJ",
            Motion::MovL => "MOVL",
            Motion::MovC => "MOVC",
            Motion::MovS => "MOVS",
            Motion::IMov => "IMOV",
            Motion::SMovJ => "SMOVJ",
            Motion::SMovL => "SMOVL",
            Motion::SMovC => "SMOVC",
            Motion::SMovS => "SMOVS",
        }
    }

    /// The motion of a mnemonic.
    pub fn from_mnemonic(s: &str) -> Option<Motion> {
        Motion::ALL.into_iter().find(|m| m.mnemonic() == s)
    }

    /// `MOVC` or `SMOVC`.
    pub fn is_circular(self) -> bool {
        matches!(self, Motion::MovC | Motion::SMovC)
    }
}

/// One position of a motion part, with the control group it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct PartPosition {
    /// The control group the position moves (from the variable kind and the part's slot).
    pub group: ControlGroup,
    /// The variable referenced.
    pub var: VarRef,
    /// Source column of the reference.
    pub column: usize,
}

/// One group slot's part of a motion line: `MOVL C00004 EC00002 V=11.0` or `+MOVJ EC00003`.
#[derive(Debug, Clone, PartialEq)]
pub struct MovePart {
    /// The mnemonic.
    pub motion: Motion,
    /// The `///GROUPn` slot (0-based: the first part is `GROUP1`, the first `+` part `GROUP2`).
    pub slot: usize,
    /// Source column of the mnemonic.
    pub column: usize,
    /// The positions of the part, one per control group of its slot at most.
    pub positions: Vec<PartPosition>,
    /// `V=` (mm/s).
    pub v: Option<f64>,
    /// `VJ=` (percent).
    pub vj: Option<f64>,
    /// `VR=` (posture speed, deg/s).
    pub vr: Option<f64>,
    /// `VE=` (external axis speed, percent).
    pub ve: Option<f64>,
    /// `PL=` (0..8).
    pub pl: Option<u8>,
    /// Other tags, verbatim (`NWAIT`, `ACC=50`, `FPT`, `BF`, `UF#(1)`, …).
    pub tags: Vec<String>,
}

impl MovePart {
    /// The part's speed as a model speed (`V` or `VJ`).
    pub fn speed(&self) -> Option<Speed> {
        match (self.v, self.vj) {
            (Some(v), _) => Some(Speed::Linear { mm_per_s: v }),
            (None, Some(p)) => Some(Speed::Joint { percent: p }),
            (None, None) => None,
        }
    }
}

/// One instruction of `//INST`.
#[derive(Debug, Clone, PartialEq)]
pub enum ParsedInstruction {
    /// `NOP`, the first instruction.
    Nop,
    /// `END`, the last instruction.
    End,
    /// A motion line: one part per group slot, the master first.
    Move(Vec<MovePart>),
    /// `ARCON [ASF#(n)]`.
    ArcOn {
        /// The weld job, when given.
        asf: Option<u32>,
    },
    /// `ARCSET [ASF#(n)]`.
    ArcSet {
        /// The weld job, when given.
        asf: Option<u32>,
    },
    /// `ARCOF`.
    ArcOff,
    /// `CALL JOB:name`.
    Call {
        /// The called job's name.
        job: String,
    },
    /// `'text` (the text after the apostrophe).
    Comment(String),
    /// `TIMER T=s`.
    Timer {
        /// The wait (s).
        seconds: f64,
    },
    /// `DOUT OT#(n) ON|OFF`.
    Dout {
        /// The general-purpose output (from 1).
        output: u16,
        on: bool,
    },
    /// `PULSE OT#(n) [T=s]`.
    Pulse {
        /// The general-purpose output (from 1).
        output: u16,
        /// The pulse length (s); [`DEFAULT_PULSE_S`] when the line gives none.
        seconds: f64,
    },
    /// `WAIT IN#(n)=ON|OFF [T=s]`.
    Wait {
        /// The general-purpose input (from 1).
        input: u16,
        on: bool,
        /// The longest wait (s), when given.
        timeout_s: Option<f64>,
    },
    /// `PSTART JOB:name SUBn`: start job `name` on sub-task `n` and go on.
    Pstart {
        /// The started job's name.
        job: String,
        /// The sub-task (1..=[`MAX_SUBTASK`]).
        task: u8,
    },
    /// `PWAIT SUBn`: wait until the job on sub-task `n` has ended.
    Pwait {
        /// The sub-task (1..=[`MAX_SUBTASK`]).
        task: u8,
    },
}

/// The highest sub-task number (`SUB1`..`SUB7`: the DX200 runs the master job and up to seven
/// parallel jobs).
pub const MAX_SUBTASK: u8 = 7;

/// An instruction with its source line (what a virtual controller reports as the job line).
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedLine {
    /// 1-based line number in the file.
    pub line: usize,
    /// The instruction.
    pub instruction: ParsedInstruction,
}

/// A whole `.JBI` job as [`parse`] reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParsedJob {
    /// `//NAME`.
    pub name: String,
    /// `///NPOS` (all zero when the job has no `//POS`).
    pub npos: Npos,
    /// The position variables in file order.
    pub positions: Vec<PositionVar>,
    /// `///DATE`, verbatim.
    pub date: Option<String>,
    /// `///ATTR`, verbatim.
    pub attr: Option<String>,
    /// The `///GROUPn` lines in order.
    pub groups: Vec<GroupLine>,
    /// Other `///` lines of the instruction header, verbatim (e.g. `///LVARS …`).
    pub attributes: Vec<String>,
    /// The instructions from `NOP` to `END`.
    pub instructions: Vec<ParsedLine>,
}

impl ParsedJob {
    /// The position variable `var`, if defined.
    pub fn position(&self, var: VarRef) -> Option<&PositionVar> {
        self.positions.iter().find(|p| p.var == var)
    }

    /// The instruction on source line `line`, if any.
    pub fn instruction_at_line(&self, line: usize) -> Option<&ParsedInstruction> {
        self.instructions.iter().find(|l| l.line == line).map(|l| &l.instruction)
    }
}

// ---------------------------------------------------------------------------------------------
// Parser
// ---------------------------------------------------------------------------------------------

/// A non-blank source line, trimmed, with what was trimmed on the left.
#[derive(Debug, Clone, Copy)]
struct SrcLine<'a> {
    no: usize,
    text: &'a str,
    indent: usize,
}

/// A whitespace-separated token of a line.
#[derive(Debug, Clone, Copy)]
struct Tok<'a> {
    text: &'a str,
    /// 1-based column.
    col: usize,
}

impl<'a> SrcLine<'a> {
    /// 1-based column of byte offset `byte` of the trimmed text.
    fn col(&self, byte: usize) -> usize {
        self.indent + self.text.get(..byte).map_or(0, |s| s.chars().count()) + 1
    }

    fn tokens(&self) -> Vec<Tok<'a>> {
        let mut out = Vec::new();
        let mut start: Option<usize> = None;
        for (i, c) in self.text.char_indices() {
            match (c.is_whitespace(), start) {
                (true, Some(s)) => {
                    out.push(self.tok(s, i));
                    start = None;
                }
                (false, None) => start = Some(i),
                _ => {}
            }
        }
        if let Some(s) = start {
            out.push(self.tok(s, self.text.len()));
        }
        out
    }

    fn tok(&self, from: usize, to: usize) -> Tok<'a> {
        Tok { text: self.text.get(from..to).unwrap_or(""), col: self.col(from) }
    }

    /// The comma-separated items of the text from byte `from` on, trimmed, with columns.
    fn list(&self, from: usize) -> Vec<Tok<'a>> {
        let rest = self.text.get(from..).unwrap_or("");
        let mut out = Vec::new();
        let mut offset = from;
        for item in rest.split(',') {
            let lead = item.len() - item.trim_start().len();
            let byte = offset + lead;
            out.push(Tok { text: item.trim(), col: self.col(byte) });
            offset += item.len() + 1;
        }
        out
    }

    /// `Some(byte offset of the argument)` when the line is `key` alone or `key args`.
    fn directive(&self, key: &str) -> Option<usize> {
        let rest = self.text.strip_prefix(key)?;
        if rest.is_empty() {
            return Some(self.text.len());
        }
        if !rest.starts_with(char::is_whitespace) {
            return None;
        }
        Some(self.text.len() - rest.trim_start().len())
    }

    /// The argument text of a directive (empty when none).
    fn arg(&self, byte: usize) -> &'a str {
        self.text.get(byte..).unwrap_or("")
    }
}

fn syntax(line: usize, column: usize, expected: impl Into<String>, found: &str) -> InformError {
    let found = if found.is_empty() { "end of line".to_string() } else { format!("`{found}`") };
    InformError::Syntax { line, column, expected: expected.into(), found }
}

fn invalid(line: usize, column: usize, message: impl Into<String>) -> InformError {
    InformError::Invalid { line, column, message: message.into() }
}

/// A decimal number as INFORM writes it (`11.0`, `-1277.959`); no `inf`, `nan` or exponent.
fn parse_decimal(s: &str) -> Option<f64> {
    let body = s.strip_prefix(['-', '+']).unwrap_or(s);
    let ok = !body.is_empty()
        && body.bytes().all(|b| b.is_ascii_digit() || b == b'.')
        && body.bytes().filter(|&b| b == b'.').count() <= 1
        && body.bytes().any(|b| b.is_ascii_digit());
    if !ok {
        return None;
    }
    s.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// `#(n)` argument such as `ASF#(215)`.
fn parse_hash_arg(tok: &str, key: &str) -> Option<u32> {
    tok.strip_prefix(key)?.strip_prefix("#(")?.strip_suffix(')')?.trim().parse().ok()
}

/// What kind of data the position lines of `//POS` hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PosType {
    Pulse,
    Robot,
    Base,
    User,
}

/// The state of the `//POS` section while reading it.
#[derive(Debug, Default)]
struct PosState {
    tool: Option<u8>,
    postype: Option<PosType>,
    user: u32,
    rconf: Vec<i32>,
}

/// Parses one `.JBI` job; see the module documentation for what is supported and checked.
pub fn parse(text: &str) -> Result<ParsedJob> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let lines: Vec<SrcLine<'_>> = text
        .split('\n')
        .enumerate()
        .filter_map(|(i, raw)| {
            let end_trimmed = raw.trim_end();
            let text = end_trimmed.trim_start();
            (!text.is_empty()).then(|| SrcLine {
                no: i + 1,
                text,
                indent: end_trimmed
                    .get(..end_trimmed.len() - text.len())
                    .map_or(0, |s| s.chars().count()),
            })
        })
        .collect();
    let eof_line = lines.last().map_or(1, |l| l.no + 1);
    let at = |i: usize, expected: &str| -> Result<SrcLine<'_>> {
        lines.get(i).copied().ok_or_else(|| InformError::Syntax {
            line: eof_line,
            column: 1,
            expected: expected.to_string(),
            found: "end of file".to_string(),
        })
    };

    // /JOB and //NAME.
    let first = at(0, "`/JOB`")?;
    if first.text != "/JOB" {
        return Err(syntax(first.no, first.col(0), "`/JOB`", first.text));
    }
    let l = at(1, "`//NAME <name>`")?;
    let name_at =
        l.directive("//NAME").ok_or_else(|| syntax(l.no, l.col(0), "`//NAME <name>`", l.text))?;
    let name = l.arg(name_at);
    if !valid_job_name(name) {
        return Err(InformError::BadJobName {
            line: l.no,
            column: l.col(name_at),
            found: name.to_string(),
        });
    }
    let mut i = 2;

    // //POS.
    let mut npos = Npos::default();
    let mut npos_at: Option<(usize, Vec<usize>)> = None;
    let mut positions: Vec<PositionVar> = Vec::new();
    let mut defined: BTreeMap<VarRef, usize> = BTreeMap::new();
    if at(i, "`//POS` or `//INST`")?.text == "//POS" {
        i += 1;
        let mut st = PosState::default();
        loop {
            let l = at(i, "`//INST`")?;
            if l.text == "//INST" {
                break;
            }
            if let Some(b) = l.directive("///NPOS") {
                let items = l.list(b);
                if items.len() != 6 {
                    return Err(syntax(
                        l.no,
                        l.col(b),
                        "six counts `nC,nBC,nEC,nP,nBP,nEX`",
                        l.arg(b),
                    ));
                }
                let mut cols = Vec::with_capacity(6);
                for (kind, item) in VarKind::ALL.into_iter().zip(&items) {
                    *npos.slot(kind) = item
                        .text
                        .parse()
                        .map_err(|_| syntax(l.no, item.col, "a position count", item.text))?;
                    cols.push(item.col);
                }
                npos_at = Some((l.no, cols));
            } else if let Some(b) = l.directive("///TOOL") {
                let t = l.arg(b);
                st.tool =
                    Some(t.parse().map_err(|_| syntax(l.no, l.col(b), "a tool number 0..255", t))?);
            } else if let Some(b) = l.directive("///POSTYPE") {
                st.postype = Some(match l.arg(b) {
                    "PULSE" => PosType::Pulse,
                    "ROBOT" => PosType::Robot,
                    "BASE" => PosType::Base,
                    "USER" => PosType::User,
                    other => {
                        return Err(syntax(l.no, l.col(b), "PULSE, ROBOT, BASE or USER", other));
                    }
                });
            } else if let Some(b) = l.directive("///PULSE") {
                if b != l.text.len() {
                    return Err(syntax(l.no, l.col(b), "end of line", l.arg(b)));
                }
                st.postype = Some(PosType::Pulse);
            } else if let Some(b) = l.directive("///RECTAN") {
                if b != l.text.len() {
                    return Err(syntax(l.no, l.col(b), "end of line", l.arg(b)));
                }
                if st.postype.is_none_or(|p| p == PosType::Pulse) {
                    return Err(syntax(
                        l.no,
                        l.col(0),
                        "`///POSTYPE ROBOT`, `BASE` or `USER` before `///RECTAN`",
                        l.text,
                    ));
                }
            } else if let Some(b) = l.directive("///RCONF") {
                st.rconf = l
                    .list(b)
                    .iter()
                    .map(|t| {
                        t.text.parse().map_err(|_| syntax(l.no, t.col, "an integer flag", t.text))
                    })
                    .collect::<Result<_>>()?;
            } else if let Some(b) = l.directive("///USER") {
                let u = l.arg(b);
                st.user =
                    u.parse().map_err(|_| syntax(l.no, l.col(b), "a user frame number", u))?;
            } else if l.text.starts_with("//") {
                return Err(syntax(
                    l.no,
                    l.col(0),
                    "a position line or ///NPOS, ///TOOL, ///POSTYPE, ///PULSE, ///RECTAN, ///RCONF, ///USER or //INST",
                    l.text,
                ));
            } else {
                let var = parse_position_line(&l, &st)?;
                if let Some(first) = defined.get(&var.var).and_then(|&i| positions.get(i)) {
                    return Err(InformError::DuplicateVariable {
                        line: l.no,
                        column: l.col(0),
                        name: var.var.to_string(),
                        first: first.line,
                    });
                }
                defined.insert(var.var, positions.len());
                positions.push(var);
            }
            i += 1;
        }
        let Some((npos_line, cols)) = &npos_at else {
            let l = at(i, "`//INST`")?;
            return Err(syntax(l.no, l.col(0), "`///NPOS` before `//INST`", l.text));
        };
        for (kind, &col) in VarKind::ALL.into_iter().zip(cols) {
            let found = positions.iter().filter(|p| p.var.kind == kind).count();
            if found != npos.get(kind) {
                return Err(InformError::NposMismatch {
                    line: *npos_line,
                    column: col,
                    kind,
                    declared: npos.get(kind),
                    found,
                });
            }
        }
    }

    // //INST header.
    let l = at(i, "`//INST`")?;
    if l.text != "//INST" {
        return Err(syntax(l.no, l.col(0), "`//INST`", l.text));
    }
    i += 1;
    let mut date = None;
    let mut attr = None;
    let mut groups: Vec<GroupLine> = Vec::new();
    let mut attributes = Vec::new();
    while let Some(l) = lines.get(i).copied()
        && l.text.starts_with("///")
    {
        if let Some(b) = l.directive("///DATE") {
            date = Some(l.arg(b).to_string());
        } else if let Some(b) = l.directive("///ATTR") {
            attr = Some(l.arg(b).to_string());
        } else if let Some(rest) = l.text.strip_prefix("///GROUP") {
            groups.push(parse_group_line(&l, rest, &groups)?);
        } else {
            attributes.push(l.text.to_string());
        }
        i += 1;
    }

    // Instructions.
    let mut instructions = Vec::new();
    let mut ended = false;
    while let Some(l) = lines.get(i).copied() {
        if ended {
            return Err(syntax(l.no, l.col(0), "end of file after END", l.text));
        }
        let instruction = parse_instruction(&l, &groups)?;
        ended = instruction == ParsedInstruction::End;
        instructions.push(ParsedLine { line: l.no, instruction });
        i += 1;
    }
    if !ended {
        return Err(InformError::Syntax {
            line: eof_line,
            column: 1,
            expected: "`END`".to_string(),
            found: "end of file".to_string(),
        });
    }

    let job = ParsedJob {
        name: name.to_string(),
        npos,
        positions,
        date,
        attr,
        groups,
        attributes,
        instructions,
    };
    check_references(&job, &defined)?;
    Ok(job)
}

/// `C00000=1,2,3,4,5,6` under the current `///POSTYPE`.
fn parse_position_line(l: &SrcLine<'_>, st: &PosState) -> Result<PositionVar> {
    let eq = l
        .text
        .find('=')
        .ok_or_else(|| syntax(l.no, l.col(0), "a position line `NAME=values`", l.text))?;
    let name = l.text.get(..eq).unwrap_or("").trim_end();
    let var = VarRef::parse(name).ok_or_else(|| {
        syntax(l.no, l.col(0), "a position variable name (C, BC, EC, P, BP or EX and digits)", name)
    })?;
    let items = l.list(eq + 1);
    let column = items.first().map_or(l.col(eq + 1), |t| t.col);
    let postype = st
        .postype
        .ok_or_else(|| syntax(l.no, l.col(0), "`///POSTYPE` before position data", name))?;
    let count_error = |expected: &str| InformError::ValueCount {
        line: l.no,
        column,
        name: var.to_string(),
        expected: expected.to_string(),
        found: items.len(),
    };
    let value = if postype == PosType::Pulse {
        let pulses = items
            .iter()
            .map(|t| {
                t.text
                    .parse::<i64>()
                    .map_err(|_| syntax(l.no, t.col, "an integer pulse count", t.text))
            })
            .collect::<Result<Vec<_>>>()?;
        let robot = var.kind.group_kind() == ControlGroupKind::Robot;
        if robot && !(6..=7).contains(&pulses.len()) {
            return Err(count_error("6 or 7 pulses for a robot"));
        }
        if !robot && !(1..=6).contains(&pulses.len()) {
            return Err(count_error("1 to 6 pulses for a station or base"));
        }
        PositionValue::Pulse(pulses)
    } else {
        if items.len() != 6 {
            return Err(count_error("6 Cartesian values x,y,z,Rx,Ry,Rz"));
        }
        let mut values = [0.0; 6];
        for (v, t) in values.iter_mut().zip(&items) {
            *v = parse_decimal(t.text)
                .ok_or_else(|| syntax(l.no, t.col, "a decimal number", t.text))?;
        }
        let frame = match postype {
            PosType::Base => Frame::Base,
            PosType::User => Frame::User(st.user),
            _ => Frame::Robot,
        };
        PositionValue::Cartesian { frame, rconf: st.rconf.clone(), values }
    };
    Ok(PositionVar { var, tool: st.tool, value, line: l.no, column })
}

/// `///GROUP2 RB2` (`rest` is what follows `///GROUP`).
fn parse_group_line(l: &SrcLine<'_>, rest: &str, previous: &[GroupLine]) -> Result<GroupLine> {
    let expected = format!("`///GROUP{} <groups>`", previous.len() + 1);
    let digits_len = rest.bytes().take_while(u8::is_ascii_digit).count();
    let number: usize = rest.get(..digits_len).and_then(|d| d.parse().ok()).unwrap_or(0);
    let b = l.directive(&format!("///GROUP{}", rest.get(..digits_len).unwrap_or("")));
    let (Some(b), true) = (b, number == previous.len() + 1) else {
        return Err(syntax(l.no, l.col(0), expected, l.text));
    };
    let mut members: Vec<ControlGroup> = Vec::new();
    for item in l.list(b) {
        let g = ControlGroup::parse(item.text)
            .ok_or_else(|| syntax(l.no, item.col, "a control group RBn, BSn or STn", item.text))?;
        if members.iter().any(|m| m.kind == g.kind) {
            return Err(invalid(
                l.no,
                item.col,
                format!("a group line takes one control group of each kind, found a second: {g}"),
            ));
        }
        if previous.iter().flat_map(|p| &p.members).any(|m| *m == g) {
            return Err(invalid(
                l.no,
                item.col,
                format!("{g} is already in an earlier ///GROUP line"),
            ));
        }
        members.push(g);
    }
    Ok(GroupLine { line: l.no, members })
}

fn no_more(l: &SrcLine<'_>, rest: &[Tok<'_>]) -> Result<()> {
    match rest.first() {
        None => Ok(()),
        Some(t) => Err(syntax(l.no, t.col, "end of line", t.text)),
    }
}

fn parse_instruction(l: &SrcLine<'_>, groups: &[GroupLine]) -> Result<ParsedInstruction> {
    if let Some(rest) = l.text.strip_prefix('\'') {
        return Ok(ParsedInstruction::Comment(rest.to_string()));
    }
    let toks = l.tokens();
    let Some(head) = toks.first().copied() else {
        return Err(syntax(l.no, l.col(0), "an instruction", ""));
    };
    let rest = toks.get(1..).unwrap_or(&[]);
    if Motion::from_mnemonic(head.text).is_some() {
        return parse_move(l, &toks, groups).map(ParsedInstruction::Move);
    }
    Ok(match head.text {
        "NOP" => {
            no_more(l, rest)?;
            ParsedInstruction::Nop
        }
        "END" => {
            no_more(l, rest)?;
            ParsedInstruction::End
        }
        "ARCON" | "ARCSET" => {
            let asf = match rest.first() {
                None => None,
                Some(t) => Some(
                    parse_hash_arg(t.text, "ASF")
                        .ok_or_else(|| syntax(l.no, t.col, "`ASF#(<job>)`", t.text))?,
                ),
            };
            no_more(l, rest.get(1..).unwrap_or(&[]))?;
            if head.text == "ARCON" {
                ParsedInstruction::ArcOn { asf }
            } else {
                ParsedInstruction::ArcSet { asf }
            }
        }
        "ARCOF" => {
            no_more(l, rest)?;
            ParsedInstruction::ArcOff
        }
        "PSTART" => {
            let job = job_arg(l, rest)?;
            let task = subtask(l, rest.get(1))?;
            no_more(l, rest.get(2..).unwrap_or(&[]))?;
            ParsedInstruction::Pstart { job, task }
        }
        "PWAIT" => {
            let task = subtask(l, rest.first())?;
            no_more(l, rest.get(1..).unwrap_or(&[]))?;
            ParsedInstruction::Pwait { task }
        }
        "CALL" => {
            let job = job_arg(l, rest)?;
            no_more(l, rest.get(1..).unwrap_or(&[]))?;
            ParsedInstruction::Call { job }
        }
        "TIMER" => {
            let t = rest
                .first()
                .ok_or_else(|| syntax(l.no, l.col(l.text.len()), "`T=<seconds>`", ""))?;
            let seconds = t
                .text
                .strip_prefix("T=")
                .and_then(parse_decimal)
                .filter(|s| *s >= 0.0)
                .ok_or_else(|| syntax(l.no, t.col, "`T=<seconds>`", t.text))?;
            no_more(l, rest.get(1..).unwrap_or(&[]))?;
            ParsedInstruction::Timer { seconds }
        }
        "DOUT" => {
            let t = rest
                .first()
                .ok_or_else(|| syntax(l.no, l.col(l.text.len()), "`OT#(<output>)`", ""))?;
            let output = io_number(l, t, "OT")?;
            let v =
                rest.get(1).ok_or_else(|| syntax(l.no, l.col(l.text.len()), "ON or OFF", ""))?;
            let on = on_off(l, v)?;
            no_more(l, rest.get(2..).unwrap_or(&[]))?;
            ParsedInstruction::Dout { output, on }
        }
        "PULSE" => {
            let t = rest
                .first()
                .ok_or_else(|| syntax(l.no, l.col(l.text.len()), "`OT#(<output>)`", ""))?;
            let output = io_number(l, t, "OT")?;
            let seconds = match rest.get(1) {
                None => DEFAULT_PULSE_S,
                Some(t) => t
                    .text
                    .strip_prefix("T=")
                    .and_then(parse_decimal)
                    .filter(|s| *s > 0.0)
                    .ok_or_else(|| syntax(l.no, t.col, "`T=<seconds>` above 0", t.text))?,
            };
            no_more(l, rest.get(2..).unwrap_or(&[]))?;
            ParsedInstruction::Pulse { output, seconds }
        }
        "WAIT" => {
            // `IN#(n)=ON`, also written with spaces around `=`.
            let mut cond = String::new();
            let mut used = 0;
            let col = rest.first().map_or(l.col(l.text.len()), |t| t.col);
            for t in rest {
                if t.text.starts_with("T=") && cond.contains('=') && !cond.ends_with('=') {
                    break;
                }
                cond.push_str(t.text);
                used += 1;
            }
            let (signal, value) = cond
                .split_once('=')
                .ok_or_else(|| syntax(l.no, col, "`IN#(<input>)=ON` or `=OFF`", &cond))?;
            let sig = Tok { text: signal, col };
            let input = io_number(l, &sig, "IN")?;
            let on = on_off(l, &Tok { text: value, col })?;
            let timeout_s = match rest.get(used) {
                None => None,
                Some(t) => Some(
                    t.text
                        .strip_prefix("T=")
                        .and_then(parse_decimal)
                        .filter(|s| *s >= 0.0)
                        .ok_or_else(|| syntax(l.no, t.col, "`T=<seconds>`", t.text))?,
                ),
            };
            no_more(l, rest.get(used + 1..).unwrap_or(&[]))?;
            ParsedInstruction::Wait { input, on, timeout_s }
        }
        other => {
            return Err(InformError::UnknownInstruction {
                line: l.no,
                column: head.col,
                found: other.to_string(),
            });
        }
    })
}

/// `SUBn` (the token `t`, missing at the end of the line): a sub-task number
/// 1..=[`MAX_SUBTASK`].
fn subtask(l: &SrcLine<'_>, t: Option<&Tok<'_>>) -> Result<u8> {
    let expected = format!("`SUB<1..{MAX_SUBTASK}>`");
    let t = t.ok_or_else(|| syntax(l.no, l.col(l.text.len()), expected.clone(), ""))?;
    t.text
        .strip_prefix("SUB")
        .and_then(|n| n.parse::<u8>().ok())
        .filter(|n| (1..=MAX_SUBTASK).contains(n))
        .ok_or_else(|| syntax(l.no, t.col, expected, t.text))
}

/// `JOB:<name>`, the first token of `rest` (`CALL`, `PSTART`).
fn job_arg(l: &SrcLine<'_>, rest: &[Tok<'_>]) -> Result<String> {
    let t = rest.first().ok_or_else(|| syntax(l.no, l.col(l.text.len()), "`JOB:<name>`", ""))?;
    let job =
        t.text.strip_prefix("JOB:").ok_or_else(|| syntax(l.no, t.col, "`JOB:<name>`", t.text))?;
    if !valid_job_name(job) {
        return Err(InformError::BadJobName {
            line: l.no,
            column: t.col + 4,
            found: job.to_string(),
        });
    }
    Ok(job.to_string())
}

/// `OT#(n)` / `IN#(n)`: a general-purpose signal number 1..=[`MAX_IO`].
fn io_number(l: &SrcLine<'_>, t: &Tok<'_>, key: &str) -> Result<u16> {
    let expected = format!("`{key}#(<1..{MAX_IO}>)`");
    match parse_hash_arg(t.text, key) {
        Some(n) if (1..=u32::from(MAX_IO)).contains(&n) => Ok(n as u16),
        Some(_) => Err(syntax(l.no, t.col, expected, t.text)),
        None => {
            // Name what is there when it is a signal kind we know but do not execute.
            let kind = t.text.split('#').next().unwrap_or("");
            if !kind.is_empty() && t.text.contains('#') && kind != key {
                Err(invalid(
                    l.no,
                    t.col,
                    format!(
                        "`{}`: only general-purpose signals ({key}#) are supported here",
                        t.text
                    ),
                ))
            } else {
                Err(syntax(l.no, t.col, expected, t.text))
            }
        }
    }
}

fn on_off(l: &SrcLine<'_>, t: &Tok<'_>) -> Result<bool> {
    match t.text {
        "ON" => Ok(true),
        "OFF" => Ok(false),
        other => Err(syntax(l.no, t.col, "ON or OFF", other)),
    }
}

/// A motion line: parts separated by `+`, each a mnemonic, positions and tags.
fn parse_move(l: &SrcLine<'_>, toks: &[Tok<'_>], groups: &[GroupLine]) -> Result<Vec<MovePart>> {
    let mut parts: Vec<MovePart> = Vec::new();
    let mut want_motion = true;
    for t in toks {
        let mut text = t.text;
        let mut col = t.col;
        if let Some(rest) = text.strip_prefix('+') {
            if parts.is_empty() {
                return Err(syntax(l.no, t.col, "a motion instruction", t.text));
            }
            want_motion = true;
            text = rest;
            col += 1;
            if text.is_empty() {
                continue;
            }
        }
        if want_motion {
            let motion = Motion::from_mnemonic(text).ok_or_else(|| {
                syntax(l.no, col, "a motion instruction (MOVJ, MOVL, MOVC, MOVS, IMOV, SMOVJ, SMOVL, SMOVC, SMOVS)", text)
            })?;
            let slot = parts.len();
            if slot >= groups.len() {
                return Err(invalid(
                    l.no,
                    col,
                    format!(
                        "part {} of the line needs ///GROUP{}, the job declares {} group line(s)",
                        slot + 1,
                        slot + 1,
                        groups.len()
                    ),
                ));
            }
            parts.push(MovePart {
                motion,
                slot,
                column: col,
                positions: Vec::new(),
                v: None,
                vj: None,
                vr: None,
                ve: None,
                pl: None,
                tags: Vec::new(),
            });
            want_motion = false;
            continue;
        }
        let Some(part) = parts.last_mut() else {
            return Err(syntax(l.no, col, "a motion instruction", text));
        };
        if let Some((key, value)) = text.split_once('=') {
            parse_tag(l, part, key, value, text, col)?;
        } else if matches!(text, "NWAIT" | "FPT" | "BF" | "RF" | "TF")
            || parse_hash_arg(text, "UF").is_some()
        {
            part.tags.push(text.to_string());
        } else if let Some(var) = VarRef::parse(text) {
            let members = groups.get(part.slot).map_or(&[][..], |g| &g.members[..]);
            let kind = var.kind.group_kind();
            let group = members.iter().copied().find(|m| m.kind == kind).ok_or_else(|| {
                invalid(
                    l.no,
                    col,
                    format!(
                        "{var} needs a {} group but ///GROUP{} is {}",
                        match kind {
                            ControlGroupKind::Robot => "robot (RBn)",
                            ControlGroupKind::Base => "base (BSn)",
                            ControlGroupKind::Station => "station (STn)",
                        },
                        part.slot + 1,
                        members.iter().map(ToString::to_string).collect::<Vec<_>>().join(",")
                    ),
                )
            })?;
            if part.positions.iter().any(|p| p.group == group) {
                return Err(invalid(l.no, col, format!("{group} has two positions in one part")));
            }
            part.positions.push(PartPosition { group, var, column: col });
        } else {
            return Err(syntax(
                l.no,
                col,
                "a position variable or a tag (V=, VJ=, VR=, VE=, PL=, ACC=, DEC=, NWAIT, FPT, BF, RF, TF, UF#(n), +MOVx)",
                text,
            ));
        }
    }
    if want_motion {
        let end = l.col(l.text.len());
        return Err(syntax(l.no, end, "a motion instruction after `+`", ""));
    }
    for part in &parts {
        if part.positions.is_empty() {
            return Err(invalid(
                l.no,
                part.column,
                format!("{} has no position variable", part.motion.mnemonic()),
            ));
        }
    }
    Ok(parts)
}

fn parse_tag(
    l: &SrcLine<'_>,
    part: &mut MovePart,
    key: &str,
    value: &str,
    text: &str,
    col: usize,
) -> Result<()> {
    let positive = || parse_decimal(value).filter(|v| *v > 0.0);
    let speed_set = part.v.is_some() || part.vj.is_some() || part.vr.is_some() || part.ve.is_some();
    let is_speed = matches!(key, "V" | "VJ" | "VR" | "VE");
    if is_speed && speed_set {
        return Err(invalid(l.no, col, format!("a part takes one speed, found a second: {text}")));
    }
    match key {
        "V" => {
            part.v = Some(positive().ok_or_else(|| syntax(l.no, col, "V=<mm/s> above 0", text))?)
        }
        "VJ" => {
            part.vj = Some(
                positive()
                    .filter(|v| *v <= 100.0)
                    .ok_or_else(|| syntax(l.no, col, "VJ=<percent> in 0..100", text))?,
            )
        }
        "VR" => {
            part.vr = Some(positive().ok_or_else(|| syntax(l.no, col, "VR=<deg/s> above 0", text))?)
        }
        "VE" => {
            part.ve =
                Some(positive().ok_or_else(|| syntax(l.no, col, "VE=<percent> above 0", text))?)
        }
        "PL" => {
            if part.pl.is_some() {
                return Err(invalid(
                    l.no,
                    col,
                    format!("a part takes one PL, found a second: {text}"),
                ));
            }
            part.pl = Some(
                value
                    .parse::<u8>()
                    .ok()
                    .filter(|p| *p <= 8)
                    .ok_or_else(|| syntax(l.no, col, "PL=<0..8>", text))?,
            );
        }
        "ACC" | "DEC" => {
            value
                .parse::<u32>()
                .map_err(|_| syntax(l.no, col, format!("{key}=<percent>"), text))?;
            part.tags.push(text.to_string());
        }
        _ => {
            return Err(syntax(l.no, col, "a tag V=, VJ=, VR=, VE=, PL=, ACC= or DEC=", text));
        }
    }
    Ok(())
}

/// Every referenced variable exists, and each group's pulse positions have one length.
fn check_references(job: &ParsedJob, defined: &BTreeMap<VarRef, usize>) -> Result<()> {
    let mut lengths: BTreeMap<ControlGroup, (usize, VarRef)> = BTreeMap::new();
    for line in &job.instructions {
        let ParsedInstruction::Move(parts) = &line.instruction else { continue };
        for pos in parts.iter().flat_map(|p| &p.positions) {
            let Some(var) = defined.get(&pos.var).and_then(|&i| job.positions.get(i)) else {
                return Err(InformError::UnknownVariable {
                    line: line.line,
                    column: pos.column,
                    name: pos.var.to_string(),
                });
            };
            let PositionValue::Pulse(pulses) = &var.value else { continue };
            match lengths.get(&pos.group) {
                None => {
                    lengths.insert(pos.group, (pulses.len(), var.var));
                }
                Some(&(n, first)) if n != pulses.len() => {
                    return Err(InformError::ValueCount {
                        line: var.line,
                        column: var.column,
                        name: var.var.to_string(),
                        expected: format!("{n} pulses for {} like {first}", pos.group),
                        found: pulses.len(),
                    });
                }
                Some(_) => {}
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Back to a program
// ---------------------------------------------------------------------------------------------

/// Converts one parsed job into a [`Program`] over `groups` (the cell's groups, in the same
/// order as the program that was emitted: `RBn` is the n-th robot of `groups`, `STn` the n-th
/// station). Pulses become rad with each group's [`Group::pulses_per_deg`]. A `CALL` is an
/// error here: use [`link`] to follow calls. See the module documentation for the rules.
pub fn to_program(job: &ParsedJob, groups: &[Group]) -> Result<Program> {
    let mut c = Converter::new(groups, &[]);
    c.run(job)?;
    Ok(Program { name: job.name.clone(), groups: groups.to_vec(), instructions: c.out })
}

/// Like [`to_program`] for the job named `entry` of `jobs`, following each `CALL JOB:x` into
/// the job `x` of `jobs` (as the controller runs a paged master job). Targets carry over
/// across calls, so a circle that opens a page starts where the page before ended.
pub fn link(jobs: &[ParsedJob], entry: &str, groups: &[Group]) -> Result<Program> {
    link_with_lines(jobs, entry, groups).map(|(p, _)| p)
}

/// Where a program instruction comes from: the job and its 1-based source line, for a move
/// the `///TOOL` its robots' positions were taught with (group index, tool file), and for a
/// `PSTART` where the started job's instructions come from. (The `///RCONF` of a Cartesian
/// position is its target's [`ArmConfig`].)
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceLine {
    pub job: String,
    pub line: usize,
    pub tools: Vec<(usize, u8)>,
    /// For a `PSTART`: the started job's own sources, instruction by instruction of the
    /// program it starts.
    pub task: Vec<SourceLine>,
}

/// [`link`], also giving the source of every instruction of the program (a circle's, its
/// last `MOVC` line).
pub fn link_with_lines(
    jobs: &[ParsedJob],
    entry: &str,
    groups: &[Group],
) -> Result<(Program, Vec<SourceLine>)> {
    let job = jobs.iter().find(|j| j.name == entry).ok_or_else(|| InformError::Job {
        name: entry.to_string(),
        message: "not among the given jobs".to_string(),
    })?;
    let mut c = Converter::new(groups, jobs);
    c.run(job)?;
    let program = Program { name: job.name.clone(), groups: groups.to_vec(), instructions: c.out };
    Ok((program, c.lines))
}

/// Interpolation class of a motion part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Interp {
    Joint,
    Linear,
    Circular,
}

/// One group's position on one motion line, resolved against the program's groups.
#[derive(Debug)]
struct Resolved<'v> {
    group: usize,
    value: &'v PositionValue,
    /// The `///TOOL` the position was taught with.
    tool: Option<u8>,
    target: Target,
    interp: Interp,
    /// A station written in a robot's part: it moves with the robot.
    riding: bool,
    speed: Speed,
}

impl Resolved<'_> {
    /// The model kind of a non-circular move.
    fn plain_kind(&self) -> MoveKind {
        if self.riding || self.interp == Interp::Joint { MoveKind::J } else { MoveKind::L }
    }
}

#[derive(Debug)]
struct Converter<'a> {
    groups: &'a [Group],
    jobs: &'a [ParsedJob],
    prev: Vec<Option<PositionValue>>,
    out: Vec<Instruction>,
    /// The source of each instruction of `out`.
    lines: Vec<SourceLine>,
    /// The robots' tools of the moves of `out` not yet marked, by instruction index.
    tools: BTreeMap<usize, Vec<(usize, u8)>>,
    /// The sources of the jobs the `PSTART`s of `out` not yet marked start, by index.
    tasks: BTreeMap<usize, Vec<SourceLine>>,
    stack: Vec<String>,
}

impl<'a> Converter<'a> {
    fn new(groups: &'a [Group], jobs: &'a [ParsedJob]) -> Self {
        Self {
            groups,
            jobs,
            prev: vec![None; groups.len()],
            out: Vec::new(),
            lines: Vec::new(),
            tools: BTreeMap::new(),
            tasks: BTreeMap::new(),
            stack: Vec::new(),
        }
    }

    /// Attributes the instructions pushed since the last call to `line` of `job`.
    fn mark(&mut self, job: &str, line: usize) {
        while self.lines.len() < self.out.len() {
            let i = self.lines.len();
            let tools = self.tools.remove(&i).unwrap_or_default();
            let task = self.tasks.remove(&i).unwrap_or_default();
            self.lines.push(SourceLine { job: job.to_string(), line, tools, task });
        }
    }

    /// Converts `job`; an error in a job below the entry names that job.
    fn run(&mut self, job: &ParsedJob) -> Result<()> {
        let nested = !self.stack.is_empty();
        self.run_job(job).map_err(|e| match e {
            InformError::InJob { .. } => e,
            e if nested => InformError::InJob { job: job.name.clone(), source: Box::new(e) },
            e => e,
        })
    }

    fn run_job(&mut self, job: &ParsedJob) -> Result<()> {
        self.stack.push(job.name.clone());
        let vars: BTreeMap<VarRef, &PositionVar> =
            job.positions.iter().map(|p| (p.var, p)).collect();
        let mut pending: Vec<(usize, &[MovePart])> = Vec::new();
        let lone_circle = |pending: &[(usize, &[MovePart])]| {
            let (line, parts) = pending.first().copied().unwrap_or((0, &[]));
            invalid(
                line,
                parts.first().map_or(1, |p| p.column),
                format!(
                    "expected three consecutive MOVC lines (start, via, end), found {}",
                    pending.len()
                ),
            )
        };
        for pl in &job.instructions {
            if let ParsedInstruction::Move(parts) = &pl.instruction
                && parts.iter().any(|p| p.motion.is_circular())
            {
                pending.push((pl.line, parts));
                if pending.len() == 3 {
                    self.circle(&pending, &vars)?;
                    pending.clear();
                    self.mark(&job.name, pl.line);
                }
                continue;
            }
            if !pending.is_empty() {
                return Err(lone_circle(&pending));
            }
            match &pl.instruction {
                ParsedInstruction::Nop | ParsedInstruction::End => {}
                ParsedInstruction::Move(parts) => {
                    let (resolved, blend) = self.resolve(pl.line, parts, &vars)?;
                    let moves =
                        resolved.iter().map(|r| self.group_move(r, r.plain_kind())).collect();
                    self.push_move(moves, &resolved, blend);
                }
                ParsedInstruction::ArcOn { asf } | ParsedInstruction::ArcSet { asf } => {
                    let is_on = matches!(pl.instruction, ParsedInstruction::ArcOn { .. });
                    let job_no = asf.ok_or_else(|| {
                        invalid(
                            pl.line,
                            1,
                            "expected ASF#(<job>): the program needs the weld job number",
                        )
                    })?;
                    let w = WeldSetting::Job(job_no);
                    self.out.push(if is_on {
                        Instruction::ArcOn(w)
                    } else {
                        Instruction::ArcSet(w)
                    });
                }
                ParsedInstruction::ArcOff => self.out.push(Instruction::ArcOff),
                ParsedInstruction::Comment(s) => self.out.push(Instruction::Comment(s.clone())),
                ParsedInstruction::Timer { seconds } => {
                    self.out.push(Instruction::Wait { seconds: *seconds })
                }
                ParsedInstruction::Dout { output, on } => {
                    self.out.push(Instruction::SetOutput { output: *output, on: *on })
                }
                ParsedInstruction::Pulse { output, seconds } => {
                    self.out.push(Instruction::Pulse { output: *output, seconds: *seconds })
                }
                ParsedInstruction::Wait { input, on, timeout_s } => self
                    .out
                    .push(Instruction::WaitInput { input: *input, on: *on, timeout_s: *timeout_s }),
                ParsedInstruction::Pstart { job: name, task } => {
                    let jobs = self.jobs;
                    let started = self.other_job(pl.line, "PSTART", name)?;
                    // A parallel job is a program of its own: its targets start from where
                    // its groups are when it starts, not from the master's last lines.
                    let mut sub = Converter::new(self.groups, jobs);
                    sub.stack = self.stack.clone();
                    sub.run(started)?;
                    let program = Program {
                        name: started.name.clone(),
                        groups: self.groups.to_vec(),
                        instructions: sub.out,
                    };
                    self.tasks.insert(self.out.len(), sub.lines);
                    self.out
                        .push(Instruction::StartTask { task: *task, program: Box::new(program) });
                }
                ParsedInstruction::Pwait { task } => {
                    self.out.push(Instruction::WaitTask { task: *task })
                }
                ParsedInstruction::Call { job: name } => {
                    let called = self.other_job(pl.line, "CALL", name)?;
                    self.run(called)?;
                }
            }
            self.mark(&job.name, pl.line);
        }
        if !pending.is_empty() {
            return Err(lone_circle(&pending));
        }
        self.stack.pop();
        Ok(())
    }

    /// The job `name` that line `line` calls or starts (`what`), when it is given and not
    /// already running below this one.
    fn other_job(&self, line: usize, what: &str, name: &str) -> Result<&'a ParsedJob> {
        let Some(job) = self.jobs.iter().find(|j| j.name == name) else {
            return Err(invalid(
                line,
                1,
                format!(
                    "{what} JOB:{name}: the job is not given (to_program reads one job; link follows CALL and PSTART)"
                ),
            ));
        };
        if self.stack.iter().any(|s| s == name) || self.stack.len() >= MAX_CALL_DEPTH {
            return Err(invalid(
                line,
                1,
                format!("{what} JOB:{name}: the job calls or starts itself, or nests too deep"),
            ));
        }
        Ok(job)
    }

    fn group_move(&self, r: &Resolved<'_>, kind: MoveKind) -> GroupMove {
        GroupMove { group: r.group, kind, target: r.target.clone(), speed: r.speed }
    }

    fn push_move(&mut self, moves: Vec<GroupMove>, resolved: &[Resolved<'_>], blend: u8) {
        for r in resolved {
            if let Some(p) = self.prev.get_mut(r.group) {
                *p = Some(r.value.clone());
            }
        }
        let tools: Vec<(usize, u8)> = resolved
            .iter()
            .filter(|r| self.groups[r.group].kind == GroupKind::Robot)
            .filter_map(|r| r.tool.map(|t| (r.group, t)))
            .collect();
        if !tools.is_empty() {
            self.tools.insert(self.out.len(), tools);
        }
        self.out.push(Instruction::Move { moves, blend });
    }

    /// Three `MOVC` lines: start (a move of its own only when it is not where the groups
    /// are), via, end.
    fn circle(
        &mut self,
        lines: &[(usize, &[MovePart])],
        vars: &BTreeMap<VarRef, &PositionVar>,
    ) -> Result<()> {
        let [(l1, p1), (l2, p2), (l3, p3)] = lines else { return Ok(()) };
        let (start, b1) = self.resolve(*l1, p1, vars)?;
        let (via, _) = self.resolve(*l2, p2, vars)?;
        let (end, b3) = self.resolve(*l3, p3, vars)?;
        if start.iter().any(|r| self.prev.get(r.group).and_then(Option::as_ref) != Some(r.value)) {
            let moves = start.iter().map(|r| self.group_move(r, r.plain_kind())).collect();
            self.push_move(moves, &start, b1);
        }
        let mut moves = Vec::with_capacity(end.len());
        for r in &end {
            let kind = if r.interp == Interp::Circular && !r.riding {
                let v = via.iter().find(|v| v.group == r.group).ok_or_else(|| {
                    invalid(
                        *l2,
                        1,
                        format!(
                            "the MOVC via line has no position for group {}",
                            self.groups[r.group].name
                        ),
                    )
                })?;
                MoveKind::C { via: v.target.clone() }
            } else {
                r.plain_kind()
            };
            moves.push(self.group_move(r, kind));
        }
        self.push_move(moves, &end, b3);
        Ok(())
    }

    fn resolve<'v>(
        &self,
        line: usize,
        parts: &[MovePart],
        vars: &BTreeMap<VarRef, &'v PositionVar>,
    ) -> Result<(Vec<Resolved<'v>>, u8)> {
        let master =
            parts.first().ok_or_else(|| invalid(line, 1, "a motion line without parts"))?;
        let master_speed = master.speed().ok_or_else(|| {
            invalid(line, master.column, "expected V= or VJ= on the first part of the line")
        })?;
        let mut out: Vec<Resolved<'v>> = Vec::new();
        for part in parts {
            let part_speed = part.speed().unwrap_or(master_speed);
            // SMOVL/SMOVC: the robot's V is relative to the station's part (coordinated motion);
            // the base-frame speed is not in the job, so it is reported as the same value.
            let coordinated = matches!(part.motion, Motion::SMovL | Motion::SMovC);
            let interp = match part.motion {
                Motion::MovJ | Motion::SMovJ => Interp::Joint,
                Motion::MovL | Motion::SMovL => Interp::Linear,
                Motion::MovC | Motion::SMovC => Interp::Circular,
                Motion::MovS | Motion::SMovS | Motion::IMov => {
                    return Err(invalid(
                        line,
                        part.column,
                        format!(
                            "{} cannot be converted to a program; expected MOVJ, MOVL, MOVC or their SMOV forms",
                            part.motion.mnemonic()
                        ),
                    ));
                }
            };
            let has_robot = part.positions.iter().any(|p| p.group.kind == ControlGroupKind::Robot);
            for pos in &part.positions {
                let gi = self.group_index(pos.group).ok_or_else(|| {
                    invalid(
                        line,
                        pos.column,
                        format!("{} of {} is not among the given groups", pos.group, pos.var),
                    )
                })?;
                let var = vars.get(&pos.var).ok_or_else(|| InformError::UnknownVariable {
                    line,
                    column: pos.column,
                    name: pos.var.to_string(),
                })?;
                if out.iter().any(|r| r.group == gi) {
                    return Err(invalid(
                        line,
                        pos.column,
                        format!("{} moves twice on one line", pos.group),
                    ));
                }
                let target = self.target(gi, var)?;
                let riding = self.groups[gi].kind == GroupKind::Station && has_robot;
                let speed = match (coordinated, self.groups[gi].kind, part_speed) {
                    (true, GroupKind::Robot, Speed::Linear { mm_per_s }) => {
                        Speed::Relative { mm_per_s, base_mm_per_s: mm_per_s }
                    }
                    (_, _, s) => s,
                };
                out.push(Resolved {
                    group: gi,
                    value: &var.value,
                    tool: var.tool,
                    target,
                    interp,
                    riding,
                    speed,
                });
            }
        }
        let blend = parts.iter().find_map(|p| p.pl).unwrap_or(0);
        Ok((out, blend))
    }

    /// `RBn` → the n-th robot of the groups, `STn` → the n-th station.
    fn group_index(&self, g: ControlGroup) -> Option<usize> {
        let kind = match g.kind {
            ControlGroupKind::Robot => GroupKind::Robot,
            ControlGroupKind::Station => GroupKind::Station,
            ControlGroupKind::Base => return None,
        };
        self.groups
            .iter()
            .enumerate()
            .filter(|(_, gr)| gr.kind == kind)
            .nth(usize::from(g.number).checked_sub(1)?)
            .map(|(i, _)| i)
    }

    fn target(&self, gi: usize, var: &PositionVar) -> Result<Target> {
        let g = &self.groups[gi];
        match &var.value {
            PositionValue::Pulse(pulses) => {
                if pulses.len() != g.dof || g.pulses_per_deg.len() != g.dof {
                    return Err(InformError::ValueCount {
                        line: var.line,
                        column: var.column,
                        name: var.var.to_string(),
                        expected: format!("{} pulses for group {} ({} axes)", g.dof, g.name, g.dof),
                        found: pulses.len(),
                    });
                }
                if g.pulses_per_deg.iter().any(|k| !k.is_finite() || *k == 0.0) {
                    return Err(invalid(
                        var.line,
                        var.column,
                        format!("group {} has a zero or non-finite pulse scale", g.name),
                    ));
                }
                let joints = pulses
                    .iter()
                    .zip(&g.pulses_per_deg)
                    .map(|(&p, &k)| (p as f64 / k).to_radians())
                    .collect();
                Ok(Target::Joints(joints))
            }
            PositionValue::Cartesian { frame, values, rconf } => {
                if g.kind != GroupKind::Robot {
                    return Err(invalid(
                        var.line,
                        var.column,
                        format!("{} is Cartesian but group {} is a station", var.var, g.name),
                    ));
                }
                if let Frame::User(n) = frame {
                    return Err(invalid(
                        var.line,
                        var.column,
                        format!("{} is in user frame {n}; expected ROBOT or BASE", var.var),
                    ));
                }
                let config = match rconf.as_slice() {
                    [] => None,
                    flags => Some(ArmConfig::from_rconf(flags).map_err(|i| {
                        invalid(
                            var.line,
                            var.column,
                            match flags.get(i) {
                                Some(f) => format!(
                                    "{} is under ///RCONF whose flag {} is {f}; expected {}",
                                    var.var,
                                    i + 1,
                                    if i < 6 {
                                        "0 or 1"
                                    } else {
                                        "0 (redundant and external axes)"
                                    }
                                ),
                                None => format!(
                                    "{} is under ///RCONF with {i} flags; expected at least 6",
                                    var.var
                                ),
                            },
                        )
                    })?),
                };
                let (translation_mm, rotation_wxyz) = yaskawa_to_pose(*values);
                Ok(Target::Pose { translation_mm, rotation_wxyz, config })
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Emitter
// ---------------------------------------------------------------------------------------------

/// The INFORM group slots of a program: `slots[s]` lists the program groups of `///GROUP{s+1}`
/// (robot first), `ids[g]` is group g's control group.
#[derive(Debug, Clone)]
struct Layout {
    slots: Vec<Vec<usize>>,
    ids: Vec<ControlGroup>,
}

impl Layout {
    fn new(program: &Program) -> Result<Self> {
        let groups = &program.groups;
        let robots: Vec<usize> =
            (0..groups.len()).filter(|&g| groups[g].kind == GroupKind::Robot).collect();
        let stations: Vec<usize> =
            (0..groups.len()).filter(|&g| groups[g].kind == GroupKind::Station).collect();
        for g in groups {
            let dof_ok = match g.kind {
                GroupKind::Robot => (6..=7).contains(&g.dof),
                GroupKind::Station => (1..=6).contains(&g.dof),
            };
            if !dof_ok || g.pulses_per_deg.len() != g.dof {
                return Err(InformError::Layout(format!(
                    "group {} has {} axes and {} pulse scales (robots take 6 or 7 axes, stations 1 to 6)",
                    g.name,
                    g.dof,
                    g.pulses_per_deg.len()
                )));
            }
            if g.pulses_per_deg.iter().any(|k| !k.is_finite() || *k == 0.0) {
                return Err(InformError::Layout(format!(
                    "group {} has a zero or non-finite pulse scale",
                    g.name
                )));
            }
        }
        let slots = match (robots.as_slice(), stations.as_slice()) {
            ([r], []) => vec![vec![*r]],
            ([], [s]) => vec![vec![*s]],
            ([r], [s]) => vec![vec![*r], vec![*s]],
            ([r1, r2], []) => vec![vec![*r1], vec![*r2]],
            ([r1, r2], [s]) => vec![vec![*r1, *s], vec![*r2]],
            _ => {
                return Err(InformError::Layout(format!(
                    "{} robots and {} stations; expected one or two robots and at most one station, or one station alone",
                    robots.len(),
                    stations.len()
                )));
            }
        };
        let mut ids = vec![ControlGroup { kind: ControlGroupKind::Robot, number: 1 }; groups.len()];
        for (n, &r) in robots.iter().enumerate() {
            ids[r] = ControlGroup { kind: ControlGroupKind::Robot, number: n as u8 + 1 };
        }
        for (n, &s) in stations.iter().enumerate() {
            ids[s] = ControlGroup { kind: ControlGroupKind::Station, number: n as u8 + 1 };
        }
        Ok(Self { slots, ids })
    }

    fn group_lines(&self) -> Vec<String> {
        self.slots
            .iter()
            .enumerate()
            .map(|(s, slot)| {
                let ids: Vec<String> = slot.iter().map(|&g| self.ids[g].to_string()).collect();
                format!("///GROUP{} {}", s + 1, ids.join(","))
            })
            .collect()
    }
}

/// A position a body line needs, numbered when its page is rendered.
#[derive(Debug, Clone)]
struct VarPlan {
    kind: VarKind,
    tool: u8,
    /// The manipulator type of a Cartesian (`P`) position.
    config: Option<ArmConfig>,
    /// The text after `=`.
    values: String,
}

/// One part of a motion line before numbering.
#[derive(Debug, Clone)]
struct PartPlan {
    mnemonic: &'static str,
    vars: Vec<VarPlan>,
    /// Speed and PL tags.
    tail: Vec<String>,
}

#[derive(Debug, Clone)]
enum BodyLine {
    Text(String),
    Motion(Vec<PartPlan>),
}

/// The lines of one program instruction: a page never splits them.
#[derive(Debug, Clone)]
struct Unit {
    index: usize,
    lines: Vec<BodyLine>,
    arcof: bool,
}

impl Unit {
    fn vars(&self) -> impl Iterator<Item = &VarPlan> {
        self.lines
            .iter()
            .flat_map(|l| match l {
                BodyLine::Text(_) => &[][..],
                BodyLine::Motion(parts) => &parts[..],
            })
            .flat_map(|p| &p.vars)
    }
}

/// The `///TOOL` sequence of one position section.
#[derive(Debug, Clone, Copy, Default)]
struct ToolRun {
    first: Option<u8>,
    last: Option<u8>,
    changes: usize,
    count: usize,
}

impl ToolRun {
    fn push(&mut self, tool: u8) {
        match self.last {
            None => self.first = Some(tool),
            Some(l) if l != tool => self.changes += 1,
            Some(_) => {}
        }
        self.last = Some(tool);
        self.count += 1;
    }
}

/// Counts the lines of a job as units are added, exactly as [`Emitter::render`] writes them.
#[derive(Debug, Clone, Copy, Default)]
struct Meter {
    c: ToolRun,
    ec: ToolRun,
    p: ToolRun,
    /// The manipulator type the `P` positions so far end under, and how many `///RCONF`
    /// lines they take.
    config: Option<ArmConfig>,
    rconf_lines: usize,
    body: usize,
}

impl Meter {
    fn add(&mut self, unit: &Unit) {
        for v in unit.vars() {
            match v.kind {
                VarKind::C => self.c.push(v.tool),
                VarKind::Ec => self.ec.push(v.tool),
                _ => {
                    self.p.push(v.tool);
                    if v.config.is_some() && v.config != self.config {
                        self.config = v.config;
                        self.rconf_lines += 1;
                    }
                }
            }
        }
        self.body += unit.lines.len();
    }

    fn lines(&self, slots: usize) -> usize {
        // /JOB, //NAME, //POS, ///NPOS.
        let mut n = 4;
        let vars = self.c.count + self.ec.count + self.p.count;
        if vars > 0 {
            let mut tool_lines = 1;
            let mut last: Option<u8> = None;
            for run in [self.c, self.ec, self.p] {
                if run.count == 0 {
                    continue;
                }
                if last.is_some() && last != run.first {
                    tool_lines += 1;
                }
                tool_lines += run.changes;
                last = run.last;
            }
            n += tool_lines + vars;
            if self.c.count + self.ec.count > 0 {
                n += 2; // ///POSTYPE PULSE, ///PULSE
            }
            if self.p.count > 0 {
                n += 2 + self.rconf_lines; // ///POSTYPE ROBOT, ///RECTAN, each ///RCONF
            }
        }
        // //INST, ///DATE, ///ATTR, groups, NOP, body, END.
        n + 3 + slots + 1 + self.body + 1
    }
}

#[derive(Debug)]
struct Emitter<'p> {
    program: &'p Program,
    options: &'p InformOptions,
    layout: Layout,
    /// The tool station positions carry: RB1's.
    ec_tool: u8,
    prev: Vec<Option<Target>>,
}

/// Writes `program` as INFORM jobs: one job, or (when it needs more than
/// [`InformOptions::max_lines`] lines) the master job followed by its pages. See the module
/// documentation for the rules.
pub fn emit(program: &Program, options: &InformOptions) -> Result<Vec<Job>> {
    let mut jobs = emit_one(program, options)?;
    // The jobs it starts in parallel (`PSTART`), after its own, each once.
    let mut started: Vec<&Program> = Vec::new();
    let mut todo: Vec<&Program> = vec![program];
    while let Some(p) = todo.pop() {
        for i in &p.instructions {
            if let Instruction::StartTask { program: sub, .. } = i
                && !started.iter().any(|q| q.name == sub.name)
            {
                started.push(sub);
                todo.push(sub);
            }
        }
    }
    for sub in started {
        for job in emit_one(&moving_groups_only(sub), options)? {
            if jobs.iter().any(|j| j.name == job.name) {
                return Err(InformError::InvalidName {
                    name: sub.name.clone(),
                    reason: format!("two jobs would be named {}", job.name),
                });
            }
            jobs.push(job);
        }
    }
    Ok(jobs)
}

/// A started job as its own job file writes it: with only the groups it moves (a sub-task's
/// job names its groups, `///GROUP1 ST1`), the moves' group indices renumbered.
fn moving_groups_only(program: &Program) -> Program {
    let moved: Vec<usize> = program.moved_groups().into_iter().collect();
    let mut p = program.clone();
    p.groups = moved.iter().map(|&g| program.groups[g].clone()).collect();
    for i in &mut p.instructions {
        if let Instruction::Move { moves, .. } = i {
            for m in moves {
                m.group = moved.iter().position(|&g| g == m.group).unwrap_or(m.group);
            }
        }
    }
    p
}

/// [`emit`] of one program (and its pages), without the jobs it starts.
fn emit_one(program: &Program, options: &InformOptions) -> Result<Vec<Job>> {
    if !valid_date(&options.date) {
        return Err(InformError::InvalidOption {
            option: "date",
            expected: "yyyy/mm/dd hh:mm",
            found: options.date.clone(),
        });
    }
    let name = sanitize_job_name(&program.name)?;
    let layout = Layout::new(program)?;
    let ec_tool = program
        .groups
        .iter()
        .find(|g| g.kind == GroupKind::Robot)
        .and_then(|g| g.tool_number)
        .unwrap_or(0);
    let mut em =
        Emitter { program, options, layout, ec_tool, prev: vec![None; program.groups.len()] };
    let units = em.prepare()?;
    let slots = em.layout.slots.len();
    let max = options.max_lines;

    let mut whole = Meter::default();
    units.iter().for_each(|u| whole.add(u));
    if whole.lines(slots) <= max {
        let text = em.render(&name, &units);
        return Ok(vec![Job { name, text }]);
    }

    let ranges = paginate(&units, slots, max)?;
    if ranges.len() > MAX_PAGES {
        return Err(InformError::Paging(format!(
            "the program needs {} pages of {max} lines; at most {MAX_PAGES}",
            ranges.len()
        )));
    }
    let master_lines = 7 + slots + 1 + ranges.len() + 1;
    if master_lines > max {
        return Err(InformError::Paging(format!(
            "the master job would need {master_lines} lines for {} pages; max_lines is {max}",
            ranges.len()
        )));
    }
    let base: String = name.chars().take(MAX_JOB_NAME_LEN - PAGE_SUFFIX_LEN).collect();
    let page_names: Vec<String> = (1..=ranges.len()).map(|n| format!("{base}_{n:03}")).collect();
    let mut jobs = Vec::with_capacity(ranges.len() + 1);
    jobs.push(Job { name: base.clone(), text: em.render_master(&base, &page_names) });
    for (range, page) in ranges.into_iter().zip(page_names) {
        let text = em.render(&page, &units[range]);
        let n = text.lines().count();
        if n > max {
            return Err(InformError::Paging(format!(
                "page {page} came out with {n} lines, above {max}"
            )));
        }
        jobs.push(Job { name: page, text });
    }
    Ok(jobs)
}

/// Splits units into pages of at most `max` lines: greedy, broken after the last `ARCOF` in
/// the second half of a full page when there is one.
fn paginate(units: &[Unit], slots: usize, max: usize) -> Result<Vec<Range<usize>>> {
    let mut ranges = Vec::new();
    let mut start = 0;
    while start < units.len() {
        let mut meter = Meter::default();
        let mut end = start;
        let mut after_arcof: Option<usize> = None;
        while let Some(unit) = units.get(end) {
            let mut trial = meter;
            trial.add(unit);
            if trial.lines(slots) > max {
                break;
            }
            meter = trial;
            end += 1;
            if unit.arcof && 2 * meter.lines(slots) > max {
                after_arcof = Some(end);
            }
        }
        if end == start {
            let mut alone = Meter::default();
            alone.add(&units[start]);
            return Err(InformError::Instruction {
                index: units[start].index,
                message: format!(
                    "needs a job of {} lines with its header; max_lines is {max}",
                    alone.lines(slots)
                ),
            });
        }
        if end < units.len()
            && let Some(b) = after_arcof
        {
            end = b;
        }
        ranges.push(start..end);
        start = end;
    }
    Ok(ranges)
}

impl Emitter<'_> {
    fn prepare(&mut self) -> Result<Vec<Unit>> {
        let program = self.program;
        let mut units = Vec::with_capacity(program.instructions.len());
        for (index, ins) in program.instructions.iter().enumerate() {
            let text = |s: String| vec![BodyLine::Text(s)];
            let (lines, arcof) = match ins {
                Instruction::Move { moves, blend } => (self.motion(index, moves, *blend)?, false),
                Instruction::ArcOn(w) => {
                    (text(format!("ARCON ASF#({})", self.weld_job(index, *w)?)), false)
                }
                Instruction::ArcSet(w) => {
                    (text(format!("ARCSET ASF#({})", self.weld_job(index, *w)?)), false)
                }
                Instruction::ArcOff => (text("ARCOF".to_string()), true),
                Instruction::Comment(s) => {
                    (comment_lines(s).into_iter().map(BodyLine::Text).collect(), false)
                }
                Instruction::Wait { seconds } => (timer_lines(index, *seconds)?, false),
                Instruction::SetOutput { output, on } => {
                    (text(format!("DOUT OT#({output}) {}", on_off_text(*on))), false)
                }
                Instruction::Pulse { output, seconds } => {
                    let t = hundredths(index, "PULSE", *seconds)?.max(1);
                    (text(format!("PULSE OT#({output}) T={}", fmt_hundredths(t))), false)
                }
                Instruction::StartTask { task, program } => (
                    text(format!("PSTART JOB:{} SUB{task}", sanitize_job_name(&program.name)?)),
                    false,
                ),
                Instruction::WaitTask { task } => (text(format!("PWAIT SUB{task}")), false),
                Instruction::WaitInput { input, on, timeout_s } => {
                    let mut line = format!("WAIT IN#({input})={}", on_off_text(*on));
                    if let Some(t) = timeout_s {
                        line.push_str(&format!(
                            " T={}",
                            fmt_hundredths(hundredths(index, "WAIT", *t)?)
                        ));
                    }
                    (text(line), false)
                }
            };
            if !lines.is_empty() {
                units.push(Unit { index, lines, arcof });
            }
        }
        Ok(units)
    }

    fn weld_job(&self, index: usize, w: WeldSetting) -> Result<u32> {
        match w {
            WeldSetting::Job(n) => Ok(n),
            WeldSetting::FeedIpm(ipm) => {
                let offset =
                    self.options.job_offset.ok_or(InformError::MissingJobOffset { index, ipm })?;
                WeldJob::for_feed(offset, ipm).map(|j| j.0).ok_or_else(|| {
                    InformError::Instruction {
                        index,
                        message: format!("wire feed {ipm} ipm gives no weld job number"),
                    }
                })
            }
        }
    }

    /// The body lines of one move: one line, or three for a circle.
    fn motion(&mut self, index: usize, moves: &[GroupMove], blend: u8) -> Result<Vec<BodyLine>> {
        let program = self.program;
        let groups = &program.groups;
        let err = |message: String| InformError::Instruction { index, message };
        if moves.is_empty() {
            return Err(err("a move needs at least one group".to_string()));
        }
        if blend > 8 {
            return Err(err(format!("blend {blend} is outside 0..8")));
        }
        let mut by_group: Vec<Option<&GroupMove>> = vec![None; groups.len()];
        for gm in moves {
            let slot = by_group
                .get_mut(gm.group)
                .ok_or_else(|| err(format!("group index {} is out of range", gm.group)))?;
            if slot.is_some() {
                return Err(err(format!("group {} moves twice", groups[gm.group].name)));
            }
            let (value, ok) = match gm.speed {
                Speed::Linear { mm_per_s } => (mm_per_s, mm_per_s.is_finite() && mm_per_s >= 0.0),
                Speed::Joint { percent } => (percent, percent.is_finite() && percent >= 0.0),
                Speed::Relative { mm_per_s, .. } => {
                    (mm_per_s, mm_per_s.is_finite() && mm_per_s >= 0.0)
                }
            };
            if !ok {
                return Err(err(format!(
                    "group {}: speed {value} is not a speed",
                    groups[gm.group].name
                )));
            }
            *slot = Some(gm);
        }
        let circular = moves.iter().any(|m| matches!(m.kind, MoveKind::C { .. }));
        let n_lines = if circular { 3 } else { 1 };
        let mut targets: Vec<Vec<Target>> = vec![Vec::new(); groups.len()];
        for gm in moves {
            let name = &groups[gm.group].name;
            targets[gm.group] = if circular {
                let start = self.prev[gm.group].clone().ok_or_else(|| {
                    err(format!("group {name}: a circular move starts at the previous target, and there is none"))
                })?;
                let via = match &gm.kind {
                    MoveKind::C { via } => via.clone(),
                    _ => midpoint(&start, &gm.target).ok_or_else(|| {
                        err(format!("group {name}: cannot interpolate between a joint and a pose target in a circular move"))
                    })?,
                };
                vec![start, via, gm.target.clone()]
            } else {
                vec![gm.target.clone()]
            };
        }
        let first_moving = self
            .layout
            .slots
            .iter()
            .flatten()
            .find_map(|&g| by_group[g])
            .ok_or_else(|| err("no group of the move is in the layout".to_string()))?;

        let mut lines = Vec::with_capacity(n_lines);
        for k in 0..n_lines {
            let mut parts: Vec<PartPlan> = Vec::new();
            let target_at = |g: usize| {
                targets[g]
                    .get(k)
                    .ok_or_else(|| err(format!("internal: no target {k} of group {g}")))
            };
            for (s, slot) in self.layout.slots.iter().enumerate() {
                let robot = slot.iter().copied().find(|&g| groups[g].kind == GroupKind::Robot);
                let station = slot.iter().copied().find(|&g| groups[g].kind == GroupKind::Station);
                let moving = |g: &usize| by_group[*g].is_some();
                let master = parts.is_empty();
                if let Some(r) = robot.filter(moving) {
                    let gm = by_group[r].ok_or_else(|| err("internal: robot move".to_string()))?;
                    // A coordinated (relative) speed makes the robot the station's slave: SMOVx.
                    let coordinated = matches!(gm.speed, Speed::Relative { .. });
                    let (mnemonic, interp) = match (&gm.kind, coordinated) {
                        (MoveKind::J, _) => ("MOVJ", Interp::Joint),
                        (MoveKind::L, false) => ("MOVL", Interp::Linear),
                        (MoveKind::L, true) => ("SMOVL", Interp::Linear),
                        (MoveKind::C { .. }, false) => ("MOVC", Interp::Circular),
                        (MoveKind::C { .. }, true) => ("SMOVC", Interp::Circular),
                    };
                    let mut vars = vec![self.var(index, r, target_at(r)?)?];
                    if let Some(st) = station.filter(moving) {
                        vars.push(self.var(index, st, target_at(st)?)?);
                    }
                    let tail = speed_tag(index, &groups[r], interp, gm.speed, master)?;
                    parts.push(PartPlan { mnemonic, vars, tail: tail.into_iter().collect() });
                } else if let Some(st) = station.filter(moving) {
                    let gm =
                        by_group[st].ok_or_else(|| err("internal: station move".to_string()))?;
                    let vars = vec![self.var(index, st, target_at(st)?)?];
                    // The station of a coordinated move sets the pace itself: no speed.
                    let slaved = moves.iter().any(|m| matches!(m.speed, Speed::Relative { .. }));
                    let tail = if slaved && !master {
                        None
                    } else {
                        speed_tag(index, &groups[st], Interp::Joint, gm.speed, master)?
                    };
                    parts.push(PartPlan {
                        mnemonic: "MOVJ",
                        vars,
                        tail: tail.into_iter().collect(),
                    });
                } else if s == 0 {
                    // GROUP1 leads every line: hold it where it is.
                    let hold =
                        robot.or(station).ok_or_else(|| err("internal: empty slot".to_string()))?;
                    let g = &groups[hold];
                    let at = self.prev[hold].clone().ok_or_else(|| {
                        err(format!(
                            "group {} does not move and has no previous target to hold, but INFORM writes GROUP1 ({}) first on every line",
                            g.name, self.layout.ids[hold]
                        ))
                    })?;
                    let (mnemonic, interp) = match (g.kind, first_moving.speed) {
                        (GroupKind::Robot, Speed::Linear { .. } | Speed::Relative { .. }) => {
                            ("MOVL", Interp::Linear)
                        }
                        _ => ("MOVJ", Interp::Joint),
                    };
                    let vars = vec![self.var(index, hold, &at)?];
                    let tail = speed_tag(index, g, interp, first_moving.speed, true)?;
                    parts.push(PartPlan { mnemonic, vars, tail: tail.into_iter().collect() });
                }
            }
            if blend > 0
                && k + 1 == n_lines
                && let Some(first) = parts.first_mut()
            {
                first.tail.push(format!("PL={blend}"));
            }
            lines.push(BodyLine::Motion(parts));
        }
        for gm in moves {
            self.prev[gm.group] = Some(gm.target.clone());
        }
        Ok(lines)
    }

    /// The position variable of group `gi` at `target`.
    fn var(&self, index: usize, gi: usize, target: &Target) -> Result<VarPlan> {
        let g = &self.program.groups[gi];
        let err = |message: String| InformError::Instruction {
            index,
            message: format!("group {}: {message}", g.name),
        };
        match target {
            Target::Joints(joints) => {
                let pulses = to_pulses(g, joints).map_err(err)?;
                let (kind, tool) = match g.kind {
                    GroupKind::Robot => (VarKind::C, g.tool_number.unwrap_or(0)),
                    GroupKind::Station => (VarKind::Ec, self.ec_tool),
                };
                let values: Vec<String> = pulses.iter().map(ToString::to_string).collect();
                Ok(VarPlan { kind, tool, config: None, values: values.join(",") })
            }
            Target::Pose { translation_mm, rotation_wxyz, config } => {
                if g.kind != GroupKind::Robot {
                    return Err(err("a station takes joint targets only".to_string()));
                }
                let v = pose_to_yaskawa(*translation_mm, *rotation_wxyz).ok_or_else(|| {
                    err("the pose is not finite or its quaternion is zero".to_string())
                })?;
                let values: Vec<String> = v
                    .iter()
                    .enumerate()
                    .map(|(i, x)| fmt_fixed(*x, if i < 3 { 3 } else { 4 }))
                    .collect();
                Ok(VarPlan {
                    kind: VarKind::P,
                    tool: g.tool_number.unwrap_or(0),
                    config: Some(config.unwrap_or(DEFAULT_CONFIG)),
                    values: values.join(","),
                })
            }
        }
    }

    /// One job of `units`, variables numbered from 0.
    fn render(&self, name: &str, units: &[Unit]) -> String {
        // (tool, line, manipulator type) of each position.
        type Pos = (u8, String, Option<ArmConfig>);
        let mut c: Vec<Pos> = Vec::new();
        let mut ec: Vec<Pos> = Vec::new();
        let mut p: Vec<Pos> = Vec::new();
        let mut body: Vec<String> = Vec::new();
        for line in units.iter().flat_map(|u| &u.lines) {
            match line {
                BodyLine::Text(t) => body.push(t.clone()),
                BodyLine::Motion(parts) => {
                    let mut s = String::new();
                    for (i, part) in parts.iter().enumerate() {
                        if i > 0 {
                            s.push_str("  +");
                        }
                        s.push_str(part.mnemonic);
                        for v in &part.vars {
                            let list = match v.kind {
                                VarKind::C => &mut c,
                                VarKind::Ec => &mut ec,
                                _ => &mut p,
                            };
                            let r = VarRef {
                                kind: v.kind,
                                index: u32::try_from(list.len()).unwrap_or(u32::MAX),
                            };
                            s.push(' ');
                            s.push_str(&r.to_string());
                            list.push((v.tool, format!("{r}={}", v.values), v.config));
                        }
                        for t in &part.tail {
                            s.push(' ');
                            s.push_str(t);
                        }
                    }
                    body.push(s);
                }
            }
        }
        let mut out: Vec<String> = vec![
            "/JOB".to_string(),
            format!("//NAME {name}"),
            "//POS".to_string(),
            format!("///NPOS {},0,{},{},0,0", c.len(), ec.len(), p.len()),
        ];
        if let Some(t0) = c.first().or(ec.first()).or(p.first()).map(|v| v.0) {
            out.push(format!("///TOOL {t0}"));
            let mut current = t0;
            let mut config: Option<ArmConfig> = None;
            let mut push = |out: &mut Vec<String>, list: &[Pos]| {
                for (tool, line, c) in list {
                    // ///RCONF first: the testbed's jobs write it right after ///RECTAN.
                    if let Some(k) = c
                        && config != Some(*k)
                    {
                        out.push(rconf_line(k));
                        config = Some(*k);
                    }
                    if *tool != current {
                        out.push(format!("///TOOL {tool}"));
                        current = *tool;
                    }
                    out.push(line.clone());
                }
            };
            if !c.is_empty() || !ec.is_empty() {
                out.push("///POSTYPE PULSE".to_string());
                out.push("///PULSE".to_string());
                push(&mut out, &c);
                push(&mut out, &ec);
            }
            if !p.is_empty() {
                out.push("///POSTYPE ROBOT".to_string());
                out.push("///RECTAN".to_string());
                push(&mut out, &p);
            }
        }
        self.inst_header(&mut out);
        out.extend(body);
        out.push("END".to_string());
        join_lines(&out)
    }

    /// The master job of a paged program: no positions, one `CALL` per page.
    fn render_master(&self, name: &str, pages: &[String]) -> String {
        let mut out: Vec<String> = vec![
            "/JOB".to_string(),
            format!("//NAME {name}"),
            "//POS".to_string(),
            "///NPOS 0,0,0,0,0,0".to_string(),
        ];
        self.inst_header(&mut out);
        out.extend(pages.iter().map(|p| format!("CALL JOB:{p}")));
        out.push("END".to_string());
        join_lines(&out)
    }

    /// `//INST` … `NOP`.
    fn inst_header(&self, out: &mut Vec<String>) {
        out.push("//INST".to_string());
        out.push(format!("///DATE {}", self.options.date));
        out.push("///ATTR SC,RW".to_string());
        out.extend(self.layout.group_lines());
        out.push("NOP".to_string());
    }
}

/// The longest `TIMER` (s): `T=` holds hundredths in 16 bits.
const MAX_TIMER_HUNDREDTHS: u32 = 65_535;

fn on_off_text(on: bool) -> &'static str {
    if on { "ON" } else { "OFF" }
}

/// A time as INFORM's `T=` holds it: whole hundredths of a second.
fn hundredths(index: usize, what: &str, seconds: f64) -> Result<u32> {
    let h = (seconds * 100.0).round();
    if !(0.0..=f64::from(u32::MAX)).contains(&h) {
        return Err(InformError::Instruction {
            index,
            message: format!("{what}: {seconds} s is not a time INFORM can hold"),
        });
    }
    Ok(h as u32)
}

fn fmt_hundredths(h: u32) -> String {
    format!("{}.{:02}", h / 100, h % 100)
}

/// `TIMER` lines for a wait (several when it is longer than one `TIMER` holds; none when it
/// rounds to 0.00 s).
fn timer_lines(index: usize, seconds: f64) -> Result<Vec<BodyLine>> {
    let mut left = hundredths(index, "TIMER", seconds)?;
    let mut out = Vec::new();
    while left > 0 {
        let t = left.min(MAX_TIMER_HUNDREDTHS);
        out.push(BodyLine::Text(format!("TIMER T={}", fmt_hundredths(t))));
        left -= t;
    }
    Ok(out)
}

fn join_lines(lines: &[String]) -> String {
    let mut s = lines.join("\n");
    s.push('\n');
    s
}

/// The speed tag of a part, `None` for a `+` part whose speed INFORM cannot write there.
fn speed_tag(
    index: usize,
    group: &Group,
    interp: Interp,
    speed: Speed,
    master: bool,
) -> Result<Option<String>> {
    match (interp, speed) {
        (Interp::Joint, Speed::Joint { percent }) => {
            Ok(Some(format!("VJ={:.2}", quantize_joint_speed(percent))))
        }
        (
            Interp::Linear | Interp::Circular,
            Speed::Linear { mm_per_s } | Speed::Relative { mm_per_s, .. },
        ) => Ok(Some(format!("V={:.1}", quantize_linear_speed(mm_per_s)))),
        _ if !master => Ok(None),
        (Interp::Joint, _) => Err(InformError::Instruction {
            index,
            message: format!(
                "group {}: MOVJ needs a joint speed (VJ, percent), found a linear speed",
                group.name
            ),
        }),
        _ => Err(InformError::Instruction {
            index,
            message: format!(
                "group {}: MOVL and MOVC need a linear speed (V, mm/s), found a joint speed",
                group.name
            ),
        }),
    }
}

/// Halfway between two targets of one kind: joint-space mean, or translation mean and the
/// normalised quaternion sum (the slerp midpoint).
fn midpoint(a: &Target, b: &Target) -> Option<Target> {
    match (a, b) {
        (Target::Joints(a), Target::Joints(b)) if a.len() == b.len() => {
            Some(Target::Joints(a.iter().zip(b).map(|(x, y)| (x + y) / 2.0).collect()))
        }
        (
            Target::Pose { translation_mm: ta, rotation_wxyz: qa, config: ca },
            Target::Pose { translation_mm: tb, rotation_wxyz: qb, config: cb },
        ) => {
            let dot: f64 = qa.iter().zip(qb).map(|(x, y)| x * y).sum();
            let sign = if dot < 0.0 { -1.0 } else { 1.0 };
            let sum: [f64; 4] = std::array::from_fn(|i| qa[i] + sign * qb[i]);
            let n = sum.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !n.is_finite() || n < 1e-12 {
                return None;
            }
            Some(Target::Pose {
                translation_mm: std::array::from_fn(|i| (ta[i] + tb[i]) / 2.0),
                rotation_wxyz: sum.map(|v| v / n),
                // Halfway between two targets of one manipulator type is of that type.
                config: if ca == cb { *ca } else { None },
            })
        }
        _ => None,
    }
}

/// A comment as `'` lines of at most [`MAX_COMMENT_LEN`] printable ASCII characters.
fn comment_lines(s: &str) -> Vec<String> {
    let clean: Vec<char> =
        s.trim_end().chars().map(|c| if (' '..='~').contains(&c) { c } else { '?' }).collect();
    let lines: Vec<String> = clean
        .chunks(MAX_COMMENT_LEN)
        .map(|chunk| chunk.iter().collect::<String>().trim_end().to_string())
        .filter(|c| !c.is_empty())
        .map(|c| format!("'{c}"))
        .collect();
    if lines.is_empty() { vec!["'".to_string()] } else { lines }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const AAA: &str = include_str!("../../tests/data/inform-samples/AAA.JBI");
    const R1_MOVE: &str = include_str!("../../tests/data/inform-samples/R1-MOVE.JBI");
    const R1_R2_S1: &str = include_str!("../../tests/data/inform-samples/R1-R2-S1.JBI");
    const R1_S1_SAMPLE: &str = include_str!("../../tests/data/inform-samples/R1-S1-SAMPLE.JBI");
    const S1_MOV: &str = include_str!("../../tests/data/inform-samples/S1-MOV.JBI");

    fn ma2010() -> Group {
        crate::program::from_plan::cell_groups(&waam_schemas::config::CellConfig::reference(), true)
            .expect("the reference cell has a welder, a positioner and a monitor")
            .swap_remove(0)
    }

    fn d500b() -> Group {
        crate::program::from_plan::cell_groups(&waam_schemas::config::CellConfig::reference(), true)
            .expect("the reference cell has a welder, a positioner and a monitor")
            .swap_remove(1)
    }

    fn ma1440() -> Group {
        crate::program::from_plan::cell_groups(&waam_schemas::config::CellConfig::reference(), true)
            .expect("the reference cell has a welder, a positioner and a monitor")
            .swap_remove(2)
    }

    fn options() -> InformOptions {
        InformOptions { date: "2026/12/13 14:54".to_string(), ..InformOptions::default() }
    }

    fn lin(mm_per_s: f64) -> Speed {
        Speed::Linear { mm_per_s }
    }

    fn jnt(percent: f64) -> Speed {
        Speed::Joint { percent }
    }

    fn gm(group: usize, kind: MoveKind, joints: &[f64], speed: Speed) -> GroupMove {
        GroupMove { group, kind, target: Target::Joints(joints.to_vec()), speed }
    }

    fn pose_target(t: [f64; 3], axis: [f64; 3], angle_deg: f64) -> Target {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let h = angle_deg.to_radians() / 2.0;
        let s = h.sin() / n;
        Target::Pose {
            translation_mm: t,
            rotation_wxyz: [h.cos(), axis[0] * s, axis[1] * s, axis[2] * s],
            config: None,
        }
    }

    fn mv(moves: Vec<GroupMove>, blend: u8) -> Instruction {
        Instruction::Move { moves, blend }
    }

    /// A joint vector that differs per step.
    fn wave(k: usize, dof: usize, phase: f64) -> Vec<f64> {
        (0..dof).map(|j| 0.8 * ((k as f64) * 0.013 + phase + j as f64 * 0.7).sin()).collect()
    }

    fn quantized(s: Speed) -> Speed {
        match s {
            Speed::Linear { mm_per_s } => lin(quantize_linear_speed(mm_per_s)),
            Speed::Joint { percent } => jnt(quantize_joint_speed(percent)),
            Speed::Relative { mm_per_s, base_mm_per_s } => Speed::Relative {
                mm_per_s: quantize_linear_speed(mm_per_s),
                base_mm_per_s: quantize_linear_speed(base_mm_per_s),
            },
        }
    }

    fn angle_diff_deg(a: f64, b: f64) -> f64 {
        let d = (a - b).rem_euclid(360.0);
        d.min(360.0 - d)
    }

    fn assert_same_target(g: &Group, expected: &Target, actual: &Target, what: &str) {
        match (expected, actual) {
            (Target::Joints(e), Target::Joints(a)) => {
                assert_eq!(
                    to_pulses(g, e).unwrap(),
                    to_pulses(g, a).unwrap(),
                    "{what}: pulses of {}",
                    g.name
                );
            }
            (
                Target::Pose { translation_mm: te, rotation_wxyz: qe, config: ce },
                Target::Pose { translation_mm: ta, rotation_wxyz: qa, config: ca },
            ) => {
                // A target without a configuration is written as the default one.
                assert_eq!(*ca, Some(ce.unwrap_or(DEFAULT_CONFIG)), "{what}: manipulator type");
                for i in 0..3 {
                    assert!((te[i] - ta[i]).abs() < 1e-3, "{what}: translation {te:?} vs {ta:?}");
                }
                let ye = pose_to_yaskawa(*te, *qe).unwrap();
                let ya = pose_to_yaskawa(*ta, *qa).unwrap();
                for i in 3..6 {
                    assert!(angle_diff_deg(ye[i], ya[i]) < 1e-4, "{what}: angles {ye:?} vs {ya:?}");
                }
            }
            _ => panic!("{what}: target kinds differ: {expected:?} vs {actual:?}"),
        }
    }

    /// `actual` is `expected` after INFORM quantisation (pulses, speeds, poses).
    fn assert_equivalent(expected: &Program, actual: &Program) {
        assert_eq!(expected.instructions.len(), actual.instructions.len(), "instruction count");
        for (i, (e, a)) in expected.instructions.iter().zip(&actual.instructions).enumerate() {
            match (e, a) {
                (
                    Instruction::Move { moves: me, blend: be },
                    Instruction::Move { moves: ma, blend: ba },
                ) => {
                    assert_eq!(be, ba, "instruction {i}: blend");
                    assert_eq!(me.len(), ma.len(), "instruction {i}: groups");
                    for (x, y) in me.iter().zip(ma) {
                        let what = format!("instruction {i}");
                        assert_eq!(x.group, y.group, "{what}: group order");
                        let g = &expected.groups[x.group];
                        assert_same_target(g, &x.target, &y.target, &what);
                        match (&x.kind, &y.kind) {
                            (MoveKind::C { via: v1 }, MoveKind::C { via: v2 }) => {
                                assert_same_target(g, v1, v2, &what)
                            }
                            (k1, k2) => assert_eq!(k1, k2, "{what}: kind"),
                        }
                        assert_eq!(quantized(x.speed), y.speed, "{what}: speed of {}", g.name);
                    }
                }
                _ => assert_eq!(e, a, "instruction {i}"),
            }
        }
    }

    fn single_job(program: &Program, options: &InformOptions) -> Job {
        let mut jobs = emit(program, options).unwrap();
        assert_eq!(jobs.len(), 1);
        jobs.remove(0)
    }

    fn roundtrip(program: &Program, options: &InformOptions) -> (String, Program) {
        let job = single_job(program, options);
        let parsed = parse(&job.text).unwrap();
        assert_eq!(parsed.name, job.name);
        (job.text, to_program(&parsed, &program.groups).unwrap())
    }

    fn moves_of(job: &ParsedJob) -> Vec<&[MovePart]> {
        job.instructions
            .iter()
            .filter_map(|l| match &l.instruction {
                ParsedInstruction::Move(parts) => Some(&parts[..]),
                _ => None,
            })
            .collect()
    }

    fn var_ref(s: &str) -> VarRef {
        VarRef::parse(s).unwrap()
    }

    fn pulses(job: &ParsedJob, name: &str) -> Vec<i64> {
        match &job.position(var_ref(name)).unwrap().value {
            PositionValue::Pulse(p) => p.clone(),
            other => panic!("{name} is {other:?}"),
        }
    }

    // ----- the five testbed jobs -------------------------------------------------------------

    #[test]
    fn sample_r1_move() {
        let job = parse(R1_MOVE).unwrap();
        assert_eq!(job.name, "R1-MOVE");
        assert_eq!(job.npos, Npos { c: 6, ..Npos::default() });
        assert_eq!(pulses(&job, "C00003"), vec![27444, -46438, -64636, -14046, -21223, 6588]);
        assert_eq!(job.position(var_ref("C00003")).unwrap().tool, Some(0));
        assert_eq!(job.date.as_deref(), Some("2023/02/06 16:49"));
        assert_eq!(job.attr.as_deref(), Some("SC,RW"));
        assert_eq!(job.groups.len(), 1);
        assert_eq!(
            job.groups[0].members,
            vec![ControlGroup { kind: ControlGroupKind::Robot, number: 1 }]
        );
        // MOVL C00003 V=83.3 is line 22.
        let ParsedInstruction::Move(parts) = job.instruction_at_line(22).unwrap() else { panic!() };
        assert_eq!(parts.len(), 1);
        assert_eq!(parts[0].motion, Motion::MovL);
        assert_eq!(parts[0].positions[0].var, var_ref("C00003"));
        assert_eq!(parts[0].v, Some(83.3));
        assert_eq!(
            job.instructions.first().unwrap(),
            &ParsedLine { line: 18, instruction: ParsedInstruction::Nop }
        );
        assert_eq!(
            job.instructions.last().unwrap(),
            &ParsedLine { line: 25, instruction: ParsedInstruction::End }
        );

        let program = to_program(&job, &[ma2010()]).unwrap();
        assert_eq!(program.instructions.len(), 6);
        let Instruction::Move { moves, blend } = &program.instructions[3] else { panic!() };
        assert_eq!(*blend, 0);
        assert_eq!(moves[0].kind, MoveKind::L);
        assert_eq!(moves[0].speed, lin(83.3));
        let Target::Joints(j) = &moves[0].target else { panic!() };
        assert_eq!(
            to_pulses(&ma2010(), j).unwrap(),
            vec![27444, -46438, -64636, -14046, -21223, 6588]
        );
        assert!((j[0].to_degrees() - 27444.0 / 1341.380023).abs() < 1e-12);
    }

    #[test]
    fn sample_s1_mov() {
        let job = parse(S1_MOV).unwrap();
        assert_eq!(job.name, "S1-MOV");
        assert_eq!(job.npos.ec, 4);
        assert_eq!(job.npos.c, 0);
        assert_eq!(job.positions.iter().filter(|p| p.var.kind == VarKind::Ec).count(), 4);
        assert_eq!(pulses(&job, "EC00001"), vec![70924, 108240]);
        assert_eq!(
            job.groups[0].members,
            vec![ControlGroup { kind: ControlGroupKind::Station, number: 1 }]
        );
        let moves = moves_of(&job);
        assert_eq!(moves.len(), 4);
        assert!(moves.iter().all(|m| m[0].motion == Motion::MovJ && m[0].vj == Some(10.0)));
        let program = to_program(&job, &[d500b()]).unwrap();
        assert_eq!(program.instructions.len(), 4);
        let Instruction::Move { moves, .. } = &program.instructions[2] else { panic!() };
        assert_eq!(moves[0].speed, jnt(10.0));
        let Target::Joints(j) = &moves[0].target else { panic!() };
        assert_eq!(to_pulses(&d500b(), j).unwrap(), vec![-83889, 279840]);
    }

    #[test]
    fn sample_r1_s1_sample() {
        let job = parse(R1_S1_SAMPLE).unwrap();
        assert_eq!(job.npos, Npos { c: 5, ec: 5, ..Npos::default() });
        assert_eq!(job.groups.len(), 2);
        assert_eq!(
            job.groups[1].members,
            vec![ControlGroup { kind: ControlGroupKind::Station, number: 1 }]
        );
        // Line 26: MOVL C00002 V=11.0  +MOVJ EC00002 VJ=0.78
        let ParsedInstruction::Move(parts) = job.instruction_at_line(26).unwrap() else { panic!() };
        assert_eq!((parts[0].motion, parts[0].v, parts[0].slot), (Motion::MovL, Some(11.0), 0));
        assert_eq!((parts[1].motion, parts[1].vj, parts[1].slot), (Motion::MovJ, Some(0.78), 1));
        assert_eq!(
            parts[1].positions[0].group,
            ControlGroup { kind: ControlGroupKind::Station, number: 1 }
        );
        // Line 27: SMOVL C00003 V=11.0  +MOVJ EC00003 (no station speed).
        let ParsedInstruction::Move(parts) = job.instruction_at_line(27).unwrap() else { panic!() };
        assert_eq!(parts[0].motion, Motion::SMovL);
        assert_eq!(parts[1].speed(), None);
        assert_eq!(parts[1].positions[0].var, var_ref("EC00003"));

        let program = to_program(&job, &[ma2010(), d500b()]).unwrap();
        assert_eq!(program.instructions.len(), 5);
        let Instruction::Move { moves, .. } = &program.instructions[3] else { panic!() };
        assert_eq!(moves[0].kind, MoveKind::L);
        assert_eq!(moves[1].group, 1);
        assert_eq!(moves[1].speed, lin(11.0), "a part without speed follows the master");
    }

    #[test]
    fn sample_r1_r2_s1() {
        let job = parse(R1_R2_S1).unwrap();
        assert_eq!(job.npos, Npos { c: 8, bc: 0, ec: 4, p: 2, bp: 0, ex: 1 });
        assert_eq!(job.position(var_ref("C00001")).unwrap().tool, Some(1));
        assert_eq!(job.position(var_ref("C00002")).unwrap().tool, Some(0));
        assert_eq!(pulses(&job, "EC00000"), vec![-28898, 221232]);
        assert_eq!(pulses(&job, "EX00000"), vec![0, 0]);
        let rb1 = ControlGroup { kind: ControlGroupKind::Robot, number: 1 };
        let st1 = ControlGroup { kind: ControlGroupKind::Station, number: 1 };
        let rb2 = ControlGroup { kind: ControlGroupKind::Robot, number: 2 };
        assert_eq!(job.groups[0].members, vec![rb1, st1]);
        assert_eq!(job.groups[1].members, vec![rb2]);
        let PositionValue::Cartesian { frame, rconf, values } =
            &job.position(var_ref("P00001")).unwrap().value
        else {
            panic!()
        };
        assert_eq!(*frame, Frame::Robot);
        assert_eq!(rconf.len(), 24);
        assert_eq!(*values, [1643.8, -1180.0, -230.0, 179.003, -13.063, -24.758]);
        // Line 44: MOVL C00004 EC00002 V=11.0  +MOVL C00005 V=11.0
        let ParsedInstruction::Move(parts) = job.instruction_at_line(44).unwrap() else { panic!() };
        assert_eq!(
            parts[0].positions.iter().map(|p| (p.group, p.var)).collect::<Vec<_>>(),
            vec![(rb1, var_ref("C00004")), (st1, var_ref("EC00002"))]
        );
        assert_eq!(parts[1].positions[0].group, rb2);
        // Line 47: MOVL P000 EX000 V=23.0  +MOVL P001: P000 is P00000.
        let ParsedInstruction::Move(parts) = job.instruction_at_line(47).unwrap() else { panic!() };
        assert_eq!(parts[0].positions[0].var, VarRef { kind: VarKind::P, index: 0 });
        assert_eq!(parts[0].positions[0].var.to_string(), "P00000");
        assert_eq!(parts[0].positions[1].var, VarRef { kind: VarKind::Ex, index: 0 });
        assert_eq!(parts[0].v, Some(23.0));
        assert_eq!(parts[1].positions[0].var, VarRef { kind: VarKind::P, index: 1 });

        let program = to_program(&job, &[ma2010(), d500b(), ma1440()]).unwrap();
        assert_eq!(program.instructions.len(), 6);
        let Instruction::Move { moves, .. } = &program.instructions[5] else { panic!() };
        assert_eq!(moves.len(), 3);
        assert_eq!((moves[1].group, &moves[1].kind, moves[1].speed), (1, &MoveKind::J, lin(23.0)));
        let Target::Pose { translation_mm, rotation_wxyz, config } = &moves[2].target else {
            panic!()
        };
        assert_eq!(*translation_mm, [1643.8, -1180.0, -230.0]);
        assert_eq!(*config, Some(DEFAULT_CONFIG), "///RCONF 1,0,0,...: no flip");
        let back = pose_to_yaskawa(*translation_mm, *rotation_wxyz).unwrap();
        for (a, b) in back[3..].iter().zip([179.003, -13.063, -24.758]) {
            assert!((a - b).abs() < 1e-9, "{back:?}");
        }
    }

    #[test]
    fn sample_aaa() {
        let job = parse(AAA).unwrap();
        assert_eq!(job.name, "AAA");
        assert_eq!(job.position(var_ref("C00000")).unwrap().tool, Some(12));
        let ParsedInstruction::Move(parts) = job.instruction_at_line(14).unwrap() else { panic!() };
        assert_eq!((parts[0].motion, parts[0].vj, parts[0].pl), (Motion::MovJ, Some(1.0), Some(0)));
        let program = to_program(&job, &[ma2010()]).unwrap();
        assert_eq!(
            program.instructions,
            vec![mv(vec![gm(0, MoveKind::J, &[0.0; 6], jnt(1.0))], 0)]
        );
    }

    #[test]
    fn parser_tolerates_crlf_trailing_and_double_spaces() {
        let messy: String = R1_S1_SAMPLE
            .lines()
            .map(|l| if l.starts_with("MOV") { l.replace(' ', "  ") } else { l.to_string() })
            .map(|l| format!("{l}  \t\r\n"))
            .collect();
        let a = parse(R1_S1_SAMPLE).unwrap();
        let b = parse(&messy).unwrap();
        assert_eq!(a.positions, b.positions);
        assert_eq!(a.groups, b.groups);
        type Stripped = Vec<(usize, Vec<(Motion, Vec<VarRef>, Option<Speed>)>)>;
        let strip = |j: &ParsedJob| -> Stripped {
            j.instructions
                .iter()
                .filter_map(|l| match &l.instruction {
                    ParsedInstruction::Move(p) => Some((
                        l.line,
                        p.iter()
                            .map(|p| {
                                (p.motion, p.positions.iter().map(|x| x.var).collect(), p.speed())
                            })
                            .collect(),
                    )),
                    _ => None,
                })
                .collect()
        };
        assert_eq!(strip(&a), strip(&b));
        assert_eq!(
            to_program(&a, &[ma2010(), d500b()]).unwrap(),
            to_program(&b, &[ma2010(), d500b()]).unwrap()
        );
    }

    // ----- round trips -----------------------------------------------------------------------

    fn two_group_program() -> Program {
        let (r, s) = (0, 1);
        Program {
            name: "two groups".to_string(),
            groups: vec![ma2010(), d500b()],
            instructions: vec![
                Instruction::Comment("approach".to_string()),
                mv(
                    vec![
                        gm(r, MoveKind::J, &[0.1, -0.2, 0.3, 0.0, -0.5, 1.0], jnt(10.0)),
                        gm(s, MoveKind::J, &[-0.3, 1.2], jnt(10.0)),
                    ],
                    0,
                ),
                Instruction::ArcOn(WeldSetting::Job(215)),
                mv(
                    vec![
                        gm(r, MoveKind::L, &[0.12, -0.21, 0.31, 0.01, -0.52, 1.01], lin(11.04)),
                        gm(s, MoveKind::J, &[-0.25, 1.25], jnt(0.784)),
                    ],
                    3,
                ),
                mv(
                    vec![
                        gm(r, MoveKind::L, &[0.14, -0.2, 0.3, 0.02, -0.5, 1.02], lin(8.0)),
                        gm(s, MoveKind::J, &[-0.2, 1.3], jnt(0.5)),
                    ],
                    0,
                ),
                mv(
                    vec![
                        GroupMove {
                            group: r,
                            kind: MoveKind::C {
                                via: Target::Joints(vec![0.16, -0.19, 0.29, 0.02, -0.49, 1.03]),
                            },
                            target: Target::Joints(vec![0.18, -0.2, 0.3, 0.03, -0.5, 1.04]),
                            speed: lin(9.0),
                        },
                        gm(s, MoveKind::J, &[-0.1, 1.4], jnt(1.0)),
                    ],
                    2,
                ),
                Instruction::ArcSet(WeldSetting::Job(216)),
                mv(vec![gm(r, MoveKind::L, &[0.2, -0.2, 0.3, 0.03, -0.5, 1.05], lin(0.01))], 0),
                Instruction::ArcOff,
                mv(vec![gm(r, MoveKind::J, &[0.0; 6], jnt(250.0))], 8),
            ],
        }
    }

    #[test]
    fn roundtrip_two_groups() {
        let program = two_group_program();
        let (text, back) = roundtrip(&program, &options());
        assert!(text.contains("///GROUP1 RB1\n///GROUP2 ST1\n"), "{text}");
        assert!(text.contains("MOVL C00001 V=11.0 PL=3  +MOVJ EC00001 VJ=0.78\n"), "{text}");
        assert!(text.contains("MOVL C00006 V=0.1\n"), "{text}");
        assert!(text.contains("MOVJ C00007 VJ=100.00 PL=8\n"), "{text}");
        assert!(text.contains("'approach\nMOVJ"), "{text}");
        assert!(
            text.contains("ARCON ASF#(215)\n")
                && text.contains("ARCSET ASF#(216)\n")
                && text.contains("ARCOF\n")
        );
        assert!(
            text.starts_with("/JOB\n//NAME TWO_GROUPS\n//POS\n///NPOS 8,0,6,0,0,0\n///TOOL 12\n"),
            "{text}"
        );
        assert!(!text.contains("///TOOL 0"), "station positions carry RB1's tool: {text}");
        assert!(text.ends_with("\nEND\n"));
        assert_equivalent(&program, &back);
    }

    #[test]
    fn movc_writes_three_points() {
        let program = two_group_program();
        let job = single_job(&program, &options());
        let parsed = parse(&job.text).unwrap();
        let circles: Vec<&[MovePart]> =
            moves_of(&parsed).into_iter().filter(|m| m[0].motion == Motion::MovC).collect();
        assert_eq!(circles.len(), 3);
        // The start is the previous target again, the station moves through its midpoint.
        let start = circles[0][0].positions[0].var;
        assert_eq!(pulses(&parsed, &start.to_string()), pulses(&parsed, "C00002"));
        let via_st = pulses(&parsed, &circles[1][1].positions[0].var.to_string());
        assert_eq!(via_st, to_pulses(&d500b(), &[-0.15, 1.35]).unwrap());
        let via_r = pulses(&parsed, &circles[1][0].positions[0].var.to_string());
        assert_eq!(via_r, to_pulses(&ma2010(), &[0.16, -0.19, 0.29, 0.02, -0.49, 1.03]).unwrap());
        assert!(circles.iter().all(|c| c[1].motion == Motion::MovJ && c[0].v == Some(9.0)));
        assert_eq!(circles.iter().map(|c| c[0].pl).collect::<Vec<_>>(), vec![None, None, Some(2)]);
        // A circle needs a start.
        let lone = Program {
            name: "X".to_string(),
            groups: vec![ma2010()],
            instructions: vec![mv(
                vec![GroupMove {
                    group: 0,
                    kind: MoveKind::C { via: Target::Joints(vec![0.1; 6]) },
                    target: Target::Joints(vec![0.2; 6]),
                    speed: lin(5.0),
                }],
                0,
            )],
        };
        let e = emit(&lone, &options()).unwrap_err();
        assert!(matches!(e, InformError::Instruction { index: 0, .. }), "{e}");
    }

    fn three_group_program() -> Program {
        let (r1, s1, r2) = (0, 1, 2);
        let p = |x: f64, angle: f64| {
            pose_target([900.0 + x, -1180.25, -230.0], [0.3, -1.0, 0.2], angle)
        };
        Program {
            name: "three groups".to_string(),
            groups: vec![ma2010(), d500b(), ma1440()],
            instructions: vec![
                mv(
                    vec![
                        gm(r1, MoveKind::J, &[0.1, -0.2, 0.3, 0.0, -0.5, 1.0], jnt(10.0)),
                        gm(s1, MoveKind::J, &[-0.3, 1.2], jnt(10.0)),
                        gm(r2, MoveKind::J, &[-0.4, 0.3, -0.2, 0.1, 0.6, -1.0], jnt(10.0)),
                    ],
                    0,
                ),
                Instruction::ArcOn(WeldSetting::FeedIpm(215.0)),
                mv(
                    vec![
                        gm(r1, MoveKind::L, &[0.11, -0.2, 0.3, 0.0, -0.5, 1.0], lin(11.0)),
                        gm(s1, MoveKind::J, &[-0.29, 1.21], lin(11.0)),
                        GroupMove {
                            group: r2,
                            kind: MoveKind::L,
                            target: p(0.0, 170.0),
                            speed: lin(11.0),
                        },
                    ],
                    0,
                ),
                mv(
                    vec![
                        GroupMove {
                            group: r1,
                            kind: MoveKind::C {
                                via: Target::Joints(vec![0.12, -0.19, 0.3, 0.0, -0.5, 1.0]),
                            },
                            target: Target::Joints(vec![0.13, -0.2, 0.3, 0.0, -0.5, 1.0]),
                            speed: lin(9.0),
                        },
                        gm(s1, MoveKind::J, &[-0.28, 1.22], lin(9.0)),
                        GroupMove {
                            group: r2,
                            kind: MoveKind::C { via: p(5.0, 172.5) },
                            target: p(10.0, 175.0),
                            speed: lin(9.0),
                        },
                    ],
                    1,
                ),
                Instruction::ArcSet(WeldSetting::FeedIpm(180.4)),
                mv(vec![gm(r1, MoveKind::L, &[0.14, -0.2, 0.3, 0.0, -0.5, 1.0], lin(12.0))], 0),
                // Only the scanner moves: GROUP1's robot is held.
                mv(
                    vec![GroupMove {
                        group: r2,
                        kind: MoveKind::L,
                        target: p(20.0, -179.0),
                        speed: lin(30.0),
                    }],
                    0,
                ),
                Instruction::ArcOff,
            ],
        }
    }

    #[test]
    fn roundtrip_three_groups() {
        let program = three_group_program();
        let opts = InformOptions { job_offset: Some(100), ..options() };
        let (text, back) = roundtrip(&program, &opts);
        assert!(text.contains("///GROUP1 RB1,ST1\n///GROUP2 RB2\n"), "{text}");
        assert!(text.contains("MOVJ C00000 EC00000 VJ=10.00  +MOVJ C00001 VJ=10.00\n"), "{text}");
        assert!(text.contains("MOVL C00002 EC00001 V=11.0  +MOVL P00000 V=11.0\n"), "{text}");
        assert!(
            text.contains("ARCON ASF#(122)\n") && text.contains("ARCSET ASF#(118)\n"),
            "{text}"
        );
        assert!(text.contains("///TOOL 12\n///POSTYPE PULSE\n///PULSE\nC00000="), "{text}");
        assert!(
            text.contains("///TOOL 2\nC00001=") && text.contains("///TOOL 12\nC00002="),
            "{text}"
        );
        assert!(
            text.contains(
                "///RCONF 1,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0\n///TOOL 2\nP00000="
            ),
            "{text}"
        );
        assert!(text.contains("MOVL C00007 V=30.0  +MOVL P00004 V=30.0\n"), "held RB1: {text}");
        assert!(text.contains("///POSTYPE ROBOT\n///RECTAN\n///RCONF 1,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0\n"));

        let mut expected = program.clone();
        for ins in &mut expected.instructions {
            match ins {
                Instruction::ArcOn(w) => *w = WeldSetting::Job(122),
                Instruction::ArcSet(w) => *w = WeldSetting::Job(118),
                _ => {}
            }
        }
        // The held RB1 comes back as a move to where it is.
        let Instruction::Move { moves, .. } = &mut expected.instructions[6] else { panic!() };
        moves.insert(0, gm(0, MoveKind::L, &[0.14, -0.2, 0.3, 0.0, -0.5, 1.0], lin(30.0)));
        assert_equivalent(&expected, &back);

        let parsed = parse(&text).unwrap();
        assert_eq!(parsed.npos, Npos { c: 8, ec: 5, p: 5, ..Npos::default() });
    }

    #[test]
    fn roundtrip_cartesian() {
        let mut instructions = vec![mv(vec![gm(0, MoveKind::J, &[0.0; 6], jnt(5.0))], 0)];
        let axes =
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.3, -0.7, 0.2], [-1.0, 2.0, 3.0]];
        for (i, axis) in axes.iter().enumerate() {
            for angle in [-179.9, -120.0, -45.5, 0.0, 33.3, 90.0, 179.99] {
                let t = [1643.8 - i as f64 * 0.1234, -1180.0 + angle, -230.0004];
                // Every manipulator type, none, and runs of one (each switch a ///RCONF line).
                let mut target = pose_target(t, *axis, angle);
                if let Target::Pose { config, .. } = &mut target {
                    let k = instructions.len() / 2;
                    *config = (k % 9 != 8).then(|| {
                        ArmConfig::from_rconf(
                            &[0, 1, 2, 3, 4, 5].map(|b| i32::from(k & (1 << b) != 0)),
                        )
                        .unwrap()
                    });
                }
                instructions.push(mv(
                    vec![GroupMove { group: 0, kind: MoveKind::L, target, speed: lin(20.0) }],
                    1,
                ));
            }
        }
        let program = Program { name: "poses".to_string(), groups: vec![ma2010()], instructions };
        let (text, back) = roundtrip(&program, &options());
        assert!(!text.contains("-0.000"), "{text}");
        assert_equivalent(&program, &back);
        // One ///RCONF where the type changes: 35 poses in 18 runs of one type (two of them
        // without one, written as the default 1,0,0,...).
        let rconfs = text.lines().filter(|l| l.starts_with("///RCONF ")).count();
        assert_eq!(rconfs, 18, "{text}");
        assert!(text.contains("///RCONF 0,1,1,0,0,0,0,"), "{text}");
    }

    #[test]
    fn yaskawa_angles_convention_and_gimbal_lock() {
        // Rz(30)·Ry(20)·Rx(10), built from its three rotations.
        let (_, q) = yaskawa_to_pose([0.0, 0.0, 0.0, 10.0, 20.0, 30.0]);
        let h = |d: f64| d.to_radians() / 2.0;
        let qz = [h(30.0).cos(), 0.0, 0.0, h(30.0).sin()];
        let qy = [h(20.0).cos(), 0.0, h(20.0).sin(), 0.0];
        let qx = [h(10.0).cos(), h(10.0).sin(), 0.0, 0.0];
        let expected = quat_mul(quat_mul(qz, qy), qx);
        for i in 0..4 {
            assert!((q[i] - expected[i]).abs() < 1e-12);
        }
        let v = pose_to_yaskawa([1.0, 2.0, 3.0], q).unwrap();
        for (a, b) in v.iter().zip([1.0, 2.0, 3.0, 10.0, 20.0, 30.0]) {
            assert!((a - b).abs() < 1e-9, "{v:?}");
        }
        // Ry = ±90: the rotation survives the round trip even though Rx and Rz do not.
        for ry in [90.0, -90.0] {
            let (_, q) = yaskawa_to_pose([0.0, 0.0, 0.0, 25.0, ry, -40.0]);
            let v = pose_to_yaskawa([0.0; 3], q).unwrap();
            assert_eq!(v[3], 0.0);
            let (_, q2) = yaskawa_to_pose(v);
            let dot: f64 = q.iter().zip(q2).map(|(a, b)| a * b).sum();
            assert!(dot.abs() > 1.0 - 1e-12, "{v:?}");
        }
        assert!(pose_to_yaskawa([0.0; 3], [0.0; 4]).is_none());
    }

    // ----- paging ----------------------------------------------------------------------------

    fn long_program(n: usize) -> Program {
        let mut instructions = Vec::with_capacity(n + n / 100);
        for k in 0..n {
            if k % 250 == 10 {
                instructions.push(Instruction::ArcOn(WeldSetting::Job(200 + (k / 250) as u32)));
            }
            instructions.push(mv(
                vec![
                    gm(0, MoveKind::L, &wave(k, 6, 0.0), lin(8.0 + (k % 7) as f64)),
                    gm(1, MoveKind::J, &wave(k, 2, 1.0), jnt(1.0 + (k % 5) as f64 * 0.25)),
                ],
                (k % 3) as u8,
            ));
            if k % 250 == 200 {
                instructions.push(Instruction::ArcOff);
            }
        }
        Program { name: "paged".to_string(), groups: vec![ma2010(), d500b()], instructions }
    }

    #[test]
    fn paging_5000_moves() {
        let program = long_program(5000);
        let opts = options();
        let jobs = emit(&program, &opts).unwrap();
        assert!(jobs.len() > 3, "{} jobs", jobs.len());
        let master = parse(&jobs[0].text).unwrap();
        assert_eq!(master.name, "PAGED");
        assert_eq!(jobs[0].file_name(), "PAGED.JBI");
        let calls: Vec<&str> = master
            .instructions
            .iter()
            .filter_map(|l| match &l.instruction {
                ParsedInstruction::Call { job } => Some(job.as_str()),
                _ => None,
            })
            .collect();
        let names: Vec<String> = (1..jobs.len()).map(|n| format!("PAGED_{n:03}")).collect();
        assert_eq!(calls, names);
        assert_eq!(jobs[1..].iter().map(|j| j.name.clone()).collect::<Vec<_>>(), names);

        let mut parsed = vec![master];
        for (i, job) in jobs[1..].iter().enumerate() {
            let lines = job.text.lines().count();
            assert!(lines <= opts.max_lines, "{} has {lines} lines", job.name);
            let page = parse(&job.text).unwrap();
            assert_eq!(page.name, job.name);
            let body: Vec<&ParsedInstruction> =
                page.instructions.iter().map(|l| &l.instruction).collect();
            assert_eq!(body.first(), Some(&&ParsedInstruction::Nop));
            let last_instruction = body[body.len() - 2];
            if i + 2 < jobs.len() {
                // ARCOF every 250 moves (~760 lines): every full page ends after one.
                assert_eq!(
                    last_instruction,
                    &ParsedInstruction::ArcOff,
                    "{} does not end after ARCOF",
                    job.name
                );
                assert!(lines > opts.max_lines / 2, "{} has only {lines} lines", job.name);
            }
            // Each page is standalone: it converts alone.
            to_program(&page, &program.groups).unwrap();
            parsed.push(page);
        }
        let linked = link(&parsed, "PAGED", &program.groups).unwrap();
        assert_equivalent(&program, &linked);
    }

    #[test]
    fn paging_without_arcof_fills_pages_and_counts_tool_lines() {
        // Three groups with alternating tools, Cartesian and pulse positions, circles and
        // comments: pages are full to within one instruction and never above the limit.
        let mut instructions = Vec::new();
        for k in 0..400 {
            let a = wave(k, 6, 0.0);
            let b = wave(k, 6, 2.0);
            let s = wave(k, 2, 1.0);
            let r2_target = if k % 4 == 1 {
                pose_target([1000.0 + k as f64, -500.0, 200.0], [0.0, 1.0, 0.2], k as f64)
            } else {
                Target::Joints(b)
            };
            let circle = k % 5 == 3;
            let r1_kind = if circle {
                MoveKind::C { via: Target::Joints(wave(k, 6, 0.05)) }
            } else {
                MoveKind::L
            };
            let mut moves = vec![GroupMove {
                group: 0,
                kind: r1_kind,
                target: Target::Joints(a),
                speed: lin(10.0),
            }];
            if k % 3 != 0 {
                moves.push(gm(1, MoveKind::J, &s, lin(10.0)));
            }
            if !circle {
                moves.push(GroupMove {
                    group: 2,
                    kind: MoveKind::L,
                    target: r2_target,
                    speed: lin(10.0),
                });
            }
            instructions.push(mv(moves, 1));
            if k % 37 == 0 {
                instructions.push(Instruction::Comment(format!(
                    "step {k} of a long comment that has to be split"
                )));
            }
        }
        let program = Program {
            name: "a very long job name that is cut down".to_string(),
            groups: vec![ma2010(), d500b(), ma1440()],
            instructions,
        };
        for max in [100, 157, 400] {
            let opts = InformOptions { max_lines: max, ..options() };
            let jobs = emit(&program, &opts).unwrap();
            let base = &jobs[0].name;
            assert_eq!(base, "A_VERY_LONG_JOB_NAME_THAT_IS");
            assert!(jobs.iter().all(|j| j.name.len() <= MAX_JOB_NAME_LEN));
            let mut parsed = vec![parse(&jobs[0].text).unwrap()];
            for job in &jobs[1..] {
                let lines = job.text.lines().count();
                assert!(lines <= max, "{}: {lines} > {max}", job.name);
                parsed.push(parse(&job.text).unwrap());
            }
            // Greedy: adding the next page's first instruction would not have fitted, which
            // the meter agrees with exactly (the largest instruction here is < 25 lines).
            for job in &jobs[1..jobs.len() - 1] {
                assert!(job.text.lines().count() + 25 > max, "{} is not full", job.name);
            }
            let linked = link(&parsed, base, &program.groups).unwrap();
            let single = {
                let whole = InformOptions { max_lines: 100_000, ..options() };
                let job = single_job(&program, &whole);
                to_program(&parse(&job.text).unwrap(), &program.groups).unwrap()
            };
            assert_eq!(linked.instructions, single.instructions, "max_lines {max}");
        }
    }

    #[test]
    fn meter_matches_rendered_lines() {
        for program in [two_group_program(), three_group_program(), long_program(300)] {
            let opts = InformOptions { job_offset: Some(3), max_lines: 1_000_000, ..options() };
            let mut em = Emitter {
                program: &program,
                options: &opts,
                layout: Layout::new(&program).unwrap(),
                ec_tool: 12,
                prev: vec![None; program.groups.len()],
            };
            let units = em.prepare().unwrap();
            for end in 0..=units.len() {
                let mut m = Meter::default();
                units[..end].iter().for_each(|u| m.add(u));
                let text = em.render("X", &units[..end]);
                assert_eq!(m.lines(em.layout.slots.len()), text.lines().count(), "{} units", end);
            }
        }
    }

    #[test]
    fn page_too_small_is_an_error() {
        let e =
            emit(&two_group_program(), &InformOptions { max_lines: 12, ..options() }).unwrap_err();
        assert!(matches!(e, InformError::Instruction { .. }), "{e}");
    }

    // ----- snapshot --------------------------------------------------------------------------

    #[test]
    fn snapshot_small_three_group_job() {
        let p = |x: f64| pose_target([1200.0 + x, -350.5, 410.25], [0.0, 1.0, 0.0], 180.0 - x);
        let program = Program {
            name: "small job".to_string(),
            groups: vec![ma2010(), d500b(), ma1440()],
            instructions: vec![
                Instruction::Comment("layer 1 of a small wall".to_string()),
                mv(
                    vec![
                        gm(0, MoveKind::J, &[0.0, 0.1, -0.1, 0.0, -0.6, 0.0], jnt(10.0)),
                        gm(1, MoveKind::J, &[-0.25, 1.5], jnt(10.0)),
                        gm(2, MoveKind::J, &[-0.3, 0.2, -0.1, 0.0, 0.5, 0.0], jnt(10.0)),
                    ],
                    0,
                ),
                Instruction::ArcOn(WeldSetting::Job(215)),
                mv(
                    vec![
                        gm(0, MoveKind::L, &[0.05, 0.1, -0.1, 0.0, -0.6, 0.0], lin(11.0)),
                        gm(1, MoveKind::J, &[-0.2, 1.5], lin(11.0)),
                        GroupMove { group: 2, kind: MoveKind::L, target: p(0.0), speed: lin(11.0) },
                    ],
                    0,
                ),
                mv(
                    vec![
                        GroupMove {
                            group: 0,
                            kind: MoveKind::C {
                                via: Target::Joints(vec![0.07, 0.12, -0.1, 0.0, -0.6, 0.0]),
                            },
                            target: Target::Joints(vec![0.09, 0.1, -0.1, 0.0, -0.6, 0.0]),
                            speed: lin(8.0),
                        },
                        GroupMove { group: 2, kind: MoveKind::L, target: p(10.0), speed: lin(8.0) },
                    ],
                    2,
                ),
                Instruction::ArcSet(WeldSetting::Job(216)),
                Instruction::ArcOff,
                mv(vec![gm(0, MoveKind::J, &[0.0, 0.1, -0.1, 0.0, -0.6, 0.0], jnt(25.0))], 0),
            ],
        };
        let text = single_job(&program, &options()).text;
        parse(&text).unwrap();
        insta::with_settings!({ prepend_module_to_snapshot => false }, {
            insta::assert_snapshot!("inform_small_job", text);
        });
    }

    #[test]
    fn parallel_jobs_parse_link_and_emit_as_jobs_of_their_own() {
        // R1-MOVE starts S1-MOV on SUB1 and waits for it before its last line.
        let master = R1_MOVE
            .replace("NOP\n", "NOP\nPSTART JOB:S1-MOV SUB1\n")
            .replace("MOVL C00005 V=83.3\n", "PWAIT SUB1\nMOVL C00005 V=83.3\n");
        let job = parse(&master).unwrap();
        assert_eq!(
            job.instruction_at_line(19),
            Some(&ParsedInstruction::Pstart { job: "S1-MOV".into(), task: 1 })
        );
        assert_eq!(job.instruction_at_line(25), Some(&ParsedInstruction::Pwait { task: 1 }));
        let groups = [ma2010(), d500b()];
        let sub = parse(S1_MOV).unwrap();
        let p = link(&[job.clone(), sub.clone()], "R1-MOVE", &groups).unwrap();
        let Instruction::StartTask { task: 1, program } = &p.instructions[0] else {
            panic!("{:?}", p.instructions[0]);
        };
        assert_eq!(**program, link(std::slice::from_ref(&sub), "S1-MOV", &groups).unwrap());
        assert_eq!(program.moved_groups().into_iter().collect::<Vec<_>>(), [1]);
        assert_eq!(p.instructions[6], Instruction::WaitTask { task: 1 });
        // Emitted: the master, then the started job; they parse and link back to the program.
        let jobs = emit(&p, &options()).unwrap();
        let names: Vec<&str> = jobs.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["R1_MOVE", "S1_MOV"]);
        assert!(jobs[0].text.contains("\nPSTART JOB:S1_MOV SUB1\n"), "{}", jobs[0].text);
        assert!(jobs[0].text.contains("\nPWAIT SUB1\n"), "{}", jobs[0].text);
        let parsed: Vec<ParsedJob> = jobs.iter().map(|j| parse(&j.text).unwrap()).collect();
        let back = link(&parsed, "R1_MOVE", &groups).unwrap();
        assert_eq!(back.instructions.len(), p.instructions.len());
        let Instruction::StartTask { program: back_sub, .. } = &back.instructions[0] else {
            panic!("{:?}", back.instructions[0]);
        };
        assert_eq!(back_sub.instructions.len(), program.instructions.len());
        // Errors name the line: a task out of range, a missing job, a job that starts itself.
        for (bad, column) in
            [("PSTART JOB:S1-MOV SUB8", 19), ("PSTART JOB:S1-MOV", 18), ("PWAIT SUB0", 7)]
        {
            let e = parse(&AAA.replace("END", &format!("{bad}\nEND"))).unwrap_err();
            assert_eq!((e.line(), e.column()), (Some(15), Some(column)), "{bad}: {e}");
        }
        let e = link(std::slice::from_ref(&job), "R1-MOVE", &groups).unwrap_err();
        assert_eq!(e.line(), Some(19), "{e}");
        assert!(e.to_string().contains("PSTART JOB:S1-MOV"), "{e}");
        let own = parse(&AAA.replace("END", "PSTART JOB:AAA SUB2\nEND")).unwrap();
        let e = link(&[own], "AAA", &[ma2010()]).unwrap_err();
        assert!(e.to_string().contains("starts itself"), "{e}");
    }

    // ----- errors ----------------------------------------------------------------------------

    #[test]
    fn error_wrong_npos_count() {
        let text = AAA.replace("///NPOS 1,0,0,0,0,0", "///NPOS 2,0,0,0,0,0");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.line(), Some(4));
        assert_eq!(e.to_string(), "line 4, column 9: NPOS says 2 C positions, found 1");
        let text = R1_S1_SAMPLE.replace("///NPOS 5,0,5,0,0,0", "///NPOS 5,0,4,0,0,0");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.to_string(), "line 4, column 13: NPOS says 4 EC positions, found 5");
    }

    #[test]
    fn error_unknown_variable() {
        let text = AAA.replace("MOVJ C00000", "MOVJ C00001");
        let e = parse(&text).unwrap_err();
        assert!(matches!(e, InformError::UnknownVariable { line: 14, column: 6, .. }), "{e}");
        assert!(
            e.to_string().starts_with("line 14, column 6: unknown position variable C00001"),
            "{e}"
        );
    }

    #[test]
    fn error_bad_pulse_count() {
        let text = AAA.replace("C00000=0,0,0,0,0,0", "C00000=0,0,0,0,0");
        let e = parse(&text).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 8, column 8: C00000 has 5 values, expected 6 or 7 pulses for a robot"
        );
        // One station position with three pulses among two-pulse ones.
        let text = S1_MOV.replace("EC00002=-83889,279840", "EC00002=-83889,279840,5");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.line(), Some(10), "{e}");
        assert!(
            e.to_string().contains("EC00002 has 3 values, expected 2 pulses for ST1 like EC00000"),
            "{e}"
        );
        // The group's axes: a 3-axis station cannot take the 2-pulse positions.
        let three_axes = Group {
            dof: 3,
            pulses_per_deg: vec![1.0; 3],
            velocity_limits_rad_per_s: vec![1.0; 3],
            ..d500b()
        };
        let e = to_program(&parse(S1_MOV).unwrap(), &[three_axes]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 8, column 9: EC00000 has 2 values, expected 3 pulses for group s1 (3 axes)"
        );
        // A job for RB2 when the cell has one robot.
        let e = to_program(&parse(R1_R2_S1).unwrap(), &[ma2010(), d500b()]).unwrap_err();
        assert_eq!(e.line(), Some(42), "{e}");
        assert!(
            e.to_string().contains("column 37: RB2 of C00001 is not among the given groups"),
            "{e}"
        );
    }

    #[test]
    fn error_unknown_instruction() {
        let text = AAA.replace("END", "SPEED VJ=5\nEND");
        let e = parse(&text).unwrap_err();
        assert!(matches!(e, InformError::UnknownInstruction { line: 15, column: 1, .. }), "{e}");
        assert!(
            e.to_string().contains("unknown instruction `SPEED`; expected NOP, END, MOVJ"),
            "{e}"
        );
        let text = AAA.replace("VJ=1.0 PL=0", "VJ=1.0 PL=9");
        assert_eq!(
            parse(&text).unwrap_err().to_string(),
            "line 14, column 20: expected PL=<0..8>, found `PL=9`"
        );
        let text = AAA.replace("VJ=1.0 PL=0", "VJ=1.0 BOGUS");
        assert_eq!(parse(&text).unwrap_err().line(), Some(14));
        // Timing and I/O instructions are parsed and converted.
        let text = AAA.replace(
            "END",
            "TIMER T=0.50\nDOUT OT#(1) ON\nWAIT IN#(2)=ON T=1.00\nPULSE OT#(3)\nWAIT IN#(4) = OFF\nEND",
        );
        let job = parse(&text).unwrap();
        assert_eq!(job.instruction_at_line(15), Some(&ParsedInstruction::Timer { seconds: 0.5 }));
        assert_eq!(
            job.instruction_at_line(16),
            Some(&ParsedInstruction::Dout { output: 1, on: true })
        );
        assert_eq!(
            job.instruction_at_line(17),
            Some(&ParsedInstruction::Wait { input: 2, on: true, timeout_s: Some(1.0) })
        );
        assert_eq!(
            job.instruction_at_line(18),
            Some(&ParsedInstruction::Pulse { output: 3, seconds: DEFAULT_PULSE_S })
        );
        assert_eq!(
            job.instruction_at_line(19),
            Some(&ParsedInstruction::Wait { input: 4, on: false, timeout_s: None })
        );
        let p = to_program(&job, &[ma2010()]).unwrap();
        assert_eq!(
            p.instructions[1..],
            [
                Instruction::Wait { seconds: 0.5 },
                Instruction::SetOutput { output: 1, on: true },
                Instruction::WaitInput { input: 2, on: true, timeout_s: Some(1.0) },
                Instruction::Pulse { output: 3, seconds: DEFAULT_PULSE_S },
                Instruction::WaitInput { input: 4, on: false, timeout_s: None },
            ]
        );
        for (bad, column) in [
            ("DOUT OG#(1) 5", 6),
            ("DOUT OT#(0) ON", 6),
            ("DOUT OT#(1) MAYBE", 13),
            ("PULSE OT#(1) T=0", 14),
            ("WAIT IN#(2)=B000", 6),
            ("WAIT IN#(2)=ON T=x", 16),
        ] {
            let e = parse(&AAA.replace("END", &format!("{bad}\nEND"))).unwrap_err();
            assert_eq!((e.line(), e.column()), (Some(15), Some(column)), "{bad}: {e}");
        }
    }

    #[test]
    fn error_bad_name() {
        let text = AAA.replace("//NAME AAA", "//NAME bad name");
        let e = parse(&text).unwrap_err();
        assert!(matches!(e, InformError::BadJobName { line: 2, column: 8, .. }), "{e}");
        assert_eq!(sanitize_job_name("  part-1 v2.é ").unwrap(), "PART_1_V2__");
        assert_eq!(sanitize_job_name(&"x".repeat(40)).unwrap(), "X".repeat(32));
        assert!(matches!(sanitize_job_name(" \t"), Err(InformError::InvalidName { .. })));
        let mut program = two_group_program();
        program.name = String::new();
        assert!(emit(&program, &options()).is_err());
        let e = parse(&AAA.replace("END", "CALL JOB:lower\nEND")).unwrap_err();
        assert!(matches!(e, InformError::BadJobName { line: 15, column: 10, .. }), "{e}");
    }

    #[test]
    fn error_structure() {
        let e = parse(&AAA.replace("END\n", "")).unwrap_err();
        assert!(e.to_string().contains("expected `END`, found end of file"), "{e}");
        let e = parse(&AAA.replace("C00000=0,0,0,0,0,0", "C00000=0,0,0,0,0,0\nC00000=0,0,0,0,0,0"))
            .unwrap_err();
        assert!(matches!(e, InformError::DuplicateVariable { line: 9, first: 8, .. }), "{e}");
        let e = parse(
            &R1_MOVE.replace("MOVL C00001 V=83.3", "MOVL C00001 V=83.3  +MOVJ EC00000 VJ=1.0"),
        )
        .unwrap_err();
        assert_eq!(e.line(), Some(20), "{e}");
        let e =
            parse(&R1_MOVE.replace("MOVL C00001 V=83.3", "MOVL C00001 V=83.3 VJ=1.0")).unwrap_err();
        assert_eq!(e.line(), Some(20), "{e}");
        // A lone MOVC cannot be converted.
        let job = parse(&R1_MOVE.replace("MOVL C00002", "MOVC C00002")).unwrap();
        let e = to_program(&job, &[ma2010()]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 21, column 1: expected three consecutive MOVC lines (start, via, end), found 1"
        );
        // CALL needs link.
        let job = parse(&AAA.replace("END", "CALL JOB:R1-MOVE\nEND")).unwrap();
        assert_eq!(to_program(&job, &[ma2010()]).unwrap_err().line(), Some(15));
        let linked = link(&[job, parse(R1_MOVE).unwrap()], "AAA", &[ma2010()]).unwrap();
        assert_eq!(linked.instructions.len(), 7);
    }

    #[test]
    fn emitter_errors() {
        let mut program = two_group_program();
        program.instructions.push(Instruction::ArcOn(WeldSetting::FeedIpm(200.0)));
        let e = emit(&program, &options()).unwrap_err();
        assert!(matches!(e, InformError::MissingJobOffset { index: 10, .. }), "{e}");
        let e = emit(
            &two_group_program(),
            &InformOptions { date: "2026-12-13".to_string(), ..options() },
        )
        .unwrap_err();
        assert!(matches!(e, InformError::InvalidOption { option: "date", .. }), "{e}");
        // MOVJ with a linear speed on the master part.
        let mut program = two_group_program();
        program.instructions = vec![mv(vec![gm(0, MoveKind::J, &[0.0; 6], lin(5.0))], 0)];
        assert!(matches!(
            emit(&program, &options()),
            Err(InformError::Instruction { index: 0, .. })
        ));
        // Wrong joint count.
        program.instructions = vec![mv(vec![gm(0, MoveKind::J, &[0.0; 5], jnt(5.0))], 0)];
        assert!(matches!(
            emit(&program, &options()),
            Err(InformError::Instruction { index: 0, .. })
        ));
        // Two stations.
        program.groups = vec![ma2010(), d500b(), d500b()];
        assert!(matches!(emit(&program, &options()), Err(InformError::Layout(_))));
    }

    #[test]
    fn emit_is_deterministic() {
        let program = three_group_program();
        let opts = InformOptions { job_offset: Some(100), ..options() };
        assert_eq!(emit(&program, &opts).unwrap(), emit(&program, &opts).unwrap());
    }

    mod prop {
        use super::*;
        use proptest::prelude::*;

        fn joints(dof: usize) -> impl Strategy<Value = Vec<f64>> {
            proptest::collection::vec(-3.0f64..3.0, dof)
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(64))]

            #[test]
            fn pulses_and_speeds_survive(
                steps in proptest::collection::vec(
                    (joints(6), joints(2), joints(6), 0.0f64..300.0, 0.0f64..120.0, 0u8..=8, any::<bool>()),
                    1..30,
                ),
                three in any::<bool>(),
            ) {
                let groups = if three { vec![ma2010(), d500b(), ma1440()] } else { vec![ma2010(), d500b()] };
                let instructions = steps.iter().map(|(a, s, b, v, vj, blend, linear)| {
                    let (kind, speed) = if *linear { (MoveKind::L, lin(*v)) } else { (MoveKind::J, jnt(*vj)) };
                    let mut moves = vec![
                        gm(0, kind.clone(), a, speed),
                        gm(1, MoveKind::J, s, if three { speed } else { jnt(*vj) }),
                    ];
                    if three {
                        moves.push(gm(2, kind, b, speed));
                    }
                    mv(moves, *blend)
                }).collect();
                let program = Program { name: "prop".to_string(), groups, instructions };
                let (_, back) = roundtrip(&program, &options());
                assert_equivalent(&program, &back);
            }
        }
    }
}
