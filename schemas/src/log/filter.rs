//! `waam log filter`, `split` and `merge`: logs cut to some topics and a window of row time,
//! cut into windows, or put together, each a log of its own.
//!
//! Rows are kept by their own time (`t_ns`), not their message's log time: a message whose
//! rows all fall inside the window is copied byte for byte (its header's log and publish
//! times too); one that straddles an edge is cut to the rows inside and re-encoded; one with
//! none is left out. The attachments (the run's cell.toml, materials, part mesh, settings)
//! come along, so a filtered run is still a run. Outputs are written under names of their
//! own and renamed only when whole; an existing output is refused. Metadata records other
//! than the topic statistics (which the writer makes anew) are not copied: waam writes none.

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
        write!(
            f,
            "wrote {} ({} bytes): {rows} rows of {} topics and {} attachments from {}",
            self.output.display(),
            self.bytes,
            self.topics.len(),
            self.attachments,
            self.input.display()
        )?;
        for (topic, k) in &self.topics {
            write!(f, "\n  {topic}: {} rows in {} messages ({} cut)", k.rows, k.messages, k.cut)?;
        }
        Ok(())
    }
}

/// Writes the rows of `input` that `opts` keeps to `output`.
pub fn filter(input: &Path, output: &Path, opts: &FilterOptions) -> Result<FilterReport> {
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
    let report = staged(output, "filtering", |staging| write(&reader, &infos, staging, opts))?;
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
    let mut copy = Copier::new(&writer);
    for info in infos {
        if !opts.topics.is_empty() && !opts.topics.contains(&info.topic) {
            continue;
        }
        let channel = reader.channel(&info.topic)?.id;
        copy.register(reader, channel)?;
        let window = reader.log_window(info, opts.rows);
        for m in reader.messages(&[info.topic.as_str()], window)? {
            copy.message(reader, &m?, opts.rows)?;
        }
    }
    let attachments = copy.attachments(reader)?;
    let topics = copy.finish();
    writer.close()?;
    Ok(FilterReport {
        input: PathBuf::new(),
        output: PathBuf::new(),
        topics,
        attachments,
        bytes: 0,
    })
}

/// Copies messages of one or more logs into a writer: a publisher per topic (one schema a
/// topic), messages whole or cut to a window of row time, attachments once each.
struct Copier<'w> {
    writer: &'w LogWriter,
    /// By topic: the schema's name and its publisher.
    publishers: BTreeMap<String, (String, crate::log::RawPublisher)>,
    /// By (log, channel): its decoder and topic.
    decoders: BTreeMap<(PathBuf, u16), (BatchDecoder, String)>,
    kept: BTreeMap<String, TopicKept>,
    attached: BTreeMap<String, (PathBuf, Vec<u8>)>,
}

impl<'w> Copier<'w> {
    fn new(writer: &'w LogWriter) -> Self {
        Copier {
            writer,
            publishers: BTreeMap::new(),
            decoders: BTreeMap::new(),
            kept: BTreeMap::new(),
            attached: BTreeMap::new(),
        }
    }

    fn corrupt(reader: &LogReader, what: String) -> Error {
        Error::Corrupt { path: reader.path().to_path_buf(), offset: 0, what }
    }

    /// Registers `reader`'s channel `id` (its topic's publisher, made once).
    fn register(&mut self, reader: &LogReader, id: u16) -> Result<()> {
        let key = (reader.path().to_path_buf(), id);
        if self.decoders.contains_key(&key) {
            return Ok(());
        }
        let channel = reader
            .channels
            .get(&id)
            .ok_or_else(|| Self::corrupt(reader, format!("a message on unknown channel {id}")))?;
        let topic = channel.topic.clone();
        let schema = reader.schemas.get(&channel.schema_id).ok_or_else(|| {
            Self::corrupt(reader, format!("{topic}: its schema record is missing"))
        })?;
        let decoder = BatchDecoder::new(&schema.data)
            .map_err(|e| Self::corrupt(reader, format!("{topic}: schema {}: {e}", schema.name)))?;
        match self.publishers.get(&topic) {
            Some((name, _)) if name != &schema.name => {
                return Err(Error::Invalid(format!(
                    "{}: {topic} has schema {}, another log has it with {name}",
                    reader.path().display(),
                    schema.name
                )));
            }
            Some(_) => {}
            None => {
                let compression =
                    topics::by_name(&topic).map_or(topics::Compression::Zstd, |t| t.compression);
                let p = self.writer.raw_publisher(
                    &topic,
                    &schema.name,
                    decoder.schema(),
                    compression,
                )?;
                self.publishers.insert(topic.clone(), (schema.name.clone(), p));
                self.kept.entry(topic.clone()).or_default();
            }
        }
        self.decoders.insert(key, (decoder, topic));
        Ok(())
    }

