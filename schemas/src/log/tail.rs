//! Following a log while it is being written (its `.part` file, before the index and
//! summary exist): every record complete so far, then each new one as the file grows. The
//! writer closes a chunk every `chunk_flush_ms` (50 ms by default) and flushes the file
//! then, so a follower sees the run that far behind. The file is only read: the writer
//! never waits on a follower, however slow.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::log::ipc::BatchDecoder;
use crate::log::reader::decode_chunk_records;
use crate::log::records::{self, Channel, ChunkHeader, Dec, MAGIC, MessageHeader, Schema, op};
use crate::rows::Row;
use crate::{Error, Result};

/// One message as it was read.
#[derive(Debug, Clone, Copy)]
pub struct TailMessage<'a> {
    pub channel: &'a Channel,
    pub header: MessageHeader,
    pub payload: &'a [u8],
}

/// A log followed from its start.
#[derive(Debug)]
pub struct Tail {
    path: PathBuf,
    file: File,
    /// Offset of the next record to read.
    pos: u64,
    magic_checked: bool,
    schemas: BTreeMap<u16, Schema>,
    channels: BTreeMap<u16, Channel>,
    decoders: BTreeMap<u16, BatchDecoder>,
    finished: bool,
    /// Records that did not decode (a chunk failing its CRC): skipped, counted.
    pub bad_records: u64,
    pub messages: u64,
    body: Vec<u8>,
}

/// Records larger than this are taken as damage, not as a record still being written (the
/// writer's chunks are `chunk_max_bytes`, 4 MiB by default, plus one message).
const MAX_RECORD: u64 = 1 << 31;

