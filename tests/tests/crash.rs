//! Crash safety: a child records the reference-cell workload live and is killed with SIGKILL
//! at 20 moments. Every killed file recovers; per topic the recovered rows are exactly the
//! first messages the child handed over; what is lost is at most the open chunk (the 100 ms
//! flush interval, plus one message period, plus scheduling slack).
#![allow(clippy::unwrap_used)] // test helpers: a panic with the value is the report

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use waam_schemas::log::{LogReader, TimeRange, check, recover};
use waam_schemas::rows::{
    AudioChunk, CurrentSample, IrFrame, JointState, LaserProfile, MocapFrame, WeldState,
};
use waam_schemas::workload::{Message, Stream, Workload};
use waam_tests::{Sent, read_sent};

const FLUSH_MS: i64 = 100;
/// Scheduling slack on a loaded 2-core CI machine, on top of the flush interval.
const SLACK_MS: i64 = 150;

/// The rows of stream `s` in a recovered log, as workload messages.
fn recovered(r: &LogReader, s: Stream) -> Vec<Message> {
    fn group<R: Clone>(rows: Vec<R>, n: usize, f: impl Fn(Vec<R>) -> Message) -> Vec<Message> {
        rows.chunks(n).map(|c| f(c.to_vec())).collect()
    }
    let has = |t: &str| r.channels.values().any(|c| c.topic == t);
    let (_, per) = s.rate();
    match s {
        Stream::Joints if has("/robot/joint_state") => {
            group(r.read_rows::<JointState>(TimeRange::ALL).unwrap(), per, Message::Joints)
        }
        Stream::Weld if has("/weld/state") => {
            group(r.read_rows::<WeldState>(TimeRange::ALL).unwrap(), per, Message::Weld)
        }
        Stream::Current if has("/current/samples") => {
            group(r.read_rows::<CurrentSample>(TimeRange::ALL).unwrap(), per, Message::Current)
        }
        Stream::Mocap if has("/mocap/markers") => {
            group(r.read_rows::<MocapFrame>(TimeRange::ALL).unwrap(), per, Message::Mocap)
        }
        Stream::Ir if has("/ir/frame") => {
            r.read_rows::<IrFrame>(TimeRange::ALL).unwrap().into_iter().map(Message::Ir).collect()
        }
        Stream::Audio if has("/audio/chunk") => r
            .read_rows::<AudioChunk>(TimeRange::ALL)
            .unwrap()
            .into_iter()
            .map(Message::Audio)
            .collect(),
        Stream::Laser if has("/laser/profile") => r
            .read_rows::<LaserProfile>(TimeRange::ALL)
            .unwrap()
            .into_iter()
            .map(Message::Laser)
            .collect(),
        _ => Vec::new(),
    }
}

#[test]
fn killed_writers_recover_an_exact_prefix() {
    let dir = tempfile::tempdir().unwrap();
    // 20 kill moments between 0.12 s and 1.6 s (a fixed pseudo-random sequence).
    let mut x: u64 = 0x2545_F491_4F6C_DD1D;
    let moments: Vec<u64> = (0..20)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            120 + x % 1480
        })
        .collect();
    let mut worst_loss_ms: f64 = 0.0;
    for (run, kill_after_ms) in moments.iter().enumerate() {
        let seed = 1000 + run as u64;
        let t0 = 1_800_000_000_000_000_000i64;
        let out = dir.path().join(format!("run{run}.mcap"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_synth_writer"))
            .arg(&out)
            .arg(seed.to_string())
            .arg(t0.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let reader = std::thread::spawn(move || read_sent(stdout));
        std::thread::sleep(Duration::from_millis(*kill_after_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        let sent: Vec<Sent> = reader.join().unwrap();

        let part = dir.path().join(format!("run{run}.mcap.part"));
        assert!(part.exists(), "run {run}: the live file is still .part");
        let report = recover(&part, None)
            .unwrap_or_else(|e| panic!("run {run} (killed at {kill_after_ms} ms): {e}"));
        assert!(report.chunks_corrupt.is_empty(), "run {run}: {:?}", report.chunks_corrupt);
        assert_eq!(report.output, out);
        assert!(check(&out).unwrap().ok, "run {run}: recovered file checks clean");

        let log = LogReader::open(&out).unwrap();
        let w = Workload::new(seed, t0);
        let mut sent_by_stream: BTreeMap<usize, Vec<&Sent>> = BTreeMap::new();
        for s in &sent {
            sent_by_stream.entry(s.stream).or_default().push(s);
        }
        for (i, stream) in Stream::ALL.iter().enumerate() {
            let got = recovered(&log, *stream);
            let handed = sent_by_stream.get(&i).cloned().unwrap_or_default();
            assert!(got.len() <= handed.len(), "run {run} {stream:?}: more recovered than sent");
            for (k, m) in got.iter().enumerate() {
                assert_eq!(
                    *m,
                    w.message(*stream, handed[k].index),
                    "run {run} {stream:?} message {k}: exact prefix"
                );
            }
            // Loss: from the last recovered message to the last one handed over.
            let last_sent = handed.last().map(|s| s.log_time_ns);
            let last_got = got.len().checked_sub(1).map(|k| handed[k].log_time_ns);
            if let Some(ls) = last_sent {
                let lost_ns = ls - last_got.unwrap_or(t0);
                let period_ns = stream.message_period_ns();
                worst_loss_ms = worst_loss_ms.max(lost_ns as f64 * 1e-6);
                assert!(
                    lost_ns <= (FLUSH_MS + SLACK_MS) * 1_000_000 + period_ns,
                    "run {run} (killed at {kill_after_ms} ms) {stream:?}: lost {:.1} ms of data",
                    lost_ns as f64 * 1e-6
                );
            }
        }
        assert!(report.messages > 0 || *kill_after_ms < 250, "run {run}: something was recovered");
    }
    eprintln!("20 kills: worst data loss on any topic {worst_loss_ms:.1} ms");
}
