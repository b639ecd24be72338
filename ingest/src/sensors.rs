//! Sensor sources behind one trait: the recorder asks each source for the rows that are due
//! (a virtual sensor samples the cell's state at its own rate; a real device driver returns
//! what has arrived from its device) and records them with the same watch, batching and
//! fault handling whatever the source is. Adding a real device is implementing
//! [`SensorSource`] for its driver.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use waam_pipeline::kin::{CellKinematics, Iso};
use waam_pipeline::vec3::Vec3;
use waam_schemas::config::CellConfig;
use waam_schemas::rows::{
    AudioChunk, CurrentSample, IrFrame, LaserProfile, MocapBody, MocapFrame, Row, ScanFrame,
};

use crate::sim::controller::Axes;
use crate::sim::deposition::{Bead, Deposition};
use crate::sim::ir::{IrCamera, IrScene, ScenePose};
use crate::sim::ir_thread::IrRenderThread;
use crate::sim::laser::{Laser, LaserModel};

/// The cell at one instant of the simulation: what virtual sensors observe.
#[derive(Debug, Clone, Copy)]
pub struct CellView<'a> {
    /// Simulation time (ns from the start) and the log time of the start.
    pub sim_ns: f64,
    pub t0_ns: i64,
    pub axes: &'a Axes,
    pub world_from_part: Iso,
    pub world_from_tip: Iso,
    /// The wire tip in the part frame, and its travel direction while welding.
    pub tip_part: Vec3,
    pub travel: Option<Vec3>,
    /// The arc burns (the source reports it stable).
    pub burning: bool,
    /// The arc current (A) and the CMT droplet rate (Hz) at the source.
    pub current_a: f64,
    pub droplet_hz: f64,
    pub world: &'a Deposition,
    pub layer: u32,
    pub stickout_mm: f64,
    /// How far below the wire's planned tip the pool lies (the bead came out lower than
    /// planned; negative: higher): the arc burns from the wire down to the pool.
    pub pool_below_tip_mm: f64,
}

/// A source of one topic's rows.
pub trait SensorSource {
    type Row: Row;
    fn topic(&self) -> &'static str;
    /// Nominal rows per second (the recorder's watch reports a source silent for three
    /// periods, at least 50 ms).
    fn rate_hz(&self) -> f64;
    /// The rows due by `view.sim_ns`, oldest first. `deliver(t_ns)` says whether a sample at
    /// simulation time `t_ns` reaches the recorder (fault injection: a stalled sensor).
    fn poll(
        &mut self,
        view: &CellView<'_>,
        deliver: &dyn Fn(f64) -> bool,
        out: &mut Vec<Self::Row>,
    );
}

/// Rows whose time can be moved: onto the host clock by the recorder, off it by a virtual
/// sensor whose clock is set wrong.
pub(crate) trait Stamped {
    fn set_t_ns(&mut self, t: i64);
}

macro_rules! stamped {
    ($($t:ty),*) => {$(impl Stamped for $t { fn set_t_ns(&mut self, t: i64) { self.t_ns = t; } })*};
}
stamped!(CurrentSample, AudioChunk, IrFrame, MocapFrame, LaserProfile, ScanFrame);

/// A sample clock on the simulation time line (ns from the start).
#[derive(Debug, Clone)]
pub(crate) struct Clock {
    period_ns: f64,
    next: f64,
    pub(crate) count: u64,
}

impl Clock {
    pub(crate) fn new(rate_hz: f64) -> Self {
        Clock { period_ns: 1e9 / rate_hz, next: 0.0, count: 0 }
    }

    /// The next sample time due up to `t_ns`, if any.
    pub(crate) fn due(&mut self, t_ns: f64) -> Option<f64> {
        if self.next <= t_ns {
            let t = self.next;
            self.count += 1;
            self.next = self.count as f64 * self.period_ns;
            Some(t)
        } else {
            None
        }
    }
}

/// The current clamp (1 kHz): the arc current with the clamp's noise.
#[derive(Debug)]
pub struct VirtualClamp {
    clock: Clock,
    rate_hz: f64,
    rng: SmallRng,
}

impl VirtualClamp {
    pub fn new(cell: &CellConfig, seed: u64) -> Self {
        let rate_hz = cell.devices.current_clamp.rate_hz as f64;
        VirtualClamp { clock: Clock::new(rate_hz), rate_hz, rng: SmallRng::seed_from_u64(seed) }
    }
}

