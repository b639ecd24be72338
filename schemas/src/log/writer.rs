//! The live log writer: one thread that owns the file, fed by a bounded channel.
//!
//! Producers encode their rows to Arrow IPC on their own threads ([`Publisher::publish`])
//! and hand the bytes over with `try_send`: a control loop is never blocked by the disk.
//! When the channel is full the message is dropped and counted per topic; at the next chunk
//! flush the writer records a `/run/event` gap row saying which topic lost how many
//! messages between which times. Messages are grouped into open chunks by compression class,
//! and the high-rate topics each into chunks of their own (`own_chunks_min_hz`); a chunk closes when it is `chunk_flush_ms` old (wall time or log time) or holds
//! `chunk_max_bytes`, and is then handed to the OS, so a crash loses at most the open chunks.

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicI64, AtomicU16, AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arrow_schema::Schema as ArrowSchema;

use crate::config::LogConfig;
use crate::log::ipc::Payload;
use crate::log::records::{Attachment, Channel, MessageHeader, Metadata, Schema};
use crate::log::sink::{ChunkBuilder, McapSink};
use crate::log::{ARROW_ENCODING, ARROW_ENCODING_DRAFT, ARROW_ENCODING_KEY, PROFILE, ipc};
use crate::rows::{Row, RunEvent, RunEventKind};
use crate::topics::{self, Compression};
use crate::{Error, Result};

/// How the writer chunks and compresses.
#[derive(Debug, Clone, PartialEq)]
pub struct WriterOptions {
    /// Close a chunk when it is this old (wall time since its first message, or log-time span).
    pub chunk_flush_ms: u64,
    /// Close a chunk when its uncompressed records reach this size.
    pub chunk_max_bytes: usize,
    /// Capacity of the producer channel, in messages.
    pub channel_capacity: usize,
    /// Bytes the channel may hold at once (payloads queued but not yet in a chunk).
    pub channel_max_bytes: usize,
    /// `None`: each topic's catalogue compression. `Some(c)`: every topic uses `c`.
    pub compression: Option<Compression>,
    /// Level of `zstd` chunks (negative levels are zstd's fast modes).
    pub zstd_level: i32,
    /// Catalogue topics at this rate or above (Hz) get chunks of their own; the others share
    /// one open chunk per compression class. A reader of one topic then decompresses only
    /// that topic's chunks. `f64::INFINITY`: every topic shares its class's chunks.
    pub own_chunks_min_hz: f64,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions::from(&LogConfig::default())
    }
}

impl From<&LogConfig> for WriterOptions {
    fn from(c: &LogConfig) -> Self {
        WriterOptions {
            chunk_flush_ms: c.chunk_flush_ms,
            chunk_max_bytes: usize::try_from(c.chunk_max_bytes).unwrap_or(usize::MAX),
            channel_capacity: c.channel_capacity,
            channel_max_bytes: usize::try_from(c.channel_max_bytes).unwrap_or(usize::MAX),
            compression: None,
            zstd_level: c.zstd_level,
            own_chunks_min_hz: OWN_CHUNKS_MIN_HZ,
        }
    }
}

/// Default of [`WriterOptions::own_chunks_min_hz`]: the weld source (100 Hz) and everything
/// faster (joints, clamp, microphone, motion capture, laser profiles) chunk alone; events,
/// plans, tracker rows and IR frames (an uncompressed class of their own) share.
pub const OWN_CHUNKS_MIN_HZ: f64 = 100.0;

/// Which open chunk a channel's messages go to: its compression class, and its own channel
/// id when it chunks alone.
type Lane = (Compression, Option<u16>);

/// What a publish did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Publish {
    /// Queued for the writer.
    Sent,
    /// The channel was full: counted, and reported as a gap event.
    Dropped,
}

/// What a closed log holds.
#[derive(Debug, Clone, PartialEq)]
pub struct CloseReport {
    pub path: PathBuf,
    pub bytes: u64,
    pub messages: u64,
    pub chunks: u32,
    /// Messages dropped per topic because the channel was full.
    pub dropped: BTreeMap<String, u64>,
}