    /// Copies `m` (of `reader`) with its rows in `rows`: whole when all are, cut when some
    /// are, not at all when none are.
    fn message(
        &mut self,
        reader: &LogReader,
        m: &crate::log::MessageRef,
        rows: TimeRange,
    ) -> Result<()> {
        self.register(reader, m.header.channel_id)?;
        let key = (reader.path().to_path_buf(), m.header.channel_id);
        let Some((decoder, topic)) = self.decoders.get(&key) else { return Ok(()) };
        let batch = decoder.decode(&m.payload).map_err(|e| {
            Self::corrupt(
                reader,
                format!(
                    "{topic} message {}: Arrow IPC payload does not decode: {e}",
                    m.header.sequence
                ),
            )
        })?;
        let t_of = |b: &RecordBatch| {
            b.column_by_name("t_ns").and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
        };
        let t = t_of(&batch)
            .ok_or_else(|| Self::corrupt(reader, format!("{topic}: no t_ns column of Int64")))?;
        let inside: Vec<bool> = t
            .values()
            .iter()
            .map(|v| rows.start_ns.is_none_or(|s| *v >= s) && rows.end_ns.is_none_or(|e| *v < e))
            .collect();
        let n = inside.iter().filter(|x| **x).count();
        if n == 0 {
            return Ok(());
        }
        let span = |t: &Int64Array| {
            t.values().iter().fold((i64::MAX, i64::MIN), |(a, b), v| (a.min(*v), b.max(*v)))
        };
        let log_time = crate::Timestamp::from_mcap(m.header.log_time).0;
        let publish_time = crate::Timestamp::from_mcap(m.header.publish_time).0;
        let Some((_, publisher)) = self.publishers.get(topic) else { return Ok(()) };
        let k = self.kept.entry(topic.clone()).or_default();
        if n == batch.num_rows() {
            publisher.publish_encoded_blocking(
                m.payload.clone(),
                n as u32,
                span(&t),
                log_time,
                publish_time,
            )?;
        } else {
            let cut =
                arrow_select::filter::filter_record_batch(&batch, &BooleanArray::from(inside))
                    .map_err(|e| Self::corrupt(reader, format!("{topic}: {e}")))?;
            let t_cut = t_of(&cut)
                .ok_or_else(|| Self::corrupt(reader, format!("{topic}: no t_ns column")))?;
            let payload = crate::log::ipc::encode_batch(&cut)
                .map_err(|e| Error::Invalid(format!("{topic}: re-encoding a cut message: {e}")))?;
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
        Ok(())
    }

    /// `reader`'s attachments, each name once: the same name with other bytes in another log
    /// is an error naming both. Returns how many this log added.
    fn attachments(&mut self, reader: &LogReader) -> Result<usize> {
        let mut added = 0;
        for a in &reader.attachment_indexes {
            let Some(att) = reader.attachment(&a.name)? else { continue };
            match self.attached.get(&att.name) {
                Some((_, data)) if *data == att.data => continue,
                Some((from, _)) => {
                    return Err(Error::Invalid(format!(
                        "{}: attachment {} differs from {}'s",
                        reader.path().display(),
                        att.name,
                        from.display()
                    )));
                }
                None => {}
            }
            self.attached.insert(att.name.clone(), (reader.path().to_path_buf(), att.data.clone()));
            let t = crate::Timestamp::from_mcap(att.log_time).0;
            self.writer.attach(&att.name, &att.media_type, att.data, t)?;
            added += 1;
        }
        Ok(added)
    }

    fn finish(self) -> BTreeMap<String, TopicKept> {
        self.kept
    }
}

/// Writes `output` (refused if it exists) through a staging file `<output>.<what>` that
/// `write` fills with a [`LogWriter`]; renamed when whole, removed (with its `.part`) on error.
fn staged<T>(output: &Path, what: &str, write: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    if output.exists() {
        return Err(Error::io(
            output,
            std::io::Error::new(std::io::ErrorKind::AlreadyExists, "output exists; choose another"),
        ));
    }
    let mut staging = output.as_os_str().to_os_string();
    staging.push(format!(".{what}"));
    let staging = PathBuf::from(staging);
    match write(&staging) {
        Ok(r) => {
            std::fs::rename(&staging, output).map_err(|e| Error::io(output, e))?;
            Ok(r)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&staging);
            let _ = std::fs::remove_file(crate::log::writer::part_path(&staging));
            Err(e)
        }
    }
}

