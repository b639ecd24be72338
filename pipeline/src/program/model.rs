//! The universal motion primitives every dialect is generated from (REFERENCE.md §5): moveJ,
//! moveL and moveC for one or several synchronised motion groups, with joint or Cartesian
//! targets, speeds and blending, plus arc on/set/off. `script.rs` gives it a text form; the
//! dialect emitters (`inform.rs`, `rapid.rs`, `fanuc.rs`) translate it.
//!
//! Units: joint values in rad, lengths in mm, linear speeds in mm/s, joint speeds in percent
//! of each joint's maximum speed (as INFORM `VJ`, RAPID and TP `%`).

/// What kind of mechanism a motion group is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroupKind {
    /// A 6-dof arm that carries a tool (INFORM `RBn`).
    Robot,
    /// An external-axis station, e.g. a positioner (INFORM `STn`).
    Station,
}

/// One motion group of the program: its name (`r1`, `s1`, `r2`), kind, number of joints,
/// the controller tool number, and the encoder scale that pulse-based dialects need.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    pub name: String,
    pub kind: GroupKind,
    pub dof: usize,
    /// Controller tool file (INFORM `///TOOL`, TP `UT`); robots only.
    pub tool_number: Option<u8>,
    /// Encoder pulses per joint degree (`dof` entries).
    pub pulses_per_deg: Vec<f64>,
    /// Joint speed limits (rad/s, `dof` entries): what 100 % joint speed means.
    pub velocity_limits_rad_per_s: Vec<f64>,
}

/// Where a group goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// Joint values (rad), one per joint of the group.
    Joints(Vec<f64>),
    /// A TCP pose in the robot's base frame: translation (mm) and unit quaternion (w, x, y, z),
    /// and which of the arm's inverse-kinematics solutions is meant (`None`: the one nearest to
    /// where the arm is).
    Pose { translation_mm: [f64; 3], rotation_wxyz: [f64; 4], config: Option<ArmConfig> },
}

/// Which of a 6-axis arm's inverse-kinematics solutions a Cartesian target means: its
/// manipulator type, as Yaskawa's `///RCONF l,m,n,o,p,q` writes it (the DX100 and NX100
/// manuals, "Manipulator Types"; the virtual controller's `manipulator_type` gives the
/// geometry of each flag). The default is the type of the arm's zero pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ArmConfig {
    /// `l` = 0: the wrist flipped (the R axis, joint 4, within (-90, 90] degrees).
    /// `l` = 1: not flipped.
    pub no_flip: bool,
    /// `m` = 1: the elbow (U axis) on the other side of the line from the L axis to the wrist
    /// centre than at the zero pose.
    pub lower_arm: bool,
    /// `n` = 1: the TCP behind the S axis.
    pub rear: bool,
    /// `o`, `p`, `q` = 1: the R (joint 4), T (joint 6) and S (joint 1) axes at 180 degrees or
    /// more either way.
    pub beyond_180: [bool; 3],
}

impl ArmConfig {
    /// The configuration of `///RCONF` flags `l,m,n,o,p,q` (each 0 or 1); what follows them
    /// (the flags of redundant and external axes) must be 0. The error is the index (from 0) of
    /// the first bad flag, or the count of flags when there are fewer than six.
    pub fn from_rconf(flags: &[i32]) -> Result<ArmConfig, usize> {
        if flags.len() < 6 {
            return Err(flags.len());
        }
        if let Some(i) = flags.iter().position(|f| !(0..=1).contains(f)) {
            return Err(i);
        }
        if let Some(i) = flags[6..].iter().position(|f| *f != 0) {
            return Err(6 + i);
        }
        let b = |i: usize| flags[i] == 1;
        Ok(ArmConfig { no_flip: b(0), lower_arm: b(1), rear: b(2), beyond_180: [b(3), b(4), b(5)] })
    }

    /// The six flags `l,m,n,o,p,q` of `///RCONF`.
    pub fn rconf(&self) -> [i32; 6] {
        let [r, t, s] = self.beyond_180;
        [self.no_flip, self.lower_arm, self.rear, r, t, s].map(i32::from)
    }
}

/// How fast a group moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// TCP speed along a line or arc (mm/s).
    Linear { mm_per_s: f64 },
    /// Joint speed as a percentage of the joints' maximum speeds (0 < pct <= 100).
    Joint { percent: f64 },
    /// Coordinated motion of a robot with the station moving in the same instruction: the
    /// TCP speed relative to the part the station carries (`mm_per_s`, what the weld sees),
    /// and the TCP speed in the robot's base frame that gives the same duration
    /// (`base_mm_per_s`, for dialects written without coordinated motion). Robots only.
    Relative { mm_per_s: f64, base_mm_per_s: f64 },
}

impl Speed {
    /// The speed as a dialect without coordinated motion sees it: [`Speed::Relative`]
    /// becomes its base-frame linear speed.
    pub fn uncoordinated(self) -> Speed {
        match self {
            Speed::Relative { base_mm_per_s, .. } => Speed::Linear { mm_per_s: base_mm_per_s },
            other => other,
        }
    }
}

