//! The synthetic workload of the reference cell (REFERENCE.md §1): every sensor stream at its
//! real rate and size, deterministic from a seed. `waam bench log`, the crash test and the
//! demo write it; tests regenerate any message from (seed, stream, index) to compare what a
//! log holds with what was sent.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::Result;
use crate::log::{LogWriter, Publish, Publisher};
use crate::rows::{
    AudioChunk, CurrentSample, IrFrame, JointState, LaserProfile, MocapBody, MocapFrame, WeldState,
};

/// The streams of the workload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stream {
    Joints,
    Weld,
    Ir,
    Audio,
    Current,
    Mocap,
    Laser,
}

impl Stream {
    pub const ALL: [Stream; 7] = [
        Stream::Joints,
        Stream::Weld,
        Stream::Ir,
        Stream::Audio,
        Stream::Current,
        Stream::Mocap,
        Stream::Laser,
    ];

    /// (rows per second, rows per message) of the reference cell.
    pub fn rate(self) -> (f64, usize) {
        match self {
            Stream::Joints => (250.0, 25),
            Stream::Weld => (100.0, 10),
            Stream::Ir => (30.0, 1),
            Stream::Audio => (100.0, 1), // 100 chunks/s of 441 samples = 44.1 kHz
            Stream::Current => (1000.0, 100),
            Stream::Mocap => (240.0, 24),
            Stream::Laser => (140.0, 1),
        }
    }

    /// Time between messages (ns).
    pub fn message_period_ns(self) -> i64 {
        let (rate, rows) = self.rate();
        (rows as f64 / rate * 1e9).round() as i64
    }

    /// Time between rows (ns).
    pub fn row_period_ns(self) -> f64 {
        1e9 / self.rate().0
    }
}

/// Audio samples per chunk (10 ms at 44.1 kHz).
pub const AUDIO_SAMPLES_PER_CHUNK: usize = 441;
/// IR frame size.
pub const IR_WIDTH: u16 = 320;
pub const IR_HEIGHT: u16 = 240;
/// Laser points per profile (*assumed*, REFERENCE.md §1).
pub const LASER_POINTS: usize = 1024;

/// One message of the workload.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Joints(Vec<JointState>),
    Weld(Vec<WeldState>),
    Ir(IrFrame),
    Audio(AudioChunk),
    Current(Vec<CurrentSample>),
    Mocap(Vec<MocapFrame>),
    Laser(LaserProfile),
}

/// Deterministic generator of the workload starting at `t0_ns`.
#[derive(Debug, Clone)]
pub struct Workload {
    pub seed: u64,
    pub t0_ns: i64,
    next_index: [u64; 7],
}

impl Workload {
    pub fn new(seed: u64, t0_ns: i64) -> Self {
        Workload { seed, t0_ns, next_index: [0; 7] }
    }

    /// Time of message `index` of `stream`.
    pub fn message_time(&self, stream: Stream, index: u64) -> i64 {
        let (rate, rows) = stream.rate();
        self.t0_ns + (index as f64 * rows as f64 * 1e9 / rate).round() as i64
    }

    /// The next message in time order: (stream, index, time).
    pub fn next_slot(&mut self) -> (Stream, u64, i64) {
        let (i, stream) = Stream::ALL
            .iter()
            .enumerate()
            .min_by_key(|(i, s)| (self.message_time(**s, self.next_index[*i]), *i))
            .map(|(i, s)| (i, *s))
            .expect("seven streams");
        let index = self.next_index[i];
        self.next_index[i] += 1;
        (stream, index, self.message_time(stream, index))
    }