/// What `waam log merge` wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MergeReport {
    pub inputs: Vec<PathBuf>,
    pub output: PathBuf,
    pub topics: BTreeMap<String, TopicKept>,
    pub attachments: usize,
    pub bytes: u64,
}

impl std::fmt::Display for MergeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let rows: u64 = self.topics.values().map(|t| t.rows).sum();
        write!(
            f,
            "wrote {} ({} bytes): {rows} rows of {} topics and {} attachments from {} logs",
            self.output.display(),
            self.bytes,
            self.topics.len(),
            self.attachments,
            self.inputs.len()
        )?;
        for (topic, k) in &self.topics {
            write!(f, "\n  {topic}: {} rows in {} messages", k.rows, k.messages)?;
        }
        Ok(())
    }
}

/// Merges `inputs` into `output` in log-time order: a topic in several logs must have one
/// schema; attachments once each (the same name with other bytes is an error).
pub fn merge(inputs: &[PathBuf], output: &Path) -> Result<MergeReport> {
    if inputs.is_empty() {
        return Err(Error::Invalid("nothing to merge: name the logs".into()));
    }
    let readers: Vec<LogReader> = inputs.iter().map(LogReader::open).collect::<Result<_>>()?;
    let (topics, attachments) = staged(output, "merging", |staging| {
        let writer = LogWriter::create(staging, WriterOptions::default())?;
        let mut copy = Copier::new(&writer);
        for r in &readers {
            for id in r.channels.keys() {
                copy.register(r, *id)?;
            }
        }
        let mut streams = readers
            .iter()
            .map(|r| Ok((r, r.messages(&[], TimeRange::ALL)?.peekable())))
            .collect::<Result<Vec<_>>>()?;
        loop {
            // The input whose next message is the earliest (ties: the first input's).
            let mut next: Option<(usize, u64)> = None;
            for (i, (_, s)) in streams.iter_mut().enumerate() {
                let t = match s.peek() {
                    Some(Ok(m)) => m.header.log_time,
                    Some(Err(_)) => 0,
                    None => continue,
                };
                if next.is_none_or(|(_, best)| t < best) {
                    next = Some((i, t));
                }
            }
            let Some((i, _)) = next else { break };
            let (r, s) = &mut streams[i];
            if let Some(m) = s.next() {
                copy.message(r, &m?, TimeRange::ALL)?;
            }
        }
        let mut attachments = 0;
        for r in &readers {
            attachments += copy.attachments(r)?;
        }
        let topics = copy.finish();
        writer.close()?;
        Ok((topics, attachments))
    })?;
    let bytes = std::fs::metadata(output).map(|m| m.len()).unwrap_or(0);
    Ok(MergeReport {
        inputs: inputs.to_vec(),
        output: output.to_path_buf(),
        topics,
        attachments,
        bytes,
    })
}

/// The most pieces a split writes.
pub const MAX_PIECES: usize = 10_000;

/// How `waam log split` cuts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SplitBy {
    /// Windows of this much row time (ns) from the first row.
    Duration(i64),
    /// Pieces of about this many bytes (at chunk boundaries, from the chunk index).
    Bytes(u64),
}

/// What `waam log split` wrote: a piece per window that has rows.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SplitReport {
    pub input: PathBuf,
    pub dir: PathBuf,
    pub pieces: Vec<FilterReport>,
}

