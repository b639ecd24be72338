//! `waam log convert --to foxglove` on a print of the virtual cell, read back with the `mcap`
//! crate and every message decoded against the schema stored in the file: protobuf by
//! `prost-reflect` from the file's descriptor set (not by the generated types that wrote
//! it), JSON against its JSON schema by a checker written here from the JSON Schema types.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use prost_reflect::{DescriptorPool, DynamicMessage, ReflectMessage, Value};
use waam_analysis::media::Colormap;
use waam_analysis::view::foxglove::{FoxgloveOptions, convert_to_foxglove};
use waam_ingest::print::{PrintOptions, print};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::*;

/// One decoded message: its topic, log time, schema name and content.
struct Decoded {
    topic: String,
    log_time: u64,
    schema: String,
    proto: Option<DynamicMessage>,
    json: Option<serde_json::Value>,
}

/// Reads `file` with the mcap crate; decodes every message against its channel's schema.
fn decode_all(file: &std::path::Path) -> Vec<Decoded> {
    let bytes = std::fs::read(file).unwrap();
    let mut pools: BTreeMap<String, DescriptorPool> = BTreeMap::new();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        let (proto, json) = match (schema.encoding.as_str(), m.channel.message_encoding.as_str()) {
            ("protobuf", "protobuf") => {
                let pool = pools.entry(schema.name.clone()).or_insert_with(|| {
                    DescriptorPool::decode(schema.data.as_ref()).expect("a FileDescriptorSet")
                });
                let desc = pool.get_message_by_name(&schema.name).expect("the schema's message");
                let msg = DynamicMessage::decode(desc, m.data.as_ref()).unwrap_or_else(|e| {
                    panic!("{} does not decode as {}: {e}", m.channel.topic, schema.name)
                });
                (Some(msg), None)
            }
            ("jsonschema", "json") => {
                let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                if let Err(e) = conforms(&v, &s) {
                    panic!("{}: {v} does not conform to {}: {e}", m.channel.topic, schema.name);
                }
                (None, Some(v))
            }
            other => panic!("{}: unexpected encodings {other:?}", m.channel.topic),
        };
        out.push(Decoded {
            topic: m.channel.topic.clone(),
            log_time: m.log_time,
            schema: schema.name.clone(),
            proto,
            json,
        });
    }
    out
}

/// Whether `v` has the JSON Schema `s`'s `type` (one name or a list of them), its object's
/// `properties` (each present, none beyond them) and its array's `items`.
fn conforms(v: &serde_json::Value, s: &serde_json::Value) -> Result<(), String> {
    use serde_json::Value as J;
    let names: Vec<&str> = match &s["type"] {
        J::String(t) => vec![t.as_str()],
        J::Array(ts) => ts.iter().filter_map(J::as_str).collect(),
        other => return Err(format!("no type in {other}")),
    };
    let fits = |t: &str| match t {
        "null" => v.is_null(),
        "boolean" => v.is_boolean(),
        "integer" => v.is_i64() || v.is_u64(),
        "number" => v.is_number(),
        "string" => v.is_string(),
        "array" => v.is_array(),
        "object" => v.is_object(),
        _ => false,
    };
    if !names.iter().any(|t| fits(t)) {
        return Err(format!("{v} is not of type {names:?}"));
    }
    if let (J::Object(o), Some(J::Object(props))) = (v, s.get("properties")) {
        for k in o.keys() {
            if !props.contains_key(k) {
                return Err(format!("{k} is not in the schema"));
            }
        }
        for (k, ps) in props {
            conforms(o.get(k).ok_or(format!("{k} missing"))?, ps)
                .map_err(|e| format!("{k}: {e}"))?;
        }
    }
    if let (J::Array(items), Some(is)) = (v, s.get("items")) {
        for i in items {
            conforms(i, is)?;
        }
    }
    Ok(())
}

fn field<'a>(m: &'a DynamicMessage, name: &str) -> std::borrow::Cow<'a, Value> {
    assert!(
        m.descriptor().get_field_by_name(name).is_some(),
        "{} has no field {name}",
        m.descriptor().full_name()
    );
    m.get_field_by_name(name).unwrap()
}

fn f64_of(m: &DynamicMessage, name: &str) -> f64 {
    field(m, name).as_f64().unwrap()
}

fn msg(m: &DynamicMessage, name: &str) -> DynamicMessage {
    field(m, name).as_message().unwrap().clone()
}

