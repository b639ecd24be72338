//! Files written by waam are valid MCAP for other readers: an independent structural check
//! written from the MCAP specification (not from our codec), the `mcap` crate's readers, and
//! Arrow's plain IPC `StreamReader` on every payload.
#![allow(clippy::unwrap_used)] // test helpers: a panic with the value is the report

use std::collections::BTreeMap;
use std::io::Cursor;

use waam_schemas::log::{LogWriter, WriterOptions};
use waam_schemas::workload::{Publishers, Workload, log_time_of};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

fn le64(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}
fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}
fn string(b: &[u8], at: &mut usize) -> String {
    let n = le32(b, *at) as usize;
    let s = String::from_utf8(b[*at + 4..*at + 4 + n].to_vec()).unwrap();
    *at += 4 + n;
    s
}

/// Writes 1.5 s of the reference workload plus an attachment.
fn sample_log(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("compat.mcap");
    let log = LogWriter::create(&path, WriterOptions::default()).unwrap();
    log.attach(
        "cell.toml",
        "application/toml",
        waam_schemas::config::REFERENCE_CELL_TOML.as_bytes().to_vec(),
        0,
    )
    .unwrap();
    let publishers = Publishers::register(&log).unwrap();
    let mut w = Workload::new(1, 1_000_000_000);
    loop {
        let (stream, index, t) = w.next_slot();
        if t >= 2_500_000_000 {
            break;
        }
        let m = w.message(stream, index);
        publishers.publish(&m, log_time_of(stream, t)).unwrap();
    }
    drop(publishers);
    log.close().unwrap();
    path
}

/// Reads `bytes` with the `mcap` crate's linear reader, every CRC validated (chunks, data
/// section, summary section); the records read.
fn linear_read_validating(bytes: &[u8]) -> usize {
    let mut reader = mcap::sans_io::linear_reader::LinearReader::new_with_options(
        mcap::sans_io::linear_reader::LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true),
    );
    let mut cursor = Cursor::new(bytes);
    let mut records = 0;
    while let Some(event) = reader.next_event() {
        match event.expect("mcap linear reader accepts the file") {
            mcap::sans_io::linear_reader::LinearReadEvent::ReadRequest(n) => {
                let read = std::io::Read::read(&mut cursor, reader.insert(n)).unwrap();
                reader.notify_read(read);
            }
            mcap::sans_io::linear_reader::LinearReadEvent::Record { .. } => records += 1,
        }
    }
    records
}

#[test]
fn structure_follows_the_spec() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(sample_log(dir.path())).unwrap();
    assert_eq!(&bytes[..8], MAGIC, "leading magic");
    assert_eq!(&bytes[bytes.len() - 8..], MAGIC, "trailing magic");

    // Walk every record of the data section.
    let mut at = 8;
    let mut ops = Vec::new();
    let mut chunk_offsets = Vec::new();
    let mut data_end = None;
    while at < bytes.len() - 8 {
        let op = bytes[at];
        let len = le64(&bytes, at + 1) as usize;
        let body = &bytes[at + 9..at + 9 + len];
        ops.push(op);
        match op {
            0x06 => {
                // Chunk: start, end, uncompressed size, CRC, compression, records.
                chunk_offsets.push(at as u64);
                let usize_ = le64(body, 16) as usize;
                let crc = le32(body, 24);
                let mut p = 28;
                let compression = string(body, &mut p);
                let n = le64(body, p) as usize;
                let records = &body[p + 8..p + 8 + n];
                let raw = match compression.as_str() {
                    "" => records.to_vec(),
                    "zstd" => zstd::stream::decode_all(records).unwrap(),
                    "lz4" => {
                        let mut out = Vec::new();
                        std::io::Read::read_to_end(
                            &mut lz4::Decoder::new(records).unwrap(),
                            &mut out,
                        )
                        .unwrap();
                        out
                    }
                    other => panic!("compression {other}"),
                };
                assert_eq!(raw.len(), usize_, "uncompressed size");
                assert_eq!(crc32fast::hash(&raw), crc, "chunk CRC");
                // Inside: only whole Message records.
                let mut q = 0;
                while q < raw.len() {
                    assert_eq!(raw[q], 0x05, "messages only inside chunks");
                    q += 9 + le64(&raw, q + 1) as usize;
                }
                assert_eq!(q, raw.len(), "chunk records end exactly");
            }
            0x0F => {
                let saved = le32(body, 0);
                assert_eq!(crc32fast::hash(&bytes[..at]), saved, "data section CRC");
                data_end = Some(at + 9 + len);
                break;
            }
            _ => {}
        }
        at += 9 + len;
    }
    assert_eq!(ops[0], 0x01, "Header first");
    assert!(
        ops.contains(&0x03) && ops.contains(&0x04) && ops.contains(&0x07) && ops.contains(&0x09),
        "schemas, channels, message indexes, attachment: {ops:?}"
    );
    let summary_start = data_end.expect("DataEnd present");

    // Footer: summary start, summary offset start, CRC over summary through the footer fields.
    let footer = bytes.len() - 8 - 29;
    assert_eq!(bytes[footer], 0x02);
    assert_eq!(le64(&bytes, footer + 1), 20);
    assert_eq!(le64(&bytes, footer + 9) as usize, summary_start);
    let summary_offset_start = le64(&bytes, footer + 17) as usize;
    assert_eq!(
        crc32fast::hash(&bytes[summary_start..footer + 25]),
        le32(&bytes, footer + 25),
        "summary CRC"
    );

    // Summary offsets point at groups of records of the named opcode.
    let mut p = summary_offset_start;
    let mut groups = BTreeMap::new();
    while p < footer {
        assert_eq!(bytes[p], 0x0E, "summary offset section holds SummaryOffset records");
        let body = &bytes[p + 9..];
        let (op, start, len) = (body[0], le64(body, 1) as usize, le64(body, 9) as usize);
        let mut q = start;
        while q < start + len {
            assert_eq!(bytes[q], op, "group {op:#x} holds only its opcode");
            q += 9 + le64(&bytes, q + 1) as usize;
        }
        assert_eq!(q, start + len);
        groups.insert(op, len);
        p += 9 + le64(&bytes, p + 1) as usize;
    }
    for op in [0x03u8, 0x04, 0x0B, 0x08, 0x0A, 0x0D] {
        assert!(groups.contains_key(&op), "summary group {op:#x}");
    }
    // Chunk indexes point at the chunks found in the data section.
    let mut q = summary_start;
    let mut indexed = Vec::new();
    while q < summary_offset_start {
        if bytes[q] == 0x08 {
            indexed.push(le64(&bytes, q + 9 + 16));
        }
        q += 9 + le64(&bytes, q + 1) as usize;
    }
    indexed.sort_unstable();
    assert_eq!(indexed, chunk_offsets, "every chunk indexed, at its offset");
}