enum Cmd {
    Register {
        schema: Option<Schema>,
        channel: Channel,
        compression: Compression,
        own_chunks: bool,
    },
    Message {
        header: MessageHeader,
        rows: u32,
        first_t_ns: i64,
        last_t_ns: i64,
        payload: Payload,
    },
    Attach(Attachment),
    Close,
}

/// Per-channel counters shared between publishers and the writer thread.
#[derive(Debug)]
struct ChannelShared {
    topic: String,
    sequence: AtomicU32,
    dropped: AtomicU64,
    drop_first_ns: AtomicI64,
    drop_last_ns: AtomicI64,
}

#[derive(Debug, Default)]
struct Shared {
    channels: Mutex<Vec<Arc<ChannelShared>>>,
    failure: Mutex<Option<String>>,
    /// Payload bytes queued in the channel, against `max_queued_bytes`.
    queued_bytes: AtomicUsize,
    max_queued_bytes: AtomicUsize,
}

/// Handle to a log being written. Dropping it without [`LogWriter::close`] still closes the
/// file cleanly once every publisher is gone.
#[derive(Debug)]
pub struct LogWriter {
    path: PathBuf,
    tx: SyncSender<Cmd>,
    shared: Arc<Shared>,
    next_channel: AtomicU16,
    next_schema: AtomicU16,
    schema_ids: Mutex<BTreeMap<String, u16>>,
    /// topic -> (schema name, its publisher): asking again for a topic returns a clone.
    registered: Mutex<BTreeMap<String, (String, RawPublisher)>>,
    thread: Option<JoinHandle<Result<CloseReport>>>,
    event_publisher: Publisher<RunEvent>,
    own_chunks_min_hz: f64,
}

impl std::fmt::Debug for Cmd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Cmd::Register { .. } => "Register",
            Cmd::Message { .. } => "Message",
            Cmd::Attach(_) => "Attach",
            Cmd::Close => "Close",
        })
    }
}