fn str_of(m: &DynamicMessage, name: &str) -> String {
    field(m, name).as_str().unwrap().to_string()
}

/// A FrameTransform as (parent, child, parent_from_child in mm).
fn transform(t: &DynamicMessage) -> (String, String, Isometry3<f64>) {
    let p = msg(t, "translation");
    let q = msg(t, "rotation");
    let (x, y, z) = (f64_of(&p, "x"), f64_of(&p, "y"), f64_of(&p, "z"));
    let rotation = UnitQuaternion::from_quaternion(Quaternion::new(
        f64_of(&q, "w"),
        f64_of(&q, "x"),
        f64_of(&q, "y"),
        f64_of(&q, "z"),
    ));
    let iso = Isometry3::from_parts(Translation3::new(x * 1e3, y * 1e3, z * 1e3), rotation);
    (str_of(t, "parent_frame_id"), str_of(t, "child_frame_id"), iso)
}

fn segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let t = if ab.norm_squared() > 0.0 {
        ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

fn v3(v: &[f64]) -> Vector3<f64> {
    Vector3::new(v[0], v[1], v[2])
}

#[test]
fn a_printed_run_converts_to_foxglove_schemas_that_decode_and_hold_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let opts = PrintOptions {
        part: "cup".into(),
        runs_dir: dir.path().to_path_buf(),
        max_layers: Some(1),
        ir: true,
        scan: true,
        ..PrintOptions::default()
    };
    let report =
        print(&opts, &CellConfig::reference(), &MaterialTable::reference(), &mut |_| {}).unwrap();
    let run = report.path.parent().unwrap().to_path_buf();
    let out = dir.path().join("run.foxglove.mcap");
    let summary = convert_to_foxglove(&run, &out, &FoxgloveOptions::default()).unwrap();
    assert!(out.exists() && !dir.path().join("run.foxglove.mcap.part").exists());
    let got = decode_all(&out);
    let session = LogReader::open(&report.path).unwrap();
    let truth = LogReader::open(report.path.with_file_name("truth.mcap")).unwrap();

    // Each topic in its schema, as many messages as the summary says.
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for d in &got {
        *counts.entry(d.topic.clone()).or_default() += 1;
        let want = match d.topic.as_str() {
            "/tf" => "foxglove.FrameTransforms",
            "/cell" | "/paths" => "foxglove.SceneUpdate",
            "/ir/image" => "foxglove.RawImage",
            "/ir/calibration" => "foxglove.CameraCalibration",
            "/laser/profile" | "/scan/points" | "/metrology/points" => "foxglove.PointCloud",
            "/events" => "foxglove.Log",
            t => {
                assert!(d.json.is_some(), "{t}: a signal is JSON");
                continue;
            }
        };
        assert_eq!(d.schema, want, "{}", d.topic);
    }
    assert_eq!(counts, summary.topics);

    // The IR frames: every one, its counts unchanged (mono16, little-endian), at its time.
    let frames: Vec<IrFrame> = session.read_rows(TimeRange::ALL).unwrap();
    let images: Vec<&Decoded> = got.iter().filter(|d| d.topic == "/ir/image").collect();
    assert!(!frames.is_empty());
    assert_eq!(images.len(), frames.len());
    for (f, d) in frames.iter().zip(&images).step_by(37) {
        let m = d.proto.as_ref().unwrap();
        assert_eq!(d.log_time, f.t_ns as u64);
        assert_eq!(str_of(m, "encoding"), "mono16");
        assert_eq!(field(m, "width").as_u32(), Some(u32::from(f.width)));
        assert_eq!(field(m, "height").as_u32(), Some(u32::from(f.height)));
        assert_eq!(field(m, "step").as_u32(), Some(2 * u32::from(f.width)));
        let data = field(m, "data").as_bytes().unwrap().clone();
        let counts: Vec<u16> =
            data.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        assert_eq!(counts, f.counts, "frame {}", f.seq);
    }

    // The events: every one, faults as errors.
    let events: Vec<RunEvent> = session.read_rows(TimeRange::ALL).unwrap();
    let logs: Vec<&Decoded> = got.iter().filter(|d| d.topic == "/events").collect();
    assert_eq!(logs.len(), events.len());
    for (e, d) in events.iter().zip(&logs) {
        let m = d.proto.as_ref().unwrap();
        let level = field(m, "level").as_enum_number().unwrap();
        assert_eq!(level == 4, e.kind == RunEventKind::Fault, "{e:?}");
        assert!(str_of(m, "message").contains(&e.message));
    }

    // The laser profiles: every returned point, in metres.
    let profiles: Vec<LaserProfile> = session.read_rows(TimeRange::ALL).unwrap();
    let clouds: Vec<&Decoded> = got.iter().filter(|d| d.topic == "/laser/profile").collect();
    assert_eq!(clouds.len(), profiles.len());
    for (p, d) in profiles.iter().zip(&clouds).step_by(53) {
        let m = d.proto.as_ref().unwrap();
        let stride = field(m, "point_stride").as_u32().unwrap() as usize;
        let data = field(m, "data").as_bytes().unwrap().clone();
        let returned: Vec<(f32, f32)> = p
            .x_mm
            .iter()
            .zip(&p.z_mm)
            .zip(&p.intensity)
            .filter(|(_, i)| **i > 0)
            .map(|((x, z), _)| (*x, *z))
            .collect();
        assert_eq!(data.len(), stride * returned.len());
        for (chunk, (x, z)) in data.chunks_exact(stride).zip(&returned) {
            let at = |o: usize| f32::from_le_bytes(chunk[o..o + 4].try_into().unwrap());
            assert!((at(0) * 1e3 - x).abs() < 1e-3 && (at(8) * 1e3 - z).abs() < 1e-3);
        }
    }

    // The scan: every point.
    let scans: Vec<ScanFrame> = session.read_rows(TimeRange::ALL).unwrap();
    let points: usize = scans.iter().map(|s| s.points_mm.len() / 3).sum();
    let scanned: usize = got
        .iter()
        .filter(|d| d.topic == "/scan/points")
        .map(|d| {
            let m = d.proto.as_ref().unwrap();
            field(m, "data").as_bytes().unwrap().len()
                / field(m, "point_stride").as_u32().unwrap() as usize
        })
        .sum();
    assert!(points > 1000);
    assert_eq!(scanned, points);

    // The weld source as JSON for the Plot panel: every reading, its values.
    let weld: Vec<WeldState> = session.read_rows(TimeRange::ALL).unwrap();
    let json: Vec<&Decoded> = got.iter().filter(|d| d.topic == "/weld/state").collect();
    assert_eq!(json.len(), weld.len());
    for (w, d) in weld.iter().zip(&json).step_by(101) {
        let v = d.json.as_ref().unwrap();
        assert_eq!(d.log_time, w.t_ns as u64);
        assert!((v["current_a"].as_f64().unwrap() - f64::from(w.current_a)).abs() < 1e-3);
    }

    // The frames: while the arc burns, the torch frame (the wire tip) in the plate frame,
    // both from /tf, is where the virtual cell's deposition model laid the bead: within a
    // few mm of a true bead's crest (the wire tip stands above it by the arc).
    let mut plate = BTreeMap::new();
    let mut torch = BTreeMap::new();
    for d in got.iter().filter(|d| d.topic == "/tf") {
        let m = d.proto.as_ref().unwrap();
        for t in field(m, "transforms").as_list().unwrap() {
            let (parent, child, iso) = transform(t.as_message().unwrap());
            match (parent.as_str(), child.as_str()) {
                ("world", "plate") => plate.insert(d.log_time, iso),
                ("world", "torch") => torch.insert(d.log_time, iso),
                _ => None,
            };
        }
    }
    let beads: Vec<TruthBead> = truth.read_rows(TimeRange::ALL).unwrap();
    let crest = |b: &TruthBead| {
        let up = v3(&b.up) * b.height_mm;
        (v3(&b.start_mm) + up, v3(&b.end_mm) + up)
    };
    let on = events.iter().find(|e| e.kind == RunEventKind::ArcOn).unwrap().t_ns as u64;
    let off = events.iter().find(|e| e.kind == RunEventKind::ArcOff).unwrap().t_ns as u64;
    let mut d: Vec<f64> = torch
        .range(on + 500_000_000..off)
        .filter_map(|(t, w_t)| {
            let w_p = plate.get(t)?;
            let tip = (w_p.inverse() * w_t) * Point3::origin();
            Some(
                beads
                    .iter()
                    .map(|b| {
                        let (a, c) = crest(b);
                        segment_distance(&tip.coords, &a, &c)
                    })
                    .fold(f64::INFINITY, f64::min),
            )
        })
        .collect();
    assert!(d.len() > 100, "{} poses while the arc burned", d.len());
    d.sort_by(f64::total_cmp);
    let (least, median, worst) = (d[0], d[d.len() / 2], d[d.len() - 1]);
    println!(
        "wire tip from the true crest: least {least:.3} mm, median {median:.3} mm, worst {worst:.3} mm over {} poses",
        d.len()
    );
    // Measured: 2.11 mm median, 2.26 mm worst (a frame mixed up, or metres read as mm, is
    // tens to thousands of mm off).
    assert!(least > 1.0 && worst < 3.0, "least {least} mm, median {median} mm, worst {worst} mm");
}

