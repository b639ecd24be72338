//! The drivers: pure clients of the addresses in cell.toml. Job upload over FTP; host control
//! over HSES with every reply checked; the joint feedback the controller streams to this
//! host; the weld source's Modbus master; the sensor streams. None of them binds a device's
//! port (the feedback port is this host's own: the controller sends to it).

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use waam_schemas::rows::{
    AudioChunk, CurrentSample, IrFrame, LaserProfile, MocapFrame, Row, WeldCommand, WeldState,
};

use crate::Result;
use crate::clock::CellClock;
use crate::net::feedback::FeedbackReceiver;
use crate::net::hses::HsesClient;
use crate::net::modbus::WeldDriver;
use crate::protocol::feedback::{Feedback, SequenceEvent, SequenceStats};
use crate::protocol::weldcom::{ControlBits, WriteBlock};
use crate::streams::StreamClient;
use crate::virtual_cell::CellAddresses;

/// How long a driver waits to connect to a device (host time).
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// The sensor streams the recorder reads.
#[derive(Debug)]
pub struct SensorClients {
    pub current: StreamClient<CurrentSample>,
    pub audio: StreamClient<AudioChunk>,
    pub ir: Option<StreamClient<IrFrame>>,
    pub mocap: StreamClient<MocapFrame>,
    pub laser: StreamClient<LaserProfile>,
}

impl SensorClients {
    pub fn connect(a: &CellAddresses, ir: bool, clock: CellClock) -> Result<Self> {
        let t = CONNECT_TIMEOUT;
        Ok(SensorClients {
            current: StreamClient::connect(a.current, t, clock)?,
            audio: StreamClient::connect(a.audio, t, clock)?,
            ir: if ir { Some(StreamClient::connect(a.ir, t, clock)?) } else { None },
            mocap: StreamClient::connect(a.mocap, t, clock)?,
            laser: StreamClient::connect(a.laser, t, clock)?,
        })
    }
}

