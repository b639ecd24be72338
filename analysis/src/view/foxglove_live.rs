//! A run shown live in Foxglove while it is recorded (`waam print --view foxglove`, `waam
//! record --view foxglove`, `waam view <run> --follow --foxglove`): a Foxglove WebSocket
//! server (the `foxglove` crate's, loopback by default) whose channels carry what the run's
//! growing log holds, in the schemas of `waam log convert --to foxglove` ([`super::foxglove`]),
//! thinned as the Rerun live view is ([`LiveOptions`]).
//!
//! The follower reads the log ([`super::live::pump`]); the server queues what it logs for each
//! client and drops a slow client's oldest messages, so a client that falls behind, stalls or
//! goes away never holds the follower, and the recorder never knows either is there.
//!
//! Every channel is advertised when the server starts, before anything is recorded, so a client
//! that connects first misses nothing. Each message's log time is its row's `t_ns`.

use std::sync::Arc;

use ::foxglove::messages::{
    CameraCalibration, FrameTransforms, Log, PointCloud, RawImage, SceneUpdate,
};
use ::foxglove::{Context, Encode, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use serde::Serialize;
use waam_schemas::log::tail::{Decoders, TailMessage};
use waam_schemas::rows::{ControllerStatus, WeldCommand};

use super::foxglove::{
    Publish, cell_pose, deposited_update, event_log, executed_update, planned_update,
    profile_cloud, row_json, row_json_schema, tf, write_ir_frame, write_scan_frame,
};
use super::live::{
    Learnt, LiveOptions, LiveSummary, LiveTips, RunState, Shows, check_rates, open_tail, pump,
};
use super::run::{Every, joints2};
use super::*;
use crate::media::Colormap;

/// Where `--view foxglove` serves by default (Foxglove's own default port).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// The protobuf topics, each with its Foxglove schema.
fn protobuf_channels() -> Vec<(&'static str, Option<Schema>, String)> {
    fn of<T: Encode>(topic: &'static str) -> (&'static str, Option<Schema>, String) {
        (topic, T::get_schema(), T::get_message_encoding())
    }
    vec![
        of::<FrameTransforms>("/tf"),
        of::<SceneUpdate>("/cell"),
        of::<SceneUpdate>("/paths"),
        of::<RawImage>("/ir/image"),
        of::<CameraCalibration>("/ir/calibration"),
        of::<PointCloud>("/laser/profile"),
        of::<PointCloud>("/scan/points"),
        of::<Log>("/events"),
    ]
}

/// A Foxglove WebSocket server with the run's channels; stopped when dropped.
pub struct FoxgloveServer {
    /// The channels' context (the server and its channels hold it weakly).
    _ctx: Arc<Context>,
    handle: Option<WebSocketServerHandle>,
    host: String,
    port: u16,
    channels: BTreeMap<String, Arc<RawChannel>>,
    /// Messages logged per topic.
    sent: std::sync::Mutex<BTreeMap<String, u64>>,
}

impl std::fmt::Debug for FoxgloveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FoxgloveServer").field("url", &self.url()).finish_non_exhaustive()
    }
}

impl FoxgloveServer {
    /// Binds `addr` (`host:port`; port 0 takes a free one) and advertises every channel.
    pub fn start(addr: &str) -> Result<FoxgloveServer> {
        let bad = |why: &str| Error::Invalid(format!("--viewer {addr}: {why}"));
        let (host, port) = addr.rsplit_once(':').ok_or_else(|| bad("give host:port"))?;
        let port: u16 = port.parse().map_err(|_| bad("the port is not a number 0-65535"))?;
        let host = host.trim_start_matches('[').trim_end_matches(']').to_string();
        let ctx = Context::new();
        let mut channels = BTreeMap::new();
        let mut add = |topic: &str, schema: Option<Schema>, encoding: &str| -> Result<()> {
            let channel = ctx
                .channel_builder(topic)
                .message_encoding(encoding)
                .schema(schema)
                .build_raw()
                .map_err(|e| Error::Invalid(format!("Foxglove channel {topic}: {e}")))?;
            channels.insert(topic.to_string(), channel);
            Ok(())
        };
        for (topic, schema, encoding) in protobuf_channels() {
            add(topic, schema, &encoding)?;
        }
        for (topic, (name, schema)) in json_channels()? {
            add(topic, Some(Schema::new(name, "jsonschema", schema)), "json")?;
        }
        let handle = ctx
            .websocket_server()
            .name(concat!("waam ", env!("CARGO_PKG_VERSION")))
            .bind(host.clone(), port)
            .start_blocking()
            .map_err(|e| bad(&format!("the Foxglove server did not start: {e}")))?;
        let port = handle.port();
        Ok(FoxgloveServer {
            _ctx: ctx,
            handle: Some(handle),
            host,
            port,
            channels,
            sent: Default::default(),
        })
    }

