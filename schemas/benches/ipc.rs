//! Decoding MCAP message payloads (one IPC RecordBatch message each) the way the log reader
//! does, against two baselines in the same run: the previous per-message `StreamDecoder`
//! primed with the schema message, and Arrow's `StreamReader` reading the same batches as one
//! stream (the schema parsed once, no per-message independence: a lower bound).
//!
//! `cargo bench -p waam-schemas --bench ipc`. Payloads: 1 kHz clamp samples, 100 rows a
//! message (the `/current/samples` batching), and 25-row joint states with list columns.
#![allow(clippy::unwrap_used)] // bench setup

use arrow_array::RecordBatch;
use arrow_buffer::Buffer;
use arrow_ipc::reader::{StreamDecoder, StreamReader};
use waam_schemas::log::ipc::{BatchDecoder, encode_batch, encode_schema};
use waam_schemas::rows::{CurrentSample, JointState, Row};

const MESSAGES: usize = 2000;
const END: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0, 0, 0, 0];

fn main() {
    divan::main();
}

struct Fixture {
    schema_message: Vec<u8>,
    payloads: Vec<Vec<u8>>,
    stream: Vec<u8>,
}

fn fixture<R: Row>(batch: RecordBatch) -> Fixture {
    let schema_message = encode_schema(R::schema().as_ref());
    let payload = encode_batch(&batch).unwrap();
    let payloads = vec![payload; MESSAGES];
    let mut stream = schema_message.clone();
    for p in &payloads {
        stream.extend_from_slice(p);
    }
    stream.extend_from_slice(&END);
    Fixture { schema_message, payloads, stream }
}

fn clamp() -> Fixture {
    let rows: Vec<CurrentSample> = (0..100)
        .map(|i| CurrentSample { t_ns: i * 1_000_000, current_a: 120.0 + i as f32 * 0.1 })
        .collect();
    fixture::<CurrentSample>(CurrentSample::to_batch(&rows).unwrap())
}

fn joints() -> Fixture {
    let rows: Vec<JointState> = (0..25)
        .map(|i| JointState {
            t_ns: i * 4_000_000,
            seq: i as u32,
            r1_rad: vec![0.1; 6],
            r2_rad: vec![0.2; 6],
            s1_rad: vec![0.3; 2],
            ..Default::default()
        })
        .collect();
    fixture::<JointState>(JointState::to_batch(&rows).unwrap())
}

fn rows_of(batches: impl Iterator<Item = RecordBatch>) -> usize {
    batches.map(|b| b.num_rows()).sum()
}

fn this(f: &Fixture) -> usize {
    let d = BatchDecoder::new(&f.schema_message).unwrap();
    rows_of(f.payloads.iter().map(|p| d.decode(p).unwrap()))
}

/// The decoder before this bench: a fresh StreamDecoder per message, primed with the schema.
fn primed_stream_decoder(f: &Fixture) -> usize {
    rows_of(f.payloads.iter().map(|p| {
        let mut bytes = Vec::with_capacity(f.schema_message.len() + p.len() + 8);
        bytes.extend_from_slice(&f.schema_message);
        bytes.extend_from_slice(p);
        bytes.extend_from_slice(&END);
        let mut buf = Buffer::from(bytes);
        StreamDecoder::new().decode(&mut buf).unwrap().unwrap()
    }))
}

fn one_stream(f: &Fixture) -> usize {
    rows_of(StreamReader::try_new(f.stream.as_slice(), None).unwrap().map(|b| b.unwrap()))
}

/// The payloads by name: the 100-row clamp messages or the 25-row joint messages.
fn payloads(name: &str) -> Fixture {
    if name == "clamp_100_rows" { clamp() } else { joints() }
}

const KINDS: [&str; 2] = ["clamp_100_rows", "joints_25_rows"];

#[divan::bench(args = KINDS, sample_count = 20)]
fn batch_decoder(b: divan::Bencher<'_, '_>, kind: &str) {
    let f = payloads(kind);
    b.bench(|| this(&f));
}

#[divan::bench(args = KINDS, sample_count = 20)]
fn baseline_primed_stream_decoder(b: divan::Bencher<'_, '_>, kind: &str) {
    let f = payloads(kind);
    b.bench(|| primed_stream_decoder(&f));
}

#[divan::bench(args = KINDS, sample_count = 20)]
fn baseline_one_stream(b: divan::Bencher<'_, '_>, kind: &str) {
    let f = payloads(kind);
    b.bench(|| one_stream(&f));
}
