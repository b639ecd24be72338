//! Reading one high-rate topic out of a session log: the clamp current (1 kHz, 100 rows a
//! message) next to the weld source (100 Hz) and the joints (250 Hz), 120 s of each, with the
//! default chunking (topics of 100 Hz and more chunk alone) against every topic sharing its
//! compression class's chunks (the layout before), in the same run.
//!
//! `cargo bench -p waam-schemas --bench read`; prints the chunk counts and file sizes first.
#![allow(clippy::unwrap_used)] // bench setup

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use waam_schemas::log::{LogReader, LogWriter, TimeRange, WriterOptions};
use waam_schemas::rows::{CurrentSample, JointState, Row, WeldState};

const SECONDS: i64 = 120;

fn main() {
    for (name, p) in [("own chunks", &logs().own), ("shared chunks", &logs().shared)] {
        let r = LogReader::open(p).unwrap();
        let bytes = std::fs::metadata(p).unwrap().len();
        println!("{name}: {} chunks, {:.2} MB", r.chunk_indexes.len(), bytes as f64 / 1e6);
    }
    divan::main();
}

fn write(path: &Path, own_chunks_min_hz: f64) {
    let log =
        LogWriter::create(path, WriterOptions { own_chunks_min_hz, ..Default::default() }).unwrap();
    let (clamp, weld, joints) = (
        log.publisher::<CurrentSample>().unwrap(),
        log.publisher::<WeldState>().unwrap(),
        log.publisher::<JointState>().unwrap(),
    );
    // Every 100 ms: 100 clamp rows, 10 weld rows, 25 joint rows, as the recorder batches them.
    for step in 0..SECONDS * 10 {
        let t0 = step * 100_000_000;
        let c: Vec<CurrentSample> = (0..100)
            .map(|i| CurrentSample {
                t_ns: t0 + i * 1_000_000,
                current_a: 120.0 + ((step * 100 + i) % 37) as f32,
            })
            .collect();
        let w: Vec<WeldState> = (0..10)
            .map(|i| WeldState {
                t_ns: t0 + i * 10_000_000,
                current_a: 121.0,
                voltage_v: 18.0 + (i % 3) as f32,
                ..Default::default()
            })
            .collect();
        let j: Vec<JointState> = (0..25)
            .map(|i| JointState {
                t_ns: t0 + i * 4_000_000,
                seq: (step * 25 + i) as u32,
                r1_rad: (0..6).map(|k| 0.001 * (step * 25 + i + k) as f64).collect(),
                r2_rad: vec![0.2; 6],
                s1_rad: vec![0.3, (step as f64) * 0.01],
                ..Default::default()
            })
            .collect();
        let t_log = t0 + 99_000_000;
        clamp.publish_blocking(&c, t_log).unwrap();
        weld.publish_blocking(&w, t_log).unwrap();
        joints.publish_blocking(&j, t_log).unwrap();
    }
    drop((clamp, weld, joints));
    log.close().unwrap();
}

/// The two logs, written once per run.
struct Logs {
    _dir: tempfile::TempDir,
    own: PathBuf,
    shared: PathBuf,
}

fn logs() -> &'static Logs {
    static LOGS: OnceLock<Logs> = OnceLock::new();
    LOGS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let (own, shared) = (dir.path().join("own.mcap"), dir.path().join("shared.mcap"));
        write(&own, WriterOptions::default().own_chunks_min_hz);
        write(&shared, f64::INFINITY);
        Logs { _dir: dir, own, shared }
    })
}

fn clamp_sum(path: &Path) -> f64 {
    let r = LogReader::open(path).unwrap();
    let mut sum = 0.0;
    for b in r.batches(CurrentSample::TOPIC.name, TimeRange::ALL).unwrap() {
        for row in CurrentSample::from_batch(&b.unwrap()).unwrap() {
            sum += f64::from(row.current_a);
        }
    }
    sum
}

#[divan::bench(sample_count = 10)]
fn clamp_own_chunks() -> f64 {
    clamp_sum(&logs().own)
}

#[divan::bench(sample_count = 10)]
fn clamp_shared_chunks_baseline() -> f64 {
    clamp_sum(&logs().shared)
}