    /// Message `index` of `stream`, always the same for the same seed.
    pub fn message(&self, stream: Stream, index: u64) -> Message {
        let mut rng = SmallRng::seed_from_u64(
            self.seed
                ^ (stream as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03),
        );
        let t = self.message_time(stream, index);
        let (_, rows) = stream.rate();
        let row_t = |k: usize| t + (k as f64 * stream.row_period_ns()).round() as i64;
        let row0 = index * rows as u64;
        match stream {
            Stream::Joints => Message::Joints(
                (0..rows)
                    .map(|k| {
                        let s = (row0 + k as u64) as f64 * 0.004;
                        JointState {
                            t_ns: row_t(k),
                            seq: (row0 + k as u64) as u32,
                            controller_clock_ms: (s * 1000.0) as i64,
                            r1_rad: (0..6).map(|j| 0.3 * (s * 0.5 + j as f64).sin()).collect(),
                            r2_rad: (0..6).map(|j| 0.2 * (s * 0.3 + j as f64).cos()).collect(),
                            s1_rad: vec![-0.5, (s * 0.2) % std::f64::consts::TAU],
                            status_flags: 0x808,
                            job_line: (s as i32) % 2000,
                            job_step: (s as i32) % 2000,
                        }
                    })
                    .collect(),
            ),
            Stream::Weld => Message::Weld(
                (0..rows)
                    .map(|k| WeldState {
                        t_ns: row_t(k),
                        status_bits: 0b1111,
                        error_code: 0,
                        warning_code: 0,
                        voltage_v: 14.0 + rng.random_range(-1.0..1.0),
                        current_a: 120.0 + rng.random_range(-15.0..15.0),
                        wire_speed_m_per_min: 2.79,
                        motor_current_a: 1.2 + rng.random_range(-0.1..0.1),
                        energy_kj: (row0 + k as u64) as f32 * 0.017,
                        wire_position_mm: (row0 + k as u64) as f32 * 0.47,
                    })
                    .collect(),
            ),
            Stream::Ir => Message::Ir(ir_frame(&mut rng, t, index)),
            Stream::Audio => Message::Audio(AudioChunk {
                t_ns: t,
                first_sample: index * AUDIO_SAMPLES_PER_CHUNK as u64,
                sample_rate_hz: 44100.0,
                samples: (0..AUDIO_SAMPLES_PER_CHUNK)
                    .map(|k| {
                        let n = (index * AUDIO_SAMPLES_PER_CHUNK as u64 + k as u64) as f64;
                        // CMT droplet frequency (~70 Hz) with harmonics, plus noise.
                        let s = 0.3 * (n * std::f64::consts::TAU * 70.0 / 44100.0).sin()
                            + 0.1 * (n * std::f64::consts::TAU * 210.0 / 44100.0).sin();
                        (s + rng.random_range(-0.05..0.05)) as f32
                    })
                    .collect(),
            }),
            Stream::Current => Message::Current(
                (0..rows)
                    .map(|k| CurrentSample {
                        t_ns: row_t(k),
                        current_a: 120.0 + rng.random_range(-40.0..40.0),
                    })
                    .collect(),
            ),
            Stream::Mocap => Message::Mocap(
                (0..rows)
                    .map(|k| MocapFrame {
                        t_ns: row_t(k),
                        frame: row0 + k as u64,
                        bodies: ["r1_base", "r1_tool", "r2_tool"]
                            .iter()
                            .map(|name| MocapBody {
                                name: (*name).to_string(),
                                translation_mm: (0..3)
                                    .map(|_| rng.random_range(-1000.0..1000.0))
                                    .collect(),
                                rotation_wxyz: vec![1.0, 0.0, 0.0, 0.0],
                                markers_mm: (0..12)
                                    .map(|_| rng.random_range(-1000.0..1000.0))
                                    .collect(),
                                residual_mm: rng.random_range(0.0..0.3),
                            })
                            .collect(),
                    })
                    .collect(),
            ),
            Stream::Laser => Message::Laser(LaserProfile {
                t_ns: t,
                seq: index as u32,
                x_mm: (0..LASER_POINTS)
                    .map(|k| -20.0 + 40.0 * k as f32 / LASER_POINTS as f32)
                    .collect(),
                z_mm: (0..LASER_POINTS)
                    .map(|k| {
                        let x = -20.0 + 40.0 * k as f32 / LASER_POINTS as f32;
                        (100.0 + 1.5 * (-(x * x) / 8.0).exp()) + rng.random_range(-0.02..0.02)
                    })
                    .collect(),
                intensity: (0..LASER_POINTS).map(|_| rng.random_range(800..1200)).collect(),
            }),
        }
    }
}

/// A 320x240 frame: background counts with sensor noise and a hot bead blob that moves.
fn ir_frame(rng: &mut SmallRng, t_ns: i64, index: u64) -> IrFrame {
    let (w, h) = (IR_WIDTH as usize, IR_HEIGHT as usize);
    let cx = 60.0 + (index % 200) as f32;
    let cy = 140.0;
    let mut counts = Vec::with_capacity(w * h);
    let mut state: u64 = rng.random();
    for y in 0..h {
        for x in 0..w {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let noise = (state & 63) as f32 - 32.0;
            let (dx, dy) = (x as f32 - cx, y as f32 - cy);
            let hot = 12000.0 * (-(dx * dx + dy * dy) / 200.0).exp();
            counts.push((7000.0 + noise + hot) as u16);
        }
    }
    IrFrame {
        t_ns,
        seq: index as u32,
        width: IR_WIDTH,
        height: IR_HEIGHT,
        format: "counts_u16".into(),
        counts,
        world_from_camera_translation_mm: vec![2200.0, -300.0, 600.0],
        world_from_camera_rotation_wxyz: vec![0.0, 0.0, 0.9914, 0.1305],
    }
}

