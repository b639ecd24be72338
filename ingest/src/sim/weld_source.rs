//! The simulated Fronius TPS/i: a pure state machine on the simulation clock, driven through
//! the same WeldCom register blocks as the real one ([`waam_codecs::weldcom`]).
//!
//! The caller writes the robot's [`WriteBlock`] ([`WeldSource::write`]), advances the clock
//! ([`WeldSource::step`]) and reads the [`ReadBlock`] ([`WeldSource::read`]) or the weld
//! current as a 1 kHz clamp sees it ([`WeldSource::clamp_sample_a`],
//! [`WeldSource::clamp_samples`]). No wall clock, no IO; the only randomness is a
//! [`SmallRng`] seeded by the caller, so a seed and a sequence of calls give the same output
//! every time.
//!
//! # Behaviour
//! - **Start** on the rising edge of *weld start*: refused with
//!   [`ErrorCodes::robot_not_ready`] without *robot ready*, with
//!   [`ErrorCodes::unsupported_mode`] in a working mode other than job mode (the only mode
//!   simulated), with [`ErrorCodes::no_such_job`] for a job not in the model's
//!   [`JobFamily`] table. A refused start does not strike an arc, and while an error is
//!   latched a rising edge does nothing. Holding *weld start* through an error reset does not
//!   restart: the robot has to raise it again (no unintended re-ignition).
//! - **Jobs**: feed-rate jobs, `feed_ipm = (job - job_offset) x 10` for a family whose feed
//!   range holds it (REFERENCE.md §6; the testbed offsets 200 ER4043, 300 ER70S-6,
//!   400 ER316L). In job mode the job sets the wire feed; the write block's wire-feed command
//!   and welding speed are ignored. A job change while the arc burns (`ARCSET`) takes effect
//!   from the next CMT cycle; a change to a job that does not exist stops the arc with
//!   [`ErrorCodes::no_such_job`].
//! - **Ignition** lasts [`WeldSourceModel::ignition_s`]: no current, the open-circuit
//!   voltage, *process active*. Then the arc burns: *arc stable*, *current flow* and
//!   *motion release*.
//! - **CMT cycle** at the droplet frequency `f = droplet_hz_at_zero_feed +
//!   droplet_hz_per_m_per_min x feed`, clamped to `[droplet_hz_min, droplet_hz_max]`. Each
//!   cycle is three phases of constant current and voltage (no ramps): boost, base, short
//!   circuit. The short circuit takes [`WeldSourceModel::short_circuit_fraction`] of the
//!   period; the boost fraction is solved so that the mean current is
//!   `mean_current_a_per_m_per_min x feed`, clamped to [0.05, 0.95 - short-circuit fraction]
//!   (with the defaults the mean is exactly proportional from about 59 to 261 ipm and
//!   saturates outside). Every cycle draws its period (relative jitter
//!   [`WeldSourceModel::period_jitter`]) and its levels (relative noise
//!   [`WeldSourceModel::level_noise`]) from the seeded generator.
//! - **Stop** on weld start cleared: the arc goes out at once (no burn-back or crater fill
//!   is simulated); current and voltage read 0 from that instant. Dropping *robot ready*
//!   while the arc burns stops it too and latches [`ErrorCodes::robot_not_ready`].
//! - **Read block**: voltage and current are the step means through a first-order filter of
//!   time constant [`WeldSourceModel::report_filter_s`] (the TPS/i reports averaged actual
//!   values; at 100 Hz an instantaneous CMT sample would be meaningless), reset to 0 when
//!   the arc goes out. Energy is `∫ V I dt` since the weld started (kJ). Wire speed: the
//!   job's feed while igniting or burning, the inch / retract speed while inching /
//!   retracting. Motor currents: `motor_current_a_per_m_per_min[i] x wire speed`. Wire
//!   position: while burning, the CMT drive's stroke (rising from 0 to
//!   [`WeldSourceModel::cmt_stroke_mm`] through boost and base, back to 0 in the short
//!   circuit); while inching or retracting, the displacement since it began; else 0.
//!   Warnings are not simulated (0).
//! - **Status bits**: *ready* = no error latched; *arc stable*, *current flow*, *motion
//!   release* = the arc burns; *process active* = igniting, burning, or (arc off) gas test,
//!   blow-out, wire inch or wire retract; *wire stuck* = the injected fault.
//! - **Gas test, blow-out** set *process active* only. **Wire inch / retract** move the
//!   wire (both at once: neither). All four are ignored while the arc burns. **Touch
//!   sense** is not simulated.
//! - **Wire stick** ([`WeldSource::inject_wire_stick`]): the wire is welded to the part;
//!   *wire stuck*, [`ErrorCodes::wire_stuck`], the arc goes out. An error reset (rising edge)
//!   clears every error and the stick (the operator has cut the wire).
//!
//! Every number in [`WeldSourceModel::reference_cell`] is *assumed* (no source gave the
//! TPS/i's CMT waveform or its error numbers): keep them in configuration.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_schemas::weld_job::WeldJob;

use waam_codecs::weldcom::{ControlBits, JOB_MODE, ReadBlock, StatusBits, WriteBlock};

/// m/min per inch per minute.
const M_PER_MIN_PER_IPM: f64 = waam_schemas::units::M_PER_MIN_PER_IPM;

/// A material's feed-rate jobs: job `job_offset + feed_ipm / 10` for every feed in
/// `min_feed_ipm..=max_feed_ipm` that is a multiple of 10 (the rule of
/// [`waam_schemas::weld_job`], the offset the material's in `materials.toml`).
#[derive(Debug, Clone, PartialEq)]
pub struct JobFamily {
    pub material: String,
    pub job_offset: u32,
    pub min_feed_ipm: u16,
    pub max_feed_ipm: u16,
}