    /// The address a Foxglove app connects to (Open connection > Foxglove WebSocket).
    pub fn url(&self) -> String {
        if self.host.contains(':') {
            format!("ws://[{}]:{}", self.host, self.port)
        } else {
            format!("ws://{}:{}", self.host, self.port)
        }
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    /// Clients connected now.
    pub fn clients(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// The topics served.
    pub fn topics(&self) -> Vec<String> {
        self.channels.keys().cloned().collect()
    }

    /// Messages logged so far, per topic (those logged while no client subscribed included).
    pub fn sent(&self) -> BTreeMap<String, u64> {
        self.sent.lock().map(|s| s.clone()).unwrap_or_default()
    }

    fn put(&self, topic: &str, t_ns: i64, data: &[u8]) -> Result<()> {
        let channel = self.channel(topic)?;
        channel
            .log_with_meta(data, PartialMetadata::with_log_time(u64::try_from(t_ns).unwrap_or(0)));
        if let Ok(mut sent) = self.sent.lock() {
            *sent.entry(topic.to_string()).or_default() += 1;
        }
        Ok(())
    }

    fn channel(&self, topic: &str) -> Result<&Arc<RawChannel>> {
        self.channels
            .get(topic)
            .ok_or_else(|| Error::Invalid(format!("{topic}: not a channel of the live server")))
    }
}

impl Drop for FoxgloveServer {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            // Not waited on: a stuck client must not hold the command's exit.
            h.stop().detach_all();
        }
    }
}

/// The server as a place to publish to.
struct ToServer<'a>(&'a FoxgloveServer);

impl Publish for ToServer<'_> {
    fn write<T: Encode>(&mut self, topic: &str, t_ns: i64, msg: &T) -> Result<()> {
        // Nothing is encoded for a channel no client subscribed to.
        if !self.0.channel(topic)?.has_sinks() {
            return Ok(());
        }
        let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
        msg.encode(&mut buf).map_err(|e| Error::Invalid(format!("{topic}: {e}")))?;
        self.0.put(topic, t_ns, &buf)
    }
}

/// The signal topics, as JSON messages for the Plot panel, each with its JSON schema.
/// A JSON channel: its topic, schema name and JSON schema.
type JsonChannel = (&'static str, (String, Vec<u8>));

fn json_channels() -> Result<Vec<JsonChannel>> {
    Ok(vec![
        (WeldState::TOPIC.name, row_json_schema::<WeldState>()?),
        (WeldCommand::TOPIC.name, row_json_schema::<WeldCommand>()?),
        (CurrentSample::TOPIC.name, row_json_schema::<CurrentSample>()?),
        (TrackFrame::TOPIC.name, row_json_schema::<TrackFrame>()?),
        (TrackLayer::TOPIC.name, row_json_schema::<TrackLayer>()?),
        (ControllerStatus::TOPIC.name, row_json_schema::<ControllerStatus>()?),
        (TruthStickout::TOPIC.name, row_json_schema::<TruthStickout>()?),
        (TruthLayer::TOPIC.name, row_json_schema::<TruthLayer>()?),
    ])
}

/// Follows the log at `log` until its end is read or `stop` says so, publishing it to the
/// clients of `server`.
pub fn follow_foxglove(
    log: &Path,
    server: &FoxgloveServer,
    opts: &LiveOptions,
    stop: &dyn Fn() -> bool,
) -> Result<LiveSummary> {
    check_rates(opts)?;
    let mut tail = open_tail(log)?;
    let mut live = FoxLive::new(server, tail.path(), opts);
    pump(&mut tail, &mut live, opts, stop)?;
    let mut summary = live.summary;
    let sent = server.sent();
    summary.entities = sent.keys().cloned().collect();
    Ok(summary)
}

/// The follower's state for Foxglove: what it has learnt of the run so far.
struct FoxLive<'a> {
    out: ToServer<'a>,
    state: RunState,
    tips: LiveTips,
    beads: BTreeMap<i64, Vec<TruthBead>>,
    scan_placed: bool,
    pose_due: Every,
    ir_due: Every,
    profile_due: Every,
    signal_due: BTreeMap<&'static str, Every>,
    opts: LiveOptions,
    summary: LiveSummary,
}

