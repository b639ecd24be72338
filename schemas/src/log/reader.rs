//! Reading logs through their summary: topics, attachments, and time-ordered message
//! streams that decompress one chunk at a time (memory does not grow with the file).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;

use crate::log::ipc::BatchDecoder;
use crate::log::records::{
    self, Attachment, AttachmentIndex, Channel, ChunkHeader, ChunkIndex, Dec, FOOTER_RECORD_LEN,
    Footer, MAGIC, MessageHeader, Metadata, MetadataIndex, Schema, Statistics, op,
};
use crate::rows::Row;
use crate::topics;
use crate::{Error, Result};

/// A half-open range of log times, `[start_ns, end_ns)`; `None` is unbounded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TimeRange {
    pub start_ns: Option<i64>,
    pub end_ns: Option<i64>,
}

impl TimeRange {
    /// Everything.
    pub const ALL: TimeRange = TimeRange { start_ns: None, end_ns: None };

    pub fn contains(&self, t: u64) -> bool {
        let t = i64::try_from(t).unwrap_or(i64::MAX);
        self.start_ns.is_none_or(|s| t >= s) && self.end_ns.is_none_or(|e| t < e)
    }

    /// Does `[start, end]` (inclusive, a chunk's span) overlap the range?
    pub fn overlaps(&self, start: u64, end: u64) -> bool {
        let start = i64::try_from(start).unwrap_or(i64::MAX);
        let end = i64::try_from(end).unwrap_or(i64::MAX);
        self.start_ns.is_none_or(|s| end >= s) && self.end_ns.is_none_or(|e| start < e)
    }
}

/// One topic of a log, from its summary.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TopicInfo {
    pub channel_id: u16,
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    /// Rows, when the log carries waam's topic statistics.
    pub rows: Option<u64>,
    /// First and last row time (`t_ns`) or, lacking statistics, message log time.
    pub first_ns: Option<i64>,
    pub last_ns: Option<i64>,
    /// Rows (or messages) per second over the span.
    pub rate_hz: Option<f64>,
    /// At most how far a message's log time lies after its first row and before its last
    /// (from waam's topic statistics): see [`LogReader::log_window`].
    pub max_lag_ns: Option<i64>,
    pub max_lead_ns: Option<i64>,
}

/// One message as read from a chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageRef {
    pub header: MessageHeader,
    pub payload: Vec<u8>,
}

/// Random access to a log's bytes: a local file (`pread`), or whatever else holds them (an
/// object store's ranged reads, in `waam-analysis`). The reader asks for the footer, the
/// summary and then only the chunks a read needs, each in one call.
pub trait Source: Send + Sync + std::fmt::Debug {
    /// Fills `buf` with the bytes from `offset`.
    fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()>;
    /// The length in bytes.
    fn size(&self) -> std::io::Result<u64>;
}

impl Source for File {
    fn read_exact_at(&self, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
        FileExt::read_exact_at(self, buf, offset)
    }

    fn size(&self) -> std::io::Result<u64> {
        Ok(self.metadata()?.len())
    }
}

/// A log opened through its summary.
#[derive(Debug)]
pub struct LogReader {
    path: PathBuf,
    file: Box<dyn Source>,
    len: u64,
    pub profile: String,
    pub library: String,
    pub schemas: BTreeMap<u16, Schema>,
    pub channels: BTreeMap<u16, Channel>,
    pub statistics: Option<Statistics>,
    pub chunk_indexes: Vec<ChunkIndex>,
    pub attachment_indexes: Vec<AttachmentIndex>,
    pub metadata_indexes: Vec<MetadataIndex>,
    /// Where the summary starts (the DataEnd record ends there).
    pub summary_start: u64,
    /// Chunks read (decompressed) since the log was opened: what a query cost.
    chunks_read: std::sync::atomic::AtomicU64,
}