impl LogWriter {
    /// Starts writing `path` (as `path.part`, renamed on close). Fails if either exists.
    pub fn create(path: impl AsRef<Path>, options: WriterOptions) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        if path.exists() {
            return Err(Error::io(
                &path,
                std::io::Error::new(std::io::ErrorKind::AlreadyExists, "log already exists"),
            ));
        }
        let part = part_path(&path);
        let sink = McapSink::create(&part, PROFILE, options.zstd_level)?;
        let (tx, rx) = mpsc::sync_channel(options.channel_capacity.max(1));
        let shared = Arc::new(Shared::default());
        shared.max_queued_bytes.store(options.channel_max_bytes, Ordering::Relaxed);
        let own_chunks_min_hz = options.own_chunks_min_hz;
        let thread = {
            let shared = shared.clone();
            let final_path = path.clone();
            std::thread::Builder::new()
                .name("waam-log-writer".into())
                .spawn(move || {
                    let result =
                        WriterThread::new(sink, options, shared.clone(), final_path).run(rx);
                    if let Err(e) = &result
                        && let Ok(mut f) = shared.failure.lock()
                    {
                        *f = Some(e.to_string());
                    }
                    result
                })
                .map_err(|e| Error::io(&path, e))?
        };
        let mut writer = LogWriter {
            path,
            tx,
            shared,
            next_channel: AtomicU16::new(1),
            next_schema: AtomicU16::new(1),
            schema_ids: Mutex::new(BTreeMap::new()),
            registered: Mutex::new(BTreeMap::new()),
            thread: Some(thread),
            event_publisher: Publisher::dangling(),
            own_chunks_min_hz,
        };
        writer.event_publisher = writer.publisher::<RunEvent>()?;
        Ok(writer)
    }

    /// The final path of the log.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Registers the topic of `R` and returns a publisher for it.
    pub fn publisher<R: Row>(&self) -> Result<Publisher<R>> {
        let topic = R::TOPIC;
        let raw =
            self.raw_publisher(topic.name, &topic.schema_name(), &R::schema(), topic.compression)?;
        Ok(Publisher { raw, _row: PhantomData })
    }

    /// Registers a topic with any Arrow schema (for stage outputs not in the catalogue yet).
    /// Blocks while the channel is full: registration is set-up, not a control loop.
    pub fn raw_publisher(
        &self,
        topic: &str,
        schema_name: &str,
        schema: &ArrowSchema,
        compression: Compression,
    ) -> Result<RawPublisher> {
        if !topics::is_valid_topic_name(topic) {
            return Err(Error::Invalid(format!(
                "topic {topic:?}: expected /segment/segment with [a-z0-9_] segments"
            )));
        }
        if topics::split_schema_name(schema_name).is_none() {
            return Err(Error::Invalid(format!(
                "schema name {schema_name:?}: expected name/version, e.g. waam.WeldState/1"
            )));
        }
        let mut registered = self.registered.lock().map_err(|_| self.stopped())?;
        if let Some((existing, publisher)) = registered.get(topic) {
            if existing == schema_name {
                return Ok(publisher.clone());
            }
            return Err(Error::Invalid(format!(
                "topic {topic} is already registered with schema {existing}, not {schema_name}"
            )));
        }
        let (schema_id, new_schema) = {
            let mut ids = self.schema_ids.lock().map_err(|_| self.stopped())?;
            match ids.get(schema_name) {
                Some(id) => (*id, None),
                None => {
                    let id = self.next_schema.fetch_add(1, Ordering::Relaxed);
                    ids.insert(schema_name.to_string(), id);
                    let record = Schema {
                        id,
                        name: schema_name.to_string(),
                        encoding: ARROW_ENCODING.to_string(),
                        data: ipc::encode_schema(schema),
                    };
                    (id, Some(record))
                }
            }
        };
        let id = self.next_channel.fetch_add(1, Ordering::Relaxed);
        let mut metadata = BTreeMap::new();
        metadata.insert(ARROW_ENCODING_KEY.to_string(), ARROW_ENCODING_DRAFT.to_string());
        let channel = Channel {
            id,
            schema_id,
            topic: topic.to_string(),
            message_encoding: ARROW_ENCODING.to_string(),
            metadata,
        };
        let shared = Arc::new(ChannelShared {
            topic: topic.to_string(),
            sequence: AtomicU32::new(0),
            dropped: AtomicU64::new(0),
            drop_first_ns: AtomicI64::new(i64::MAX),
            drop_last_ns: AtomicI64::new(i64::MIN),
        });
        self.shared.channels.lock().map_err(|_| self.stopped())?.push(shared.clone());
        let own_chunks =
            topics::by_name(topic).is_some_and(|t| t.rate_hz >= self.own_chunks_min_hz);
        self.tx
            .send(Cmd::Register { schema: new_schema, channel, compression, own_chunks })
            .map_err(|_| self.stopped())?;
        let publisher = RawPublisher {
            channel_id: id,
            tx: Some(self.tx.clone()),
            channel: shared,
            path: self.path.clone(),
            writer: self.shared.clone(),
        };
        registered.insert(topic.to_string(), (schema_name.to_string(), publisher.clone()));
        Ok(publisher)
    }

    /// Records a `/run/event` row (queued like any message; may be dropped when full).
    pub fn event(&self, event: RunEvent) -> Result<Publish> {
        let t = event.t_ns;
        self.event_publisher.publish(&[event], t)
    }

    /// As [`LogWriter::event`] but waits for room (offline writers only).
    pub fn event_blocking(&self, event: RunEvent) -> Result<()> {
        let t = event.t_ns;
        self.event_publisher.publish_blocking(&[event], t)
    }

    /// Stores a file (cell config, part mesh) in the log as an MCAP attachment. Blocks while
    /// the channel is full.
    pub fn attach(
        &self,
        name: &str,
        media_type: &str,
        data: Vec<u8>,
        log_time_ns: i64,
    ) -> Result<()> {
        let t = crate::Timestamp(log_time_ns).to_mcap();
        let a = Attachment {
            log_time: t,
            create_time: t,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data,
        };
        self.tx.send(Cmd::Attach(a)).map_err(|_| self.stopped())
    }

    /// Flushes every chunk, writes the summary and renames `.part` to the final name.
    pub fn close(mut self) -> Result<CloseReport> {
        self.finish()
    }

    fn finish(&mut self) -> Result<CloseReport> {
        // A failed send means the thread already ended; its result says why.
        let _ = self.tx.send(Cmd::Close);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| Error::WriterStopped {
                path: self.path.clone(),
                reason: "writer thread panicked".into(),
            })?,
            None => Err(self.stopped()),
        }
    }

    fn stopped(&self) -> Error {
        stopped_error(&self.path, &self.shared)
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.finish();
        }
    }
}