fn write_run(dir: &std::path::Path, frames: &[IrFrame]) -> std::path::PathBuf {
    use waam_schemas::log::{LogWriter, WriterOptions};
    let run = dir.join("r1");
    std::fs::create_dir_all(&run).unwrap();
    let log = LogWriter::create(run.join("session.mcap"), WriterOptions::default()).unwrap();
    let config = RunConfig {
        run_id: "r1".into(),
        cell_toml: CellConfig::reference().to_toml_string(),
        part: "cup".into(),
        material: "ER4043".into(),
        ..Default::default()
    };
    log.publisher::<RunConfig>().unwrap().publish_blocking(&[config], 0).unwrap();
    if !frames.is_empty() {
        log.publisher::<IrFrame>().unwrap().publish_blocking(frames, frames[0].t_ns).unwrap();
    }
    log.close().unwrap();
    run
}

fn frame(seq: u32, counts: usize) -> IrFrame {
    IrFrame {
        t_ns: 1_000_000_000 * i64::from(seq + 1),
        seq,
        width: 5,
        height: 4,
        format: "counts_u16".into(),
        counts: (0..counts).map(|i| i as u16 * 100).collect(),
        ..Default::default()
    }
}

#[test]
fn a_bad_source_or_target_is_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    let nothing = |what: &str| {
        assert!(!out.exists(), "{what}: {} written", out.display());
        assert!(!dir.path().join("x.mcap.part").exists(), "{what}: .part left");
    };
    // Not a run.
    std::fs::create_dir(dir.path().join("empty")).unwrap();
    let e = convert_to_foxglove(&dir.path().join("empty"), &out, &FoxgloveOptions::default())
        .unwrap_err();
    assert!(e.to_string().contains("empty"), "{e}");
    nothing("not a run");
    // A frame with 19 counts for 5x4: the error names the log and the frame, mid-way.
    let run = write_run(dir.path(), &[frame(0, 20), frame(1, 19)]);
    let e = convert_to_foxglove(&run, &out, &FoxgloveOptions::default()).unwrap_err();
    assert!(e.to_string().contains("session.mcap") && e.to_string().contains("seq 1"), "{e}");
    nothing("a malformed frame");
    // The run's own log as the target.
    let e = convert_to_foxglove(&run, &run.join("session.mcap"), &FoxgloveOptions::default())
        .unwrap_err();
    assert!(e.to_string().contains("own logs"), "{e}");
    assert!(LogReader::open(run.join("session.mcap")).is_ok(), "the source is untouched");
    // A good run with a colour map: rgb8 over the run's range (0..1900 counts here).
    let run = write_run(&dir.path().join("b"), &[frame(0, 20)]);
    let opts = FoxgloveOptions { colormap: Colormap::Viridis, ..FoxgloveOptions::default() };
    convert_to_foxglove(&run, &out, &opts).unwrap();
    let got = decode_all(&out);
    let image = got.iter().find(|d| d.topic == "/ir/image").unwrap().proto.as_ref().unwrap();
    assert_eq!(str_of(image, "encoding"), "rgb8");
    let data = field(image, "data").as_bytes().unwrap().clone();
    assert_eq!(data.len(), 3 * 20);
    // matplotlib's viridis: #440154 at the least count, #FDE725 at the greatest (plotters'
    // last stop is (254, 232, 37)), within 2 a channel.
    let near = |px: &[u8], rgb: [u8; 3]| px.iter().zip(rgb).all(|(a, b)| a.abs_diff(b) <= 2);
    assert!(near(&data[0..3], [0x44, 0x01, 0x54]), "{:?}", &data[0..3]);
    assert!(near(&data[57..60], [0xFD, 0xE7, 0x25]), "{:?}", &data[57..60]);
}