#[test]
fn mcap_crate_reads_it_and_payloads_are_plain_arrow_ipc() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(sample_log(dir.path())).unwrap();

    let records = linear_read_validating(&bytes);
    assert!(records > 100);

    let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
    let stats = summary.stats.as_ref().expect("statistics");
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut rows: BTreeMap<String, usize> = BTreeMap::new();
    for m in
        mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::ValidateChunkCrcs.into())
            .unwrap()
    {
        let m = m.expect("message");
        assert_eq!(m.channel.message_encoding, "arrow");
        assert_eq!(
            m.channel.metadata.get("arrow_encoding").map(String::as_str),
            Some("draft-1748")
        );
        let schema = m.channel.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "arrow");
        // A plain IPC stream: the schema message followed by the batch message.
        let mut stream = schema.data.to_vec();
        stream.extend_from_slice(&m.data);
        let batches: Vec<_> = arrow_ipc::reader::StreamReader::try_new(Cursor::new(stream), None)
            .expect("schema decodes")
            .collect::<Result<_, _>>()
            .expect("batch decodes");
        assert_eq!(batches.len(), 1);
        *rows.entry(m.channel.topic.clone()).or_default() += batches[0].num_rows();
        *per_topic.entry(m.channel.topic.clone()).or_default() += 1;
    }
    assert_eq!(per_topic.values().sum::<u64>(), stats.message_count);
    // 1.5 s of the reference cell.
    assert_eq!(rows["/robot/joint_state"], 375);
    assert_eq!(rows["/weld/state"], 150);
    assert_eq!(rows["/ir/frame"], 45);
    assert_eq!(rows["/current/samples"], 1500);
    assert_eq!(rows["/mocap/markers"], 360);
    assert_eq!(rows["/laser/profile"], 210);
    assert_eq!(rows["/audio/chunk"], 150);

    let att = &summary.attachment_indexes[0];
    let a = mcap::read::attachment(&bytes, att).unwrap();
    assert_eq!(a.name, "cell.toml");
    assert_eq!(&*a.data, waam_schemas::config::REFERENCE_CELL_TOML.as_bytes());
}

#[test]
fn a_chunk_index_larger_than_memory_holds_spills_and_the_summary_reads_whole() {
    // One chunk per message: some 20 000 chunks, about 2 MB of chunk index, more than the
    // sink keeps in memory (1 MiB), so most of it goes through the spill file.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("long.mcap");
    let opts = WriterOptions { chunk_max_bytes: 1, ..WriterOptions::default() };
    let log = LogWriter::create(&path, opts).unwrap();
    let publishers = Publishers::register(&log).unwrap();
    let mut w = Workload::new(1, 1_000_000_000);
    let mut sent = 0u64;
    while sent < 20_000 {
        let (stream, index, t) = w.next_slot();
        publishers.publish(&w.message(stream, index), log_time_of(stream, t)).unwrap();
        sent += 1;
    }
    drop(publishers);
    let report = log.close().unwrap();
    // Nothing but the log is left in its folder.
    let left: Vec<_> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("long.mcap")]);

    let bytes = std::fs::read(&path).unwrap();
    linear_read_validating(&bytes);
    let summary = mcap::Summary::read(&bytes).unwrap().expect("summary");
    let stats = summary.stats.as_ref().expect("statistics");
    assert!(stats.chunk_count >= 15_000, "{} chunks", stats.chunk_count);
    assert_eq!(summary.chunk_indexes.len() as u32, stats.chunk_count);
    // Every message is reached through the chunk index, in order of the index.
    let mut through_index = 0u64;
    for ci in &summary.chunk_indexes {
        assert_eq!(bytes[ci.chunk_start_offset as usize], 0x06, "a chunk at {ci:?}");
        through_index += summary.stream_chunk(&bytes, ci).unwrap().count() as u64;
    }
    assert_eq!(through_index, stats.message_count);
    assert_eq!(report.messages, stats.message_count);
    let dropped: u64 = report.dropped.values().sum();
    assert!(stats.message_count + dropped >= sent, "{} + {dropped} of {sent}", stats.message_count);
}