impl LogReader {
    /// Opens a log and reads its summary. A file that is not MCAP, is cut short or has a
    /// damaged summary gives an error naming the file and what is wrong.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::open(&path).map_err(|e| Error::io(&path, e))?;
        Self::open_source(path, Box::new(file))
    }

    /// Opens the log whose bytes `file` holds; `path` names it in errors and in [`Self::path`]
    /// (an `s3://...` URL for an object, say).
    pub fn open_source(path: PathBuf, file: Box<dyn Source>) -> Result<Self> {
        let len = file.size().map_err(|e| Error::io(&path, e))?;
        check_magic(&path, &*file, len)?;
        let corrupt =
            |offset: u64, what: String| Error::Corrupt { path: path.clone(), offset, what };
        let truncated =
            |what: &str| Error::Truncated { path: path.clone(), len, what: what.into() };

        let tail_len = (FOOTER_RECORD_LEN + MAGIC.len()) as u64;
        if len < MAGIC.len() as u64 + tail_len {
            return Err(truncated("too short to hold a footer"));
        }
        let mut tail = vec![0; tail_len as usize];
        read_at(&path, &*file, len - tail_len, &mut tail)?;
        if tail[FOOTER_RECORD_LEN..] != MAGIC {
            return Err(truncated("no closing magic, so no footer or summary"));
        }
        let footer_offset = len - tail_len;
        let (opcode, body) = Dec::new(&tail[..FOOTER_RECORD_LEN])
            .record()
            .map_err(|e| corrupt(footer_offset, format!("footer: {e}")))?;
        if opcode != op::FOOTER {
            return Err(corrupt(
                footer_offset,
                format!("expected a Footer record, found opcode {opcode:#04x}"),
            ));
        }
        let footer = Footer::decode(body).map_err(|e| corrupt(footer_offset, e.to_string()))?;
        if footer.summary_start == 0 {
            return Err(corrupt(
                footer_offset,
                "the file has no summary section (unindexed); `waam log recover` indexes it".into(),
            ));
        }
        if footer.summary_start > footer_offset
            || (footer.summary_offset_start != 0
                && (footer.summary_offset_start < footer.summary_start
                    || footer.summary_offset_start > footer_offset))
        {
            return Err(corrupt(
                footer_offset,
                format!(
                    "footer offsets out of range (summary_start {}, summary_offset_start {}, footer at {footer_offset})",
                    footer.summary_start, footer.summary_offset_start
                ),
            ));
        }
        let mut summary = vec![0; (footer_offset - footer.summary_start) as usize];
        read_at(&path, &*file, footer.summary_start, &mut summary)?;
        if footer.summary_crc != 0 {
            let mut h = crc32fast::Hasher::new();
            h.update(&summary);
            h.update(&tail[..FOOTER_RECORD_LEN - 4]);
            let calculated = h.finalize();
            if calculated != footer.summary_crc {
                return Err(corrupt(
                    footer.summary_start,
                    format!(
                        "summary CRC failed (expected {:08X}, got {calculated:08X})",
                        footer.summary_crc
                    ),
                ));
            }
        }
        let mut reader = LogReader {
            path: path.clone(),
            file,
            len,
            profile: String::new(),
            library: String::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            statistics: None,
            chunk_indexes: Vec::new(),
            attachment_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            summary_start: footer.summary_start,
            chunks_read: Default::default(),
        };
        // Chunk indexes are most of a long log's summary: count them first and reserve once.
        let mut d = Dec::new(&summary);
        let mut n_chunks = 0usize;
        while let Ok((opcode, _)) = d.record() {
            n_chunks += usize::from(opcode == op::CHUNK_INDEX);
        }
        reader.chunk_indexes.reserve_exact(n_chunks);
        let mut d = Dec::new(&summary);
        while !d.is_empty() {
            let at = footer.summary_start + d.pos() as u64;
            let (opcode, body) = d.record().map_err(|e| corrupt(at, format!("summary: {e}")))?;
            let bad = |e: records::DecodeError| corrupt(at, e.to_string());
            match opcode {
                op::SCHEMA => {
                    let s = Schema::decode(body).map_err(bad)?;
                    reader.schemas.insert(s.id, s);
                }
                op::CHANNEL => {
                    let c = Channel::decode(body).map_err(bad)?;
                    reader.channels.insert(c.id, c);
                }
                op::STATISTICS => reader.statistics = Some(Statistics::decode(body).map_err(bad)?),
                op::CHUNK_INDEX => {
                    reader.chunk_indexes.push(ChunkIndex::decode(body).map_err(bad)?)
                }
                op::ATTACHMENT_INDEX => {
                    reader.attachment_indexes.push(AttachmentIndex::decode(body).map_err(bad)?)
                }
                op::METADATA_INDEX => {
                    reader.metadata_indexes.push(MetadataIndex::decode(body).map_err(bad)?)
                }
                _ => {} // summary offsets and records of later spec versions
            }
        }
        for c in reader.channels.values() {
            if c.schema_id != 0 && !reader.schemas.contains_key(&c.schema_id) {
                return Err(corrupt(
                    footer.summary_start,
                    format!(
                        "channel {} refers to schema {} which is not in the summary",
                        c.topic, c.schema_id
                    ),
                ));
            }
        }
        for ci in &reader.chunk_indexes {
            if ci.chunk_start_offset.saturating_add(ci.chunk_length) > footer.summary_start {
                return Err(corrupt(
                    footer.summary_start,
                    format!(
                        "chunk index points past the data section (chunk at {})",
                        ci.chunk_start_offset
                    ),
                ));
            }
        }
        // Unstable (no buffer of half the indexes): the offsets make every key distinct.
        reader.chunk_indexes.sort_unstable_by_key(|c| (c.message_start_time, c.chunk_start_offset));
        reader.read_header()?;
        Ok(reader)
    }

    fn read_header(&mut self) -> Result<()> {
        let mut prefix = [0u8; records::RECORD_PREFIX];
        read_at(&self.path, &*self.file, MAGIC.len() as u64, &mut prefix)?;
        let len = u64::from_le_bytes(prefix[1..].try_into().expect("8 bytes"));
        if prefix[0] != op::HEADER || len > 1 << 20 {
            return Err(Error::Corrupt {
                path: self.path.clone(),
                offset: MAGIC.len() as u64,
                what: "expected a Header record after the magic".into(),
            });
        }
        let mut body = vec![0; len as usize];
        read_at(&self.path, &*self.file, (MAGIC.len() + records::RECORD_PREFIX) as u64, &mut body)?;
        let mut d = Dec::new(&body);
        let bad = |e: records::DecodeError| Error::Corrupt {
            path: self.path.clone(),
            offset: MAGIC.len() as u64,
            what: format!("header: {e}"),
        };
        self.profile = d.str("header profile").map_err(bad)?;
        self.library = d.str("header library").map_err(bad)?;
        Ok(())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// File size in bytes.
    pub fn len_bytes(&self) -> u64 {
        self.len
    }

    /// Fails with [`Error::UnknownSchema`] if a channel's schema is not one this build reads:
    /// a catalogue schema at another version, or a non-Arrow encoding.
    pub fn verify_schemas(&self) -> Result<()> {
        for c in self.channels.values() {
            let schema = self.schemas.get(&c.schema_id);
            let name = schema.map_or("", |s| s.name.as_str());
            let known = |base: &str| {
                topics::CATALOGUE
                    .iter()
                    .filter(|t| t.schema == base)
                    .map(|t| t.schema_name())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let encoding_ok = c.message_encoding == crate::log::ARROW_ENCODING
                && schema.is_some_and(|s| s.encoding == crate::log::ARROW_ENCODING);
            let unknown = |known: String| Error::UnknownSchema {
                path: self.path.clone(),
                topic: c.topic.clone(),
                found: format!("{name} ({} encoding)", c.message_encoding),
                known,
            };
            if !encoding_ok {
                return Err(unknown("arrow-encoded schemas".into()));
            }
            match topics::split_schema_name(name) {
                None => return Err(unknown("name/version schema names".into())),
                Some((base, version)) => {
                    if let Some(t) = topics::by_schema(base)
                        && t.version != version
                    {
                        return Err(unknown(known(base)));
                    }
                }
            }
        }
        Ok(())
    }

    /// The channel of `topic`.
    pub fn channel(&self, topic: &str) -> Result<&Channel> {
        self.channels.values().find(|c| c.topic == topic).ok_or_else(|| Error::NoSuchTopic {
            path: self.path.clone(),
            topic: topic.to_string(),
            known: self.channels.values().map(|c| c.topic.as_str()).collect::<Vec<_>>().join(", "),
        })
    }

    /// The decoder of a channel's payloads.
    pub fn decoder(&self, channel_id: u16) -> Result<BatchDecoder> {
        let c = self
            .channels
            .get(&channel_id)
            .ok_or_else(|| Error::Invalid(format!("no channel {channel_id}")))?;
        let s = self.schemas.get(&c.schema_id).ok_or_else(|| Error::Corrupt {
            path: self.path.clone(),
            offset: self.summary_start,
            what: format!("channel {} has no schema", c.topic),
        })?;
        BatchDecoder::new(&s.data).map_err(|e| Error::Corrupt {
            path: self.path.clone(),
            offset: self.summary_start,
            what: format!("schema {} of {}: not an Arrow IPC schema message: {e}", s.name, c.topic),
        })
    }

    /// A metadata record by name.
    pub fn metadata(&self, name: &str) -> Result<Option<Metadata>> {
        let Some(idx) = self.metadata_indexes.iter().find(|m| m.name == name) else {
            return Ok(None);
        };
        let body = self.record_at(idx.offset, idx.length, op::METADATA)?;
        Metadata::decode(&body).map(Some).map_err(|e| self.corrupt(idx.offset, e.to_string()))
    }

    /// An attachment by name (CRC checked).
    pub fn attachment(&self, name: &str) -> Result<Option<Attachment>> {
        let Some(idx) = self.attachment_indexes.iter().find(|a| a.name == name) else {
            return Ok(None);
        };
        let body = self.record_at(idx.offset, idx.length, op::ATTACHMENT)?;
        Attachment::decode(&body).map(Some).map_err(|e| self.corrupt(idx.offset, e.to_string()))
    }

    /// Topics with message counts, rows, time spans and rates.
    pub fn topics(&self) -> Result<Vec<TopicInfo>> {
        let stats = self.metadata(crate::log::TOPIC_STATS_METADATA)?;
        let counts = self.statistics.as_ref().map(|s| &s.channel_message_counts);
        let mut spans: BTreeMap<u16, (u64, u64)> = BTreeMap::new();
        for ci in &self.chunk_indexes {
            for ch in ci.message_index_offsets.keys() {
                let e = spans.entry(*ch).or_insert((u64::MAX, 0));
                e.0 = e.0.min(ci.message_start_time);
                e.1 = e.1.max(ci.message_end_time);
            }
        }
        Ok(self
            .channels
            .values()
            .map(|c| {
                let get = |k: &str| {
                    stats
                        .as_ref()
                        .and_then(|m| m.metadata.get(&format!("{}.{k}", c.topic)))
                        .and_then(|v| v.parse::<i64>().ok())
                };
                let messages = counts.and_then(|m| m.get(&c.id)).copied().unwrap_or(0);
                let rows = get("rows").map(|r| r as u64);
                let (first_ns, last_ns) = match (get("first_t_ns"), get("last_t_ns")) {
                    (Some(a), Some(b)) => (Some(a), Some(b)),
                    _ => spans
                        .get(&c.id)
                        .map_or((None, None), |(a, b)| (Some(*a as i64), Some(*b as i64))),
                };
                let n = rows.unwrap_or(messages);
                let rate_hz = match (first_ns, last_ns) {
                    (Some(a), Some(b)) if b > a && n > 1 => {
                        Some((n - 1) as f64 / ((b - a) as f64 * 1e-9))
                    }
                    _ => None,
                };
                TopicInfo {
                    max_lag_ns: get("max_lag_ns"),
                    max_lead_ns: get("max_lead_ns"),
                    channel_id: c.id,
                    topic: c.topic.clone(),
                    schema: self
                        .schemas
                        .get(&c.schema_id)
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    messages,
                    rows,
                    first_ns,
                    last_ns,
                    rate_hz,
                }
            })
            .collect())
    }

    /// Messages of `topics` (all when empty) in `range`, in log-time order.
    pub fn messages(&self, topics: &[&str], range: TimeRange) -> Result<Messages<'_>> {
        let (channels, pending) = self.plan_messages(topics, range)?;
        Ok(MessagesOf { reader: self, pending, active: Vec::new(), channels, range, failed: false })
    }

    /// [`LogReader::messages`] owning its reader: for a stream that outlives the borrow (a
    /// query engine's partition).
    pub fn messages_owned(
        self: &std::sync::Arc<Self>,
        topics: &[&str],
        range: TimeRange,
    ) -> Result<MessagesOf<std::sync::Arc<LogReader>>> {
        let (channels, pending) = self.plan_messages(topics, range)?;
        Ok(MessagesOf {
            reader: self.clone(),
            pending,
            active: Vec::new(),
            channels,
            range,
            failed: false,
        })
    }

    /// `window` cut into at most `parts` consecutive, disjoint log-time windows that together
    /// cover it, each over about as many of the chunks holding `topic` in it (at least
    /// `min_chunks` each): the messages of each can be read apart, on another core, and
    /// together they are [`LogReader::messages`] of the whole. A chunk spanning a cut is read
    /// by both sides (each keeps its own messages).
    pub fn split_window(
        &self,
        topic: &str,
        window: TimeRange,
        parts: usize,
        min_chunks: usize,
    ) -> Result<Vec<TimeRange>> {
        let (_, chunks) = self.plan_messages(&[topic], window)?;
        let parts = parts.min(chunks.len() / min_chunks.max(1)).max(1);
        let mut cuts: Vec<i64> = (1..parts)
            .map(|i| {
                let t = chunks[i * chunks.len() / parts].message_start_time;
                i64::try_from(t).unwrap_or(i64::MAX)
            })
            .filter(|&t| {
                window.start_ns.is_none_or(|s| t > s) && window.end_ns.is_none_or(|e| t < e)
            })
            .collect();
        cuts.sort_unstable();
        cuts.dedup();
        let starts = std::iter::once(window.start_ns).chain(cuts.iter().map(|&t| Some(t)));
        let ends = cuts.iter().map(|&t| Some(t)).chain(std::iter::once(window.end_ns));
        Ok(starts.zip(ends).map(|(start_ns, end_ns)| TimeRange { start_ns, end_ns }).collect())
    }

    /// The channels of `topics` and, in file order, the chunks that may hold their messages
    /// in `range` (chunk index: time span and channels).
    fn plan_messages(
        &self,
        topics: &[&str],
        range: TimeRange,
    ) -> Result<(BTreeSet<u16>, VecDeque<ChunkIndex>)> {
        let channels: BTreeSet<u16> = if topics.is_empty() {
            self.channels.keys().copied().collect()
        } else {
            topics.iter().map(|t| self.channel(t).map(|c| c.id)).collect::<Result<_>>()?
        };
        let pending = self
            .chunk_indexes
            .iter()
            .filter(|ci| range.overlaps(ci.message_start_time, ci.message_end_time))
            .filter(|ci| {
                ci.message_index_offsets.keys().any(|k| channels.contains(k))
                    || ci.message_index_offsets.is_empty()
            })
            .cloned()
            .collect();
        Ok((channels, pending))
    }

    /// Record batches of one topic in `range`, in log-time order.
    pub fn batches(
        &self,
        topic: &str,
        range: TimeRange,
    ) -> Result<impl Iterator<Item = Result<RecordBatch>> + '_> {
        let channel = self.channel(topic)?.id;
        let decoder = self.decoder(channel)?;
        let path = self.path.clone();
        let topic = topic.to_string();
        Ok(self.messages(&[topic.as_str()], range)?.map(move |m| {
            let m = m?;
            decoder.decode(&m.payload).map_err(|e| Error::Corrupt {
                path: path.clone(),
                offset: 0,
                what: format!(
                    "{topic} message {}: Arrow IPC payload does not decode: {e}",
                    m.header.sequence
                ),
            })
        }))
    }

    /// All rows of `R`'s topic in `range` (checks the schema version).
    pub fn read_rows<R: Row>(&self, range: TimeRange) -> Result<Vec<R>> {
        let mut rows = Vec::new();
        for b in self.row_batches::<R>(range)? {
            rows.extend(b?);
        }
        Ok(rows)
    }

    /// The rows of `R`'s topic in `range` a message at a time, in log-time order (checks the
    /// schema version): memory for one message, not the whole topic.
    pub fn row_batches<R: Row>(
        &self,
        range: TimeRange,
    ) -> Result<impl Iterator<Item = Result<Vec<R>>> + '_> {
        let c = self.channel(R::TOPIC.name)?;
        let found = self.schemas.get(&c.schema_id).map(|s| s.name.clone()).unwrap_or_default();
        if found != R::TOPIC.schema_name() {
            return Err(Error::UnknownSchema {
                path: self.path.clone(),
                topic: c.topic.clone(),
                found,
                known: R::TOPIC.schema_name(),
            });
        }
        Ok(self.batches(R::TOPIC.name, range)?.map(|b| R::from_batch(&b?)))
    }

    /// Chunks read and decompressed through this reader so far.
    pub fn chunks_read(&self) -> u64 {
        self.chunks_read.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The log-time window whose messages can hold rows of `topic` with `t_ns` in `rows`:
    /// the row window widened by the topic's recorded lag and lead. Without those statistics
    /// (a log from another writer) anything may hold anything: the whole log.
    pub fn log_window(&self, topic: &TopicInfo, rows: TimeRange) -> TimeRange {
        match (topic.max_lag_ns, topic.max_lead_ns) {
            (Some(lag), Some(lead)) => TimeRange {
                start_ns: rows.start_ns.map(|s| s.saturating_sub(lead.max(0))),
                end_ns: rows.end_ns.map(|e| e.saturating_add(lag.max(0)).saturating_add(1)),
            },
            _ => TimeRange::ALL,
        }
    }

    /// Reads and checks the chunk of `index`: its decompressed records.
    pub fn read_chunk(&self, index: &ChunkIndex) -> Result<Vec<u8>> {
        self.chunks_read.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let body = self.record_at(index.chunk_start_offset, index.chunk_length, op::CHUNK)?;
        let at = index.chunk_start_offset;
        let (header, data) =
            ChunkHeader::decode(&body).map_err(|e| self.corrupt(at, format!("chunk: {e}")))?;
        decode_chunk_records(&header, data).map_err(|what| self.corrupt(at, what))
    }

    fn corrupt(&self, offset: u64, what: String) -> Error {
        Error::Corrupt { path: self.path.clone(), offset, what }
    }

    /// The body of the record at `offset` whose whole length (prefix included) is `length`.
    fn record_at(&self, offset: u64, length: u64, opcode: u8) -> Result<Vec<u8>> {
        if length < records::RECORD_PREFIX as u64 || offset.saturating_add(length) > self.len {
            return Err(self.corrupt(
                offset,
                format!("{} record of {length} bytes does not fit the file", op::name(opcode)),
            ));
        }
        let mut buf = vec![0; length as usize];
        read_at(&self.path, &*self.file, offset, &mut buf)?;
        let (found, body) =
            Dec::new(&buf).record().map_err(|e| self.corrupt(offset, e.to_string()))?;
        if found != opcode {
            return Err(self.corrupt(
                offset,
                format!(
                    "expected a {} record, found {} ({found:#04x})",
                    op::name(opcode),
                    op::name(found)
                ),
            ));
        }
        Ok(body.to_vec())
    }
}