fn stopped_error(path: &Path, shared: &Shared) -> Error {
    let reason =
        shared.failure.lock().ok().and_then(|f| f.clone()).unwrap_or_else(|| "closed".to_string());
    Error::WriterStopped { path: path.to_path_buf(), reason }
}

/// `x.mcap` -> `x.mcap.part`.
pub fn part_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".part");
    PathBuf::from(s)
}

/// Sends pre-encoded payloads of one channel.
#[derive(Debug, Clone)]
pub struct RawPublisher {
    channel_id: u16,
    tx: Option<SyncSender<Cmd>>,
    /// This channel's sequence and drop counters.
    channel: Arc<ChannelShared>,
    path: PathBuf,
    /// The writer's shared state (byte budget, failure reason).
    writer: Arc<Shared>,
}

impl RawPublisher {
    /// The MCAP channel id.
    pub fn channel_id(&self) -> u16 {
        self.channel_id
    }

    /// As [`RawPublisher::publish_encoded`], but waits for room instead of dropping: for
    /// offline writers (benchmarks, replay, conversions), never for a control loop.
    pub fn publish_encoded_blocking(
        &self,
        payload: impl Into<Payload>,
        rows: u32,
        (first_t_ns, last_t_ns): (i64, i64),
        log_time_ns: i64,
        publish_time_ns: i64,
    ) -> Result<()> {
        let Some(tx) = &self.tx else { return Err(stopped_error(&self.path, &self.writer)) };
        let payload = payload.into();
        let bytes = payload.len();
        let budget = &self.writer;
        // Wait while the queue holds more than its byte budget (a lone oversized message
        // still goes through once the queue is empty).
        loop {
            let queued = budget.queued_bytes.load(Ordering::Relaxed);
            if queued == 0 || queued + bytes <= budget.max_queued_bytes.load(Ordering::Relaxed) {
                break;
            }
            std::thread::sleep(Duration::from_micros(50));
        }
        budget.queued_bytes.fetch_add(bytes, Ordering::Relaxed);
        let header = MessageHeader {
            channel_id: self.channel_id,
            sequence: self.channel.sequence.fetch_add(1, Ordering::Relaxed),
            log_time: crate::Timestamp(log_time_ns).to_mcap(),
            publish_time: crate::Timestamp(publish_time_ns).to_mcap(),
        };
        tx.send(Cmd::Message { header, rows, first_t_ns, last_t_ns, payload }).map_err(|_| {
            budget.queued_bytes.fetch_sub(bytes, Ordering::Relaxed);
            stopped_error(&self.path, &self.writer)
        })
    }

    /// Queues one encoded message of `rows` rows spanning `first_t_ns..=last_t_ns`; never
    /// blocks. `log_time_ns`: when the recorder received it; `publish_time_ns`: the device's
    /// timestamp mapped onto the host clock.
    pub fn publish_encoded(
        &self,
        payload: impl Into<Payload>,
        rows: u32,
        (first_t_ns, last_t_ns): (i64, i64),
        log_time_ns: i64,
        publish_time_ns: i64,
    ) -> Result<Publish> {
        let Some(tx) = &self.tx else { return Err(stopped_error(&self.path, &self.writer)) };
        let header = MessageHeader {
            channel_id: self.channel_id,
            sequence: self.channel.sequence.fetch_add(1, Ordering::Relaxed),
            log_time: crate::Timestamp(log_time_ns).to_mcap(),
            publish_time: crate::Timestamp(publish_time_ns).to_mcap(),
        };
        let payload = payload.into();
        let bytes = payload.len();
        let budget = &self.writer;
        let queued = budget.queued_bytes.fetch_add(bytes, Ordering::Relaxed);
        let over_budget = queued + bytes > budget.max_queued_bytes.load(Ordering::Relaxed);
        let sent = if over_budget {
            Err(TrySendError::Full(()))
        } else {
            tx.try_send(Cmd::Message { header, rows, first_t_ns, last_t_ns, payload }).map_err(
                |e| match e {
                    TrySendError::Full(_) => TrySendError::Full(()),
                    TrySendError::Disconnected(_) => TrySendError::Disconnected(()),
                },
            )
        };
        if sent.is_err() {
            budget.queued_bytes.fetch_sub(bytes, Ordering::Relaxed);
        }
        match sent {
            Ok(()) => Ok(Publish::Sent),
            Err(TrySendError::Full(())) => {
                self.channel.dropped.fetch_add(1, Ordering::Relaxed);
                self.channel.drop_first_ns.fetch_min(log_time_ns, Ordering::Relaxed);
                self.channel.drop_last_ns.fetch_max(log_time_ns, Ordering::Relaxed);
                Ok(Publish::Dropped)
            }
            Err(TrySendError::Disconnected(())) => Err(stopped_error(&self.path, &self.writer)),
        }
    }
}