impl SensorSource for VirtualClamp {
    type Row = CurrentSample;
    fn topic(&self) -> &'static str {
        "/current/samples"
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
    fn poll(
        &mut self,
        view: &CellView<'_>,
        deliver: &dyn Fn(f64) -> bool,
        out: &mut Vec<CurrentSample>,
    ) {
        while let Some(t) = self.clock.due(view.sim_ns) {
            if !deliver(t) {
                continue;
            }
            let i_a = view.current_a + self.rng.random_range(-0.5..0.5);
            out.push(CurrentSample { t_ns: view.t0_ns + t as i64, current_a: i_a as f32 });
        }
    }
}

/// The microphone (44.1 kHz, in 10 ms chunks): the arc's sound follows the current's changes
/// and the CMT droplet rate, over room noise.
#[derive(Debug)]
pub struct VirtualMicrophone {
    clock: Clock,
    sample_rate_hz: f64,
    first_sample: u64,
    last_current_a: f64,
    rng: SmallRng,
}

impl VirtualMicrophone {
    /// Chunks per second.
    pub const CHUNK_HZ: f64 = 100.0;

    pub fn new(cell: &CellConfig, seed: u64) -> Self {
        VirtualMicrophone {
            clock: Clock::new(Self::CHUNK_HZ),
            sample_rate_hz: cell.devices.microphone.rate_hz as f64,
            first_sample: 0,
            last_current_a: 0.0,
            rng: SmallRng::seed_from_u64(seed),
        }
    }
}

impl SensorSource for VirtualMicrophone {
    type Row = AudioChunk;
    fn topic(&self) -> &'static str {
        "/audio/chunk"
    }
    fn rate_hz(&self) -> f64 {
        Self::CHUNK_HZ
    }
    fn poll(
        &mut self,
        view: &CellView<'_>,
        deliver: &dyn Fn(f64) -> bool,
        out: &mut Vec<AudioChunk>,
    ) {
        while let Some(t) = self.clock.due(view.sim_ns) {
            let n = (self.sample_rate_hz / Self::CHUNK_HZ).round() as usize;
            let i_now = view.current_a;
            let first = self.first_sample;
            self.first_sample += n as u64;
            let di = (i_now - self.last_current_a) / n as f64;
            self.last_current_a = i_now;
            if !deliver(t) {
                continue;
            }
            let mut samples = Vec::with_capacity(n);
            for k in 0..n {
                let u = k as f64 / n as f64;
                let tone = if view.burning {
                    (std::f64::consts::TAU * view.droplet_hz * (first + k as u64) as f64
                        / self.sample_rate_hz)
                        .sin()
                        * 0.2
                } else {
                    0.0
                };
                samples.push(
                    (tone + di * 0.01 * (1.0 - u) + self.rng.random_range(-0.01..0.01)) as f32,
                );
            }
            out.push(AudioChunk {
                t_ns: view.t0_ns + t as i64,
                first_sample: first,
                sample_rate_hz: self.sample_rate_hz,
                samples,
            });
        }
    }
}

/// Motion capture (240 Hz): the three tool bodies from forward kinematics, with noise.
#[derive(Debug)]
pub struct VirtualMocap {
    clock: Clock,
    rate_hz: f64,
    kin: CellKinematics,
    /// The torch body: the contact tip on the flange (the TCP without the stick-out).
    flange_from_contact: Iso,
    rng: SmallRng,
}

impl VirtualMocap {
    pub fn new(cell: &CellConfig, kin: CellKinematics, seed: u64) -> Self {
        let flange_from_contact = cell.tools.get("torch").map_or(Iso::identity(), |t| {
            waam_pipeline::kin::chain::transform_iso(&t.flange_from_tcp)
        });
        let rate_hz = cell.devices.mocap.rate_hz;
        VirtualMocap {
            clock: Clock::new(rate_hz),
            rate_hz,
            kin,
            flange_from_contact,
            rng: SmallRng::seed_from_u64(seed),
        }
    }
}

