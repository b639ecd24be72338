//! Durability and bad input: truncation at any byte, corrupted chunks, non-MCAP files,
//! unknown schema versions, drops under back-pressure, the chunk timer.
#![allow(clippy::unwrap_used)] // test helpers: a panic with the value is the report

mod common;

use std::path::{Path, PathBuf};

use waam_schemas::Error;
use waam_schemas::log::records::Dec;
use waam_schemas::log::{LogReader, LogWriter, Publish, TimeRange, WriterOptions, check, recover};
use waam_schemas::rows::{JointState, Row, RunEvent, RunEventKind, WeldState};
use waam_schemas::topics::Compression;

/// A small log with many chunks: joint and weld rows, 2 KiB chunks.
fn small_log(
    dir: &Path,
    compression: Option<Compression>,
) -> (PathBuf, Vec<JointState>, Vec<WeldState>) {
    let path = dir.join("small.mcap");
    let log = LogWriter::create(
        &path,
        WriterOptions { chunk_max_bytes: 2048, compression, ..Default::default() },
    )
    .unwrap();
    let joints = log.publisher::<JointState>().unwrap();
    let weld = log.publisher::<WeldState>().unwrap();
    let (mut js, mut ws) = (Vec::new(), Vec::new());
    for i in 0..60i64 {
        let j = common::joint(i * 4_000_000);
        joints.publish(std::slice::from_ref(&j), j.t_ns).unwrap();
        js.push(j);
        if i % 3 == 0 {
            let w = common::weld(i * 4_000_000 + 1);
            weld.publish(std::slice::from_ref(&w), w.t_ns).unwrap();
            ws.push(w);
        }
    }
    drop((joints, weld));
    log.close().unwrap();
    (path, js, ws)
}

/// (end offset, messages) of every chunk, in file order.
fn chunk_ends(path: &Path) -> Vec<(u64, u64)> {
    let r = LogReader::open(path).unwrap();
    let mut v: Vec<(u64, u64)> = r
        .chunk_indexes
        .iter()
        .map(|ci| {
            let records = r.read_chunk(ci).unwrap();
            let mut d = Dec::new(&records);
            let mut n = 0;
            while !d.is_empty() {
                d.record().unwrap();
                n += 1;
            }
            (ci.chunk_start_offset + ci.chunk_length, n)
        })
        .collect();
    v.sort_unstable();
    v
}

#[test]
fn a_file_cut_at_any_byte_recovers_every_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (path, js, ws) = small_log(dir.path(), None);
    let bytes = std::fs::read(&path).unwrap();
    let ends = chunk_ends(&path);
    assert!(ends.len() >= 8, "many chunks: {}", ends.len());
    // Every byte of the first 2 KiB (header, schema and channel records, the first chunk and
    // its message indexes), every byte within 32 of each chunk's end, a stride of 61 bytes
    // everywhere else, and the whole file.
    let mut cuts: Vec<usize> = (0..2048).chain((0..bytes.len()).step_by(61)).collect();
    for (end, _) in &ends {
        cuts.extend((*end as usize).saturating_sub(32)..(*end as usize + 32).min(bytes.len()));
    }
    cuts.push(bytes.len());
    cuts.retain(|c| *c >= 8);
    cuts.sort_unstable();
    cuts.dedup();
    for (n, cut) in cuts.into_iter().enumerate() {
        let cut_path = dir.path().join("cut.mcap.part");
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let out = dir.path().join("cut.mcap");
        let report = recover(&cut_path, Some(&out)).unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let expected: u64 =
            ends.iter().filter(|(end, _)| *end as usize <= cut).map(|(_, n)| n).sum();
        assert_eq!(report.messages, expected, "cut at {cut}: every complete chunk, nothing else");
        assert!(report.chunks_corrupt.is_empty(), "cut at {cut}: {:?}", report.chunks_corrupt);
        let r = LogReader::open(&out).unwrap();
        let j: Vec<JointState> = r.read_rows(TimeRange::ALL).unwrap_or_default();
        let w: Vec<WeldState> = r.read_rows(TimeRange::ALL).unwrap_or_default();
        assert_eq!(j[..], js[..j.len()], "cut at {cut}: joints are an exact prefix");
        assert_eq!(w[..], ws[..w.len()], "cut at {cut}: weld rows are an exact prefix");
        assert_eq!((j.len() + w.len()) as u64, expected);
        if n % 16 == 0 {
            assert!(check(&out).unwrap().ok, "cut at {cut}: the recovered file checks clean");
        }
        std::fs::remove_file(&out).unwrap();
    }
}

