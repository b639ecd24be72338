//! The low-level MCAP file writer shared by the live writer thread and recovery: it appends
//! records to a file, keeps the data-section CRC and the summary, and closes the file with
//! summary, summary offsets and footer. No threads, no clocks.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::log::ipc::Payload;
use crate::log::records::{
    self, Attachment, AttachmentIndex, Channel, ChunkHeader, ChunkIndex, Enc, MAGIC, MessageHeader,
    Metadata, MetadataIndex, Schema, Statistics, op,
};
use crate::topics::Compression;
use crate::{Error, Result};

/// Messages of one chunk being built, uncompressed, with their index. Payloads are kept as
/// they arrived (no copy); the chunk CRC is computed as they come in.
#[derive(Debug)]
pub struct ChunkBuilder {
    pub compression: Compression,
    /// Message record headers (opcode, length, channel, sequence, times), back to back.
    heads: Vec<u8>,
    payloads: Vec<Payload>,
    len: usize,
    crc: crc32fast::Hasher,
    start_time: u64,
    end_time: u64,
    index: BTreeMap<u16, Vec<(u64, u64)>>,
    messages: u64,
}

/// Bytes of a message record before its payload.
/// Chunk index records kept in memory before they move to the spill file.
const INDEX_SPILL_BYTES: usize = 1 << 20;

/// A compression buffer grown past this by one outsized chunk is let go after it.
const KEEP_BUFFER_BYTES: usize = 8 << 20;

const MESSAGE_RECORD_HEAD: usize = records::RECORD_PREFIX + records::MESSAGE_HEADER_LEN;

impl ChunkBuilder {
    pub fn new(compression: Compression) -> Self {
        ChunkBuilder {
            compression,
            heads: Vec::new(),
            payloads: Vec::new(),
            len: 0,
            crc: crc32fast::Hasher::new(),
            start_time: u64::MAX,
            end_time: 0,
            index: BTreeMap::new(),
            messages: 0,
        }
    }

    /// Appends one message.
    pub fn push(&mut self, header: &MessageHeader, payload: Payload) {
        let offset = self.len as u64;
        let at = self.heads.len();
        header.encode(&[], &mut self.heads);
        // The record length covers the payload too.
        let record_len = (records::MESSAGE_HEADER_LEN + payload.len()) as u64;
        self.heads[at + 1..at + 9].copy_from_slice(&record_len.to_le_bytes());
        self.crc.update(&self.heads[at..]);
        self.crc.update(&payload.head);
        self.crc.update(&payload.body);
        self.len += MESSAGE_RECORD_HEAD + payload.len();
        self.payloads.push(payload);
        self.index.entry(header.channel_id).or_default().push((header.log_time, offset));
        self.start_time = self.start_time.min(header.log_time);
        self.end_time = self.end_time.max(header.log_time);
        self.messages += 1;
    }

    pub fn is_empty(&self) -> bool {
        self.messages == 0
    }

    /// Uncompressed bytes so far.
    pub fn len_bytes(&self) -> usize {
        self.len
    }

    /// Span of log times in the chunk (ns).
    pub fn span_ns(&self) -> u64 {
        if self.is_empty() { 0 } else { self.end_time - self.start_time }
    }

    /// The uncompressed records, piece by piece, in order.
    fn pieces(&self) -> impl Iterator<Item = &[u8]> {
        self.payloads.iter().enumerate().flat_map(|(i, p)| {
            let head = &self.heads[i * MESSAGE_RECORD_HEAD..(i + 1) * MESSAGE_RECORD_HEAD];
            [head, p.head.as_slice(), p.body.as_slice()]
        })
    }
}

/// What [`McapSink::finish`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SinkSummary {
    pub bytes: u64,
    pub messages: u64,
    pub chunks: u32,
    pub channel_message_counts: BTreeMap<u16, u64>,
}

/// An MCAP file being written.
pub struct McapSink {
    path: PathBuf,
    out: BufWriter<File>,
    pos: u64,
    data_crc: crc32fast::Hasher,
    scratch: Vec<u8>,
    compressed: Vec<u8>,
    zstd: zstd::bulk::Compressor<'static>,
    schemas: Vec<Schema>,
    channels: Vec<Channel>,
    /// The summary's chunk index records, encoded as each chunk is written: about 90 bytes
    /// a chunk instead of a struct with a map and a string (an hour at one chunk per lane
    /// every 50 ms is some 300 000 chunks, 30 MB). Past [`INDEX_SPILL_BYTES`] they move to
    /// `index_spill` (below), so a long recording's memory does not grow with it.
    chunk_index_records: Vec<u8>,
    /// The chunk index records written out so far, in order: an unnamed temporary file
    /// beside the log, which the system removes with the process however it ends.
    index_spill: Option<File>,
    /// No spill file could be made: the index stays in memory.
    index_in_memory: bool,
    attachment_indexes: Vec<AttachmentIndex>,
    metadata_indexes: Vec<MetadataIndex>,
    stats: Statistics,
}