/// The joint feedback, read all the time on a thread of its own (as a UDP reader must: the
/// socket's buffer holds about a second), each datagram stamped with its arrival on the
/// cell's clock. The interlock looks at the last arrival, so a busy recorder is not taken
/// for a silent controller.
#[derive(Debug)]
pub struct FeedbackStream {
    rx: Receiver<(Feedback, SequenceEvent, i64, SequenceStats)>,
    last_rx_ns: Arc<AtomicI64>,
    /// The sequence statistics as of the last datagram drained.
    stats: std::cell::Cell<SequenceStats>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FeedbackStream {
    pub fn start(mut receiver: FeedbackReceiver, clock: CellClock) -> Result<Self> {
        let (tx, rx) = std::sync::mpsc::channel();
        let last_rx_ns = Arc::new(AtomicI64::new(clock.now_ns()));
        let stop = Arc::new(AtomicBool::new(false));
        let (l, sp) = (last_rx_ns.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("feedback-reader".into())
            .spawn(move || {
                while !sp.load(Ordering::SeqCst) {
                    let got = match receiver.drain() {
                        Ok(g) => g,
                        Err(_) => break,
                    };
                    if got.is_empty() {
                        std::thread::sleep(Duration::from_micros(200));
                        continue;
                    }
                    let now = clock.now_ns();
                    l.store(now, Ordering::SeqCst);
                    let stats = receiver.tracker.stats();
                    for (f, e) in got {
                        if tx.send((f, e, now, stats)).is_err() {
                            return;
                        }
                    }
                }
            })
            .map_err(|e| crate::Error::Invalid(format!("cannot start the feedback reader: {e}")))?;
        Ok(FeedbackStream {
            rx,
            last_rx_ns,
            stats: std::cell::Cell::new(SequenceStats::default()),
            stop,
            thread: Some(thread),
        })
    }

    /// Every datagram that has arrived, in arrival order, with its arrival time.
    pub fn drain(&self) -> Vec<(Feedback, SequenceEvent, i64)> {
        self.rx
            .try_iter()
            .map(|(f, e, t, s)| {
                self.stats.set(s);
                (f, e, t)
            })
            .collect()
    }

    /// When the last datagram arrived (cell clock, ns).
    pub fn last_rx_ns(&self) -> i64 {
        self.last_rx_ns.load(Ordering::SeqCst)
    }

    /// The sequence statistics of the datagrams drained so far.
    pub fn stats(&self) -> SequenceStats {
        self.stats.get()
    }
}

impl Drop for FeedbackStream {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How far behind its schedule the weld master may fall and still make the cycles up: ten
/// cycles, or the host floor of the interlocks (100 ms of host time) on a fast clock.
fn catch_up_s(period_s: f64, speed: f64) -> f64 {
    (10.0 * period_s).max(super::interlocks::HOST_FLOOR_S * speed)
}

/// The weld source's fieldbus master on a thread of its own: the command block out and the
/// state block in, every cycle of cell time (100 Hz), whatever the recorder is doing; at
/// once when [`WeldLink::urgent`] asks (the interlock's arc-off).
#[derive(Debug)]
pub struct WeldLink {
    block: Arc<Mutex<WriteBlock>>,
    urgent: Arc<AtomicBool>,
    rx: Receiver<(i64, Result<WeldState>)>,
    reconnects: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl WeldLink {
    /// Starts cycling `driver` at `cycle_hz` of cell time; a call may take `timeout`.
    /// `read_only`: the state block alone by function 4, never a write (`waam record`).
    pub fn start(
        mut driver: WeldDriver,
        clock: CellClock,
        cycle_hz: f64,
        timeout: Duration,
        read_only: bool,
    ) -> Result<Self> {
        driver.timeout = timeout;
        let block = Arc::new(Mutex::new(driver.block()));
        let urgent = Arc::new(AtomicBool::new(false));
        let reconnects = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel();
        let (b, u, r, sp) = (block.clone(), urgent.clone(), reconnects.clone(), stop.clone());
        let period = 1.0 / cycle_hz.max(1e-3);
        let catch_up = catch_up_s(period, clock.speed());
        let thread = std::thread::Builder::new()
            .name("weld-master".into())
            .spawn(move || {
                let mut next = clock.elapsed_s();
                while !sp.load(Ordering::SeqCst) {
                    let now = clock.elapsed_s();
                    if now < next && !u.swap(false, Ordering::SeqCst) {
                        clock.sleep_until(next, Duration::from_micros(200));
                        continue;
                    }
                    // A cycle the host started late is made up at once (a burst), as long as
                    // the master is at most `catch_up_s` behind: on a fast cell clock the
                    // host's scheduling jitter is many cycles of cell time, and the source
                    // must still see its 100 Hz on average. Further behind, the schedule
                    // restarts from now and those cycles are lost.
                    next += period;
                    if now - next > catch_up {
                        next = now;
                    }
                    if let Ok(b) = b.lock() {
                        driver.set_block(*b);
                    }
                    let t = clock.now_ns();
                    let res = if read_only { driver.read_state(t) } else { driver.cycle(t) };
                    r.store(driver.reconnects, Ordering::SeqCst);
                    if tx.send((t, res)).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| crate::Error::Invalid(format!("cannot start the weld master: {e}")))?;
        Ok(WeldLink { block, urgent, rx, reconnects, stop, thread: Some(thread) })
    }

    /// Whether the block asks for the arc.
    pub fn weld_start(&self) -> bool {
        self.block.lock().is_ok_and(|b| b.control.weld_start())
    }

    /// Sets weld start (with `job`) or stop from the next cycle; the `/weld/command` row.
    pub fn command(&self, start: bool, job: u16, t_ns: i64) -> WeldCommand {
        let mut b = self.block.lock().unwrap_or_else(|p| p.into_inner());
        b.control =
            b.control.with(ControlBits::WELD_START, start).with(ControlBits::ROBOT_READY, true);
        if start {
            b.job = job;
        }
        crate::net::modbus::command_row(&b, t_ns)
    }

    /// The next cycle goes out now.
    pub fn urgent(&self) {
        self.urgent.store(true, Ordering::SeqCst);
    }

    /// The cycles done since the last call: (cell time, state or why not).
    pub fn drain(&self) -> Vec<(i64, Result<WeldState>)> {
        self.rx.try_iter().collect()
    }

    /// Waits (at most `timeout`, host time) for the next cycle's result.
    pub fn next(&self, timeout: Duration) -> Option<(i64, Result<WeldState>)> {
        self.rx.recv_timeout(timeout).ok()
    }

    pub fn reconnects(&self) -> u64 {
        self.reconnects.load(Ordering::SeqCst)
    }
}

impl Drop for WeldLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Every driver of a cell.
#[derive(Debug)]
pub struct Drivers {
    pub addresses: CellAddresses,
    pub hses: HsesClient,
    pub weld: WeldLink,
    pub feedback: FeedbackStream,
    /// The sensor streams (`None` once closed).
    pub sensors: Option<SensorClients>,
}

impl Drivers {
    /// Connects to `addresses`, the feedback arriving on `feedback` (bound by the caller:
    /// this host's port).
    /// Connects to `addresses`; `passive`: every driver read-only (`waam record`).
    pub fn connect(
        addresses: CellAddresses,
        feedback: FeedbackReceiver,
        ir: bool,
        cell: &waam_schemas::config::CellConfig,
        clock: CellClock,
        passive: bool,
    ) -> Result<Self> {
        // A weld-source call may take 20 ms of cell time, and at least 5 ms of host time
        // (the host's scheduling).
        let timeout = clock.wall(0.02).max(Duration::from_millis(5));
        let weld = WeldLink::start(
            WeldDriver::connect(addresses.modbus)?,
            clock,
            cell.devices.weld_source.cycle_hz,
            timeout,
            passive,
        )?;
        Ok(Drivers {
            addresses,
            hses: HsesClient::connect(addresses.hses)?,
            weld,
            feedback: FeedbackStream::start(feedback, clock)?,
            sensors: Some(SensorClients::connect(&addresses, ir, clock)?),
        })
    }
}

/// The offset of a device's clock from the host's (the cell's), measured from the stamps
/// of what it sends: `host receive time - device stamp`, whose smallest value over the
/// first `warmup` samples is the offset plus the shortest transit. The offset is then held
/// (so mapped times stay in order); later samples still measure the spread and the drift.
#[derive(Debug, Clone)]
pub struct ClockOffset {
    pub device: &'static str,
    pub domain: &'static str,
    warmup: u32,
    samples: u64,
    offset_ns: Option<i64>,
    window_min_ns: i64,
    window_max_ns: i64,
    first_host_ns: i64,
    first_min_ns: Option<i64>,
}

impl ClockOffset {
    pub fn new(device: &'static str, domain: &'static str, warmup: u32) -> Self {
        ClockOffset {
            device,
            domain,
            warmup,
            samples: 0,
            offset_ns: None,
            window_min_ns: i64::MAX,
            window_max_ns: i64::MIN,
            first_host_ns: 0,
            first_min_ns: None,
        }
    }

    /// A sample stamped `device_ns` arrived at `host_ns`.
    pub fn sample(&mut self, device_ns: i64, host_ns: i64) {
        let d = host_ns - device_ns;
        self.samples += 1;
        if self.samples <= u64::from(self.warmup) {
            self.offset_ns = Some(self.offset_ns.map_or(d, |o| o.min(d)));
            self.first_host_ns = host_ns;
        }
        self.window_min_ns = self.window_min_ns.min(d);
        self.window_max_ns = self.window_max_ns.max(d);
    }

    /// Maps a device stamp onto the host clock.
    pub fn to_host(&self, device_ns: i64) -> i64 {
        device_ns + self.offset_ns.unwrap_or(0)
    }

    pub fn offset_ns(&self) -> Option<i64> {
        self.offset_ns
    }

    /// The `/clock/sync` row of the window since the last call (none before any sample).
    pub fn row(&mut self, t_ns: i64) -> Option<waam_schemas::rows::ClockSync> {
        let offset = self.offset_ns?;
        if self.window_min_ns == i64::MAX {
            return None;
        }
        let first = *self.first_min_ns.get_or_insert(self.window_min_ns);
        let span_s = (t_ns - self.first_host_ns) as f64 * 1e-9;
        let drift_ppm =
            if span_s > 1.0 { (self.window_min_ns - first) as f64 * 1e-3 / span_s } else { 0.0 };
        let row = waam_schemas::rows::ClockSync {
            t_ns,
            device: self.device.into(),
            domain: self.domain.into(),
            offset_ns: offset,
            drift_ppm,
            // The spread of receive - stamp over the window: transit jitter plus batching.
            error_ns: (self.window_max_ns - self.window_min_ns).max(0)
                + (self.window_min_ns - offset).abs(),
        };
        self.window_min_ns = i64::MAX;
        self.window_max_ns = i64::MIN;
        Some(row)
    }
}

/// The topic name of a row type.
pub fn topic<R: Row>() -> &'static str {
    R::TOPIC.name
}

/// An address as `host:port` for messages.
pub fn addr(a: SocketAddr) -> String {
    a.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_is_the_shortest_transit_and_holds_after_warm_up() {
        let mut c = ClockOffset::new("dev", "sim", 3);
        // Device 5 s behind the host; transits 3, 1, 2 ms, then a fast one after warm-up.
        c.sample(0, 5_003_000_000);
        c.sample(10_000_000, 5_011_000_000);
        c.sample(20_000_000, 5_022_000_000);
        assert_eq!(c.offset_ns(), Some(5_001_000_000));
        c.sample(30_000_000, 5_030_500_000);
        assert_eq!(c.offset_ns(), Some(5_001_000_000), "held after warm-up");
        assert_eq!(c.to_host(40_000_000), 5_041_000_000);
        let r = c.row(5_040_000_000).unwrap_or_default();
        assert_eq!(r.offset_ns, 5_001_000_000);
        assert_eq!(r.error_ns, (3_000_000 - 500_000) + 500_000);
        assert!(c.row(5_050_000_000).is_none(), "no samples in the new window");
    }
}
