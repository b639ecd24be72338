//! The virtual cell on its own (`waam sim`): the DX200's FTP job store, its HSES host-control
//! server and joint-feedback stream, and the TPS/i's Modbus TCP server, all served for an
//! external client (our drivers in another process, a vendor tool, a test).
//!
//! The controller acts on what arrives over the network only: a job uploaded over FTP, then
//! servo on, select and start over HSES, runs on the interpreter; its `ARCON`/`ARCOF` go to
//! the weld source as the controller's fieldbus does on the real cell (the command block is
//! written every weld cycle, so the source's watchdog sees a live link); the joints stream
//! out at the feedback rate to the driver's port. A hold pauses the job and puts the arc out;
//! a start after it resumes; servo off stops it.
//!
//! The clock is the simulation's, paced against the wall clock by [`VirtualCell::run`].

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use waam_pipeline::kin::CellKinematics;
use waam_pipeline::program::from_plan::cell_groups;
use waam_pipeline::program::inform;
use waam_pipeline::program::model::Group;
use waam_schemas::config::CellConfig;

use crate::net::feedback::{FeedbackSender, UdpFaults};
use crate::net::ftp::{FtpFaults, FtpJobServer};
use crate::net::hses::{HostCommand, HsesServer};
use crate::net::modbus::TpsiServer;
use crate::print::{Ports, service_addresses};
use crate::protocol::feedback::{Feedback, StatusFlags};
use crate::protocol::weldcom::{ControlBits, JOB_MODE, WriteBlock};
use crate::sim::controller::{Axes, ControllerEvent, Interpreter};
use crate::{Error, Result};

/// Where the virtual cell's services listen, and where its feedback goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellAddresses {
    pub ftp: SocketAddr,
    pub hses: SocketAddr,
    pub modbus: SocketAddr,
    /// The driver's feedback port the controller streams to.
    pub feedback_to: SocketAddr,
}

/// What the virtual cell did, for its console and for tests.
#[derive(Debug, Clone, PartialEq)]
pub enum CellEvent {
    Host(HostCommand),
    JobStarted {
        job: String,
        instructions: usize,
    },
    /// The job could not start: not in the store, does not parse or link, wrong groups.
    JobRefused {
        job: String,
        why: String,
    },
    Arc {
        on: bool,
        job: u32,
    },
    JobFinished {
        job: String,
        sim_time_s: f64,
    },
}

/// The virtual cell serving its protocols.
#[derive(Debug)]
pub struct VirtualCell {
    ftp: FtpJobServer,
    hses: HsesServer,
    tpsi: TpsiServer,
    feedback: FeedbackSender,
    addresses: CellAddresses,
    kin: CellKinematics,
    groups: Vec<Group>,
    ppd: [Vec<f64>; 3],
    feedback_rate_hz: f64,
    weld_cycle_hz: f64,
    axes: Axes,
    job: Option<(String, Interpreter)>,
    block: WriteBlock,
    /// The job's arc (the weld job number) as the program has it, whatever a hold did.
    arc_job: Option<u32>,
    sim_s: f64,
    next_feedback_s: f64,
    next_weld_s: f64,
    /// Feedback datagrams sent.
    pub feedback_sent: u64,
    /// The job store's change counter when it was last listed.
    seen_changes: Option<u32>,
}

