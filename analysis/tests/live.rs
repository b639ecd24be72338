//! The live view: a follower of a run's log while it is recorded (`waam_analysis::view::live`).
//! The runs are synthetic sessions of the reference cell, paced at real time and written
//! through the same log writer as a print; their rows depend only on the seed and the start
//! time, so two sessions of one seed are the same run shifted in time.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use arrow_array::{ArrayRef, Int64Array, RecordBatch};
use waam_analysis::view::Target;
use waam_analysis::view::live::{LiveOptions, LiveSummary, follow, new_run_log, run_folders};
use waam_ingest::synthetic::{SessionOptions, SessionReport, record_session};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::RunEvent;
use waam_schemas::workload::Stream;

fn options(runs: &Path) -> SessionOptions {
    SessionOptions {
        runs_dir: runs.to_path_buf(),
        layers: 2,
        layer_secs: 1.5,
        hop_secs: 0.5,
        speed: Some(1.0),
        seed: 7,
        streams: vec![Stream::Joints, Stream::Weld, Stream::Ir, Stream::Current, Stream::Laser],
        ..SessionOptions::default()
    }
}

fn record(runs: &Path) -> SessionReport {
    record_session(&options(runs), &CellConfig::reference(), &MaterialTable::reference(), |_| {})
        .unwrap()
}

/// Starts a follower of the next run to appear in `runs`, showing it on `target`; its
/// result comes on the channel.
fn follower(runs: &Path, target: Target) -> mpsc::Receiver<waam_analysis::Result<LiveSummary>> {
    std::fs::create_dir_all(runs).unwrap();
    let before = run_folders(runs);
    let runs = runs.to_path_buf();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let t0 = std::time::Instant::now();
        let give_up = || t0.elapsed() > Duration::from_secs(60);
        let log = new_run_log(&runs, &before, &give_up).expect("a run appears");
        let r = follow(&log, &target, &LiveOptions::default(), Duration::from_secs(1), &|| false);
        let _ = tx.send(r);
    });
    rx
}

/// The run followed as it was written, to an .rrd: every message the writer wrote was read,
/// over many reads while the file grew (not once at the end), and the cell, IR frames,
/// signals and events were shown at the follower's rates.
#[test]
fn a_live_view_shows_a_run_while_it_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let rrd = dir.path().join("live.rrd");
    let rx = follower(&runs, Target::Rrd(rrd.clone()));
    let report = record(&runs);
    let live = rx.recv_timeout(Duration::from_secs(60)).expect("the follower ends").unwrap();
    println!("{live}; {} reads", live.reads);
    assert!(live.finished, "{live:?}");
    assert_eq!(live.messages, report.log.messages, "every message written is read");
    // 4 s of recording, looked at every 100 ms: a follower that read only the finished file
    // would have read it in one go.
    assert!(live.reads >= 10, "{} reads", live.reads);
    let (t0, t1) = (report.layers[0].0, report.layers.last().unwrap().1);
    let secs = (t1 - t0) as f64 * 1e-9;
    let opts = LiveOptions::default();
    // Poses at joint_hz over the whole session (the hops too), IR frames at ir_hz.
    let reader = LogReader::open(&report.path).unwrap();
    let span = |topic: &str| {
        let t = reader.topics().unwrap();
        let t = t.iter().find(|i| i.topic == topic).unwrap();
        (t.last_ns.unwrap() - t.first_ns.unwrap()) as f64 * 1e-9
    };
    use waam_schemas::rows::{IrFrame, JointState, LaserProfile, Row};
    let want = span(JointState::TOPIC.name) * opts.joint_hz;
    assert!((live.poses as f64 - want).abs() <= 2.0, "{} poses, {want:.1} expected", live.poses);
    let want = span(IrFrame::TOPIC.name) * opts.ir_hz;
    assert!(
        (live.ir_frames as f64 - want).abs() <= 2.0,
        "{} IR frames, {want:.1} expected",
        live.ir_frames
    );
    let want = span(LaserProfile::TOPIC.name) * opts.signal_hz / 4.0;
    assert!((live.profiles as f64 - want).abs() <= 2.0, "{} profiles, {want:.1}", live.profiles);
    let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL).unwrap();
    assert_eq!(live.events, events.len() as u64);
    for e in [
        "world/r1/links",
        "world/r1/torch",
        "world/ir_camera/image",
        "series/weld/current_a",
        "series/clamp/current_a",
        "laser/profile",
        "events",
    ] {
        assert!(live.entities.iter().any(|x| x == e), "{e} not in {:?}", live.entities);
    }
    // The wire tip's path while the arc burned, for both layers.
    let executed = live.entities.iter().filter(|e| e.contains("path/executed")).count();
    assert_eq!(executed, 2, "{:?}", live.entities);
    assert!(secs > 3.0 && live.series_points > (secs * opts.signal_hz) as u64);
    assert!(std::fs::metadata(&rrd).unwrap().len() > 0);
}

