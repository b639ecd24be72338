//! Sensor streams over TCP: each sensor's rows as one Arrow IPC stream (the IPC streaming
//! format: the schema message, then record batches of the sensor's topic schema exactly as
//! `/schemas` records it, then the end-of-stream marker), one TCP port per sensor.
//!
//! Any Arrow implementation reads them (`pyarrow.ipc.open_stream(socket.makefile("rb"))`).
//! The device end ([`StreamServer`]) serves every client that connects from then on; rows
//! produced while nobody listens are gone, as a live sensor's are. A client ends its stream
//! by sending one byte: the server then writes the end-of-stream marker and closes, so the
//! client has read every row the server wrote, and the server knows how many that was
//! ([`StreamServer::closed`]). The scanner's port is a request: a client that connects is
//! sent one scan and the end of the stream.
//!
//! A slow client never blocks the device: each connection has a bounded queue, and a batch
//! that does not fit is dropped and counted.

use std::io::{BufReader, BufWriter, Read};
use std::marker::PhantomData;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arrow_array::RecordBatch;
use waam_schemas::rows::Row;

use crate::clock::CellClock;
use crate::{Error, Result};

/// Batches a connection may have queued before the device drops what comes next.
pub const QUEUE_BATCHES: usize = 1024;

/// Batches a client's reader thread holds decoded before it stops reading: a recorder that
/// falls behind leaves the rest in the socket, then the device's queue drops them (counted
/// there, a gap in the log), so its memory stays bounded however far behind it is.
pub const CLIENT_QUEUE_BATCHES: usize = 256;

/// How often a device's listener looks for a new connection, and how often an idle
/// connection's writer looks at its flags (host time).
const ACCEPT_POLL: Duration = Duration::from_millis(20);
const WRITER_POLL: Duration = Duration::from_millis(50);

fn dev(topic: &str, message: String) -> Error {
    Error::Device { device: format!("sensor stream {topic}"), message }
}

enum Msg {
    Batch(RecordBatch, u64),
    Finish,
    /// The client asked for the end of its stream (sent by the connection's reader).
    Closing,
    /// Half a message, then the connection closed (fault injection: a pulled cable).
    Cut,
}

/// A connection's queue and what it has written.
struct Subscriber {
    tx: SyncSender<Msg>,
    peer: SocketAddr,
}

/// How a connection ended: its peer and the rows written to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamClosed {
    pub peer: SocketAddr,
    pub rows: u64,
}

#[derive(Default)]
struct Shared {
    subscribers: Mutex<Vec<Subscriber>>,
    closed: Mutex<Vec<StreamClosed>>,
    stop: AtomicBool,
}

/// The device end of one sensor's stream.
pub struct StreamServer<R: Row> {
    shared: Arc<Shared>,
    accept: Option<std::thread::JoinHandle<()>>,
    pub addr: SocketAddr,
    pending: Vec<R>,
    batch_rows: usize,
    max_age_ns: i64,
    pending_since_ns: Option<i64>,
    /// Rows queued to at least one connection, and rows dropped for a full queue.
    pub sent_rows: u64,
    pub dropped_rows: u64,
    /// Cut ([`StreamServer::cut_all`]): nothing more is sent.
    cut: bool,
    _row: PhantomData<R>,
}

impl<R: Row> std::fmt::Debug for StreamServer<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamServer")
            .field("topic", &R::TOPIC.name)
            .field("addr", &self.addr)
            .finish()
    }
}