impl std::fmt::Debug for McapSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSink").field("path", &self.path).field("pos", &self.pos).finish()
    }
}

impl McapSink {
    /// Creates `path` (which must not exist) and writes magic and header.
    pub fn create(path: &Path, profile: &str, zstd_level: i32) -> Result<Self> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let zstd = zstd::bulk::Compressor::new(zstd_level).map_err(|e| Error::io(path, e))?;
        let mut sink = McapSink {
            path: path.to_path_buf(),
            // Small records gather in the buffer; payloads larger than it (IR frames) go to the
            // file without another copy.
            out: BufWriter::with_capacity(1 << 16, file),
            pos: 0,
            data_crc: crc32fast::Hasher::new(),
            scratch: Vec::new(),
            compressed: Vec::new(),
            zstd,
            schemas: Vec::new(),
            channels: Vec::new(),
            chunk_index_records: Vec::new(),
            index_spill: None,
            index_in_memory: false,
            attachment_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            stats: Statistics { message_start_time: u64::MAX, ..Default::default() },
        };
        let mut head = MAGIC.to_vec();
        records::record(&mut head, op::HEADER, |e| {
            e.str(profile).str(concat!("waam ", env!("CARGO_PKG_VERSION")));
        });
        sink.emit_data(&head)?;
        sink.flush()?;
        Ok(sink)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Bytes written so far.
    pub fn position(&self) -> u64 {
        self.pos
    }

    fn emit_data(&mut self, bytes: &[u8]) -> Result<()> {
        self.data_crc.update(bytes);
        self.emit(bytes)
    }

    fn emit(&mut self, bytes: &[u8]) -> Result<()> {
        self.out.write_all(bytes).map_err(|e| Error::io(&self.path, e))?;
        self.pos += bytes.len() as u64;
        Ok(())
    }

    /// Writes bytes of the summary section, which its CRC covers.
    fn emit_summary(&mut self, crc: &mut crc32fast::Hasher, bytes: &[u8]) -> Result<()> {
        crc.update(bytes);
        self.emit(bytes)
    }

    /// Moves the chunk index records in memory to the end of the spill file (made on first
    /// use; if no temporary file can be made beside the log they stay in memory).
    fn spill_index(&mut self) -> Result<()> {
        if self.index_in_memory {
            return Ok(());
        }
        if self.index_spill.is_none() {
            let dir = self.path.parent().filter(|d| !d.as_os_str().is_empty());
            let made = match dir {
                Some(d) => tempfile::tempfile_in(d),
                None => tempfile::tempfile(),
            };
            match made {
                Ok(f) => self.index_spill = Some(f),
                Err(_) => {
                    self.index_in_memory = true;
                    return Ok(());
                }
            }
        }
        if let Some(f) = &mut self.index_spill {
            f.write_all(&self.chunk_index_records).map_err(|e| Error::io(&self.path, e))?;
            self.chunk_index_records.clear();
        }
        Ok(())
    }