/// Publishes rows of one topic.
#[derive(Debug, Clone)]
pub struct Publisher<R: Row> {
    raw: RawPublisher,
    _row: PhantomData<fn(R)>,
}

impl<R: Row> Publisher<R> {
    fn dangling() -> Self {
        Publisher {
            raw: RawPublisher {
                channel_id: 0,
                tx: None,
                channel: Arc::new(ChannelShared {
                    topic: String::new(),
                    sequence: AtomicU32::new(0),
                    dropped: AtomicU64::new(0),
                    drop_first_ns: AtomicI64::new(0),
                    drop_last_ns: AtomicI64::new(0),
                }),
                path: PathBuf::new(),
                writer: Arc::new(Shared::default()),
            },
            _row: PhantomData,
        }
    }

    /// Encodes `rows` as one message (on the calling thread) and queues it; never blocks.
    /// `publish_time` is the first row's `t_ns`.
    pub fn publish(&self, rows: &[R], log_time_ns: i64) -> Result<Publish> {
        let publish_time = rows.first().map_or(log_time_ns, Row::t_ns);
        self.publish_at(rows, log_time_ns, publish_time)
    }

    /// As [`Publisher::publish`] with an explicit device time.
    pub fn publish_at(
        &self,
        rows: &[R],
        log_time_ns: i64,
        publish_time_ns: i64,
    ) -> Result<Publish> {
        let batch = R::to_batch(rows)?;
        let payload = ipc::encode_batch_parts(&batch)?;
        let span = rows
            .iter()
            .fold((i64::MAX, i64::MIN), |(lo, hi), r| (lo.min(r.t_ns()), hi.max(r.t_ns())));
        self.raw.publish_encoded(payload, rows.len() as u32, span, log_time_ns, publish_time_ns)
    }

    /// As [`Publisher::publish`], but waits for room instead of dropping (offline writers only).
    pub fn publish_blocking(&self, rows: &[R], log_time_ns: i64) -> Result<()> {
        let publish_time = rows.first().map_or(log_time_ns, Row::t_ns);
        let batch = R::to_batch(rows)?;
        let payload = ipc::encode_batch_parts(&batch)?;
        let span = rows
            .iter()
            .fold((i64::MAX, i64::MIN), |(lo, hi), r| (lo.min(r.t_ns()), hi.max(r.t_ns())));
        self.raw.publish_encoded_blocking(
            payload,
            rows.len() as u32,
            span,
            log_time_ns,
            publish_time,
        )
    }

    /// The untyped publisher underneath.
    pub fn raw(&self) -> &RawPublisher {
        &self.raw
    }
}

#[derive(Debug, Default, Clone)]
struct TopicStats {
    topic: String,
    rows: u64,
    first_t_ns: Option<i64>,
    last_t_ns: Option<i64>,
    /// How far a message's log time lies after its first row (`lag`) and before its last
    /// (`lead`), at most: readers turn a row-time window into the log-time window of the
    /// chunk index with them.
    lag_lead_ns: Option<(i64, i64)>,
}

impl TopicStats {
    fn add(&mut self, rows: u32, span: (i64, i64), log_time_ns: i64) {
        self.rows += u64::from(rows);
        if rows > 0 {
            self.first_t_ns = Some(self.first_t_ns.map_or(span.0, |t| t.min(span.0)));
            self.last_t_ns = Some(self.last_t_ns.map_or(span.1, |t| t.max(span.1)));
            let (lag, lead) =
                (log_time_ns.saturating_sub(span.0), span.1.saturating_sub(log_time_ns));
            self.lag_lead_ns =
                Some(self.lag_lead_ns.map_or((lag, lead), |(a, b)| (a.max(lag), b.max(lead))));
        }
    }