impl<R: Row> StreamServer<R> {
    /// Listens on `bind` (port 0: an ephemeral one). Rows are sent in batches of the topic's
    /// rows per message, or whatever is pending after `max_age_s` of cell time.
    pub fn bind(bind: SocketAddr, max_age_s: f64) -> Result<Self> {
        let topic = R::TOPIC.name;
        let listener = TcpListener::bind(bind)
            .map_err(|e| dev(topic, format!("cannot listen on {bind}: {e}")))?;
        listener.set_nonblocking(true).map_err(|e| dev(topic, e.to_string()))?;
        let addr = listener.local_addr().map_err(|e| dev(topic, e.to_string()))?;
        let shared = Arc::new(Shared::default());
        let s = shared.clone();
        let accept = std::thread::Builder::new()
            .name(format!("stream-{}", topic.trim_start_matches('/').replace('/', "-")))
            .spawn(move || accept_loop::<R>(listener, s))
            .map_err(|e| dev(topic, e.to_string()))?;
        Ok(StreamServer {
            shared,
            accept: Some(accept),
            addr,
            pending: Vec::new(),
            batch_rows: (R::TOPIC.rows_per_message as usize).max(1),
            max_age_ns: (max_age_s * 1e9) as i64,
            pending_since_ns: None,
            sent_rows: 0,
            dropped_rows: 0,
            cut: false,
            _row: PhantomData,
        })
    }

    /// Connections open now.
    pub fn subscribers(&self) -> usize {
        self.shared.subscribers.lock().map_or(0, |s| s.len())
    }

    /// Connections that have ended, with the rows each was sent (taken).
    pub fn closed(&self) -> Vec<StreamClosed> {
        self.shared.closed.lock().map(|mut c| std::mem::take(&mut *c)).unwrap_or_default()
    }

    /// Adds rows produced at cell time `now_ns`; sends what is due.
    pub fn push(&mut self, rows: Vec<R>, now_ns: i64) -> Result<()> {
        if rows.is_empty() && self.pending.is_empty() {
            return Ok(());
        }
        if self.pending_since_ns.is_none() && !rows.is_empty() {
            self.pending_since_ns = Some(now_ns);
        }
        self.pending.extend(rows);
        let old = self.pending_since_ns.is_some_and(|t| now_ns - t >= self.max_age_ns);
        while self.pending.len() >= self.batch_rows {
            let rest = self.pending.split_off(self.batch_rows);
            let batch = std::mem::replace(&mut self.pending, rest);
            self.send(&batch)?;
        }
        if old && !self.pending.is_empty() {
            let batch = std::mem::take(&mut self.pending);
            self.send(&batch)?;
        }
        if self.pending.is_empty() {
            self.pending_since_ns = None;
        }
        Ok(())
    }

    /// Sends whatever is pending.
    pub fn flush(&mut self) -> Result<()> {
        let batch = std::mem::take(&mut self.pending);
        self.pending_since_ns = None;
        if batch.is_empty() { Ok(()) } else { self.send(&batch) }
    }

    fn send(&mut self, rows: &[R]) -> Result<()> {
        let Ok(mut subs) = self.shared.subscribers.lock() else { return Ok(()) };
        if subs.is_empty() || self.cut {
            return Ok(());
        }
        let batch = R::to_batch(rows)?;
        let n = rows.len() as u64;
        let mut taken = false;
        subs.retain(|s| match s.tx.try_send(Msg::Batch(batch.clone(), n)) {
            Ok(()) => {
                taken = true;
                true
            }
            Err(TrySendError::Full(_)) => {
                self.dropped_rows += n;
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
        if taken {
            self.sent_rows += n;
        }
        Ok(())
    }

    /// Cuts every open connection in the middle of a message, and sends nothing more to
    /// anyone (fault injection: the sensor's cable pulled).
    pub fn cut_all(&mut self) {
        self.cut = true;
        self.pending.clear();
        if let Ok(mut subs) = self.shared.subscribers.lock() {
            for s in subs.drain(..) {
                let _ = s.tx.send(Msg::Cut);
            }
        }
    }

    /// Whether [`StreamServer::cut_all`] was called.
    pub fn is_cut(&self) -> bool {
        self.cut
    }

    /// Ends every open connection's stream (the scanner, after a scan).
    pub fn finish_all(&mut self) {
        if let Ok(mut subs) = self.shared.subscribers.lock() {
            for s in subs.drain(..) {
                let _ = s.tx.send(Msg::Finish);
            }
        }
    }
}

impl<R: Row> Drop for StreamServer<R> {
    fn drop(&mut self) {
        self.finish_all();
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

fn accept_loop<R: Row>(listener: TcpListener, shared: Arc<Shared>) {
    let mut writers = Vec::new();
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, peer)) => {
                let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE_BATCHES);
                let wake = tx.clone();
                if let Ok(mut subs) = shared.subscribers.lock() {
                    subs.push(Subscriber { tx, peer });
                }
                let s = shared.clone();
                if let Ok(h) = std::thread::Builder::new()
                    .name("stream-writer".into())
                    .spawn(move || write_loop::<R>(stream, peer, (rx, wake), s))
                {
                    writers.push(h);
                }
            }
            // Connections are rare: a client waits at most this long to be served, and an
            // idle device does not wake its threads a thousand times a second.
            Err(_) => std::thread::sleep(ACCEPT_POLL),
        }
    }
    // Writers end when their queue is finished or dropped.
    if let Ok(mut subs) = shared.subscribers.lock() {
        subs.clear();
    }
    for h in writers {
        let _ = h.join();
    }
}