impl VirtualCell {
    /// Serves the cell of `cell` on `ports` (the cell.toml ports, or ephemeral ones), its
    /// feedback going to `feedback_to` (default: the driver's port of cell.toml on loopback).
    pub fn start(
        cell: &CellConfig,
        ports: Ports,
        feedback_to: Option<SocketAddr>,
        seed: u64,
    ) -> Result<Self> {
        let [ftp_bind, hses_bind, feedback_port, modbus_bind] = service_addresses(cell, ports)?;
        let feedback_to = match (feedback_to, ports) {
            (Some(a), _) => a,
            (None, Ports::Cell) => feedback_port,
            (None, Ports::Ephemeral) => {
                return Err(Error::Invalid(
                    "the virtual cell on ephemeral ports needs the address to stream feedback to"
                        .into(),
                ));
            }
        };
        let c = &cell.devices.controller;
        let ftp =
            FtpJobServer::start_on(ftp_bind, &c.ftp_user, &c.ftp_password, FtpFaults::default())?;
        let hses = HsesServer::bind(hses_bind)?;
        let tpsi = TpsiServer::start(modbus_bind, seed ^ 0x5eed)?;
        let feedback = FeedbackSender::new(feedback_to, UdpFaults::default())?;
        let kin = CellKinematics::from_config(cell)?;
        let groups = cell_groups(cell, true)?;
        let ppd = |name: &str| {
            cell.robots.get(name).map(|r| r.pulses_per_deg.clone()).unwrap_or_default()
        };
        let ppd = [
            ppd(&kin.welder.chain.name),
            kin.monitor.as_ref().map(|m| ppd(&m.chain.name)).unwrap_or_default(),
            ppd(&kin.positioner.chain.name),
        ];
        let addresses = CellAddresses {
            ftp: ftp.addr,
            hses: hses.local_addr()?,
            modbus: tpsi.addr,
            feedback_to,
        };
        let block = WriteBlock {
            control: ControlBits(0).with(ControlBits::ROBOT_READY, true),
            working_mode: JOB_MODE,
            ..WriteBlock::default()
        };
        Ok(VirtualCell {
            ftp,
            hses,
            tpsi,
            feedback,
            addresses,
            kin,
            groups,
            ppd,
            feedback_rate_hz: c.feedback_rate_hz,
            weld_cycle_hz: cell.devices.weld_source.cycle_hz,
            axes: {
                let home = waam_pipeline::plan::PlanConfig::default();
                Axes {
                    welder: home.welder_home_rad,
                    positioner: [0.0, 0.0],
                    monitor: home.monitor_home_rad,
                }
            },
            job: None,
            block,
            arc_job: None,
            sim_s: 0.0,
            next_feedback_s: 0.0,
            next_weld_s: 0.0,
            feedback_sent: 0,
            seen_changes: None,
        })
    }

    pub fn addresses(&self) -> CellAddresses {
        self.addresses
    }

    /// Simulated seconds since the start.
    pub fn sim_time_s(&self) -> f64 {
        self.sim_s
    }

    pub fn axes(&self) -> &Axes {
        &self.axes
    }

    /// The physical arc current (A), as a clamp would read it.
    pub fn current_a(&self) -> f64 {
        self.tpsi.source().current_a()
    }

    fn set_arc(&mut self, on: bool, job: u32) {
        self.block.control = self.block.control.with(ControlBits::WELD_START, on);
        if on {
            self.block.job = job as u16;
        }
        self.tpsi.source().write(&self.block);
    }

    fn start_job(&mut self, name: &str) -> std::result::Result<usize, String> {
        // The entry job and every other job in the store it may CALL.
        let mut parsed = Vec::new();
        for j in self.ftp.jobs() {
            let Some(text) = self.ftp.job(&j) else { continue };
            match inform::parse(&text) {
                Ok(p) => parsed.push(p),
                Err(e) if j == name => return Err(format!("{j}.JBI: {e}")),
                Err(_) => {}
            }
        }
        let program = inform::link(&parsed, name, &self.groups).map_err(|e| e.to_string())?;
        let n = program.instructions.len();
        let interp =
            Interpreter::new(self.kin.clone(), program, self.axes).map_err(|e| e.to_string())?;
        self.job = Some((name.to_string(), interp));
        Ok(n)
    }