    fn write(&self, meta: &mut BTreeMap<String, String>) {
        meta.insert(format!("{}.rows", self.topic), self.rows.to_string());
        if let (Some(a), Some(b)) = (self.first_t_ns, self.last_t_ns) {
            meta.insert(format!("{}.first_t_ns", self.topic), a.to_string());
            meta.insert(format!("{}.last_t_ns", self.topic), b.to_string());
        }
        if let Some((lag, lead)) = self.lag_lead_ns {
            meta.insert(format!("{}.max_lag_ns", self.topic), lag.to_string());
            meta.insert(format!("{}.max_lead_ns", self.topic), lead.to_string());
        }
    }
}

struct WriterThread {
    sink: McapSink,
    options: WriterOptions,
    shared: Arc<Shared>,
    final_path: PathBuf,
    /// The open chunks, one per lane, with the instant each one's first message arrived.
    open: BTreeMap<Lane, (ChunkBuilder, Instant)>,
    channel_lane: BTreeMap<u16, Lane>,
    stats: BTreeMap<u16, TopicStats>,
    event_channel: Option<u16>,
    event_sequence: u32,
    dropped_total: BTreeMap<String, u64>,
}

impl WriterThread {
    fn new(
        sink: McapSink,
        options: WriterOptions,
        shared: Arc<Shared>,
        final_path: PathBuf,
    ) -> Self {
        WriterThread {
            sink,
            options,
            shared,
            final_path,
            open: BTreeMap::new(),
            channel_lane: BTreeMap::new(),
            stats: BTreeMap::new(),
            event_channel: None,
            event_sequence: 0,
            dropped_total: BTreeMap::new(),
        }
    }

    fn run(mut self, rx: Receiver<Cmd>) -> Result<CloseReport> {
        let flush_after = Duration::from_millis(self.options.chunk_flush_ms);
        loop {
            let deadline = self.open.values().map(|(_, opened)| *opened + flush_after).min();
            let cmd = match deadline {
                Some(d) => match rx.recv_timeout(d.saturating_duration_since(Instant::now())) {
                    Ok(cmd) => Some(cmd),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => Some(Cmd::Close),
                },
                None => Some(rx.recv().unwrap_or(Cmd::Close)),
            };
            match cmd {
                None => {}
                Some(Cmd::Message { header, rows, first_t_ns, last_t_ns, payload }) => {
                    self.shared.queued_bytes.fetch_sub(payload.len(), Ordering::Relaxed);
                    self.message(header, rows, (first_t_ns, last_t_ns), payload)?;
                }
                Some(Cmd::Register { schema, channel, compression, own_chunks }) => {
                    if let Some(s) = schema {
                        self.sink.add_schema(s)?;
                    }
                    let compression = self.options.compression.unwrap_or(compression);
                    let lane = (compression, own_chunks.then_some(channel.id));
                    self.channel_lane.insert(channel.id, lane);
                    if channel.topic == topics::RUN_EVENT.name {
                        self.event_channel = Some(channel.id);
                    }
                    self.stats.insert(
                        channel.id,
                        TopicStats { topic: channel.topic.clone(), ..Default::default() },
                    );
                    self.sink.add_channel(channel)?;
                    self.sink.flush()?;
                }
                Some(Cmd::Attach(a)) => {
                    self.sink.add_attachment(&a)?;
                    self.sink.flush()?;
                }
                Some(Cmd::Close) => return self.close(),
            }
            self.flush_due(flush_after)?;
        }
    }

    fn message(
        &mut self,
        header: MessageHeader,
        rows: u32,
        span: (i64, i64),
        payload: Payload,
    ) -> Result<()> {
        let lane = self.lane(header.channel_id);
        if let Some(s) = self.stats.get_mut(&header.channel_id) {
            s.add(rows, span, crate::Timestamp::from_mcap(header.log_time).0);
        }
        // A flushed chunk is removed, so a new one starts its clock at its first message.
        let (chunk, _) =
            self.open.entry(lane).or_insert_with(|| (ChunkBuilder::new(lane.0), Instant::now()));
        chunk.push(&header, payload);
        let too_big = chunk.len_bytes() >= self.options.chunk_max_bytes;
        let too_long = chunk.span_ns() >= self.options.chunk_flush_ms * 1_000_000;
        if too_big || too_long {
            self.flush_group(lane)?;
        }
        Ok(())
    }

