//! Weld power source rows (Fronius TPS/i over WeldCom, REFERENCE.md §6).

use serde::{Deserialize, Serialize};

use crate::rows::serde_row;
use crate::topics;

/// `/weld/command`: what was written to the weld source, on change.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct WeldCommand {
    pub t_ns: i64,
    /// Raw control word (0xF001): bit 0 weld start, 1 robot ready, 2 error reset, 3 gas test,
    /// 4 wire inch, 5 wire retract, 6 blow-out, 8 touch sense.
    pub control_bits: u16,
    /// Working mode (0xF008; 2 = job mode).
    pub mode: u16,
    /// Job number (0xF009).
    pub job: u16,
    /// Program number (0xF00A).
    pub program: u16,
    /// Wire-feed command in m/min (0xF00B / 100).
    pub feed_cmd_m_per_min: f32,
    /// Welding speed command in cm/min (0xF00F / 10).
    pub speed_cmd_cm_per_min: f32,
}
serde_row!(WeldCommand, topics::WELD_COMMAND);

impl WeldCommand {
    pub fn weld_start(&self) -> bool {
        self.control_bits & 1 != 0
    }
    pub fn robot_ready(&self) -> bool {
        self.control_bits & 2 != 0
    }
}

/// `/weld/state`: one reading of the weld source.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct WeldState {
    pub t_ns: i64,
    /// Raw status word (0xF101): ready, arc stable, current flow, process active, motion
    /// release, wire stuck.
    pub status_bits: u16,
    /// Error code (0xF108), 0 when none.
    pub error_code: u16,
    /// Warning code (0xF109).
    pub warning_code: u16,
    pub voltage_v: f32,
    pub current_a: f32,
    pub wire_speed_m_per_min: f32,
    /// Motor current of the wire drive (0xF10C / 100), A.
    pub motor_current_a: f32,
    /// Arc energy counter (0xF112 / 10) in the device's unit (*assumed* kJ).
    pub energy_kj: f32,
    /// Wire position counter (0xF113 / 100), mm.
    pub wire_position_mm: f32,
}
serde_row!(WeldState, topics::WELD_STATE);