impl SensorSource for VirtualMocap {
    type Row = MocapFrame;
    fn topic(&self) -> &'static str {
        "/mocap/markers"
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
    fn poll(
        &mut self,
        view: &CellView<'_>,
        deliver: &dyn Fn(f64) -> bool,
        out: &mut Vec<MocapFrame>,
    ) {
        let a = view.axes;
        while let Some(t) = self.clock.due(view.sim_ns) {
            if !deliver(t) {
                continue;
            }
            let rng = &mut self.rng;
            let mut noise = || {
                Vec3::new(
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-0.2..0.2),
                )
            };
            let body = |name: &str, p: Vec3| MocapBody {
                name: name.into(),
                translation_mm: p.as_slice().to_vec(),
                rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
                markers_mm: p.as_slice().to_vec(),
                residual_mm: 0.2,
            };
            let kin = &self.kin;
            let contact = kin.welder.chain.world_from_base
                * kin.welder.chain.fk(&a.welder)
                * self.flange_from_contact;
            let cam = kin
                .monitor
                .as_ref()
                .map(|m| m.world_from_tcp(&a.monitor).translation.vector)
                .unwrap_or_default();
            let plate = kin.positioner.world_from_plate(&a.positioner).translation.vector;
            out.push(MocapFrame {
                t_ns: view.t0_ns + t as i64,
                frame: self.clock.count,
                bodies: vec![
                    body("r1_tool", contact.translation.vector + noise()),
                    body("r2_tool", cam + noise()),
                    body("s1_tool", plate + noise()),
                ],
            });
        }
    }
}

/// The IR camera on the monitoring robot (30 FPS, 16-bit counts) rendering the scene.
#[derive(Debug)]
pub struct VirtualIrCamera {
    clock: Clock,
    rate_hz: f64,
    renderer: Renderer,
    kin: CellKinematics,
    size: (u16, u16),
}

/// A frame's time (ns on the cell's clock), sequence number and camera pose, which travel
/// with it through the renderer.
type FrameTag = (i64, u32, Iso);

/// The renderer on its own thread, or in the cell's where no thread could be started.
#[derive(Debug)]
enum Renderer {
    Thread(IrRenderThread<FrameTag>),
    Here(Box<IrCamera>),
}

impl VirtualIrCamera {
    pub fn new(cell: &CellConfig, kin: CellKinematics, seed: u64) -> Self {
        let c = &cell.devices.ir_camera;
        let renderer = match IrRenderThread::start(IrCamera::new(c, seed)) {
            Ok(t) => Renderer::Thread(t),
            Err(_) => Renderer::Here(Box::new(IrCamera::new(c, seed))),
        };
        VirtualIrCamera {
            clock: Clock::new(c.rate_hz),
            rate_hz: c.rate_hz,
            renderer,
            kin,
            size: (c.width_px as u16, c.height_px as u16),
        }
    }

    /// The frames still being rendered (at the cell's end).
    pub fn finish(&mut self, out: &mut Vec<IrFrame>) {
        let mut done = Vec::new();
        if let Renderer::Thread(t) = &mut self.renderer {
            t.finish(&mut done);
        }
        out.extend(done.into_iter().map(|(tag, counts)| self.frame(tag, counts)));
    }

    fn frame(&self, (t_ns, seq, world_from_camera): FrameTag, counts: Vec<u16>) -> IrFrame {
        let ct = world_from_camera.translation.vector;
        let cq = world_from_camera.rotation.quaternion();
        IrFrame {
            t_ns,
            seq,
            width: self.size.0,
            height: self.size.1,
            format: "counts_u16".into(),
            counts,
            world_from_camera_translation_mm: vec![ct.x, ct.y, ct.z],
            world_from_camera_rotation_wxyz: vec![cq.w, cq.i, cq.j, cq.k],
        }
    }
}