/// The error codes the simulated TPS/i reports in register 0xF108 (*assumed* numbers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorCodes {
    /// Weld start without robot ready, or robot ready lost while welding (default 56).
    pub robot_not_ready: u16,
    /// The job does not exist (default 14).
    pub no_such_job: u16,
    /// Weld start in a working mode other than job mode (default 15).
    pub unsupported_mode: u16,
    /// The wire is stuck (default 54).
    pub wire_stuck: u16,
}

/// The physics-lite model of the TPS/i in CMT. Units in the names; see the module docs for
/// what each does.
#[derive(Debug, Clone, PartialEq)]
pub struct WeldSourceModel {
    pub jobs: Vec<JobFamily>,
    pub ignition_s: f64,
    /// Mean arc current per m/min of wire feed.
    pub mean_current_a_per_m_per_min: f64,
    pub boost_current_a: f64,
    pub base_current_a: f64,
    pub short_circuit_current_a: f64,
    /// Share of the CMT period in short circuit (0..1).
    pub short_circuit_fraction: f64,
    pub boost_voltage_v: f64,
    pub base_voltage_v: f64,
    pub short_circuit_voltage_v: f64,
    /// Voltage while igniting (no current yet).
    pub open_circuit_voltage_v: f64,
    pub droplet_hz_at_zero_feed: f64,
    pub droplet_hz_per_m_per_min: f64,
    pub droplet_hz_min: f64,
    pub droplet_hz_max: f64,
    /// Relative standard deviation of the CMT period, cycle to cycle.
    pub period_jitter: f64,
    /// Relative standard deviation of the phase currents and voltages, cycle to cycle.
    pub level_noise: f64,
    pub cmt_stroke_mm: f64,
    pub inch_speed_m_per_min: f64,
    pub retract_speed_m_per_min: f64,
    /// Motor currents per m/min of wire speed: torch drive, feeder, unused.
    pub motor_current_a_per_m_per_min: [f64; 3],
    /// Time constant of the reported voltage and current.
    pub report_filter_s: f64,
    /// Relative change of the mean arc current per mm of wire extension beyond the nominal
    /// contact-tip-to-work distance: the longer extension heats the wire by its resistance,
    /// so less arc current melts the same feed.
    pub current_per_extension_mm: f64,
    pub error_codes: ErrorCodes,
}

impl WeldSourceModel {
    /// The reference cell's TPS/i 500 with the testbed's job offsets. Every constant is
    /// *assumed*:
    ///
    /// | constant | value |
    /// |---|---|
    /// | jobs | each material of the embedded `materials.toml` from its `job_offset` (ER4043 200, ER70S-6 300, ER316L 400); 50..=400 ipm each |
    /// | ignition | 50 ms |
    /// | mean current | 30 A per m/min (ER4043 at 110 ipm: 83.8 A) |
    /// | boost / base / short-circuit current | 260 / 40 / 10 A |
    /// | boost / base / short-circuit voltage | 20 / 15 / 1.5 V; open circuit 65 V |
    /// | short-circuit share of the period | 0.20 |
    /// | droplet frequency | 60 Hz + 10 Hz per m/min, within 70..=130 Hz (110 ipm: 87.9 Hz) |
    /// | cycle-to-cycle noise | 3 % of the period, 3 % of each level |
    /// | CMT stroke | 1.5 mm |
    /// | inch / retract speed | 5 / 5 m/min |
    /// | motor currents | 0.30, 0.20, 0 A per m/min |
    /// | report filter | 10 ms |
    /// | mean current per mm of extra wire extension | -1 % (within ±40 %) |
    /// | error codes | robot not ready 56, no such job 14, unsupported mode 15, wire stuck 54 |
    pub fn reference_cell() -> Self {
        let jobs = waam_schemas::config::MaterialTable::reference()
            .materials
            .iter()
            .map(|(name, m)| JobFamily {
                material: name.clone(),
                job_offset: m.job_offset,
                min_feed_ipm: 50,
                max_feed_ipm: 400,
            })
            .collect();
        WeldSourceModel {
            jobs,
            ignition_s: 0.050,
            mean_current_a_per_m_per_min: 30.0,
            boost_current_a: 260.0,
            base_current_a: 40.0,
            short_circuit_current_a: 10.0,
            short_circuit_fraction: 0.20,
            boost_voltage_v: 20.0,
            base_voltage_v: 15.0,
            short_circuit_voltage_v: 1.5,
            open_circuit_voltage_v: 65.0,
            droplet_hz_at_zero_feed: 60.0,
            droplet_hz_per_m_per_min: 10.0,
            droplet_hz_min: 70.0,
            droplet_hz_max: 130.0,
            period_jitter: 0.03,
            level_noise: 0.03,
            cmt_stroke_mm: 1.5,
            inch_speed_m_per_min: 5.0,
            retract_speed_m_per_min: 5.0,
            motor_current_a_per_m_per_min: [0.30, 0.20, 0.0],
            report_filter_s: 0.010,
            current_per_extension_mm: -0.01,
            error_codes: ErrorCodes {
                robot_not_ready: 56,
                no_such_job: 14,
                unsupported_mode: 15,
                wire_stuck: 54,
            },
        }
    }

    /// The job's family and wire feed (ipm), `None` if the job does not exist.
    pub fn job(&self, job: u16) -> Option<(&JobFamily, f64)> {
        self.jobs.iter().find_map(|family| {
            let feed_ipm = WeldJob(u32::from(job)).feed_ipm(family.job_offset)?;
            (f64::from(family.min_feed_ipm)..=f64::from(family.max_feed_ipm))
                .contains(&feed_ipm)
                .then_some((family, feed_ipm))
        })
    }

    /// The CMT droplet frequency at a wire feed (Hz).
    pub fn droplet_hz(&self, feed_m_per_min: f64) -> f64 {
        (self.droplet_hz_at_zero_feed + self.droplet_hz_per_m_per_min * feed_m_per_min)
            .clamp(self.droplet_hz_min, self.droplet_hz_max)
    }