    /// A registered channel's lane (an unknown one shares the zstd chunks).
    fn lane(&self, channel_id: u16) -> Lane {
        self.channel_lane.get(&channel_id).copied().unwrap_or((Compression::Zstd, None))
    }

    fn flush_due(&mut self, flush_after: Duration) -> Result<()> {
        let now = Instant::now();
        let due: Vec<Lane> = self
            .open
            .iter()
            .filter(|(_, (c, opened))| !c.is_empty() && now.duration_since(*opened) >= flush_after)
            .map(|(k, _)| *k)
            .collect();
        for c in due {
            self.flush_group(c)?;
        }
        Ok(())
    }

    fn flush_group(&mut self, lane: Lane) -> Result<()> {
        self.record_gaps()?;
        if let Some((mut chunk, _)) = self.open.remove(&lane) {
            self.sink.write_chunk(&mut chunk)?;
            self.sink.flush()?;
        }
        Ok(())
    }

    /// Turns drop counters into `/run/event` gap rows, written into the open zstd chunk.
    fn record_gaps(&mut self) -> Result<()> {
        let Some(event_channel) = self.event_channel else { return Ok(()) };
        let channels = match self.shared.channels.lock() {
            Ok(c) => c.clone(),
            Err(_) => return Ok(()),
        };
        for ch in channels {
            let n = ch.dropped.swap(0, Ordering::Relaxed);
            if n == 0 {
                continue;
            }
            let first = ch.drop_first_ns.swap(i64::MAX, Ordering::Relaxed);
            let last = ch.drop_last_ns.swap(i64::MIN, Ordering::Relaxed);
            *self.dropped_total.entry(ch.topic.clone()).or_default() += n;
            let event = RunEvent {
                t_ns: first,
                kind: RunEventKind::Gap,
                source: "log_writer".into(),
                layer: None,
                topic: Some(ch.topic.clone()),
                dropped_messages: Some(n),
                gap_start_ns: Some(first),
                gap_end_ns: Some(last),
                message: format!("log channel full: {n} messages of {} dropped", ch.topic),
            };
            let payload = ipc::encode_batch_parts(&RunEvent::to_batch(&[event])?)?;
            let header = MessageHeader {
                channel_id: event_channel,
                sequence: u32::MAX - self.event_sequence,
                log_time: crate::Timestamp(last).to_mcap(),
                publish_time: crate::Timestamp(first).to_mcap(),
            };
            self.event_sequence += 1;
            let lane = self.lane(event_channel);
            if let Some(s) = self.stats.get_mut(&event_channel) {
                s.add(1, (first, first), last);
            }
            let (chunk, _) = self
                .open
                .entry(lane)
                .or_insert_with(|| (ChunkBuilder::new(lane.0), Instant::now()));
            chunk.push(&header, payload);
        }
        Ok(())
    }

    fn close(mut self) -> Result<CloseReport> {
        self.record_gaps()?;
        let groups: Vec<Lane> = self.open.keys().copied().collect();
        for c in groups {
            if let Some((mut chunk, _)) = self.open.remove(&c) {
                self.sink.write_chunk(&mut chunk)?;
            }
        }
        let mut meta = BTreeMap::new();
        for s in self.stats.values() {
            s.write(&mut meta);
        }
        self.sink.add_metadata(&Metadata {
            name: crate::log::TOPIC_STATS_METADATA.into(),
            metadata: meta,
        })?;
        let part = self.sink.path().to_path_buf();
        let summary = self.sink.finish()?;
        std::fs::rename(&part, &self.final_path).map_err(|e| Error::io(&part, e))?;
        Ok(CloseReport {
            path: self.final_path,
            bytes: summary.bytes,
            messages: summary.messages,
            chunks: summary.chunks,
            dropped: self.dropped_total,
        })
    }
}
