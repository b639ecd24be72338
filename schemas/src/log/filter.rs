//! `waam log filter`: a log cut to some topics and a window of row time, as a log of its own.
//!
//! Rows are kept by their own time (`t_ns`), not their message's log time: a message whose
//! rows all fall inside the window is copied byte for byte (its header's log and publish
//! times too); one that straddles an edge is cut to the rows inside and re-encoded; one with
//! none is left out. The attachments (the run's cell.toml, materials, part mesh, settings)
//! come along, so a filtered run is still a run. The output is written under a name of its
//! own and renamed only when whole; an existing output is refused.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::{Array, BooleanArray, Int64Array, RecordBatch};

use crate::log::ipc::BatchDecoder;
use crate::log::{LogReader, LogWriter, TimeRange, WriterOptions};
use crate::{Error, Result, topics};

/// What to keep.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FilterOptions {
    /// Topics kept (all when empty); each must be in the log.
    pub topics: Vec<String>,
    /// Rows kept: `t_ns` in `[start, end)`.
    pub rows: TimeRange,
}

/// What one topic kept.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct TopicKept {
    pub messages: u64,
    pub rows: u64,
    /// Messages cut at the window's edge (re-encoded).
    pub cut: u64,
}

/// What `waam log filter` wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FilterReport {
    pub input: PathBuf,
    pub output: PathBuf,
    pub topics: BTreeMap<String, TopicKept>,
    pub attachments: usize,
    pub bytes: u64,
}

impl std::fmt::Display for FilterReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let rows: u64 = self.topics.values().map(|t| t.rows).sum();
        writeln!(
            f,
            "wrote {} ({} bytes): {rows} rows of {} topics and {} attachments from {}",
            self.output.display(),
            self.bytes,
            self.topics.len(),
            self.attachments,
            self.input.display()
        )?;
        for (topic, k) in &self.topics {
            writeln!(f, "  {topic}: {} rows in {} messages ({} cut)", k.rows, k.messages, k.cut)?;
        }
        Ok(())
    }
}

/// Writes the rows of `input` that `opts` keeps to `output`.
pub fn filter(input: &Path, output: &Path, opts: &FilterOptions) -> Result<FilterReport> {
    if output.exists() {
        return Err(Error::io(
            output,
            std::io::Error::new(std::io::ErrorKind::AlreadyExists, "output exists; choose another"),
        ));
    }
    let reader = LogReader::open(input)?;
    let infos = reader.topics()?;
    for t in &opts.topics {
        if !infos.iter().any(|i| &i.topic == t) {
            let have: Vec<&str> = infos.iter().map(|i| i.topic.as_str()).collect();
            return Err(Error::Invalid(format!(
                "{}: no topic {t} (it has {})",
                input.display(),
                have.join(", ")
            )));
        }
    }
    let mut staging = output.as_os_str().to_os_string();
    staging.push(".filtering");
    let staging = PathBuf::from(staging);
    let written = write(&reader, &infos, &staging, opts);
    let report = match written {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&staging);
            let _ = std::fs::remove_file(crate::log::writer::part_path(&staging));
            return Err(e);
        }
    };
    std::fs::rename(&staging, output).map_err(|e| Error::io(output, e))?;
    let bytes = std::fs::metadata(output).map(|m| m.len()).unwrap_or(0);
    Ok(FilterReport { input: input.to_path_buf(), output: output.to_path_buf(), bytes, ..report })
}

fn write(
    reader: &LogReader,
    infos: &[crate::log::TopicInfo],
    staging: &Path,
    opts: &FilterOptions,
) -> Result<FilterReport> {
    let writer = LogWriter::create(staging, WriterOptions::default())?;
    let mut kept = BTreeMap::new();
    let corrupt =
        |what: String| Error::Corrupt { path: reader.path().to_path_buf(), offset: 0, what };
    for info in infos {
        if !opts.topics.is_empty() && !opts.topics.contains(&info.topic) {
            continue;
        }
        let channel = reader.channel(&info.topic)?;
        let schema = reader
            .schemas
            .get(&channel.schema_id)
            .ok_or_else(|| corrupt(format!("{}: its schema record is missing", info.topic)))?;
        let decoder = BatchDecoder::new(&schema.data)
            .map_err(|e| corrupt(format!("{}: schema {}: {e}", info.topic, schema.name)))?;
        let compression =
            topics::by_name(&info.topic).map_or(topics::Compression::Zstd, |t| t.compression);
        let publisher =
            writer.raw_publisher(&info.topic, &schema.name, decoder.schema(), compression)?;
        let mut k = TopicKept::default();
        let window = reader.log_window(info, opts.rows);
        for m in reader.messages(&[info.topic.as_str()], window)? {
            let m = m?;
            let batch = decoder.decode(&m.payload).map_err(|e| {
                corrupt(format!(
                    "{} message {}: Arrow IPC payload does not decode: {e}",
                    info.topic, m.header.sequence
                ))
            })?;
            let t = batch
                .column_by_name("t_ns")
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                .ok_or_else(|| corrupt(format!("{}: no t_ns column of Int64", info.topic)))?;
            let inside: Vec<bool> = t
                .values()
                .iter()
                .map(|v| {
                    opts.rows.start_ns.is_none_or(|s| *v >= s)
                        && opts.rows.end_ns.is_none_or(|e| *v < e)
                })
                .collect();
            let n = inside.iter().filter(|x| **x).count();
            if n == 0 {
                continue;
            }
            let span = |t: &Int64Array| {
                t.values().iter().fold((i64::MAX, i64::MIN), |(a, b), v| (a.min(*v), b.max(*v)))
            };
            let log_time = crate::Timestamp::from_mcap(m.header.log_time).0;
            let publish_time = crate::Timestamp::from_mcap(m.header.publish_time).0;
            if n == batch.num_rows() {
                publisher.publish_encoded_blocking(
                    m.payload,
                    n as u32,
                    span(&t),
                    log_time,
                    publish_time,
                )?;
            } else {
                let cut: RecordBatch =
                    arrow_select::filter::filter_record_batch(&batch, &BooleanArray::from(inside))
                        .map_err(|e| corrupt(format!("{}: {e}", info.topic)))?;
                let t_cut = cut
                    .column_by_name("t_ns")
                    .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                    .ok_or_else(|| corrupt(format!("{}: no t_ns column", info.topic)))?;
                let payload = crate::log::ipc::encode_batch(&cut).map_err(|e| {
                    Error::Invalid(format!("{}: re-encoding a cut message: {e}", info.topic))
                })?;
                publisher.publish_encoded_blocking(
                    payload,
                    n as u32,
                    span(&t_cut),
                    log_time,
                    publish_time,
                )?;
                k.cut += 1;
            }
            k.messages += 1;
            k.rows += n as u64;
        }
        kept.insert(info.topic.clone(), k);
    }
    let mut attachments = 0;
    for a in &reader.attachment_indexes {
        if let Some(att) = reader.attachment(&a.name)? {
            writer.attach(
                &att.name,
                &att.media_type,
                att.data,
                crate::Timestamp::from_mcap(att.log_time).0,
            )?;
            attachments += 1;
        }
    }
    writer.close()?;
    Ok(FilterReport {
        input: PathBuf::new(),
        output: PathBuf::new(),
        topics: kept,
        attachments,
        bytes: 0,
    })
}