    /// The mean arc current's share of its nominal with the wire extended `extension_mm`
    /// beyond the nominal contact-tip-to-work distance (negative: nearer).
    pub fn current_scale(&self, extension_mm: f64) -> f64 {
        (1.0 + self.current_per_extension_mm * extension_mm).clamp(0.6, 1.4)
    }

    /// Shares of the CMT period in boost, base and short circuit at a wire feed and a share
    /// of the nominal mean current.
    fn phase_fractions(&self, feed_m_per_min: f64, scale: f64) -> [f64; 3] {
        let short = self.short_circuit_fraction;
        let target_a = self.mean_current_a_per_m_per_min * feed_m_per_min * scale;
        let boost =
            (target_a - self.base_current_a * (1.0 - short) - self.short_circuit_current_a * short)
                / (self.boost_current_a - self.base_current_a);
        let boost = boost.clamp(0.05, (0.95 - short).max(0.05));
        [boost, (1.0 - short - boost).max(0.0), short]
    }
}

impl Default for WeldSourceModel {
    fn default() -> Self {
        WeldSourceModel::reference_cell()
    }
}

/// Whether the arc burns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ArcState {
    Off,
    Igniting,
    Burning,
}

/// The phases of a CMT cycle, in order.
const BOOST: usize = 0;
const SHORT_CIRCUIT: usize = 2;

/// One CMT cycle with its drawn period and levels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cycle {
    durations_s: [f64; 3],
    current_a: [f64; 3],
    voltage_v: [f64; 3],
    phase: usize,
    elapsed_s: f64,
}

