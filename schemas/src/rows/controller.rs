//! Robot-controller rows: uploaded jobs, status, joint feedback.

use serde::{Deserialize, Serialize};

use crate::rows::serde_row;
use crate::topics;

/// `/controller/job`: a program uploaded to a controller.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ControllerJob {
    pub t_ns: i64,
    /// Which controller (`dx200`, an address).
    pub controller: String,
    /// `inform`, `rapid` or `fanuc`.
    pub dialect: String,
    pub job_name: String,
    pub program: String,
    /// Lower-case hex SHA-256 of `program`.
    pub sha256: String,
}
serde_row!(ControllerJob, topics::CONTROLLER_JOB);

impl ControllerJob {
    /// The SHA-256 of a program text, as stored in `sha256`.
    pub fn program_sha256(program: &str) -> String {
        use sha2::Digest;
        hex::encode(sha2::Sha256::digest(program.as_bytes()))
    }
}

/// `/controller/status`: the controller's state, on change.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ControllerStatus {
    pub t_ns: i64,
    pub controller: String,
    pub running: bool,
    pub servo_on: bool,
    pub hold: bool,
    pub alarm: bool,
    pub alarm_code: Option<i32>,
    pub job_name: Option<String>,
    pub job_line: i32,
    pub job_step: i32,
}
serde_row!(ControllerStatus, topics::CONTROLLER_STATUS);

/// `/robot/joint_state`: one feedback sample of all 14 axes, in rad.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    pub t_ns: i64,
    /// Sequence number of the feedback datagram.
    pub seq: u32,
    /// The controller's own clock (ms), as received.
    pub controller_clock_ms: i64,
    /// Welding robot R1, 6 joints.
    pub r1_rad: Vec<f64>,
    /// Monitoring robot R2, 6 joints.
    pub r2_rad: Vec<f64>,
    /// Positioner S1, 2 joints (tilt, turntable).
    pub s1_rad: Vec<f64>,
    /// Controller status flags word (0x08 running, 0x200 alarm, 0x800 servo on).
    pub status_flags: u32,
    pub job_line: i32,
    pub job_step: i32,
}
serde_row!(JointState, topics::JOINT_STATE);