    /// One simulation step of `dt_s`: host requests, the job, the weld source, the feedback.
    pub fn step(&mut self, dt_s: f64) -> Result<Vec<CellEvent>> {
        let mut out = Vec::new();
        // The job store is listed again only when an upload changed it (not every step).
        let changes = self.ftp.changes();
        if self.seen_changes != Some(changes) {
            self.hses.jobs = self.ftp.jobs().into_iter().collect();
            self.seen_changes = Some(changes);
        }
        for cmd in self.hses.poll()? {
            out.push(CellEvent::Host(cmd.clone()));
            match cmd {
                HostCommand::Start(job) => {
                    let resume = self.job.as_ref().is_some_and(|(j, i)| *j == job && !i.finished());
                    if resume {
                        // Resuming a held weld re-strikes the arc where it stopped.
                        if let Some(w) = self.arc_job {
                            self.set_arc(true, w);
                            out.push(CellEvent::Arc { on: true, job: w });
                        }
                    } else {
                        self.arc_job = None;
                        match self.start_job(&job) {
                            Ok(n) => out.push(CellEvent::JobStarted { job, instructions: n }),
                            Err(why) => {
                                self.hses.running = false;
                                out.push(CellEvent::JobRefused { job, why });
                            }
                        }
                    }
                }
                HostCommand::Hold(true) | HostCommand::Servo(false) => {
                    if self.block.control.has(ControlBits::WELD_START) {
                        self.set_arc(false, 0);
                        out.push(CellEvent::Arc { on: false, job: 0 });
                    }
                    if matches!(cmd, HostCommand::Servo(false)) {
                        self.job = None;
                        self.arc_job = None;
                        self.hses.running = false;
                    }
                }
                HostCommand::Hold(false) | HostCommand::Servo(true) | HostCommand::Select(_) => {}
            }
        }
        let moving = self.hses.running && !self.hses.hold && self.hses.servo_on;
        if moving && let Some((name, interp)) = self.job.as_mut() {
            let events = interp.advance(dt_s)?;
            self.axes = *interp.axes();
            let name = name.clone();
            for e in events {
                match e {
                    ControllerEvent::ArcOn { job } | ControllerEvent::ArcSet { job } => {
                        self.arc_job = Some(job);
                        self.set_arc(true, job);
                        out.push(CellEvent::Arc { on: true, job });
                    }
                    ControllerEvent::ArcOff => {
                        self.arc_job = None;
                        self.set_arc(false, 0);
                        out.push(CellEvent::Arc { on: false, job: 0 });
                    }
                    ControllerEvent::Finished => {}
                }
            }
            if self.job.as_ref().is_some_and(|(_, i)| i.finished()) {
                self.hses.running = false;
                out.push(CellEvent::JobFinished { job: name, sim_time_s: self.sim_s + dt_s });
            }
        }
        self.sim_s += dt_s;
        // The fieldbus: the command block every weld cycle keeps the source's watchdog fed.
        while self.next_weld_s <= self.sim_s {
            self.tpsi.source().write(&self.block);
            self.next_weld_s += 1.0 / self.weld_cycle_hz;
        }
        self.tpsi.source().step(dt_s);
        while self.next_feedback_s <= self.sim_s {
            let (line, step) =
                self.job.as_ref().map_or((0, 0), |(_, i)| (i.line(), i.step_count()));
            let mut flags = 0;
            if self.hses.running {
                flags |= StatusFlags::RUNNING;
            }
            if self.hses.servo_on {
                flags |= StatusFlags::SERVO_ON;
            }
            let f = feedback_datagram(
                self.next_feedback_s * 1e9,
                &self.axes,
                line,
                step,
                (&self.ppd[0], &self.ppd[1], &self.ppd[2]),
                StatusFlags(flags),
            );
            self.feedback.send(&f)?;
            self.feedback_sent += 1;
            self.next_feedback_s += 1.0 / self.feedback_rate_hz;
        }
        Ok(out)
    }

    /// Runs at `speed` times real time in 1 ms steps until `stop()` says so or `seconds` of
    /// simulated time have passed, telling `on_event` what happens.
    pub fn run(
        &mut self,
        speed: f64,
        seconds: Option<f64>,
        stop: &dyn Fn() -> bool,
        on_event: &mut dyn FnMut(f64, &CellEvent),
    ) -> Result<()> {
        let wall0 = Instant::now();
        let sim0 = self.sim_s;
        let dt = 0.001;
        while !stop() && seconds.is_none_or(|s| self.sim_s - sim0 < s) {
            for e in self.step(dt)? {
                on_event(self.sim_s, &e);
            }
            let due = Duration::from_secs_f64((self.sim_s - sim0) / speed.max(1e-6));
            if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        Ok(())
    }
}

/// The feedback datagram of the axes `a` at `t_ns` (ns from the controller's start).
pub(crate) fn feedback_datagram(
    t_ns: f64,
    a: &Axes,
    line: usize,
    step: u32,
    ppd: (&[f64], &[f64], &[f64]),
    status: StatusFlags,
) -> Feedback {
    let pulses = |q: &[f64], p: &[f64]| -> Vec<i32> {
        q.iter().zip(p).map(|(r, k)| (r.to_degrees() * k).round() as i32).collect()
    };
    let e4 = |q: &[f64]| -> Vec<i32> {
        q.iter().map(|r| (r.to_degrees() * 1e4).round() as i32).collect()
    };
    let arr6 =
        |v: Vec<i32>| -> [i32; 6] { std::array::from_fn(|i| v.get(i).copied().unwrap_or(0)) };
    let arr2 =
        |v: Vec<i32>| -> [i32; 2] { std::array::from_fn(|i| v.get(i).copied().unwrap_or(0)) };
    Feedback {
        clock_ms: (t_ns * 1e-6).round() as u32,
        reserved: [0; 2],
        r1_pulses: arr6(pulses(&a.welder, ppd.0)),
        r2_pulses: arr6(pulses(&a.monitor, ppd.1)),
        s1_pulses: arr2(pulses(&a.positioner, ppd.2)),
        status,
        job_line: line as i32,
        job_step: step as i32,
        r1_deg_e4: arr6(e4(&a.welder)),
        r2_deg_e4: arr6(e4(&a.monitor)),
        s1_deg_e4: arr2(e4(&a.positioner)),
    }
}
