//! The link between the virtual controller and the virtual weld source, in process: what
//! the Fronius driver will do over Modbus TCP. Every command goes through the WeldCom
//! register map both ways (encoded by the controller side, decoded by the device), so the
//! device sees exactly the registers a real TPS/i would.

use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::rows::{WeldCommand, WeldState};

use crate::protocol::weldcom::{ControlBits, JOB_MODE, ReadBlock, WriteBlock};
use crate::sim::weld_source::{WeldSource, WeldSourceModel};
use crate::{Error, Result};

/// The controller's end of the weld interface and the simulated source behind it.
#[derive(Debug)]
pub struct WeldLink {
    source: WeldSource,
    last: WriteBlock,
}

impl WeldLink {
    pub fn new(_cell: &CellConfig, _materials: &MaterialTable, seed: u64) -> Result<Self> {
        let mut source = WeldSource::new(WeldSourceModel::default(), seed);
        // Robot ready and job mode from the start, as the controller sets them when it powers up.
        let last = WriteBlock {
            control: ControlBits(0).with(ControlBits::ROBOT_READY, true),
            working_mode: JOB_MODE,
            ..WriteBlock::default()
        };
        source.write(&decode_write(&last)?);
        Ok(WeldLink { source, last })
    }

    /// Writes a weld start (with `job`) or stop; returns the `/weld/command` row.
    pub fn command(&mut self, start: bool, job: u16, t_ns: i64) -> WeldCommand {
        let mut block = self.last;
        block.control =
            block.control.with(ControlBits::WELD_START, start).with(ControlBits::ROBOT_READY, true);
        if start {
            block.job = job;
        }
        if let Ok(decoded) = decode_write(&block) {
            self.source.write(&decoded);
        }
        self.last = block;
        WeldCommand {
            t_ns,
            control_bits: block.control.0,
            mode: block.working_mode,
            job: block.job,
            program: block.program,
            feed_cmd_m_per_min: block.wire_feed_command_m_per_min as f32,
            speed_cmd_cm_per_min: block.welding_speed_cm_per_min as f32,
        }
    }

    pub fn step(&mut self, dt_s: f64) {
        self.source.step(dt_s);
    }

    /// The source's registers read back and decoded: the `/weld/state` row.
    pub fn state(&self, t_ns: i64) -> WeldState {
        let regs = self.source.read().to_registers();
        let r = ReadBlock::from_registers(&regs).unwrap_or_default();
        WeldState {
            t_ns,
            status_bits: r.status.0,
            error_code: r.error_code,
            warning_code: r.warning,
            voltage_v: r.voltage_v as f32,
            current_a: r.current_a as f32,
            wire_speed_m_per_min: r.wire_speed_m_per_min as f32,
            motor_current_a: r.motor_currents_a[0] as f32,
            energy_kj: r.energy_kj as f32,
            wire_position_mm: r.wire_position_mm as f32,
        }
    }

    /// The instantaneous arc current (A), for the clamp.
    pub fn current_a(&self) -> f64 {
        self.source.current_a()
    }

    pub fn arc_stable(&self) -> bool {
        self.source.read().status.arc_stable()
    }

    /// The CMT droplet frequency (Hz) while arcing.
    pub fn droplet_hz(&self) -> f64 {
        self.source.droplet_hz()
    }
}

/// The registers of a write block as the device decodes them.
fn decode_write(block: &WriteBlock) -> Result<WriteBlock> {
    WriteBlock::from_registers(&block.to_registers())
        .map_err(|e| Error::Device { device: "fronius-tpsi".into(), message: e.to_string() })
}