impl Cycle {
    /// The wire's stroke position in this cycle (0..=1 of the full stroke).
    fn stroke(&self) -> f64 {
        let arc_s = self.durations_s[0] + self.durations_s[1];
        if self.phase == SHORT_CIRCUIT {
            let d = self.durations_s[SHORT_CIRCUIT];
            if d > 0.0 { 1.0 - self.elapsed_s / d } else { 0.0 }
        } else {
            let done = if self.phase == BOOST { 0.0 } else { self.durations_s[0] };
            if arc_s > 0.0 { (done + self.elapsed_s) / arc_s } else { 1.0 }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Arc {
    Off,
    Igniting { remaining_s: f64 },
    Burning(Cycle),
}

/// The simulated TPS/i. See the module docs.
#[derive(Debug, Clone)]
pub struct WeldSource {
    model: WeldSourceModel,
    rng: SmallRng,
    time_s: f64,
    command: WriteBlock,
    arc: Arc,
    /// The running weld's job and feed.
    job: u16,
    feed_m_per_min: f64,
    error_code: u16,
    wire_stuck: bool,
    /// The wire sticks at the next weld stop ([`WeldSource::stick_wire_at_stop`]).
    stick_at_stop: bool,
    energy_j: f64,
    filtered_current_a: f64,
    filtered_voltage_v: f64,
    step_mean_current_a: f64,
    wire_speed_m_per_min: f64,
    inch_position_mm: f64,
    /// The wire's extension beyond the nominal contact-tip-to-work distance (mm), as the
    /// world has it: the arc's electrical circuit.
    extension_mm: f64,
    /// Time since the last register write (s), and the fieldbus watchdog's limit (none for
    /// a source driven without a fieldbus, as in unit tests).
    since_write_s: f64,
    /// The master's silence on the cell's clock, when whoever steps the source tells it
    /// ([`WeldSource::set_master_quiet_on_clock`]).
    quiet_on_clock_s: Option<f64>,
    watchdog_s: Option<f64>,
}

/// The fieldbus watchdog (*assumed*, the RI FB/i's communication timeout): a source on a
/// fieldbus ([`WeldSource::with_watchdog`]) that hears no write for this long while welding
/// puts the arc out and reports [`COMMS_LOST_ERROR`].
pub const WATCHDOG_S: f64 = 0.1;
/// Error code of a lost fieldbus (*assumed*).
pub const COMMS_LOST_ERROR: u16 = 60;

impl WeldSource {
    /// The source with the fieldbus watchdog armed at `limit_s`.
    pub fn with_watchdog(mut self, limit_s: f64) -> Self {
        self.watchdog_s = Some(limit_s);
        self
    }

    /// A source at rest (no error, arc off) at simulation time 0.
    pub fn new(model: WeldSourceModel, seed: u64) -> Self {
        WeldSource {
            model,
            rng: SmallRng::seed_from_u64(seed),
            time_s: 0.0,
            command: WriteBlock::default(),
            arc: Arc::Off,
            job: 0,
            feed_m_per_min: 0.0,
            error_code: 0,
            wire_stuck: false,
            stick_at_stop: false,
            energy_j: 0.0,
            filtered_current_a: 0.0,
            filtered_voltage_v: 0.0,
            step_mean_current_a: 0.0,
            wire_speed_m_per_min: 0.0,
            inch_position_mm: 0.0,
            extension_mm: 0.0,
            since_write_s: 0.0,
            quiet_on_clock_s: None,
            watchdog_s: None,
        }
    }

    /// The wire's extension beyond the nominal contact-tip-to-work distance now (mm): the
    /// world's geometry acting on the arc (cycles drawn from now on carry its current).
    pub fn set_extension_mm(&mut self, extension_mm: f64) {
        self.extension_mm = if extension_mm.is_finite() { extension_mm } else { 0.0 };
    }

    /// The mean arc current's share of its nominal at the present extension.
    pub fn current_scale(&self) -> f64 {
        self.model.current_scale(self.extension_mm)
    }

    /// The model.
    pub fn model(&self) -> &WeldSourceModel {
        &self.model
    }

    /// Simulation time (s): the sum of the steps.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Time since the master's last register write (s).
    /// How long the master has been silent on the cell's clock. The watchdog fires only
    /// when this has passed its limit too: a simulation that lags its clock catches up in
    /// bursts, in which more simulated time passes between two writes than the master let
    /// pass (a real source's timer runs on real time).
    pub fn set_master_quiet_on_clock(&mut self, quiet_s: Option<f64>) {
        self.quiet_on_clock_s = quiet_s;
    }

    pub fn since_write_s(&self) -> f64 {
        self.since_write_s
    }

    /// The fieldbus watchdog's limit (s), if armed.
    pub fn watchdog_s(&self) -> Option<f64> {
        self.watchdog_s
    }

    /// Whether the arc burns.
    pub fn arc_state(&self) -> ArcState {
        match self.arc {
            Arc::Off => ArcState::Off,
            Arc::Igniting { .. } => ArcState::Igniting,
            Arc::Burning(_) => ArcState::Burning,
        }
    }

    /// The robot's write block of this cycle: takes effect at once (edges are detected
    /// against the previous write).
    pub fn write(&mut self, block: &WriteBlock) {
        let before = self.command.control;
        let now = block.control;
        let rising = |bit: u16| now.has(bit) && !before.has(bit);
        self.command = *block;
        self.since_write_s = 0.0;
        let codes = self.model.error_codes;

        if rising(ControlBits::ERROR_RESET) {
            self.error_code = 0;
            self.wire_stuck = false;
        }
        if self.arc != Arc::Off {
            if !now.weld_start() {
                self.extinguish();
                if std::mem::take(&mut self.stick_at_stop) {
                    self.inject_wire_stick();
                }
            } else if !now.robot_ready() {
                self.extinguish();
                self.error_code = codes.robot_not_ready;
            } else if block.job != self.job {
                match self.model.job(block.job) {
                    Some((_, feed_ipm)) => {
                        self.job = block.job;
                        self.feed_m_per_min = feed_ipm * M_PER_MIN_PER_IPM;
                    }
                    None => {
                        self.extinguish();
                        self.error_code = codes.no_such_job;
                    }
                }
            }
        } else if rising(ControlBits::WELD_START) && self.error_code == 0 {
            if !now.robot_ready() {
                self.error_code = codes.robot_not_ready;
            } else if block.working_mode != JOB_MODE {
                self.error_code = codes.unsupported_mode;
            } else if let Some((_, feed_ipm)) = self.model.job(block.job) {
                self.job = block.job;
                self.feed_m_per_min = feed_ipm * M_PER_MIN_PER_IPM;
                self.energy_j = 0.0;
                self.arc = Arc::Igniting { remaining_s: self.model.ignition_s };
            } else {
                self.error_code = codes.no_such_job;
            }
        }
    }

    /// The wire feed of the weld (m/min), from the job it decoded; 0 with the arc off.
    pub fn feed_m_per_min(&self) -> f64 {
        if self.arc == Arc::Off { 0.0 } else { self.feed_m_per_min }
    }

    /// The wire (material) of the job it decoded, if that job exists.
    pub fn job_material(&self) -> Option<&str> {
        self.model.job(self.job).map(|(f, _)| f.material.as_str())
    }

    /// The arc goes out (a wire stub, a gas fault) with no error of the source's: it strikes
    /// again only on a new weld start.
    pub fn lose_arc(&mut self) {
        self.extinguish();
    }

    /// The wire sticks to the part: *wire stuck*, the wire-stuck error, the arc goes out.
    pub fn inject_wire_stick(&mut self) {
        self.wire_stuck = true;
        self.error_code = self.model.error_codes.wire_stuck;
        self.extinguish();
    }

    /// The wire will stick in the pool at the next weld stop, as it does when the burn-back
    /// fails: as the arc goes out on *weld start* cleared, *wire stuck* and
    /// [`ErrorCodes::wire_stuck`] latch, with the arc already off.
    pub fn stick_wire_at_stop(&mut self) {
        self.stick_at_stop = true;
    }

    /// Whether the wire is stuck (until an error reset).
    pub fn wire_stuck(&self) -> bool {
        self.wire_stuck
    }

    /// Advances the simulation clock by `dt_s` (a non-positive or non-finite step does
    /// nothing). A step may span any number of CMT phases; current, voltage and energy are
    /// integrated exactly over them.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return;
        }
        self.since_write_s += dt_s;
        let silent = |w: f64| self.since_write_s > w && self.quiet_on_clock_s.is_none_or(|q| q > w);
        if self.watchdog_s.is_some_and(silent) && self.arc != Arc::Off {
            self.extinguish();
            self.error_code = COMMS_LOST_ERROR;
        }
        let mut charge_c = 0.0;
        let mut volt_s = 0.0;
        let mut energy_j = 0.0;
        let mut remaining_s = dt_s;
        while remaining_s > 0.0 {
            match self.arc {
                Arc::Off => break,
                Arc::Igniting { remaining_s: ignition_left_s } => {
                    let d = remaining_s.min(ignition_left_s);
                    volt_s += self.model.open_circuit_voltage_v * d;
                    if ignition_left_s <= remaining_s {
                        remaining_s -= ignition_left_s;
                        self.arc = Arc::Burning(self.draw_cycle());
                    } else {
                        remaining_s = 0.0;
                        self.arc = Arc::Igniting { remaining_s: ignition_left_s - d };
                    }
                }
                Arc::Burning(mut cycle) => {
                    let phase = cycle.phase;
                    let left_s = (cycle.durations_s[phase] - cycle.elapsed_s).max(0.0);
                    let d = remaining_s.min(left_s);
                    let (i, v) = (cycle.current_a[phase], cycle.voltage_v[phase]);
                    charge_c += i * d;
                    volt_s += v * d;
                    energy_j += v * i * d;
                    if left_s <= remaining_s {
                        remaining_s -= left_s;
                        cycle.phase += 1;
                        cycle.elapsed_s = 0.0;
                        self.arc = Arc::Burning(if cycle.phase > SHORT_CIRCUIT {
                            self.draw_cycle()
                        } else {
                            cycle
                        });
                    } else {
                        cycle.elapsed_s += remaining_s;
                        remaining_s = 0.0;
                        self.arc = Arc::Burning(cycle);
                    }
                }
            }
        }
        self.time_s += dt_s;
        self.step_mean_current_a = charge_c / dt_s;
        self.energy_j += energy_j;
        if self.arc == Arc::Off {
            self.filtered_current_a = 0.0;
            self.filtered_voltage_v = 0.0;
        } else {
            let alpha = if self.model.report_filter_s > 0.0 {
                1.0 - (-dt_s / self.model.report_filter_s).exp()
            } else {
                1.0
            };
            self.filtered_current_a += alpha * (charge_c / dt_s - self.filtered_current_a);
            self.filtered_voltage_v += alpha * (volt_s / dt_s - self.filtered_voltage_v);
        }
        self.update_wire(dt_s);
    }

    /// The read block of this instant.
    pub fn read(&self) -> ReadBlock {
        let burning = matches!(self.arc, Arc::Burning(_));
        let active = self.arc != Arc::Off || self.idle_activity();
        let status = StatusBits::default()
            .with(StatusBits::READY, self.error_code == 0)
            .with(StatusBits::ARC_STABLE, burning)
            .with(StatusBits::CURRENT_FLOW, burning)
            .with(StatusBits::PROCESS_ACTIVE, active)
            .with(StatusBits::MOTION_RELEASE, burning)
            .with(StatusBits::WIRE_STUCK, self.wire_stuck);
        let k = self.model.motor_current_a_per_m_per_min;
        ReadBlock {
            status,
            error_code: self.error_code,
            warning: 0,
            voltage_v: self.filtered_voltage_v,
            current_a: self.filtered_current_a,
            motor_currents_a: k.map(|k| k * self.wire_speed_m_per_min),
            wire_speed_m_per_min: self.wire_speed_m_per_min,
            energy_kj: self.energy_j / 1000.0,
            wire_position_mm: self.wire_position_mm(),
        }
    }

    /// The nominal CMT droplet frequency of the running weld (Hz):
    /// [`WeldSourceModel::droplet_hz`] at its feed (each cycle's own period carries the
    /// jitter). 0 when the arc is not burning.
    pub fn droplet_hz(&self) -> f64 {
        match self.arc {
            Arc::Burning(_) => self.model.droplet_hz(self.feed_m_per_min),
            _ => 0.0,
        }
    }

    /// The instantaneous weld current (A).
    pub fn current_a(&self) -> f64 {
        match &self.arc {
            Arc::Burning(cycle) => cycle.current_a[cycle.phase],
            _ => 0.0,
        }
    }

    /// The instantaneous arc voltage (V).
    pub fn voltage_v(&self) -> f64 {
        match &self.arc {
            Arc::Burning(cycle) => cycle.voltage_v[cycle.phase],
            Arc::Igniting { .. } => self.model.open_circuit_voltage_v,
            Arc::Off => 0.0,
        }
    }

    /// The mean current over the last step (A): what the clamp reports when the source is
    /// stepped at the clamp's rate (the M1k averages 100 kHz to 1 kHz).
    pub fn clamp_sample_a(&self) -> f64 {
        self.step_mean_current_a
    }

    /// Steps `n` times at `1 / rate_hz` and returns the clamp sample of each step.
    pub fn clamp_samples(&mut self, n: usize, rate_hz: f64) -> Vec<f64> {
        let dt_s = 1.0 / rate_hz;
        (0..n)
            .map(|_| {
                self.step(dt_s);
                self.clamp_sample_a()
            })
            .collect()
    }

    /// Gas test, blow-out, inch or retract with the arc off.
    fn idle_activity(&self) -> bool {
        let c = self.command.control;
        c.gas_test() || c.blow_out() || c.wire_inch() || c.wire_retract()
    }

    /// Inch (+), retract (-) or neither, with the arc off (m/min).
    fn inch_speed_m_per_min(&self) -> f64 {
        let c = self.command.control;
        match (c.wire_inch(), c.wire_retract()) {
            (true, false) => self.model.inch_speed_m_per_min,
            (false, true) => -self.model.retract_speed_m_per_min,
            _ => 0.0,
        }
    }

    fn update_wire(&mut self, dt_s: f64) {
        if self.arc != Arc::Off {
            self.wire_speed_m_per_min = self.feed_m_per_min;
            self.inch_position_mm = 0.0;
            return;
        }
        let speed = self.inch_speed_m_per_min();
        self.wire_speed_m_per_min = speed;
        if speed == 0.0 {
            self.inch_position_mm = 0.0;
        } else {
            self.inch_position_mm += speed * 1000.0 / 60.0 * dt_s;
        }
    }

    fn wire_position_mm(&self) -> f64 {
        match &self.arc {
            Arc::Burning(cycle) => self.model.cmt_stroke_mm * cycle.stroke(),
            Arc::Igniting { .. } => 0.0,
            Arc::Off => self.inch_position_mm,
        }
    }

    fn extinguish(&mut self) {
        self.arc = Arc::Off;
        self.filtered_current_a = 0.0;
        self.filtered_voltage_v = 0.0;
        self.step_mean_current_a = 0.0;
    }

    /// Draws the next CMT cycle for the running feed.
    fn draw_cycle(&mut self) -> Cycle {
        let m = &self.model;
        let fractions = m.phase_fractions(self.feed_m_per_min, m.current_scale(self.extension_mm));
        let jitter = m.period_jitter * unit_normal(&mut self.rng);
        let period_s = (1.0 + jitter).max(0.5) / m.droplet_hz(self.feed_m_per_min);
        let mut level = |x: f64| x * (1.0 + m.level_noise * unit_normal(&mut self.rng)).max(0.0);
        let current_a =
            [level(m.boost_current_a), level(m.base_current_a), level(m.short_circuit_current_a)];
        let voltage_v =
            [level(m.boost_voltage_v), level(m.base_voltage_v), level(m.short_circuit_voltage_v)];
        Cycle {
            durations_s: fractions.map(|f| f * period_s),
            current_a,
            voltage_v,
            phase: BOOST,
            elapsed_s: 0.0,
        }
    }
}

/// Zero mean, unit variance, bounded to ±3: the sum of three uniforms on [-1, 1) (each of
/// variance 1/3). Enough for cycle-to-cycle noise without a distributions crate.
fn unit_normal(rng: &mut SmallRng) -> f64 {
    (0..3).map(|_| rng.random_range(-1.0..1.0)).sum()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const DT_S: f64 = 0.001;

    fn block(control: u16, job: u16) -> WriteBlock {
        WriteBlock {
            control: ControlBits(control),
            working_mode: JOB_MODE,
            job,
            ..WriteBlock::default()
        }
    }

    const READY: u16 = ControlBits::ROBOT_READY;
    const START: u16 = ControlBits::WELD_START | ControlBits::ROBOT_READY;
    /// ER4043 (offset 200) at 110 ipm.
    const ER4043_110: u16 = 211;

    fn run(source: &mut WeldSource, secs: f64) {
        for _ in 0..(secs / DT_S).round() as usize {
            source.step(DT_S);
        }
    }

    /// A source burning ER4043 at 110 ipm, 0.2 s after the start.
    fn burning(seed: u64) -> WeldSource {
        let mut s = WeldSource::new(WeldSourceModel::reference_cell(), seed);
        s.write(&block(READY, ER4043_110));
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.2);
        assert_eq!(s.arc_state(), ArcState::Burning);
        s
    }