impl Tail {
    /// Opens `path` (the file may still be empty: its magic is checked once written).
    pub fn open(path: &Path) -> Result<Tail> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        Ok(Tail {
            path: path.to_path_buf(),
            file,
            pos: 0,
            magic_checked: false,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            decoders: BTreeMap::new(),
            finished: false,
            bad_records: 0,
            messages: 0,
            body: Vec::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the data section's end (DataEnd) was read: nothing more will come.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Bytes read so far.
    pub fn position(&self) -> u64 {
        self.pos
    }

    /// Bytes written but not read yet.
    pub fn behind_bytes(&self) -> Result<u64> {
        let len = self.file.metadata().map_err(|e| Error::io(&self.path, e))?.len();
        Ok(len.saturating_sub(self.pos))
    }

    /// The channel of a topic, once its record was read.
    pub fn channel(&self, topic: &str) -> Option<&Channel> {
        self.channels.values().find(|c| c.topic == topic)
    }

    /// Reads every record complete so far, up to about `max_bytes`, calling `on` for each
    /// message (in chunks or loose). A record still being written is left for the next call.
    /// Returns the bytes read. `on`'s error ends the call (any error type a log error
    /// converts into).
    pub fn poll<E: From<Error>>(
        &mut self,
        max_bytes: u64,
        mut on: impl FnMut(&mut Decoders<'_>, TailMessage<'_>) -> std::result::Result<(), E>,
    ) -> std::result::Result<u64, E> {
        let len = self.file.metadata().map_err(|e| Error::io(&self.path, e))?.len();
        if !self.magic_checked {
            if len < MAGIC.len() as u64 {
                return Ok(0);
            }
            let mut magic = [0u8; 8];
            self.read_at(0, &mut magic)?;
            if magic != MAGIC {
                let found = magic.iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>();
                let path = self.path.clone();
                return Err(Error::NotMcap { path, found: found.join(" ") }.into());
            }
            self.magic_checked = true;
            self.pos = MAGIC.len() as u64;
        }
        let start = self.pos;
        while !self.finished && self.pos - start < max_bytes {
            let prefix_len = records::RECORD_PREFIX as u64;
            if len.saturating_sub(self.pos) < prefix_len {
                break; // still being written (or cut shorter by someone else: nothing to read)
            }
            let mut prefix = [0u8; records::RECORD_PREFIX];
            self.read_at(self.pos, &mut prefix)?;
            let opcode = prefix[0];
            let rec_len = u64::from_le_bytes(prefix[1..].try_into().expect("8 bytes"));
            if rec_len > MAX_RECORD {
                return Err(Error::Corrupt {
                    path: self.path.clone(),
                    offset: self.pos,
                    what: format!("a {} record of {rec_len} bytes", op::name(opcode)),
                }
                .into());
            }
            let body_at = self.pos + prefix_len;
            if rec_len > len - body_at {
                break; // still being written
            }
            let mut body = std::mem::take(&mut self.body);
            body.resize(rec_len as usize, 0);
            self.read_at(body_at, &mut body)?;
            self.pos = body_at + rec_len;
            let r = self.record(opcode, &body, &mut on);
            self.body = body;
            r?;
        }
        Ok(self.pos - start)
    }

    fn record<E>(
        &mut self,
        opcode: u8,
        body: &[u8],
        on: &mut impl FnMut(&mut Decoders<'_>, TailMessage<'_>) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        match opcode {
            op::SCHEMA | op::CHANNEL => self.definition(opcode, body),
            op::MESSAGE => match MessageHeader::decode(body) {
                Ok((header, payload)) => self.message(header, payload, on)?,
                Err(_) => self.bad_records += 1,
            },
            op::CHUNK => {
                let decoded = ChunkHeader::decode(body)
                    .map_err(|e| e.to_string())
                    .and_then(|(h, data)| decode_chunk_records(&h, data));
                let Ok(records) = decoded else {
                    self.bad_records += 1;
                    return Ok(());
                };
                let mut d = Dec::new(&records);
                while !d.is_empty() {
                    let Ok((opcode, body)) = d.record() else {
                        self.bad_records += 1;
                        break;
                    };
                    match opcode {
                        op::MESSAGE => match MessageHeader::decode(body) {
                            Ok((header, payload)) => self.message(header, payload, on)?,
                            Err(_) => self.bad_records += 1,
                        },
                        op::SCHEMA | op::CHANNEL => self.definition(opcode, body),
                        _ => {}
                    }
                }
            }
            op::DATA_END => self.finished = true,
            _ => {} // indexes, attachments, metadata: not needed to follow
        }
        Ok(())
    }

    fn definition(&mut self, opcode: u8, body: &[u8]) {
        let ok = if opcode == op::SCHEMA {
            Schema::decode(body).map(|s| {
                self.schemas.insert(s.id, s);
            })
        } else {
            Channel::decode(body).map(|c| {
                self.decoders.remove(&c.id);
                self.channels.insert(c.id, c);
            })
        };
        if ok.is_err() {
            self.bad_records += 1;
        }
    }

    fn message<E>(
        &mut self,
        header: MessageHeader,
        payload: &[u8],
        on: &mut impl FnMut(&mut Decoders<'_>, TailMessage<'_>) -> std::result::Result<(), E>,
    ) -> std::result::Result<(), E> {
        let Some(channel) = self.channels.get(&header.channel_id) else {
            self.bad_records += 1; // a message before its channel: cannot be read
            return Ok(());
        };
        self.messages += 1;
        let mut decoders =
            Decoders { path: &self.path, schemas: &self.schemas, decoders: &mut self.decoders };
        on(&mut decoders, TailMessage { channel, header, payload })
    }

    fn read_at(&mut self, at: u64, buf: &mut [u8]) -> Result<()> {
        self.file.seek(SeekFrom::Start(at)).map_err(|e| Error::io(&self.path, e))?;
        self.file.read_exact(buf).map_err(|e| Error::io(&self.path, e))
    }
}

/// Decodes the payloads of the channels read so far.
#[derive(Debug)]
pub struct Decoders<'a> {
    path: &'a Path,
    schemas: &'a BTreeMap<u16, Schema>,
    decoders: &'a mut BTreeMap<u16, BatchDecoder>,
}

impl Decoders<'_> {
    /// The rows of a message of `R`'s topic: None when the message is of another topic;
    /// an error naming the file when its schema is not `R`'s or the payload does not decode.
    pub fn rows<R: Row>(&mut self, m: &TailMessage<'_>) -> Result<Option<Vec<R>>> {
        if m.channel.topic != R::TOPIC.name {
            return Ok(None);
        }
        let corrupt = |what: String| Error::Corrupt {
            path: self.path.to_path_buf(),
            offset: 0,
            what: format!("{}: {what}", m.channel.topic),
        };
        if !self.decoders.contains_key(&m.channel.id) {
            let schema = self
                .schemas
                .get(&m.channel.schema_id)
                .ok_or_else(|| corrupt("no schema record".into()))?;
            if schema.name != R::TOPIC.schema_name() {
                return Err(Error::UnknownSchema {
                    path: self.path.to_path_buf(),
                    topic: m.channel.topic.clone(),
                    found: schema.name.clone(),
                    known: R::TOPIC.schema_name(),
                });
            }
            let d = BatchDecoder::new(&schema.data)
                .map_err(|e| corrupt(format!("not an Arrow IPC schema: {e}")))?;
            self.decoders.insert(m.channel.id, d);
        }
        let batch = self.decoders[&m.channel.id]
            .decode(m.payload)
            .map_err(|e| corrupt(format!("payload: {e}")))?;
        R::from_batch(&batch).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::{LogWriter, WriterOptions};
    use crate::rows::{RunEvent, RunEventKind};

    fn event(t_ns: i64, message: &str) -> RunEvent {
        RunEvent {
            t_ns,
            kind: RunEventKind::Note,
            source: "test".into(),
            message: message.into(),
            ..RunEvent::default()
        }
    }

    /// A follower reads what the writer has flushed while the writer is still open, then the
    /// rest, then DataEnd; every row once, in order.
    #[test]
    fn a_follower_reads_a_log_while_it_is_written_and_every_row_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.mcap");
        let opts = WriterOptions { chunk_flush_ms: 5, ..Default::default() };
        let writer = LogWriter::create(&path, opts).unwrap();
        let events = writer.publisher::<RunEvent>().unwrap();
        // The writer's `.part`, renamed under the follower at close.
        let mut tail = Tail::open(&dir.path().join("s.mcap.part")).unwrap();
        let mut seen = Vec::new();
        let read = |tail: &mut Tail, seen: &mut Vec<String>| {
            tail.poll(u64::MAX, |d, m| {
                if let Some(rows) = d.rows::<RunEvent>(&m)? {
                    seen.extend(rows.into_iter().map(|r| r.message));
                }
                Ok::<_, Error>(())
            })
            .unwrap()
        };
        for i in 0..20 {
            events.publish(&[event(1_000 + i, &format!("e{i}"))], 1_000 + i).unwrap();
        }
        // The writer flushes its chunks on its own clock: wait for the first 20 rows (at
        // most 2,000 looks 5 ms apart).
        for _ in 0..2000 {
            if seen.len() >= 20 {
                break;
            }
            read(&mut tail, &mut seen);
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert_eq!(seen.len(), 20, "{seen:?}");
        assert!(!tail.finished());
        for i in 20..30 {
            events.publish(&[event(1_000 + i, &format!("e{i}"))], 1_000 + i).unwrap();
        }
        drop(events);
        writer.close().unwrap();
        read(&mut tail, &mut seen);
        assert!(tail.finished());
        let want: Vec<String> = (0..30).map(|i| format!("e{i}")).collect();
        // The writer's own rows (its open and close events) come too; ours in order, once.
        let ours: Vec<String> = seen.into_iter().filter(|m| m.starts_with('e')).collect();
        assert_eq!(ours, want);
        assert_eq!(tail.bad_records, 0);
        // Nothing more after DataEnd.
        assert_eq!(read(&mut tail, &mut Vec::new()), 0);
    }

    #[test]
    fn a_file_that_is_not_mcap_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.mcap");
        std::fs::write(&path, b"not an mcap file").unwrap();
        let e = Tail::open(&path).unwrap().poll(u64::MAX, |_, _| Ok::<_, Error>(())).unwrap_err();
        assert!(e.to_string().contains("x.mcap"), "{e}");
    }
}