impl Shows for FoxLive<'_> {
    fn message(&mut self, d: &mut Decoders<'_>, m: &TailMessage<'_>) -> Result<()> {
        FoxLive::message(self, d, m)
    }

    fn after_read(&mut self, last: bool) -> Result<()> {
        self.flush_tips(last)
    }

    fn summary(&mut self) -> &mut LiveSummary {
        &mut self.summary
    }
}

impl<'a> FoxLive<'a> {
    fn new(server: &'a FoxgloveServer, source: &Path, opts: &LiveOptions) -> Self {
        FoxLive {
            out: ToServer(server),
            state: RunState::new(source),
            tips: LiveTips::new(opts.tip_hz),
            beads: BTreeMap::new(),
            scan_placed: false,
            pose_due: Every::new(opts.joint_hz),
            ir_due: Every::new(opts.ir_hz.max(1e-9)),
            profile_due: Every::new(opts.signal_hz / 4.0),
            signal_due: BTreeMap::new(),
            opts: opts.clone(),
            summary: LiveSummary::default(),
        }
    }

    fn message(&mut self, d: &mut Decoders<'_>, m: &TailMessage<'_>) -> Result<()> {
        let t = m.header.log_time as i64;
        if let Some(learnt) = self.state.take(d, m)? {
            match learnt {
                Learnt::Cell => {}
                Learnt::Placement(at) => {
                    let transforms = vec![tf(at, "plate", "part", &self.state.plate_from_part)];
                    self.out.write("/tf", at, &FrameTransforms { transforms })?;
                }
                Learnt::Planned(layers) => {
                    for (layer, at, strips) in layers {
                        self.out.write("/paths", at, &planned_update(layer, at, &strips))?;
                    }
                    self.summary.layers_planned = self.state.layers_planned();
                }
                Learnt::Events(events) => {
                    for e in &events {
                        self.out.write("/events", e.t_ns, &event_log(e))?;
                    }
                    self.summary.events += events.len() as u64;
                }
            }
            return Ok(());
        }
        match m.channel.topic.as_str() {
            topic if topic == JointState::TOPIC.name => {
                if !self.state.wants_joints(&self.pose_due, t) {
                    return Ok(());
                }
                for j in d.rows::<JointState>(m)?.unwrap_or_default() {
                    self.joints(&j)?;
                }
            }
            topic
                if topic == IrFrame::TOPIC.name && self.opts.ir_hz > 0.0 && self.ir_due.due(t) =>
            {
                let Some((config, _)) = &self.state.cell else { return Ok(()) };
                let cam = config.devices.ir_camera.clone();
                for f in d.rows::<IrFrame>(m)?.unwrap_or_default() {
                    crate::media::check_ir_frame(&self.state.source, &f)?;
                    write_ir_frame(&mut self.out, &f, &cam, Colormap::Raw, (0, u16::MAX))?;
                    self.summary.ir_frames += 1;
                }
            }
            topic if topic == LaserProfile::TOPIC.name && self.profile_due.due(t) => {
                for p in d.rows::<LaserProfile>(m)?.unwrap_or_default() {
                    self.out.write("/laser/profile", p.t_ns, &profile_cloud(&p))?;
                    self.summary.profiles += 1;
                }
            }
            topic if topic == TruthBead::TOPIC.name => {
                let rows = d.rows::<TruthBead>(m)?.unwrap_or_default();
                let layers: BTreeSet<i64> = rows.iter().map(|b| i64::from(b.layer)).collect();
                for b in rows {
                    self.beads.entry(i64::from(b.layer)).or_default().push(b);
                }
                for layer in layers {
                    let beads = &self.beads[&layer];
                    let at = beads[0].t_ns;
                    self.out.write("/paths", at, &deposited_update(layer, at, beads))?;
                }
            }
            topic if topic == ScanFrame::TOPIC.name => {
                for f in d.rows::<ScanFrame>(m)?.unwrap_or_default() {
                    write_scan_frame(&mut self.out, &f, &mut self.scan_placed)?;
                }
            }
            topic if topic == WeldState::TOPIC.name => self.json::<WeldState>(d, m, true)?,
            topic if topic == CurrentSample::TOPIC.name => {
                self.json::<CurrentSample>(d, m, true)?
            }
            topic if topic == TrackFrame::TOPIC.name => self.json::<TrackFrame>(d, m, true)?,
            topic if topic == ControllerStatus::TOPIC.name => {
                self.json::<ControllerStatus>(d, m, true)?
            }
            topic if topic == TruthStickout::TOPIC.name => {
                self.json::<TruthStickout>(d, m, true)?
            }
            topic if topic == WeldCommand::TOPIC.name => self.json::<WeldCommand>(d, m, false)?,
            topic if topic == TrackLayer::TOPIC.name => self.json::<TrackLayer>(d, m, false)?,
            topic if topic == TruthLayer::TOPIC.name => self.json::<TruthLayer>(d, m, false)?,
            _ => {}
        }
        Ok(())
    }

