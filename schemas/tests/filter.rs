//! `waam log filter`: the rows kept are exactly those of the asked topics in the window (by
//! their own time), whole messages are copied byte for byte (read back with the `mcap`
//! crate, not our reader), attachments come along, and bad input leaves nothing behind.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;

use waam_schemas::log::{FilterOptions, LogReader, LogWriter, TimeRange, WriterOptions, filter};
use waam_schemas::rows::{CurrentSample, Row, WeldState};

const T0: i64 = 1_800_000_000_000_000_000;
const MS: i64 = 1_000_000;

fn weld(k: i64) -> WeldState {
    WeldState { t_ns: T0 + k * MS, current_a: k as f32, ..WeldState::default() }
}

/// 1,000 weld-state rows 1 ms apart in messages of 100 (log time 3 ms after each message's
/// last row), 200 clamp rows, and an attachment.
fn source(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("in.mcap");
    let log = LogWriter::create(&path, WriterOptions::default()).unwrap();
    log.attach("cell.toml", "application/toml", b"[cell]\nname = \"x\"\n".to_vec(), T0).unwrap();
    let p = log.publisher::<WeldState>().unwrap();
    for m in 0..10 {
        let rows: Vec<WeldState> = (m * 100..m * 100 + 100).map(weld).collect();
        p.publish_blocking(&rows, rows[99].t_ns + 3 * MS).unwrap();
    }
    // A timeless row (as a plan's are, stamped 0).
    let config = waam_schemas::rows::RunConfig { run_id: "r".into(), ..Default::default() };
    log.publisher::<waam_schemas::rows::RunConfig>()
        .unwrap()
        .publish_blocking(&[config], 0)
        .unwrap();
    let c = log.publisher::<CurrentSample>().unwrap();
    let rows: Vec<CurrentSample> =
        (0..200).map(|k| CurrentSample { t_ns: T0 + k * 5 * MS, current_a: 1.0 }).collect();
    c.publish_blocking(&rows, T0 + 1000 * MS).unwrap();
    drop(p);
    drop(c);
    log.close().unwrap();
    path
}

/// (topic, log time, payload) of every message, by the mcap crate.
fn messages(path: &std::path::Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

#[test]
fn a_window_of_one_topic_keeps_exactly_its_rows_and_whole_messages_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let input = source(dir.path());
    let out = dir.path().join("out.mcap");
    let rows = TimeRange { start_ns: Some(T0 + 250 * MS), end_ns: Some(T0 + 650 * MS) };
    let opts = FilterOptions { topics: vec![WeldState::TOPIC.name.into()], rows };
    let report = filter(&input, &out, &opts).unwrap();
    assert!(waam_schemas::log::check(&out).unwrap().ok);
    // The rows: 250..650, every one, nothing else; no clamp.
    let got: Vec<WeldState> = LogReader::open(&out).unwrap().read_rows(TimeRange::ALL).unwrap();
    let want: Vec<WeldState> = (250..650).map(weld).collect();
    assert_eq!(got, want);
    let r = LogReader::open(&out).unwrap();
    assert!(r.channel(CurrentSample::TOPIC.name).is_err(), "the clamp is left out");
    assert_eq!(report.topics[WeldState::TOPIC.name].rows, 400);
    assert_eq!(report.topics[WeldState::TOPIC.name].cut, 2);
    // Messages 3, 4, 5 whole and unchanged (payload and log time); 2 and 6 cut.
    let before: Vec<_> = messages(&input).into_iter().filter(|m| m.0 == "/weld/state").collect();
    let after = messages(&out);
    assert_eq!(after.len(), 5);
    for (i, m) in after.iter().enumerate() {
        let src = &before[i + 2];
        assert_eq!(m.1, src.1, "log time of message {}", i + 2);
        if (1..=3).contains(&i) {
            assert_eq!(m.2, src.2, "message {} copied byte for byte", i + 2);
        } else {
            assert!(m.2.len() < src.2.len(), "message {} cut", i + 2);
        }
    }
    // The attachment, byte for byte.
    let a = r.attachment("cell.toml").unwrap().unwrap();
    assert_eq!(a.data, b"[cell]\nname = \"x\"\n");
    assert_eq!(report.attachments, 1);
    // Every topic, no window: the same rows as the source.
    let all = dir.path().join("all.mcap");
    filter(&input, &all, &FilterOptions::default()).unwrap();
    let a = LogReader::open(&all).unwrap();
    let b = LogReader::open(&input).unwrap();
    let counts = |l: &LogReader| -> BTreeMap<String, Option<u64>> {
        l.topics().unwrap().into_iter().map(|t| (t.topic, t.rows)).collect()
    };
    assert_eq!(counts(&a), counts(&b));
    assert_eq!(messages(&all).len(), messages(&input).len());
}