impl std::fmt::Display for SplitReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (n, from, to) = (self.pieces.len(), self.input.display(), self.dir.display());
        write!(f, "wrote {n} pieces of {from} into {to}")?;
        for p in &self.pieces {
            let rows: u64 = p.topics.values().map(|t| t.rows).sum();
            write!(f, "\n  {}: {rows} rows, {} bytes", p.output.display(), p.bytes)?;
        }
        Ok(())
    }
}

/// Splits `input` into `dir` (which must not exist; written as `<dir>.part` and renamed when
/// every piece is whole): `<stem>_0000.mcap`, ... each a window of row time with every topic
/// and all the attachments, so each is a log of its own. Together they hold every row once.
pub fn split(input: &Path, dir: &Path, by: SplitBy) -> Result<SplitReport> {
    if dir.exists() {
        return Err(Error::io(
            dir,
            std::io::Error::new(std::io::ErrorKind::AlreadyExists, "exists; give a new folder"),
        ));
    }
    let reader = LogReader::open(input)?;
    let infos = reader.topics()?;
    let start = crate::log::inspect::start_of(&infos).unwrap_or(0);
    let end = infos.iter().filter_map(|t| t.last_ns).max().unwrap_or(start).saturating_add(1);
    let mut cuts: Vec<i64> = match by {
        SplitBy::Duration(d) if d > 0 => (1..)
            .map(|k| start.saturating_add(d.saturating_mul(k)))
            .take_while(|t| *t < end)
            .take(MAX_PIECES)
            .collect(),
        SplitBy::Duration(d) => {
            return Err(Error::Invalid(format!("--every {d} ns: expected a positive duration")));
        }
        SplitBy::Bytes(0) => {
            return Err(Error::Invalid("--size 0: expected a positive size".into()));
        }
        SplitBy::Bytes(target) => {
            let mut chunks: Vec<&crate::log::records::ChunkIndex> =
                reader.chunk_indexes.iter().collect();
            chunks.sort_by_key(|c| c.message_start_time);
            let mut size = 0u64;
            let mut cuts = Vec::new();
            for c in chunks {
                if size >= target {
                    cuts.push(crate::Timestamp::from_mcap(c.message_start_time).0);
                    size = 0;
                }
                size += c.compressed_size;
            }
            cuts
        }
    };
    cuts.retain(|t| *t > start && *t < end);
    cuts.dedup();
    if cuts.len() >= MAX_PIECES {
        return Err(Error::Invalid(format!(
            "{}: that would write {} pieces (at most {MAX_PIECES}): give a longer --every or a larger --size",
            input.display(),
            cuts.len() + 1
        )));
    }
    // The first piece also holds the rows before the log's start (a plan's timeless rows,
    // stamped 0), the last those after: every row is in one piece.
    let starts = std::iter::once(None).chain(cuts.iter().map(|&t| Some(t)));
    let ends = cuts.iter().map(|&t| Some(t)).chain(std::iter::once(None));
    let windows: Vec<TimeRange> =
        starts.zip(ends).map(|(start_ns, end_ns)| TimeRange { start_ns, end_ns }).collect();
    let stem = input.file_stem().map_or("log".into(), |s| s.to_string_lossy().into_owned());
    let mut part = dir.as_os_str().to_os_string();
    part.push(".part");
    let part = PathBuf::from(part);
    let _ = std::fs::remove_dir_all(&part);
    std::fs::create_dir_all(&part).map_err(|e| Error::io(&part, e))?;
    let written = (|| {
        let mut pieces = Vec::new();
        for w in &windows {
            let name = format!("{stem}_{:04}.mcap", pieces.len());
            let r =
                filter(input, &part.join(&name), &FilterOptions { topics: Vec::new(), rows: *w })?;
            if r.topics.values().all(|t| t.rows == 0) {
                std::fs::remove_file(part.join(&name))
                    .map_err(|e| Error::io(part.join(&name), e))?;
                continue;
            }
            pieces.push(FilterReport { output: dir.join(name), ..r });
        }
        Ok(pieces)
    })();
    let pieces = match written {
        Ok(p) => p,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&part);
            return Err(e);
        }
    };
    std::fs::rename(&part, dir).map_err(|e| Error::io(dir, e))?;
    Ok(SplitReport { input: input.to_path_buf(), dir: dir.to_path_buf(), pieces })
}