/// Decompresses a chunk's records and checks size and CRC.
pub fn decode_chunk_records(
    header: &ChunkHeader,
    data: &[u8],
) -> std::result::Result<Vec<u8>, String> {
    let records = records::decompress(&header.compression, data, header.uncompressed_size)
        .map_err(|e| format!("chunk does not decompress: {e}"))?;
    if header.uncompressed_crc != 0 {
        let calculated = crc32fast::hash(&records);
        if calculated != header.uncompressed_crc {
            return Err(format!(
                "chunk CRC failed (expected {:08X}, got {calculated:08X})",
                header.uncompressed_crc
            ));
        }
    }
    Ok(records)
}

pub(crate) fn read_at(path: &Path, file: &dyn Source, offset: u64, buf: &mut [u8]) -> Result<()> {
    file.read_exact_at(buf, offset).map_err(|e| Error::io(path, e))
}

pub(crate) fn check_magic(path: &Path, file: &dyn Source, len: u64) -> Result<()> {
    let mut magic = [0u8; 8];
    let n = (len.min(8)) as usize;
    read_at(path, file, 0, &mut magic[..n])?;
    if n < 8 || magic != MAGIC {
        let found = if n == 0 {
            "an empty file".to_string()
        } else {
            magic[..n].iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(" ")
        };
        return Err(Error::NotMcap { path: path.to_path_buf(), found });
    }
    Ok(())
}