/// A publisher per workload topic.
#[derive(Debug, Clone)]
pub struct Publishers {
    pub joints: Publisher<JointState>,
    pub weld: Publisher<WeldState>,
    pub ir: Publisher<IrFrame>,
    pub audio: Publisher<AudioChunk>,
    pub current: Publisher<CurrentSample>,
    pub mocap: Publisher<MocapFrame>,
    pub laser: Publisher<LaserProfile>,
}

impl Publishers {
    pub fn register(log: &LogWriter) -> Result<Self> {
        Ok(Publishers {
            joints: log.publisher()?,
            weld: log.publisher()?,
            ir: log.publisher()?,
            audio: log.publisher()?,
            current: log.publisher()?,
            mocap: log.publisher()?,
            laser: log.publisher()?,
        })
    }

    /// The publisher of a stream.
    pub fn raw(&self, stream: Stream) -> &crate::log::RawPublisher {
        match stream {
            Stream::Joints => self.joints.raw(),
            Stream::Weld => self.weld.raw(),
            Stream::Ir => self.ir.raw(),
            Stream::Audio => self.audio.raw(),
            Stream::Current => self.current.raw(),
            Stream::Mocap => self.mocap.raw(),
            Stream::Laser => self.laser.raw(),
        }
    }

    /// Encodes and queues one message with the given log time.
    pub fn publish(&self, m: &Message, log_time_ns: i64) -> Result<Publish> {
        match m {
            Message::Joints(r) => self.joints.publish(r, log_time_ns),
            Message::Weld(r) => self.weld.publish(r, log_time_ns),
            Message::Ir(r) => self.ir.publish(std::slice::from_ref(r), log_time_ns),
            Message::Audio(r) => self.audio.publish(std::slice::from_ref(r), log_time_ns),
            Message::Current(r) => self.current.publish(r, log_time_ns),
            Message::Mocap(r) => self.mocap.publish(r, log_time_ns),
            Message::Laser(r) => self.laser.publish(std::slice::from_ref(r), log_time_ns),
        }
    }
}

/// Encodes a message as its topic's Arrow IPC payload.
pub fn encode(m: &Message) -> Result<crate::log::ipc::Payload> {
    use crate::rows::Row;
    let batch = match m {
        Message::Joints(r) => JointState::to_batch(r)?,
        Message::Weld(r) => WeldState::to_batch(r)?,
        Message::Ir(r) => IrFrame::to_batch(std::slice::from_ref(r))?,
        Message::Audio(r) => AudioChunk::to_batch(std::slice::from_ref(r))?,
        Message::Current(r) => CurrentSample::to_batch(r)?,
        Message::Mocap(r) => MocapFrame::to_batch(r)?,
        Message::Laser(r) => LaserProfile::to_batch(std::slice::from_ref(r))?,
    };
    Ok(crate::log::ipc::encode_batch_parts(&batch)?)
}

/// Rows a message holds.
pub fn rows_of(m: &Message) -> usize {
    match m {
        Message::Joints(r) => r.len(),
        Message::Weld(r) => r.len(),
        Message::Current(r) => r.len(),
        Message::Mocap(r) => r.len(),
        Message::Ir(_) | Message::Audio(_) | Message::Laser(_) => 1,
    }
}

/// The timestamp a message is logged with: its last row's time (when a batch is complete).
pub fn log_time_of(stream: Stream, t_ns: i64) -> i64 {
    let (_, rows) = stream.rate();
    t_ns + ((rows - 1) as f64 * stream.row_period_ns()).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_second_has_the_reference_rates() {
        let mut w = Workload::new(7, 0);
        let mut rows = std::collections::BTreeMap::new();
        loop {
            let (stream, index, t) = w.next_slot();
            if t >= 1_000_000_000 {
                break;
            }
            let m = w.message(stream, index);
            *rows.entry(stream).or_insert(0usize) += match &m {
                Message::Audio(a) => a.samples.len(),
                other => rows_of(other),
            };
        }
        assert_eq!(rows[&Stream::Joints], 250);
        assert_eq!(rows[&Stream::Weld], 100);
        assert_eq!(rows[&Stream::Ir], 30);
        assert_eq!(rows[&Stream::Audio], 44100);
        assert_eq!(rows[&Stream::Current], 1000);
        assert_eq!(rows[&Stream::Mocap], 240);
        assert_eq!(rows[&Stream::Laser], 140);
    }

    #[test]
    fn messages_are_deterministic() {
        let w = Workload::new(42, 5);
        assert_eq!(w.message(Stream::Ir, 3), w.message(Stream::Ir, 3));
        assert_ne!(w.message(Stream::Weld, 3), w.message(Stream::Weld, 4));
    }
}