/// A viewer that accepts the connection and never reads: the run recorded with it following
/// is the run recorded without (every row of every topic the same, once shifted by the
/// sessions' start times), and nothing was dropped by the writer.
#[test]
fn a_stuck_viewer_changes_nothing_in_the_recording() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = format!("rerun+http://{}/proxy", listener.local_addr().unwrap());
    // Accepts up to four connections and holds them open, unread, for a minute.
    let accepted = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let count = accepted.clone();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        listener.set_nonblocking(true).unwrap();
        let t0 = std::time::Instant::now();
        while held.len() < 4 && t0.elapsed() < Duration::from_secs(60) {
            match listener.accept() {
                Ok((s, _)) => {
                    held.push(s);
                    count.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                }
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
        }
        std::thread::sleep(Duration::from_secs(60).saturating_sub(t0.elapsed()));
    });
    let dir = tempfile::tempdir().unwrap();
    let (with, without) = (dir.path().join("with"), dir.path().join("without"));
    let rx = follower(&with, Target::Connect(addr));
    let a = record(&with);
    let b = record(&without);
    // The follower did reach the viewer (and got no further).
    assert!(accepted.load(std::sync::atomic::Ordering::SeqCst) >= 1);
    assert!(a.log.dropped.is_empty() && b.log.dropped.is_empty(), "{:?} {:?}", a.log, b.log);
    assert_eq!(a.log.messages, b.log.messages);
    let (ta, tb) = (a.layers[0].0, b.layers[0].0);
    let (ra, rb) = (normalised(&a.path, ta), normalised(&b.path, tb));
    assert_eq!(ra.keys().collect::<Vec<_>>(), rb.keys().collect::<Vec<_>>());
    for (topic, batches) in &ra {
        if batches != &rb[topic] {
            let show = |b: &[RecordBatch]| {
                arrow_cast::pretty::pretty_format_batches(b).unwrap().to_string()
            };
            panic!(
                "{topic} differs with a stuck viewer following:\n{}\n{}",
                show(batches),
                show(&rb[topic])
            );
        }
    }
    // The follower could not hand its view to the viewer: it gave up on the flush, or is
    // still waiting on it (either is the follower's own problem, not the recording's).
    match rx.recv_timeout(Duration::from_secs(10)) {
        Ok(r) => println!("the follower ended: {:?}", r.map(|s| s.to_string())),
        Err(_) => println!("the follower is still waiting on the stuck viewer"),
    }
}

/// Every topic's batches with their times made relative to `t0`: the values of `*_ns`
/// columns within a day of `t0` (times in the session; offsets and durations are not), and
/// the run's id (its start time and the process) left out.
fn normalised(path: &PathBuf, t0: i64) -> BTreeMap<String, Vec<RecordBatch>> {
    let reader = LogReader::open(path).unwrap();
    let day = 86_400_000_000_000;
    let relative = |v: i64| if (v - t0).abs() < day { v - t0 } else { v };
    let mut out = BTreeMap::new();
    for topic in reader.topics().unwrap() {
        let mut batches = Vec::new();
        for b in reader.batches(&topic.topic, TimeRange::ALL).unwrap() {
            let mut b = b.unwrap();
            if let Ok(i) = b.schema().index_of("run_id") {
                b.remove_column(i);
            }
            let schema = b.schema();
            let columns: Vec<ArrayRef> = b
                .columns()
                .iter()
                .zip(schema.fields())
                .map(|(c, f)| match c.as_any().downcast_ref::<Int64Array>() {
                    Some(a) if f.name().ends_with("_ns") => std::sync::Arc::new(
                        Int64Array::from_iter(a.iter().map(|v| v.map(relative))),
                    ) as ArrayRef,
                    _ => c.clone(),
                })
                .collect();
            batches.push(RecordBatch::try_new(schema.clone(), columns).unwrap());
        }
        out.insert(topic.topic.clone(), batches);
    }
    out
}