    /// The rows of a signal topic as JSON messages: at `signal_hz` when `thin`, else all.
    fn json<R: Row + Serialize>(
        &mut self,
        d: &mut Decoders<'_>,
        m: &TailMessage<'_>,
        thin: bool,
    ) -> Result<()> {
        let topic = R::TOPIC.name;
        let hz = self.opts.signal_hz;
        let due = self.signal_due.entry(topic).or_insert_with(|| Every::new(hz));
        if thin && !due.due_peek(m.header.log_time as i64) {
            return Ok(());
        }
        if !self.out.0.channel(topic)?.has_sinks() {
            return Ok(());
        }
        for r in d.rows::<R>(m)?.unwrap_or_default() {
            if thin && !due.due(r.t_ns()) {
                continue;
            }
            self.out.0.put(topic, r.t_ns(), &row_json(&r)?)?;
            self.summary.series_points += 1;
        }
        Ok(())
    }

    fn joints(&mut self, j: &JointState) -> Result<()> {
        let Some((_, cell)) = &self.state.cell else { return Ok(()) };
        let layer = self.state.layers.at(j.t_ns);
        let world_from_plate = cell.positioner.world_from_plate(&joints2(&j.s1_rad));
        let world_from_tip = cell.welder.world_from_tcp(&j.r1_rad);
        if self.pose_due.due(j.t_ns) {
            let (transforms, links) = cell_pose(cell, j, &world_from_plate, &world_from_tip);
            self.out.write("/tf", j.t_ns, &transforms)?;
            self.out.write("/cell", j.t_ns, &links)?;
            self.summary.poses += 1;
        }
        let world_from_part = world_from_plate * self.state.plate_from_part;
        self.tips.sample(j.t_ns, self.state.arc, layer, || {
            let tip = world_from_part.inverse() * (world_from_tip * Point3::origin());
            [tip.x, tip.y, tip.z]
        });
        Ok(())
    }

    /// Publishes the layers' tip paths that grew, at most twice a second (`all`: now).
    fn flush_tips(&mut self, all: bool) -> Result<()> {
        for (layer, strips) in self.tips.grown(all) {
            let at = self.state.layers.start_of(layer).unwrap_or(0);
            self.out.write("/paths", at, &executed_update(layer, at, &strips))?;
        }
        Ok(())
    }
}