fn write_loop<R: Row>(
    stream: TcpStream,
    peer: SocketAddr,
    (rx, wake): (Receiver<Msg>, SyncSender<Msg>),
    shared: Arc<Shared>,
) {
    let _ = stream.set_nodelay(true);
    // The client asks for the end of the stream by sending anything (or closing): the
    // writer is woken by a message, or finds the flag when its queue is full.
    let closing = Arc::new(AtomicBool::new(false));
    if let Ok(mut r) = stream.try_clone() {
        let c = closing.clone();
        let _ = std::thread::Builder::new().name("stream-eof".into()).spawn(move || {
            let mut b = [0u8; 1];
            let _ = r.read(&mut b);
            c.store(true, Ordering::SeqCst);
            let _ = wake.try_send(Msg::Closing);
        });
    }
    let mut rows = 0u64;
    let schema = R::schema();
    let Ok(mut w) = arrow_ipc::writer::StreamWriter::try_new(BufWriter::new(stream), &schema)
    else {
        return;
    };
    let mut ok = w.flush().is_ok();
    while ok && !closing.load(Ordering::SeqCst) {
        match rx.recv_timeout(WRITER_POLL) {
            Ok(Msg::Batch(b, n)) => {
                ok = w.write(&b).and_then(|_| w.flush()).is_ok();
                if ok {
                    rows += n;
                }
            }
            Ok(Msg::Finish | Msg::Closing) => break,
            Ok(Msg::Cut) => {
                // An IPC message's continuation marker and a length, and not the message.
                use std::io::Write;
                let s = w.get_mut().get_mut();
                let _ = s.write_all(&[0xff, 0xff, 0xff, 0xff, 0x00, 0x01, 0x00, 0x00, 0x10]);
                let _ = s.shutdown(std::net::Shutdown::Both);
                ok = false;
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    // Counted before the end of the stream goes out: a client that has read to the end
    // finds its connection among the closed ones.
    if let Ok(mut subs) = shared.subscribers.lock() {
        subs.retain(|s| s.peer != peer);
    }
    if let Ok(mut c) = shared.closed.lock() {
        c.push(StreamClosed { peer, rows });
    }
    if ok {
        let _ = w.finish();
    }
}

/// The recorder's end of one sensor's stream: a reader thread decoding batches into rows.
#[derive(Debug)]
pub struct StreamClient<R: Row> {
    rx: Receiver<Result<(Vec<R>, i64)>>,
    stream: TcpStream,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Rows received so far.
    pub rows: u64,
    pub addr: SocketAddr,
    /// When the newest batch drained arrived (the reader's clock, ns).
    pub last_arrival_ns: Option<i64>,
    /// The stream broke (its error was returned once): it delivers nothing more.
    broken: bool,
}

impl<R: Row> StreamClient<R> {
    /// Connects to `addr`, trying again until `timeout` (host time) has passed; each batch
    /// is stamped with its arrival on `clock`.
    pub fn connect(addr: SocketAddr, timeout: Duration, clock: CellClock) -> Result<Self> {
        let topic = R::TOPIC.name;
        let deadline = Instant::now() + timeout;
        let stream = loop {
            match TcpStream::connect_timeout(&addr, Duration::from_millis(200)) {
                Ok(s) => break s,
                Err(e) if Instant::now() >= deadline => {
                    return Err(dev(topic, format!("cannot connect to {addr}: {e}")));
                }
                Err(_) => std::thread::sleep(Duration::from_millis(20)),
            }
        };
        let _ = stream.set_nodelay(true);
        let read = stream.try_clone().map_err(|e| dev(topic, e.to_string()))?;
        let (tx, rx) = std::sync::mpsc::sync_channel(CLIENT_QUEUE_BATCHES);
        let thread = std::thread::Builder::new()
            .name("stream-reader".into())
            .spawn(move || read_loop::<R>(read, addr, tx, clock))
            .map_err(|e| dev(topic, e.to_string()))?;
        Ok(StreamClient {
            rx,
            stream,
            thread: Some(thread),
            rows: 0,
            addr,
            last_arrival_ns: None,
            broken: false,
        })
    }

    /// Every row received so far (oldest first, into `out` also when it fails); an error
    /// once if the stream broke or does not carry this topic's schema, then `Ok(false)`, as
    /// for a stream that ended.
    pub fn drain(&mut self, out: &mut Vec<R>) -> Result<bool> {
        if self.broken {
            return Ok(false);
        }
        loop {
            match self.rx.try_recv() {
                Ok(Ok((rows, at))) => {
                    self.rows += rows.len() as u64;
                    self.last_arrival_ns = Some(at);
                    out.extend(rows);
                }
                Ok(Err(e)) => {
                    self.broken = true;
                    return Err(e);
                }
                Err(std::sync::mpsc::TryRecvError::Empty) => return Ok(true),
                Err(std::sync::mpsc::TryRecvError::Disconnected) => return Ok(false),
            }
        }
    }

    /// Asks the device to end the stream and reads it to its end (at most `timeout`).
    pub fn close(mut self, timeout: Duration, out: &mut Vec<R>) -> Result<()> {
        use std::io::Write;
        if self.broken {
            return Ok(());
        }
        let _ = self.stream.write_all(&[0]);
        let deadline = Instant::now() + timeout;
        loop {
            match self.rx.recv_timeout(Duration::from_millis(5)) {
                Ok(Ok((rows, at))) => {
                    self.rows += rows.len() as u64;
                    self.last_arrival_ns = Some(at);
                    out.extend(rows);
                }
                Ok(Err(e)) => return Err(e),
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) if Instant::now() >= deadline => {
                    let _ = self.stream.shutdown(std::net::Shutdown::Both);
                    return Err(dev(
                        R::TOPIC.name,
                        format!("the stream from {} did not end within {timeout:?}", self.addr),
                    ));
                }
                Err(_) => {}
            }
        }
        if let Some(h) = self.thread.take() {
            let _ = h.join();
        }
        Ok(())
    }
}

impl<R: Row> Drop for StreamClient<R> {
    fn drop(&mut self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }
}

fn read_loop<R: Row>(
    stream: TcpStream,
    addr: SocketAddr,
    tx: SyncSender<Result<(Vec<R>, i64)>>,
    clock: CellClock,
) {
    let topic = R::TOPIC.name;
    let reader = match arrow_ipc::reader::StreamReader::try_new(BufReader::new(stream), None) {
        Ok(r) => r,
        Err(e) => {
            let _ = tx.send(Err(dev(topic, format!("{addr}: not an Arrow IPC stream: {e}"))));
            return;
        }
    };
    let want = R::schema();
    if reader.schema().fields() != want.fields() {
        let _ = tx.send(Err(dev(
            topic,
            format!(
                "{addr} serves another schema than {}/{}: {:?}",
                R::TOPIC.schema,
                R::TOPIC.version,
                reader.schema()
            ),
        )));
        return;
    }
    for batch in reader {
        let at = clock.now_ns();
        let rows = batch
            .map_err(|e| dev(topic, format!("{addr}: broken stream: {e}")))
            .and_then(|b| R::from_batch(&b).map_err(Error::from))
            .map(|r| (r, at));
        let stop = rows.is_err();
        if tx.send(rows).is_err() || stop {
            return;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use waam_schemas::rows::CurrentSample;

    /// A client of `server`, once the server has it (at most 2 s).
    fn connected(server: &StreamServer<CurrentSample>) -> StreamClient<CurrentSample> {
        let client =
            StreamClient::connect(server.addr, Duration::from_secs(2), CellClock::start(1.0))
                .unwrap();
        let t0 = Instant::now();
        while server.subscribers() == 0 && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(1));
        }
        client
    }

    #[test]
    fn a_stream_cut_mid_message_is_an_error_once_then_ended_with_every_row_before_it() {
        let mut server =
            StreamServer::<CurrentSample>::bind("127.0.0.1:0".parse().unwrap(), 0.0).unwrap();
        let mut client = connected(&server);
        for k in 0..10 {
            server.push(vec![CurrentSample { t_ns: k, current_a: 0.0 }], k).unwrap();
        }
        server.cut_all();
        // Nothing after the cut is sent, to this client or any other.
        server.push(vec![CurrentSample { t_ns: 99, current_a: 0.0 }], 99).unwrap();
        let (mut got, mut err) = (Vec::new(), None);
        let t0 = Instant::now();
        while err.is_none() && t0.elapsed() < Duration::from_secs(2) {
            err = client.drain(&mut got).err();
            std::thread::sleep(Duration::from_millis(1));
        }
        let err = err.expect("the cut is an error").to_string();
        assert!(err.contains("broken stream") && err.contains("/current/samples"), "{err}");
        assert_eq!(got.iter().map(|r| r.t_ns).collect::<Vec<_>>(), (0..10).collect::<Vec<_>>());
        assert!(!client.drain(&mut got).unwrap(), "then ended, as a closed stream");
        client.close(Duration::from_secs(1), &mut got).unwrap();
        assert_eq!(got.len(), 10);
    }

    #[test]
    fn a_stream_carries_every_row_written_and_counts_them_at_the_close() {
        let mut server =
            StreamServer::<CurrentSample>::bind("127.0.0.1:0".parse().unwrap(), 0.01).unwrap();
        // Rows before anyone listens are gone.
        server.push(vec![CurrentSample { t_ns: 0, current_a: 1.0 }; 50], 0).unwrap();
        server.flush().unwrap();
        let mut client = connected(&server);
        let mut got = Vec::new();
        for k in 0..1234 {
            server
                .push(vec![CurrentSample { t_ns: k, current_a: k as f32 }], k * 1_000_000)
                .unwrap();
            if k % 100 == 0 {
                client.drain(&mut got).unwrap();
            }
        }
        server.flush().unwrap();
        let t0 = Instant::now();
        while got.len() < 1234 && t0.elapsed() < Duration::from_secs(2) {
            client.drain(&mut got).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        client.close(Duration::from_secs(2), &mut got).unwrap();
        let closed = server.closed();
        assert_eq!(closed.len(), 1);
        // What the client read is exactly what the server wrote to it, in order.
        assert_eq!(closed[0].rows, got.len() as u64);
        assert_eq!(got.len(), 1234);
        assert!(got.windows(2).all(|w| w[1].t_ns == w[0].t_ns + 1));
        assert_eq!(got[0].t_ns, 0);
    }

    #[test]
    fn a_stream_of_another_schema_is_refused_by_name() {
        let server =
            StreamServer::<CurrentSample>::bind("127.0.0.1:0".parse().unwrap(), 0.01).unwrap();
        let mut client = StreamClient::<waam_schemas::rows::AudioChunk>::connect(
            server.addr,
            Duration::from_secs(2),
            CellClock::start(1.0),
        )
        .unwrap();
        let t0 = Instant::now();
        let err = loop {
            let mut out = Vec::new();
            match client.drain(&mut out) {
                Err(e) => break e.to_string(),
                Ok(_) if t0.elapsed() > Duration::from_secs(2) => panic!("no error"),
                Ok(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        };
        assert!(err.contains("/audio/chunk") && err.contains("another schema"), "{err}");
    }
}