/// A run whose recorder stopped (a crash leaves its `.part`, cut anywhere): the follower
/// shows what is there and, once the file has not grown for `stalled_after`, gives up and
/// says so, instead of waiting forever on a file nobody writes.
#[test]
fn a_log_that_stops_growing_without_its_end_is_given_up_and_said() {
    let dir = tempfile::tempdir().unwrap();
    let report = record_session(
        &SessionOptions { speed: None, ..options(&dir.path().join("runs")) },
        &CellConfig::reference(),
        &MaterialTable::reference(),
        |_| {},
    )
    .unwrap();
    let bytes = std::fs::read(&report.path).unwrap();
    let crashed = dir.path().join("crashed");
    std::fs::create_dir_all(&crashed).unwrap();
    let part = crashed.join("session.mcap.part");
    std::fs::write(&part, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let opts =
        LiveOptions { stalled_after: Some(Duration::from_millis(300)), ..LiveOptions::default() };
    let rrd = Target::Rrd(dir.path().join("crashed.rrd"));
    let live = follow(&part, &rrd, &opts, Duration::from_secs(1), &|| false).unwrap();
    println!("{live}");
    assert!(live.stalled && !live.finished, "{live:?}");
    assert!(live.messages > 0 && live.messages < report.log.messages, "{live:?}");
    assert!(live.to_string().contains("waam log recover"), "{live}");
    // Without the bound it follows until told to stop.
    let polls = std::sync::atomic::AtomicUsize::new(0);
    let stop = || polls.fetch_add(1, std::sync::atomic::Ordering::SeqCst) >= 5;
    let live = follow(&part, &rrd, &LiveOptions::default(), Duration::from_secs(1), &stop).unwrap();
    assert!(!live.stalled && !live.finished, "{live:?}");
}

/// A Foxglove WebSocket client written here from the protocol's specification
/// (github.com/foxglove/ws-protocol, v1, the `foxglove.sdk.v1` subprotocol): the server's
/// `advertise` (JSON) names each channel with its schema, a `subscribe` asks for channels, and
/// each message comes as a binary frame: opcode 1, the subscription id (u32 LE), the log time
/// (u64 LE), the payload.
struct FoxgloveClient {
    ws: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>,
    /// Channel id -> (topic, message encoding, schema name, schema encoding, schema bytes).
    channels: BTreeMap<u64, (String, String, String, String, Vec<u8>)>,
    /// Subscription id -> channel id.
    subscriptions: BTreeMap<u32, u64>,
}

impl FoxgloveClient {
    /// Connects and reads the advertisements until `topics` channels are known.
    fn connect(port: u16, topics: usize) -> FoxgloveClient {
        use base64::Engine as _;
        use tungstenite::client::IntoClientRequest;
        let mut req = format!("ws://127.0.0.1:{port}").into_client_request().unwrap();
        req.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let (mut ws, response) = tungstenite::connect(req).unwrap();
        assert_eq!(response.headers()["sec-websocket-protocol"], "foxglove.sdk.v1");
        if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
            s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        }
        let mut channels = BTreeMap::new();
        let t0 = std::time::Instant::now();
        while channels.len() < topics {
            assert!(t0.elapsed() < Duration::from_secs(10), "advertised: {channels:?}");
            let Ok(tungstenite::Message::Text(text)) = ws.read() else { continue };
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            if v["op"] != "advertise" {
                continue;
            }
            for c in v["channels"].as_array().unwrap() {
                let s = |k: &str| c[k].as_str().unwrap().to_string();
                let schema = if s("schemaEncoding") == "protobuf" {
                    base64::engine::general_purpose::STANDARD.decode(s("schema")).unwrap()
                } else {
                    s("schema").into_bytes()
                };
                let id = c["id"].as_u64().unwrap();
                channels.insert(
                    id,
                    (s("topic"), s("encoding"), s("schemaName"), s("schemaEncoding"), schema),
                );
            }
        }
        FoxgloveClient { ws, channels, subscriptions: BTreeMap::new() }
    }

    fn subscribe_all(&mut self) {
        let subs: Vec<serde_json::Value> = self
            .channels
            .keys()
            .enumerate()
            .map(|(i, id)| serde_json::json!({ "id": i as u32 + 1, "channelId": id }))
            .collect();
        self.subscriptions =
            self.channels.keys().enumerate().map(|(i, id)| (i as u32 + 1, *id)).collect();
        let msg = serde_json::json!({ "op": "subscribe", "subscriptions": subs });
        self.ws.send(tungstenite::Message::Text(msg.to_string().into())).unwrap();
    }

    /// The messages received from the first one until none came for `quiet` (at most
    /// `limit` in all), as (channel id, log time, payload).
    fn read_until_quiet(&mut self, quiet: Duration, limit: Duration) -> Vec<(u64, u64, Vec<u8>)> {
        let t0 = std::time::Instant::now();
        let mut last: Option<std::time::Instant> = None;
        let mut out = Vec::new();
        while t0.elapsed() < limit && last.is_none_or(|l| l.elapsed() < quiet) {
            let Ok(tungstenite::Message::Binary(b)) = self.ws.read() else { continue };
            last = Some(std::time::Instant::now());
            assert_eq!(b[0], 1, "a message-data frame");
            let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
            let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
            out.push((self.subscriptions[&sub], t, b[13..].to_vec()));
        }
        out
    }
}