#[test]
fn truncated_file_is_reported_by_open_and_check() {
    let dir = tempfile::tempdir().unwrap();
    let (path, ..) = small_log(dir.path(), None);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = LogReader::open(&cut).unwrap_err();
    assert!(matches!(err, Error::Truncated { .. }), "{err}");
    assert!(err.to_string().contains("cut.mcap") && err.to_string().contains("recover"), "{err}");
    let report = check(&cut).unwrap();
    assert!(!report.ok);
    assert!(report.recoverable_chunks.unwrap() > 0);
}

#[test]
fn a_corrupted_chunk_is_found_and_skipped() {
    for compression in [Compression::None, Compression::Zstd, Compression::Lz4] {
        let dir = tempfile::tempdir().unwrap();
        let (path, js, _) = small_log(dir.path(), Some(compression));
        let r = LogReader::open(&path).unwrap();
        // A middle chunk of the joint states (high-rate topics chunk alone).
        let joints = r.channel(JointState::TOPIC.name).unwrap().id;
        let theirs: Vec<_> = r
            .chunk_indexes
            .iter()
            .filter(|c| c.message_index_offsets.contains_key(&joints))
            .collect();
        let victim = theirs[theirs.len() / 2].clone();
        drop(r);
        let mut bytes = std::fs::read(&path).unwrap();
        let at = (victim.chunk_start_offset + victim.chunk_length - 10) as usize;
        bytes[at] ^= 0x5A;
        std::fs::write(&path, &bytes).unwrap();

        let report = check(&path).unwrap();
        assert!(!report.ok, "{compression:?}");
        let text = format!("{:?}", report.problems);
        assert!(
            text.contains("CRC failed") || text.contains("decompress"),
            "{compression:?}: {text}"
        );
        assert!(
            text.contains(&victim.chunk_start_offset.to_string()),
            "names the chunk offset: {text}"
        );

        let out = dir.path().join("fixed.mcap");
        let rec = recover(&path, Some(&out)).unwrap();
        assert_eq!(rec.chunks_corrupt.len(), 1, "{compression:?}");
        assert_eq!(rec.chunks_corrupt[0].0, victim.chunk_start_offset);
        let j: Vec<JointState> = LogReader::open(&out).unwrap().read_rows(TimeRange::ALL).unwrap();
        assert!(j.len() < js.len() && !j.is_empty());
        // What survives is the original rows minus the damaged chunk's, in order.
        let mut it = js.iter();
        for row in &j {
            assert!(it.any(|x| x == row), "recovered rows are a subsequence of the written ones");
        }
    }
}

#[test]
fn a_file_that_is_not_mcap_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.mcap");
    std::fs::write(&path, b"PAR1 this is a parquet file, honest").unwrap();
    let err = LogReader::open(&path).unwrap_err();
    assert!(matches!(err, Error::NotMcap { .. }), "{err}");
    assert!(
        err.to_string().contains("notes.mcap") && err.to_string().contains("not an MCAP file"),
        "{err}"
    );
    assert!(matches!(check(&path).unwrap_err(), Error::NotMcap { .. }));
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    assert!(LogReader::open(&empty).unwrap_err().to_string().contains("empty file"));
    assert!(matches!(recover(&path, None).unwrap_err(), Error::NotMcap { .. }));
    assert!(!dir.path().join("notes.recovered.mcap").exists(), "nothing half-written");
}

#[test]
fn an_unknown_schema_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("future.mcap");
    let log = LogWriter::create(&path, WriterOptions::default()).unwrap();
    let raw = log
        .raw_publisher("/weld/state", "waam.WeldState/9", &WeldState::schema(), Compression::Zstd)
        .unwrap();
    let payload =
        waam_schemas::log::ipc::encode_batch(&WeldState::to_batch(&[common::weld(1)]).unwrap())
            .unwrap();
    raw.publish_encoded(payload, 1, (1, 1), 1, 1).unwrap();
    drop(raw);
    log.close().unwrap();
    let r = LogReader::open(&path).unwrap();
    let err = r.verify_schemas().unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("waam.WeldState/9")
            && msg.contains("waam.WeldState/1")
            && msg.contains("/weld/state"),
        "{msg}"
    );
    assert!(r.read_rows::<WeldState>(TimeRange::ALL).is_err());
    let report = check(&path).unwrap();
    assert!(!report.ok && format!("{:?}", report.problems).contains("waam.WeldState/9"));
}