    #[test]
    fn start_without_robot_ready_is_an_error_and_strikes_no_arc() {
        let mut s = WeldSource::new(WeldSourceModel::reference_cell(), 1);
        s.write(&block(ControlBits::WELD_START, ER4043_110));
        let samples = s.clamp_samples(200, 1000.0);
        assert!(samples.iter().all(|&i| i == 0.0));
        let r = s.read();
        assert_eq!(r.error_code, 56);
        assert!(!r.status.ready() && !r.status.current_flow() && !r.status.arc_stable());
        assert_eq!(r.current_a, 0.0);
        // Robot ready now, weld start held: no new edge, no arc.
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.1);
        assert_eq!(s.arc_state(), ArcState::Off);
        assert_eq!(s.read().error_code, 56);
    }

    #[test]
    fn valid_start_ignites_then_burns_at_the_model_current_and_droplet_rate() {
        let model = WeldSourceModel::reference_cell();
        let mut s = WeldSource::new(model.clone(), 7);
        s.write(&block(READY, ER4043_110));
        assert!(s.read().status.ready());
        s.write(&block(START, ER4043_110));

        // Ignition: 50 ms without current.
        run(&mut s, 0.045);
        assert_eq!(s.arc_state(), ArcState::Igniting);
        let r = s.read();
        assert!(r.status.process_active() && !r.status.arc_stable() && !r.status.current_flow());
        assert_eq!(s.current_a(), 0.0);
        run(&mut s, 0.010);
        let r = s.read();
        assert!(r.status.arc_stable() && r.status.current_flow() && r.status.motion_release());
        run(&mut s, 0.1);
        assert!((s.droplet_hz() - (60.0 + 10.0 * 2.794)).abs() < 1e-9);

        // One second of 1 kHz clamp samples.
        let samples = s.clamp_samples(1000, 1000.0);
        let feed_m_per_min = 110.0 * 0.0254;
        // Documented: 30 A per m/min -> 83.82 A; band ±5 %.
        let expected_mean_a = 30.0 * feed_m_per_min;
        let mean_a = samples.iter().sum::<f64>() / samples.len() as f64;
        assert!(
            (mean_a - expected_mean_a).abs() < 0.05 * expected_mean_a,
            "mean {mean_a:.2} A, expected {expected_mean_a:.2} A"
        );
        // Droplets: boost pulses are the rising crossings of the midpoint between base and
        // boost current. Documented: 60 Hz + 10 Hz per m/min -> 87.94 Hz.
        let expected_hz = 60.0 + 10.0 * feed_m_per_min;
        let threshold_a = (260.0 + 40.0) / 2.0;
        let pulses =
            samples.windows(2).filter(|w| w[0] < threshold_a && w[1] >= threshold_a).count();
        assert!(
            (pulses as f64 - expected_hz).abs() < 0.10 * expected_hz,
            "{pulses} pulses in 1 s, expected {expected_hz:.1}"
        );
        assert!(samples.iter().all(|&i| (0.0..=300.0).contains(&i)));
    }

    #[test]
    fn a_longer_wire_extension_lowers_the_mean_current_the_clamp_sees() {
        // 10 mm more extension: documented -1 % per mm, so 90 % of 83.82 A; 5 mm nearer:
        // 105 %. The clamp's one-second mean, against the same source's at nominal.
        let mean = |extension_mm: f64| {
            let mut s = burning(9);
            s.set_extension_mm(extension_mm);
            run(&mut s, 0.05);
            let samples = s.clamp_samples(2000, 1000.0);
            samples.iter().sum::<f64>() / samples.len() as f64
        };
        let nominal_a = 30.0 * 110.0 * 0.0254;
        for (ext, share) in [(0.0, 1.0), (10.0, 0.9), (-5.0, 1.05)] {
            let m = mean(ext);
            assert!(
                (m / (share * nominal_a) - 1.0).abs() < 0.03,
                "extension {ext} mm: mean {m:.2} A, expected {:.2} A",
                share * nominal_a
            );
        }
        assert!(mean(10.0) < 0.95 * mean(0.0));
    }

    #[test]
    fn the_watchdog_needs_the_master_silent_on_the_clock_too() {
        // A burst of 300 ms of simulated time with no write, while the clock says the master
        // wrote 5 ms ago (a simulation catching up with its clock): the arc burns on.
        let mut s = burning(4).with_watchdog(0.1);
        s.set_master_quiet_on_clock(Some(0.005));
        run(&mut s, 0.3);
        assert_eq!(s.arc_state(), ArcState::Burning);
        // Silent on the clock as well: out, with the fieldbus error.
        s.set_master_quiet_on_clock(Some(0.15));
        s.step(1e-3);
        assert_eq!((s.arc_state(), s.read().error_code), (ArcState::Off, COMMS_LOST_ERROR));
    }

    #[test]
    fn voltage_and_energy_while_arcing() {
        let mut s = burning(3);
        let e0_kj = s.read().energy_kj;
        let (mut v_min, mut v_max) = (f64::MAX, f64::MIN);
        let mut reported_v = Vec::new();
        for i in 0..10_000 {
            s.step(1e-4);
            v_min = v_min.min(s.voltage_v());
            v_max = v_max.max(s.voltage_v());
            if i % 100 == 99 {
                reported_v.push(s.read().voltage_v);
            }
        }
        // Short circuit near 0 V, boost around 20 V.
        assert!(v_min < 2.0 && v_max > 18.0 && v_max < 23.0, "{v_min} .. {v_max}");
        let mean_v = reported_v.iter().sum::<f64>() / reported_v.len() as f64;
        assert!((12.0..=20.0).contains(&mean_v), "mean reported voltage {mean_v}");
        // Energy over 1 s = sum over phases of share x V x I, from the documented constants:
        // boost share (83.82 - 40 x 0.8 - 10 x 0.2) / (260 - 40) = 0.22645.
        let boost = (30.0 * 2.794 - 40.0 * 0.8 - 10.0 * 0.2) / 220.0;
        let power_w = boost * 20.0 * 260.0 + (0.8 - boost) * 15.0 * 40.0 + 0.2 * 1.5 * 10.0;
        let energy_kj = s.read().energy_kj - e0_kj;
        assert!(
            (energy_kj - power_w / 1000.0).abs() < 0.05 * power_w / 1000.0,
            "{energy_kj} kJ in 1 s, expected {}",
            power_w / 1000.0
        );
        let r = s.read();
        assert!((r.wire_speed_m_per_min - 2.794).abs() < 1e-9);
        assert!((0.0..=1.5).contains(&r.wire_position_mm));
        assert!((r.motor_currents_a[0] - 0.3 * 2.794).abs() < 1e-9);
    }

    #[test]
    fn stop_drops_the_current_within_one_step() {
        let mut s = burning(11);
        s.write(&block(READY, ER4043_110));
        assert_eq!(s.current_a(), 0.0);
        assert_eq!(s.read().current_a, 0.0);
        s.step(DT_S);
        assert_eq!(s.clamp_sample_a(), 0.0);
        let r = s.read();
        assert_eq!((r.current_a, r.voltage_v), (0.0, 0.0));
        assert!(r.status.ready() && !r.status.arc_stable() && !r.status.process_active());
        assert_eq!((r.error_code, s.droplet_hz()), (0, 0.0));
        // Energy of the finished weld stays readable.
        assert!(r.energy_kj > 0.0);
    }

    #[test]
    fn bad_job_is_an_error_until_reset() {
        let mut s = WeldSource::new(WeldSourceModel::reference_cell(), 5);
        // 150: below every offset; 260: ER4043 at 600 ipm, beyond its 400 ipm; 1200: > 1000.
        for job in [150, 260, 1200] {
            s.write(&block(READY, job));
            s.write(&block(START, job));
            run(&mut s, 0.1);
            assert_eq!(s.arc_state(), ArcState::Off, "job {job}");
            assert_eq!(s.read().error_code, 14, "job {job}");
            assert_eq!(s.clamp_sample_a(), 0.0);
            s.write(&block(READY | ControlBits::ERROR_RESET, job));
            s.write(&block(READY, job));
            assert_eq!(s.read().error_code, 0);
            assert!(s.read().status.ready());
        }
        // A valid job then starts.
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.1);
        assert_eq!(s.arc_state(), ArcState::Burning);
    }

    #[test]
    fn other_modes_are_refused() {
        let mut s = WeldSource::new(WeldSourceModel::reference_cell(), 5);
        let mut b = block(START, ER4043_110);
        b.working_mode = 0;
        s.write(&b);
        run(&mut s, 0.1);
        assert_eq!(s.read().error_code, 15);
        assert_eq!(s.arc_state(), ArcState::Off);
    }

    #[test]
    fn job_table() {
        let m = WeldSourceModel::reference_cell();
        let (family, feed) = m.job(211).unwrap();
        assert_eq!((family.material.as_str(), feed), ("ER4043", 110.0));
        let (family, feed) = m.job(310).unwrap();
        assert_eq!((family.material.as_str(), feed), ("ER70S-6", 100.0));
        let (family, feed) = m.job(413).unwrap();
        assert_eq!((family.material.as_str(), feed), ("ER316L", 130.0));
        assert!(m.job(200).is_none() && m.job(204).is_none() && m.job(241).is_none());
        assert!(m.job(205).is_some() && m.job(240).is_some());
        assert!(m.job(0).is_none() && m.job(1000).is_none());
    }

    #[test]
    fn arcset_changes_the_feed_and_the_current() {
        let mut s = burning(9);
        // ER4043 at 200 ipm: 5.08 m/min -> 152.4 A.
        s.write(&block(START, 220));
        run(&mut s, 0.05);
        let samples = s.clamp_samples(1000, 1000.0);
        let mean_a = samples.iter().sum::<f64>() / 1000.0;
        assert!((mean_a - 152.4).abs() < 0.05 * 152.4, "{mean_a}");
        assert!((s.read().wire_speed_m_per_min - 5.08).abs() < 1e-9);
        // To a job that does not exist: arc off, error.
        s.write(&block(START, 299));
        assert_eq!(s.arc_state(), ArcState::Off);
        assert_eq!(s.read().error_code, 14);
    }

    #[test]
    fn robot_ready_lost_while_welding_stops_with_an_error() {
        let mut s = burning(2);
        s.write(&block(ControlBits::WELD_START, ER4043_110));
        assert_eq!(s.arc_state(), ArcState::Off);
        assert_eq!(s.read().error_code, 56);
    }

    #[test]
    fn a_wire_stuck_at_the_weld_stop_latches_with_the_arc_out() {
        let mut s = burning(5);
        s.stick_wire_at_stop();
        run(&mut s, 0.1);
        assert!(!s.wire_stuck(), "armed, not yet stuck");
        assert_eq!(s.arc_state(), ArcState::Burning);
        s.write(&block(READY, ER4043_110));
        let r = s.read();
        assert_eq!(s.arc_state(), ArcState::Off);
        assert!(r.status.wire_stuck() && !r.status.ready(), "{r:?}");
        assert_eq!(r.error_code, 54);
        // A new weld start strikes nothing until the reset; the next stop does not stick again.
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.1);
        assert_eq!(s.arc_state(), ArcState::Off);
        s.write(&block(READY | ControlBits::ERROR_RESET, ER4043_110));
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.1);
        assert_eq!(s.arc_state(), ArcState::Burning);
        s.write(&block(READY, ER4043_110));
        assert!(!s.wire_stuck() && s.read().error_code == 0);
    }

    #[test]
    fn wire_stick_sets_the_bit_and_the_error_until_reset() {
        let mut s = burning(4);
        s.inject_wire_stick();
        s.step(DT_S);
        let r = s.read();
        assert!(r.status.wire_stuck() && !r.status.ready() && !r.status.current_flow());
        assert_eq!((r.error_code, r.current_a, s.clamp_sample_a()), (54, 0.0, 0.0));
        // Restarting needs a reset and a new edge.
        s.write(&block(READY, ER4043_110));
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.1);
        assert_eq!(s.arc_state(), ArcState::Off);
        s.write(&block(READY | ControlBits::ERROR_RESET, ER4043_110));
        assert!(!s.read().status.wire_stuck() && s.read().status.ready());
        s.write(&block(START, ER4043_110));
        run(&mut s, 0.1);
        assert_eq!(s.arc_state(), ArcState::Burning);
    }

    #[test]
    fn gas_test_and_wire_inch() {
        let mut s = WeldSource::new(WeldSourceModel::reference_cell(), 8);
        s.write(&block(READY | ControlBits::GAS_TEST, 0));
        s.step(DT_S);
        let r = s.read();
        assert!(r.status.process_active() && !r.status.current_flow());
        assert_eq!(r.wire_speed_m_per_min, 0.0);

        s.write(&block(READY | ControlBits::WIRE_INCH, 0));
        run(&mut s, 0.6);
        let r = s.read();
        assert!(r.status.process_active());
        assert_eq!(r.wire_speed_m_per_min, 5.0);
        // 5 m/min for 0.6 s = 50 mm.
        assert!((r.wire_position_mm - 50.0).abs() < 1e-6, "{}", r.wire_position_mm);
        assert_eq!(s.clamp_sample_a(), 0.0);

        s.write(&block(READY | ControlBits::WIRE_RETRACT, 0));
        s.step(DT_S);
        assert_eq!(s.read().wire_speed_m_per_min, -5.0);
        s.write(&block(READY | ControlBits::WIRE_INCH | ControlBits::WIRE_RETRACT, 0));
        s.step(DT_S);
        assert_eq!(s.read().wire_speed_m_per_min, 0.0);

        s.write(&block(READY, 0));
        s.step(DT_S);
        let r = s.read();
        assert!(!r.status.process_active());
        assert_eq!((r.wire_speed_m_per_min, r.wire_position_mm), (0.0, 0.0));
    }

    /// The same calls on two sources.
    fn session(seed: u64) -> (Vec<f64>, Vec<[u16; 30]>) {
        let mut s = WeldSource::new(WeldSourceModel::reference_cell(), seed);
        s.write(&block(START, ER4043_110));
        let mut reads = Vec::new();
        let mut samples = Vec::new();
        for i in 0..500 {
            samples.extend(s.clamp_samples(10, 1000.0));
            reads.push(s.read().to_registers());
            if i == 300 {
                s.write(&block(READY, ER4043_110));
            }
        }
        (samples, reads)
    }

    #[test]
    fn deterministic_for_a_seed() {
        let a = session(1234);
        assert_eq!(a, session(1234));
        assert_ne!(a.0, session(1235).0);
    }

    #[test]
    fn step_size_does_not_change_the_charge() {
        // Exact integration across phases: one 10 ms step carries the same charge as ten
        // 1 ms steps.
        let mut a = burning(21);
        let mut b = a.clone();
        a.step(0.010);
        let coarse = a.clamp_sample_a() * 0.010;
        let fine: f64 = b.clamp_samples(10, 1000.0).iter().map(|i| i * 0.001).sum();
        assert!((coarse - fine).abs() < 1e-9, "{coarse} vs {fine}");
        assert_eq!(a.current_a(), b.current_a());
    }
}