/// `print --view foxglove` as the library runs it: a Foxglove server started before the
/// recording, a follower of the new run, and two clients connected first: one reads, one
/// subscribes and never reads again. The follower ends with the run (the stuck client holds
/// nothing), and the reading client received every message the follower published, each
/// decoded against the schema its channel advertised (protobuf by `prost-reflect` from the
/// advertised descriptor set, not by the types that encoded it): the IR frames' counts equal
/// the log's frames at the same log time, the events are every run event, the weld state is
/// the log's row at its time.
#[test]
fn a_run_is_served_live_to_foxglove_and_a_stuck_client_holds_nothing() {
    use prost_reflect::{DescriptorPool, DynamicMessage, Value};
    use waam_analysis::view::foxglove_live::FoxgloveServer;
    use waam_analysis::view::live::{FollowEnd, Follower};
    use waam_schemas::rows::{IrFrame, Row, WeldState};
    let server = std::sync::Arc::new(FoxgloveServer::start("127.0.0.1:0").unwrap());
    let topics = server.topics().len();
    let mut client = FoxgloveClient::connect(server.port(), topics);
    client.subscribe_all();
    let mut stuck = FoxgloveClient::connect(server.port(), topics);
    stuck.subscribe_all();
    // The reading client reads from the start, as a viewer does.
    let reading = std::thread::spawn(move || {
        let got = client.read_until_quiet(Duration::from_secs(3), Duration::from_secs(90));
        (client, got)
    });
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    let follower = Follower::start_foxglove(server.clone(), &runs, LiveOptions::default()).unwrap();
    let report = record(&runs);
    let live = match follower.end() {
        FollowEnd::Shown(s) => s,
        other => panic!("the follower did not end with the run: {other:?}"),
    };
    println!("{live}");
    assert!(live.finished, "{live:?}");
    assert_eq!(live.messages, report.log.messages, "every message written is read");
    let (client, got) = reading.join().unwrap();
    drop(stuck);

    let reader = LogReader::open(&report.path).unwrap();
    let frames: BTreeMap<i64, IrFrame> = reader
        .read_rows::<IrFrame>(TimeRange::ALL)
        .unwrap()
        .into_iter()
        .map(|f| (f.t_ns, f))
        .collect();
    let weld: BTreeMap<i64, WeldState> = reader
        .read_rows::<WeldState>(TimeRange::ALL)
        .unwrap()
        .into_iter()
        .map(|w| (w.t_ns, w))
        .collect();
    let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL).unwrap();
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut pools: BTreeMap<u64, DescriptorPool> = BTreeMap::new();
    let mut torch = 0;
    // The most points an entity of /paths had (each update replaces its entity).
    let mut path_points: BTreeMap<String, usize> = BTreeMap::new();
    for (channel, t, payload) in &got {
        let (topic, encoding, schema_name, schema_encoding, schema) = &client.channels[channel];
        *per_topic.entry(topic.clone()).or_default() += 1;
        match (encoding.as_str(), schema_encoding.as_str()) {
            ("protobuf", "protobuf") => {
                let pool = pools
                    .entry(*channel)
                    .or_insert_with(|| DescriptorPool::decode(schema.as_slice()).unwrap());
                let desc = pool.get_message_by_name(schema_name).unwrap();
                let msg = DynamicMessage::decode(desc, payload.as_slice())
                    .unwrap_or_else(|e| panic!("{topic} does not decode as {schema_name}: {e}"));
                let field =
                    |m: &DynamicMessage, k: &str| m.get_field_by_name(k).unwrap().into_owned();
                match topic.as_str() {
                    "/ir/image" => {
                        let f = &frames[&(*t as i64)];
                        assert_eq!(field(&msg, "encoding"), Value::String("mono16".into()));
                        let counts: Vec<u8> =
                            f.counts.iter().flat_map(|c| c.to_le_bytes()).collect();
                        assert_eq!(
                            field(&msg, "data"),
                            Value::Bytes(counts.into()),
                            "the frame at {t}"
                        );
                    }
                    "/events" => {
                        let Value::String(text) = field(&msg, "message") else { panic!() };
                        let mut at = events.iter().filter(|e| e.t_ns == *t as i64);
                        assert!(at.any(|e| text.contains(&e.message)), "{text} at {t}");
                    }
                    "/paths" => {
                        let Value::List(entities) = field(&msg, "entities") else { panic!() };
                        for e in entities {
                            let e = e.as_message().unwrap();
                            let Value::String(id) = field(e, "id") else { panic!() };
                            let Value::List(lines) = field(e, "lines") else { panic!() };
                            let points: usize = lines
                                .iter()
                                .map(|l| match field(l.as_message().unwrap(), "points") {
                                    Value::List(p) => p.len(),
                                    _ => 0,
                                })
                                .sum();
                            let n = path_points.entry(id).or_insert(0);
                            *n = (*n).max(points);
                        }
                    }
                    "/tf" => {
                        let Value::List(tfs) = field(&msg, "transforms") else { panic!() };
                        torch += tfs
                            .iter()
                            .filter(|v| {
                                let m = v.as_message().unwrap();
                                field(m, "child_frame_id") == Value::String("torch".into())
                            })
                            .count();
                    }
                    _ => {}
                }
            }
            ("json", "jsonschema") => {
                let v: serde_json::Value = serde_json::from_slice(payload).unwrap();
                if topic == WeldState::TOPIC.name {
                    let w = &weld[&(*t as i64)];
                    assert_eq!(v["current_a"].as_f64().unwrap() as f32, w.current_a);
                    assert_eq!(v["t_ns"].as_i64().unwrap(), w.t_ns);
                }
            }
            other => panic!("{topic}: unexpected encodings {other:?}"),
        }
    }
    println!("received per topic: {per_topic:?}");
    // The reading client got all the follower published (the stuck one cost it nothing).
    let sent = server.sent();
    for (topic, n) in &sent {
        assert_eq!(per_topic.get(topic), Some(n), "{topic}: sent {n}, received {per_topic:?}");
    }
    assert_eq!(per_topic["/ir/image"], live.ir_frames);
    assert_eq!(per_topic["/events"], events.len() as u64);
    let opts = LiveOptions::default();
    let span = |topic: &str| {
        let t = reader.topics().unwrap();
        let t = t.iter().find(|i| i.topic == topic).unwrap();
        (t.last_ns.unwrap() - t.first_ns.unwrap()) as f64 * 1e-9
    };
    let want = span(IrFrame::TOPIC.name) * opts.ir_hz;
    assert!((live.ir_frames as f64 - want).abs() <= 2.0, "{} frames, {want:.1}", live.ir_frames);
    let want = span(waam_schemas::rows::JointState::TOPIC.name) * opts.joint_hz;
    assert!((torch as f64 - want).abs() <= 2.0, "{torch} torch poses, {want:.1}");
    // The wire tip's path while the arc burned, for both layers (a synthetic session plans
    // no paths).
    let executed = path_points.iter().filter(|(id, n)| id.starts_with("executed/") && **n > 10);
    assert_eq!(executed.count(), 2, "{path_points:?}");
    for t in ["/cell", "/laser/profile", "/ir/calibration", WeldState::TOPIC.name] {
        assert!(per_topic.get(t).is_some_and(|n| *n > 0), "nothing on {t}: {per_topic:?}");
    }
}