/// The interpolation of one group's move.
#[derive(Debug, Clone, PartialEq)]
pub enum MoveKind {
    /// Joint interpolation.
    J,
    /// Linear TCP interpolation.
    L,
    /// Circular TCP interpolation from the current point through `via` to the target.
    C { via: Target },
}

/// One group's part of a motion instruction.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupMove {
    /// Index into [`Program::groups`].
    pub group: usize,
    pub kind: MoveKind,
    pub target: Target,
    pub speed: Speed,
}

/// The weld setting of an arc-on or arc-set instruction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WeldSetting {
    /// A weld-source job number (Fronius job, INFORM `ASF#(job)`).
    Job(u32),
    /// A wire-feed rate (inches per minute); dialects that need a job resolve it with the
    /// material's job offset.
    FeedIpm(f64),
}

/// One instruction of a program.
#[derive(Debug, Clone, PartialEq)]
pub enum Instruction {
    /// A synchronised move: every listed group starts together and arrives together. The
    /// first move is the master (INFORM writes the others after `+`).
    Move {
        moves: Vec<GroupMove>,
        /// Blending level 0 (stop exactly, INFORM `PL=0`, RAPID `fine`, TP `FINE`) to 8.
        blend: u8,
    },
    ArcOn(WeldSetting),
    ArcSet(WeldSetting),
    ArcOff,
    /// Free text carried into the dialect as a comment (no newlines).
    Comment(String),
    /// Wait a fixed time (s) with every group standing still (INFORM `TIMER T=`, RAPID
    /// `WaitTime`, TP `WAIT (sec)`).
    Wait {
        seconds: f64,
    },
    /// Switch general-purpose output `output` (from 1) on or off (INFORM `DOUT OT#(n)`, RAPID
    /// `SetDO`, TP `DO[n]=`).
    SetOutput {
        output: u16,
        on: bool,
    },
    /// Turn general-purpose output `output` on for `seconds`, then off; the program goes on at
    /// once (INFORM `PULSE OT#(n) T=`, RAPID `PulseDO \PLength`, TP `DO[n]=PULSE`).
    Pulse {
        output: u16,
        seconds: f64,
    },
    /// Wait until general-purpose input `input` (from 1) is `on` (or off), at most `timeout_s`
    /// when given, then go on (INFORM `WAIT IN#(n)=ON T=`, RAPID `WaitDI \MaxTime`, TP
    /// `WAIT DI[n]=ON`).
    WaitInput {
        input: u16,
        on: bool,
        timeout_s: Option<f64>,
    },
    /// Start `program` on parallel task `task` (1..) and go on at once (INFORM `PSTART
    /// JOB:name SUBn`); the task moves only the groups its program names in its moves, which
    /// no other running task may move.
    StartTask {
        task: u8,
        program: Box<Program>,
    },
    /// Wait until the program on task `task` has ended (INFORM `PWAIT SUBn`).
    WaitTask {
        task: u8,
    },
}

/// Highest general-purpose I/O number the dialects address (the DX200 has 2048 of each).
pub const MAX_IO: u16 = 2048;

/// A complete motion program.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    /// Program name as given; dialects sanitise it to what their controller accepts.
    pub name: String,
    pub groups: Vec<Group>,
    pub instructions: Vec<Instruction>,
}

impl Program {
    /// The groups (indices into [`Program::groups`]) that this program's own moves move, not
    /// counting the programs it starts as parallel tasks.
    pub fn moved_groups(&self) -> std::collections::BTreeSet<usize> {
        self.instructions
            .iter()
            .filter_map(|i| match i {
                Instruction::Move { moves, .. } => Some(moves.iter().map(|m| m.group)),
                _ => None,
            })
            .flatten()
            .collect()
    }

    /// The program with every [`Speed::Relative`] replaced by its base-frame linear speed:
    /// what dialects emitted without coordinated motion use.
    pub fn uncoordinated(&self) -> Program {
        let mut p = self.clone();
        for i in &mut p.instructions {
            if let Instruction::Move { moves, .. } = i {
                for m in moves {
                    m.speed = m.speed.uncoordinated();
                }
            }
        }
        p
    }
}

/// Forward kinematics as the emitters need it: dialects whose linear moves take Cartesian
/// targets (RAPID `robtarget`) turn joint targets into TCP poses with this. Implemented by
/// the planner's cell kinematics; tests may implement it with anything.
pub trait Forward {
    /// The TCP pose of group `group` (index into [`Program::groups`]) at `joints`, in that
    /// robot's base frame: translation (mm) and unit quaternion (w, x, y, z). `None` for a
    /// station or an unknown group.
    fn base_from_tcp(&self, group: usize, joints: &[f64]) -> Option<([f64; 3], [f64; 4])>;
}