struct ActiveChunk {
    records: Vec<u8>,
    /// (log_time, offset) of wanted messages, sorted by log time (stable: file order on ties).
    entries: Vec<(u64, usize)>,
    next: usize,
}

/// [`MessagesOf`] borrowing its reader.
pub type Messages<'a> = MessagesOf<&'a LogReader>;

/// Iterator over messages in log-time order across (possibly overlapping) chunks. Holds at
/// most the chunks that overlap the current time: one per compression class in waam logs.
pub struct MessagesOf<R> {
    reader: R,
    pending: VecDeque<ChunkIndex>,
    active: Vec<ActiveChunk>,
    channels: BTreeSet<u16>,
    range: TimeRange,
    failed: bool,
}

impl<R> std::fmt::Debug for MessagesOf<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Messages")
            .field("pending", &self.pending.len())
            .field("active", &self.active.len())
            .finish()
    }
}

impl<R: std::ops::Deref<Target = LogReader>> MessagesOf<R> {
    fn open(&mut self, index: &ChunkIndex) -> Result<()> {
        let records = self.reader.read_chunk(index)?;
        let mut entries = Vec::new();
        let mut d = Dec::new(&records);
        while !d.is_empty() {
            let at = d.pos();
            let (opcode, body) = d.record().map_err(|e| {
                self.reader.corrupt(index.chunk_start_offset, format!("in chunk: {e}"))
            })?;
            if opcode == op::MESSAGE {
                let (h, _) = MessageHeader::decode(body).map_err(|e| {
                    self.reader.corrupt(index.chunk_start_offset, format!("in chunk: {e}"))
                })?;
                if self.channels.contains(&h.channel_id) && self.range.contains(h.log_time) {
                    entries.push((h.log_time, at));
                }
            }
        }
        entries.sort_by_key(|e| e.0);
        if !entries.is_empty() {
            self.active.push(ActiveChunk { records, entries, next: 0 });
        }
        Ok(())
    }
}

impl<R: std::ops::Deref<Target = LogReader>> Iterator for MessagesOf<R> {
    type Item = Result<MessageRef>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            let best = self.active.iter().enumerate().map(|(i, c)| (c.entries[c.next].0, i)).min();
            if let Some(next) = self.pending.front()
                && best.is_none_or(|(t, _)| next.message_start_time <= t)
            {
                let next = self.pending.pop_front().expect("front exists");
                if let Err(e) = self.open(&next) {
                    self.failed = true;
                    return Some(Err(e));
                }
                continue;
            }
            let (_, i) = best?;
            let chunk = &mut self.active[i];
            let (_, at) = chunk.entries[chunk.next];
            chunk.next += 1;
            let (_, body) = Dec::new(&chunk.records[at..])
                .record()
                .expect("record was parsed when the chunk opened");
            let (header, payload) =
                MessageHeader::decode(body).expect("header was parsed when the chunk opened");
            let msg = MessageRef { header, payload: payload.to_vec() };
            if chunk.next == chunk.entries.len() {
                self.active.swap_remove(i);
            }
            return Some(Ok(msg));
        }
    }
}