#[test]
fn a_full_channel_drops_counts_and_records_a_gap() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("drops.mcap");
    // Room for 2 messages: a burst of 2000 must overflow.
    let log = LogWriter::create(&path, WriterOptions { channel_capacity: 2, ..Default::default() })
        .unwrap();
    let joints = log.publisher::<JointState>().unwrap();
    let mut dropped = 0;
    let mut sent = Vec::new();
    for i in 0..2000 {
        let j = common::joint(i * 1000);
        match joints.publish(std::slice::from_ref(&j), j.t_ns).unwrap() {
            Publish::Sent => sent.push(j),
            Publish::Dropped => dropped += 1,
        }
    }
    drop(joints);
    let report = log.close().unwrap();
    assert!(dropped > 0, "the burst overflowed the channel");
    assert_eq!(report.dropped.get("/robot/joint_state").copied(), Some(dropped));
    let r = LogReader::open(&path).unwrap();
    let rows: Vec<JointState> = r.read_rows(TimeRange::ALL).unwrap();
    assert_eq!(rows, sent, "what was accepted is all there, in order");
    let gaps: Vec<RunEvent> = r
        .read_rows::<RunEvent>(TimeRange::ALL)
        .unwrap()
        .into_iter()
        .filter(|e| e.kind == RunEventKind::Gap)
        .collect();
    assert_eq!(
        gaps.iter().map(|g| g.dropped_messages.unwrap()).sum::<u64>(),
        dropped,
        "gap rows account for every drop"
    );
    assert!(gaps.iter().all(
        |g| g.topic.as_deref() == Some("/robot/joint_state") && g.gap_start_ns <= g.gap_end_ns
    ));
}

#[test]
fn the_byte_budget_bounds_memory() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("budget.mcap");
    let log = LogWriter::create(
        &path,
        WriterOptions { channel_max_bytes: 400_000, ..Default::default() },
    )
    .unwrap();
    let ir = log.publisher::<waam_schemas::rows::IrFrame>().unwrap();
    let frame = common::ir(0, 320, 240);
    let results: Vec<Publish> = (0..200)
        .map(|i| {
            ir.publish(&[waam_schemas::rows::IrFrame { t_ns: i, ..frame.clone() }], i).unwrap()
        })
        .collect();
    drop(ir);
    let report = log.close().unwrap();
    let dropped = results.iter().filter(|p| **p == Publish::Dropped).count() as u64;
    assert!(dropped > 0, "200 frames of 150 kB burst past a 400 kB budget");
    assert_eq!(report.dropped["/ir/frame"], dropped);
}

#[test]
fn a_chunk_reaches_the_file_within_the_flush_interval() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("timer.mcap");
    let log = LogWriter::create(&path, WriterOptions::default()).unwrap();
    let weld = log.publisher::<WeldState>().unwrap();
    weld.publish(&[common::weld(5)], 5).unwrap();
    // The writer is idle after this message; its 100 ms timer must still close the chunk.
    std::thread::sleep(std::time::Duration::from_millis(600));
    let part = dir.path().join("timer.mcap.part");
    let scan = waam_schemas::log::recover::scan(&part, |_, _| Ok(()), |_, _| Ok(())).unwrap();
    assert_eq!(scan.good_chunks, 1, "the open chunk was flushed while the log stays open");
    assert!(!scan.complete);
    drop(weld);
    log.close().unwrap();
    assert!(!part.exists() && path.exists(), "renamed on close");
}

#[test]
fn existing_files_are_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let (path, ..) = small_log(dir.path(), None);
    assert!(LogWriter::create(&path, WriterOptions::default()).is_err());
    std::fs::write(dir.path().join("small.recovered.mcap"), b"keep me").unwrap();
    assert!(recover(&path, None).is_err());
    assert_eq!(std::fs::read(dir.path().join("small.recovered.mcap")).unwrap(), b"keep me");
}