    /// Hands buffered bytes to the OS (they then survive the process being killed).
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }

    /// Writes a schema record into the data section (once per schema).
    pub fn add_schema(&mut self, schema: Schema) -> Result<()> {
        let mut buf = Vec::new();
        schema.encode(&mut buf);
        self.emit_data(&buf)?;
        self.schemas.push(schema);
        Ok(())
    }

    /// Writes a channel record into the data section, before any chunk that uses it.
    pub fn add_channel(&mut self, channel: Channel) -> Result<()> {
        let mut buf = Vec::new();
        channel.encode(&mut buf);
        self.emit_data(&buf)?;
        self.channels.push(channel);
        Ok(())
    }

    pub fn add_attachment(&mut self, a: &Attachment) -> Result<()> {
        let mut buf = Vec::new();
        a.encode(&mut buf);
        let offset = self.pos;
        self.emit_data(&buf)?;
        self.attachment_indexes.push(AttachmentIndex {
            offset,
            length: buf.len() as u64,
            log_time: a.log_time,
            create_time: a.create_time,
            data_size: a.data.len() as u64,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
        });
        self.stats.attachment_count += 1;
        Ok(())
    }

    pub fn add_metadata(&mut self, m: &Metadata) -> Result<()> {
        let mut buf = Vec::new();
        m.encode(&mut buf);
        let offset = self.pos;
        self.emit_data(&buf)?;
        self.metadata_indexes.push(MetadataIndex {
            offset,
            length: buf.len() as u64,
            name: m.name.clone(),
        });
        self.stats.metadata_count += 1;
        Ok(())
    }

    /// Compresses, writes and indexes the chunk, then empties the builder. A chunk that does
    /// not get smaller is stored uncompressed, written straight from the payloads.
    pub fn write_chunk(&mut self, chunk: &mut ChunkBuilder) -> Result<()> {
        if chunk.is_empty() {
            return Ok(());
        }
        let io = |path: &Path, e: std::io::Error| Error::io(path, e);
        let mut compression = chunk.compression;
        self.compressed.clear();
        if compression != Compression::None {
            // Compressors want one buffer; a copy is cheap next to compressing it.
            self.scratch.clear();
            self.scratch.reserve(chunk.len);
            for piece in chunk.pieces() {
                self.scratch.extend_from_slice(piece);
            }
            match compression {
                Compression::Zstd => {
                    let bound = zstd::zstd_safe::compress_bound(self.scratch.len());
                    self.compressed.reserve(bound);
                    self.zstd
                        .compress_to_buffer(&self.scratch, &mut self.compressed)
                        .map_err(|e| io(&self.path, e))?;
                }
                Compression::Lz4 => {
                    let mut enc =
                        lz4_flex::frame::FrameEncoder::new(std::mem::take(&mut self.compressed));
                    enc.write_all(&self.scratch).map_err(|e| io(&self.path, e))?;
                    self.compressed = enc.finish().map_err(|e| io(&self.path, e.into()))?;
                }
                Compression::None => unreachable!("handled above"),
            }
            if self.compressed.len() >= chunk.len {
                compression = Compression::None;
            }
        }
        let header = ChunkHeader {
            message_start_time: chunk.start_time,
            message_end_time: chunk.end_time,
            uncompressed_size: chunk.len as u64,
            uncompressed_crc: chunk.crc.clone().finalize(),
            compression: compression.mcap_name().to_string(),
        };
        let body_len =
            if compression == Compression::None { chunk.len } else { self.compressed.len() } as u64;
        let chunk_start = self.pos;
        let mut prefix = Vec::with_capacity(64);
        header.encode_prefix(body_len, &mut prefix);
        self.emit_data(&prefix)?;
        if compression == Compression::None {
            // The bytes are the records the chunk CRC already covers: extend the data-section
            // CRC with it instead of hashing them again.
            self.data_crc.combine(&chunk.crc);
            for piece in chunk.pieces() {
                self.out.write_all(piece).map_err(|e| io(&self.path, e))?;
            }
        } else {
            self.data_crc.update(&self.compressed);
            self.out.write_all(&self.compressed).map_err(|e| io(&self.path, e))?;
        }
        self.pos += body_len;
        let chunk_length = self.pos - chunk_start;

        let index_start = self.pos;
        let mut offsets = BTreeMap::new();
        let mut index = std::mem::take(&mut self.scratch);
        index.clear();
        for (channel, entries) in &chunk.index {
            offsets.insert(*channel, index_start + index.len() as u64);
            records::encode_message_index(*channel, entries, &mut index);
            *self.stats.channel_message_counts.entry(*channel).or_default() += entries.len() as u64;
        }
        self.emit_data(&index)?;
        ChunkIndex {
            message_start_time: chunk.start_time,
            message_end_time: chunk.end_time,
            chunk_start_offset: chunk_start,
            chunk_length,
            message_index_offsets: offsets.into(),
            message_index_length: index.len() as u64,
            compression: compression.mcap_name().into(),
            compressed_size: body_len,
            uncompressed_size: chunk.len as u64,
        }
        .encode(&mut self.chunk_index_records);
        self.scratch = index;
        if self.chunk_index_records.len() >= INDEX_SPILL_BYTES {
            self.spill_index()?;
        }
        // A frame or a scan far above the chunk limit grew the buffers: give that back.
        for buf in [&mut self.scratch, &mut self.compressed] {
            if buf.capacity() > KEEP_BUFFER_BYTES {
                *buf = Vec::new();
            }
        }
        self.stats.message_count += chunk.messages;
        self.stats.chunk_count += 1;
        self.stats.message_start_time = self.stats.message_start_time.min(chunk.start_time);
        self.stats.message_end_time = self.stats.message_end_time.max(chunk.end_time);
        *chunk = ChunkBuilder::new(chunk.compression);
        Ok(())
    }

    /// Writes DataEnd, the summary, summary offsets, footer and magic; syncs the file.
    pub fn finish(mut self) -> Result<SinkSummary> {
        let mut buf = Vec::new();
        let crc = self.data_crc.clone().finalize();
        records::record(&mut buf, op::DATA_END, |e| {
            e.u32(crc);
        });
        self.emit(&buf)?;

        // The summary, written as it is made (the chunk index of a long run is tens of MB):
        // each group's place is where the file stood before and after it.
        let summary_start = self.pos;
        let mut crc = crc32fast::Hasher::new();
        let mut offsets: Vec<(u8, u64, u64)> = Vec::new();
        let mut buf = Vec::new();
        let mut stats = self.stats.clone();
        stats.schema_count = u16::try_from(self.schemas.len()).unwrap_or(u16::MAX);
        stats.channel_count = self.channels.len() as u32;
        if stats.message_count == 0 {
            stats.message_start_time = 0;
        }
        let group = |me: &mut Self,
                     crc: &mut crc32fast::Hasher,
                     offsets: &mut Vec<(u8, u64, u64)>,
                     opcode: u8,
                     bytes: &[u8]|
         -> Result<()> {
            if !bytes.is_empty() {
                offsets.push((opcode, me.pos, bytes.len() as u64));
                me.emit_summary(crc, bytes)?;
            }
            Ok(())
        };
        self.schemas.iter().for_each(|r| r.encode(&mut buf));
        group(&mut self, &mut crc, &mut offsets, op::SCHEMA, &std::mem::take(&mut buf))?;
        self.channels.iter().for_each(|r| r.encode(&mut buf));
        group(&mut self, &mut crc, &mut offsets, op::CHANNEL, &std::mem::take(&mut buf))?;
        stats.encode(&mut buf);
        group(&mut self, &mut crc, &mut offsets, op::STATISTICS, &std::mem::take(&mut buf))?;
        // The chunk index: what was spilled, then what is still in memory.
        let index_start = self.pos;
        if let Some(mut spill) = self.index_spill.take() {
            spill.seek(SeekFrom::Start(0)).map_err(|e| Error::io(&self.path, e))?;
            let mut block = vec![0u8; 1 << 16];
            loop {
                let n = spill.read(&mut block).map_err(|e| Error::io(&self.path, e))?;
                if n == 0 {
                    break;
                }
                self.emit_summary(&mut crc, &block[..n])?;
            }
        }
        let rest = std::mem::take(&mut self.chunk_index_records);
        self.emit_summary(&mut crc, &rest)?;
        if self.pos > index_start {
            offsets.push((op::CHUNK_INDEX, index_start, self.pos - index_start));
        }
        self.attachment_indexes.iter().for_each(|r| r.encode(&mut buf));
        group(&mut self, &mut crc, &mut offsets, op::ATTACHMENT_INDEX, &std::mem::take(&mut buf))?;
        self.metadata_indexes.iter().for_each(|r| r.encode(&mut buf));
        group(&mut self, &mut crc, &mut offsets, op::METADATA_INDEX, &std::mem::take(&mut buf))?;
        let summary_offset_start = self.pos;
        let mut tail = Vec::new();
        for (opcode, start, length) in &offsets {
            records::record(&mut tail, op::SUMMARY_OFFSET, |e| {
                e.u8(*opcode).u64(*start).u64(*length);
            });
        }
        tail.push(op::FOOTER);
        Enc(&mut tail).u64(20).u64(summary_start).u64(summary_offset_start);
        crc.update(&tail);
        let summary_crc = crc.finalize();
        Enc(&mut tail).u32(summary_crc);
        tail.extend_from_slice(&MAGIC);
        self.emit(&tail)?;
        self.flush()?;
        self.out.get_ref().sync_all().map_err(|e| Error::io(&self.path, e))?;
        Ok(SinkSummary {
            bytes: self.pos,
            messages: stats.message_count,
            chunks: stats.chunk_count,
            channel_message_counts: stats.channel_message_counts,
        })
    }
}