#[test]
fn bad_input_is_refused_naming_it_and_nothing_is_left() {
    let dir = tempfile::tempdir().unwrap();
    let input = source(dir.path());
    let out = dir.path().join("out.mcap");
    let left = || {
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    // A topic the log does not have: named, with the ones it has.
    let opts = FilterOptions { topics: vec!["/no/such".into()], ..FilterOptions::default() };
    let e = filter(&input, &out, &opts).unwrap_err().to_string();
    assert!(e.contains("/no/such") && e.contains("/weld/state"), "{e}");
    assert_eq!(left(), vec!["in.mcap"]);
    // An existing output is not touched.
    std::fs::write(&out, b"keep").unwrap();
    let e = filter(&input, &out, &FilterOptions::default()).unwrap_err().to_string();
    assert!(e.contains("out.mcap"), "{e}");
    assert_eq!(std::fs::read(&out).unwrap(), b"keep");
    std::fs::remove_file(&out).unwrap();
    // A message whose payload is not of its channel's schema (found only when it is read):
    // an error naming the file and the topic, and no output or staging file.
    let bad = dir.path().join("bad.mcap");
    let log = LogWriter::create(&bad, WriterOptions::default()).unwrap();
    let p = log.publisher::<WeldState>().unwrap();
    p.publish_blocking(&[weld(0)], T0).unwrap();
    let clamp = CurrentSample::to_batch(&[CurrentSample::default()]).unwrap();
    let payload = waam_schemas::log::ipc::encode_batch(&clamp).unwrap();
    p.raw().publish_encoded_blocking(payload, 1, (T0, T0), T0 + MS, T0 + MS).unwrap();
    drop(p);
    log.close().unwrap();
    let e = filter(&bad, &out, &FilterOptions::default()).unwrap_err().to_string();
    assert!(e.contains("bad.mcap") && e.contains("/weld/state"), "{e}");
    assert_eq!(left(), vec!["bad.mcap", "in.mcap"]);
}

#[test]
fn a_split_holds_every_row_once_in_windows_and_a_merge_puts_it_back() {
    use waam_schemas::log::{SplitBy, merge, split};
    let dir = tempfile::tempdir().unwrap();
    let input = source(dir.path());
    let pieces = dir.path().join("pieces");
    // 1 s of rows in windows of 300 ms: 0-300, 300-600, 600-900, 900-1000 (+ the clamp's).
    let report = split(&input, &pieces, SplitBy::Duration(300 * MS)).unwrap();
    assert!(!dir.path().join("pieces.part").exists());
    assert_eq!(report.pieces.len(), 4);
    let mut weld: Vec<WeldState> = Vec::new();
    let mut clamp = 0;
    for (k, p) in report.pieces.iter().enumerate() {
        assert!(waam_schemas::log::check(&p.output).unwrap().ok);
        let r = LogReader::open(&p.output).unwrap();
        let rows: Vec<WeldState> = r.read_rows(TimeRange::ALL).unwrap();
        // Each piece its window, no more.
        let lo = T0 + k as i64 * 300 * MS;
        assert!(rows.iter().all(|w| w.t_ns >= lo && w.t_ns < lo + 300 * MS), "piece {k}");
        assert!(r.attachment("cell.toml").unwrap().is_some(), "piece {k} has the attachments");
        clamp += r.read_rows::<CurrentSample>(TimeRange::ALL).unwrap().len();
        weld.extend(rows);
    }
    assert_eq!(weld, (0..1000).map(weld_row).collect::<Vec<_>>());
    assert_eq!(clamp, 200);
    // The timeless row is in the first piece alone.
    let configs: Vec<usize> = report
        .pieces
        .iter()
        .map(|p| {
            let r = LogReader::open(&p.output).unwrap();
            r.read_rows::<waam_schemas::rows::RunConfig>(TimeRange::ALL).map_or(0, |v| v.len())
        })
        .collect();
    assert_eq!(configs, vec![1, 0, 0, 0]);
    // Merged back: every row of both topics once, in time order, one attachment.
    let paths: Vec<_> = report.pieces.iter().map(|p| p.output.clone()).collect();
    let out = dir.path().join("merged.mcap");
    let m = merge(&paths, &out).unwrap();
    assert_eq!(m.attachments, 1);
    let r = LogReader::open(&out).unwrap();
    assert_eq!(
        r.read_rows::<WeldState>(TimeRange::ALL).unwrap(),
        (0..1000).map(weld_row).collect::<Vec<_>>()
    );
    assert_eq!(r.read_rows::<CurrentSample>(TimeRange::ALL).unwrap().len(), 200);
    // Every message of the pieces, with its log time and payload (file order is the
    // writer's: a fast topic has chunks of its own).
    let mut merged: Vec<_> = messages(&out);
    let mut all: Vec<_> = paths.iter().flat_map(|p| messages(p)).collect();
    merged.sort();
    all.sort();
    assert_eq!(merged, all);
    // By size: pieces at chunk boundaries that together hold every row.
    let by_size = split(&input, &dir.path().join("sized"), SplitBy::Bytes(1)).unwrap();
    assert!(by_size.pieces.len() >= 2, "{}", by_size.pieces.len());
    let rows: usize = by_size
        .pieces
        .iter()
        .map(|p| {
            LogReader::open(&p.output)
                .unwrap()
                .read_rows::<WeldState>(TimeRange::ALL)
                .unwrap()
                .len()
        })
        .sum();
    assert_eq!(rows, 1000);
    // Refused: an existing folder; too many pieces; a merge of one topic with two schemas
    // names both.
    assert!(split(&input, &pieces, SplitBy::Duration(MS)).is_err());
    let e = split(&input, &dir.path().join("many"), SplitBy::Duration(1)).unwrap_err().to_string();
    assert!(e.contains("pieces"), "{e}");
    assert!(!dir.path().join("many").exists() && !dir.path().join("many.part").exists());
    let other = dir.path().join("other.mcap");
    let log = LogWriter::create(&other, WriterOptions::default()).unwrap();
    let schema = CurrentSample::schema();
    let p = log
        .raw_publisher(
            WeldState::TOPIC.name,
            "waam.Other/1",
            &schema,
            waam_schemas::topics::Compression::Zstd,
        )
        .unwrap();
    let b = CurrentSample::to_batch(&[CurrentSample { t_ns: T0, current_a: 0.0 }]).unwrap();
    p.publish_encoded_blocking(
        waam_schemas::log::ipc::encode_batch(&b).unwrap(),
        1,
        (T0, T0),
        T0,
        T0,
    )
    .unwrap();
    drop(p);
    log.close().unwrap();
    let bad = dir.path().join("bad.mcap");
    let e = merge(&[input.clone(), other], &bad).unwrap_err().to_string();
    assert!(e.contains("waam.Other/1") && e.contains("/weld/state"), "{e}");
    assert!(!bad.exists() && !dir.path().join("bad.mcap.merging").exists());
}

fn weld_row(k: i64) -> WeldState {
    weld(k)
}