impl SensorSource for VirtualIrCamera {
    type Row = IrFrame;
    fn topic(&self) -> &'static str {
        "/ir/frame"
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
    /// Frames are due at the camera's rate and stamped then; rendered on the renderer's
    /// thread, they come out a frame or two later, in order.
    fn poll(&mut self, view: &CellView<'_>, deliver: &dyn Fn(f64) -> bool, out: &mut Vec<IrFrame>) {
        let mut done = Vec::new();
        while let Some(t) = self.clock.due(view.sim_ns) {
            if !deliver(t) {
                continue;
            }
            let world_from_camera = self
                .kin
                .monitor
                .as_ref()
                .map_or(Iso::identity(), |m| m.world_from_tcp(&view.axes.monitor));
            let wire_axis = -(view.world_from_tip.rotation * Vec3::z());
            let drop = if view.burning { view.pool_below_tip_mm } else { 0.0 };
            let pose = ScenePose {
                world_from_camera,
                world_from_part: view.world_from_part,
                tip: view.world_from_tip.translation.vector - wire_axis * drop,
                wire_axis,
                stickout_mm: view.stickout_mm + drop,
                arc_on: view.burning,
                t_s: view.sim_ns * 1e-9,
                excess_temperature_k: view.world.excess_temperature_k,
            };
            let tag = (view.t0_ns + t as i64, self.clock.count as u32, world_from_camera);
            match &mut self.renderer {
                Renderer::Thread(r) => r.submit(pose, &view.world.beads, tag, &mut done),
                Renderer::Here(camera) => {
                    let counts = camera.render(&IrScene { pose, beads: &view.world.beads });
                    done.push((tag, counts));
                }
            }
        }
        if let Renderer::Thread(r) = &mut self.renderer {
            r.take_done(&mut done);
        }
        out.extend(done.into_iter().map(|(tag, counts)| self.frame(tag, counts)));
    }
}

/// The laser line profiler (140 Hz) across the bead a little behind the torch.
#[derive(Debug)]
pub struct VirtualLaser {
    clock: Clock,
    rate_hz: f64,
    laser: Laser,
    behind_mm: f64,
    plate_z_mm: f64,
    near: Vec<Bead>,
}

impl VirtualLaser {
    pub fn new(cell: &CellConfig, plate_z_mm: f64, seed: u64) -> Self {
        let c = &cell.devices.laser;
        let model = LaserModel { points: c.points_per_profile as usize, ..LaserModel::default() };
        VirtualLaser {
            clock: Clock::new(c.rate_hz),
            rate_hz: c.rate_hz,
            behind_mm: model.behind_mm,
            laser: Laser::new(model, seed),
            plate_z_mm,
            near: Vec::new(),
        }
    }
}

impl SensorSource for VirtualLaser {
    type Row = LaserProfile;
    fn topic(&self) -> &'static str {
        "/laser/profile"
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
    fn poll(
        &mut self,
        view: &CellView<'_>,
        deliver: &dyn Fn(f64) -> bool,
        out: &mut Vec<LaserProfile>,
    ) {
        while let Some(t) = self.clock.due(view.sim_ns) {
            if !deliver(t) {
                continue;
            }
            let layer = view.layer;
            // The line lies across the bead `behind_mm` back along the deposited path.
            let up = view.world_from_part.inverse().rotation * Vec3::z();
            let (at, travel) = behind_on_path(view.world.layer_beads(layer), self.behind_mm)
                .unwrap_or((view.tip_part, view.travel.unwrap_or_else(Vec3::x)));
            let across = travel.cross(&up).try_normalize(1e-9).unwrap_or_else(Vec3::y);
            // Only the beads the line can reach (a 40 mm line: within 30 mm of its centre).
            let reach = |b: &&Bead| (b.start - at).norm() < 30.0 || (b.end - at).norm() < 30.0;
            self.near.clear();
            self.near.extend(view.world.layer_beads(layer).iter().filter(reach).cloned());
            if let Some(prev) = layer.checked_sub(1) {
                self.near.extend(view.world.layer_beads(prev).iter().filter(reach).cloned());
            }
            let (x_mm, z_mm, intensity) =
                self.laser.profile(&self.near, &at, &across, self.plate_z_mm);
            out.push(LaserProfile {
                t_ns: view.t0_ns + t as i64,
                seq: self.clock.count as u32,
                x_mm,
                z_mm,
                intensity,
            });
        }
    }
}

/// The point `behind_mm` back along the beads' path from its end, and the travel there.
fn behind_on_path(beads: &[Bead], behind_mm: f64) -> Option<(Vec3, Vec3)> {
    let mut left = behind_mm;
    for b in beads.iter().rev() {
        let v = b.end - b.start;
        let l = v.norm();
        if l >= left && l > 0.0 {
            return Some((b.end - v * (left / l), v / l));
        }
        left -= l;
    }
    None
}
