//! Replay (DESIGN.md §3): a stage re-run on a run's recorded inputs, its outputs compared
//! with the recorded ones field by field. This is the regression harness of the tracker and
//! the evaluator: an unchanged stage on the same build reproduces its outputs bit for bit; a
//! changed one shows where and by how much.

use std::path::Path;

use serde::Serialize;
use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::{IrFrame, LayerWaypoint, RunEvent, RunEventKind, TrackFrame, TrackLayer};

use crate::track::{TrackConfig, TrackInputs, TrackStage};
use crate::{Error, Result};

fn stage_err(message: String) -> Error {
    Error::Stage { stage: "replay", message }
}

/// The first 12 hex digits of the sha256 of `bytes` (names of replay outputs).
pub fn short_hash(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))[..12].to_string()
}

/// One field's comparison over the rows both runs have.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldDiff {
    pub field: String,
    pub equal: u64,
    pub changed: u64,
    /// The largest difference of a numeric field.
    pub max_abs_diff: f64,
    /// The first changed row: its index, the recorded and the replayed value.
    pub first_change: Option<(usize, String, String)>,
}

/// A topic's comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicDiff {
    pub topic: String,
    pub recorded_rows: usize,
    pub replayed_rows: usize,
    pub equal_rows: usize,
    pub changed_rows: usize,
    /// Rows the recording has and the replay does not, and the other way round.
    pub missing_rows: usize,
    pub extra_rows: usize,
    /// Fields with at least one change.
    pub fields: Vec<FieldDiff>,
}

impl TopicDiff {
    pub fn is_clean(&self) -> bool {
        self.changed_rows == 0 && self.missing_rows == 0 && self.extra_rows == 0
    }
}

fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, serde_json::Value)>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&key, x, out);
            }
        }
        serde_json::Value::Array(a) if a.len() <= 16 => {
            for (i, x) in a.iter().enumerate() {
                flatten(&format!("{prefix}[{i}]"), x, out);
            }
        }
        other => out.push((prefix.to_string(), other.clone())),
    }
}

/// Compares rows pairwise in order; numbers within `tolerance` (absolute) count as equal.
pub fn diff_rows<R: Serialize>(
    topic: &str,
    recorded: &[R],
    replayed: &[R],
    tolerance: f64,
) -> TopicDiff {
    let mut fields: Vec<FieldDiff> = Vec::new();
    let (mut equal_rows, mut changed_rows) = (0, 0);
    for (i, (a, b)) in recorded.iter().zip(replayed).enumerate() {
        let (mut fa, mut fb) = (Vec::new(), Vec::new());
        flatten("", &serde_json::to_value(a).unwrap_or_default(), &mut fa);
        flatten("", &serde_json::to_value(b).unwrap_or_default(), &mut fb);
        let mut row_changed = false;
        for ((name, x), (_, y)) in fa.iter().zip(&fb) {
            // Integers (time stamps, counts) are subtracted as integers: as f64, stamps near
            // 1.8e18 ns would lose about 256 ns.
            let int = |v: &serde_json::Value| {
                v.as_i64().map(i128::from).or_else(|| v.as_u64().map(i128::from))
            };
            let (same, d) = match (int(x), int(y), x.as_f64(), y.as_f64()) {
                (Some(p), Some(q), _, _) => {
                    let d = (p - q).unsigned_abs() as f64;
                    (p == q || d <= tolerance, d)
                }
                (_, _, Some(p), Some(q)) => {
                    let d = (p - q).abs();
                    (p.to_bits() == q.to_bits() || d <= tolerance, d)
                }
                _ => (x == y, 0.0),
            };
            let f = match fields.iter_mut().find(|f| f.field == *name) {
                Some(f) => f,
                None => {
                    fields.push(FieldDiff {
                        field: name.clone(),
                        equal: 0,
                        changed: 0,
                        max_abs_diff: 0.0,
                        first_change: None,
                    });
                    fields.last_mut().expect("just pushed")
                }
            };
            if same {
                f.equal += 1;
            } else {
                row_changed = true;
                f.changed += 1;
                f.max_abs_diff = f.max_abs_diff.max(d);
                if f.first_change.is_none() {
                    f.first_change = Some((i, x.to_string(), y.to_string()));
                }
            }
        }
        if row_changed || fa.len() != fb.len() {
            changed_rows += 1;
        } else {
            equal_rows += 1;
        }
    }
    fields.retain(|f| f.changed > 0);
    TopicDiff {
        topic: topic.to_string(),
        recorded_rows: recorded.len(),
        replayed_rows: replayed.len(),
        equal_rows,
        changed_rows,
        missing_rows: recorded.len().saturating_sub(replayed.len()),
        extra_rows: replayed.len().saturating_sub(recorded.len()),
        fields,
    }
}

/// The tracker's recorded inputs (`track.json`), with `config` replacing its settings.
pub fn track_inputs(
    reader: &LogReader,
    path: &Path,
    config: Option<TrackConfig>,
) -> Result<TrackInputs> {
    let a = reader.attachment("track.json")?.ok_or_else(|| {
        stage_err(format!(
            "{}: no track.json attachment (recorded before the tracker ran live?)",
            path.display()
        ))
    })?;
    let mut inputs: TrackInputs = serde_json::from_slice(&a.data)
        .map_err(|e| stage_err(format!("{}: track.json: {e}", path.display())))?;
    if let Some(c) = config {
        inputs.config = c;
    }
    Ok(inputs)
}

/// Runs the tracker stage on a session's recorded events and IR frames, as the live print
/// did: the same stage, the same inputs, in the same order.
pub fn replay_track(
    path: &Path,
    config: Option<TrackConfig>,
) -> Result<(Vec<TrackFrame>, Vec<TrackLayer>, TrackInputs)> {
    let reader = LogReader::open(path)?;
    let inputs = track_inputs(&reader, path, config)?;
    let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL)?;
    let frames: Vec<IrFrame> = reader.read_rows(TimeRange::ALL)?;
    let waypoints: Vec<LayerWaypoint> = reader.read_rows(TimeRange::ALL)?;
    let slice_of =
        |layer: u32| waypoints.iter().find(|w| w.layer == layer).map(|w| w.slice_layer as usize);
    let mut stage = TrackStage::new(inputs.clone());
    for e in &events {
        stage.event(e.kind, e.t_ns, e.layer);
    }
    let ends: Vec<&RunEvent> = events.iter().filter(|e| e.kind == RunEventKind::LayerEnd).collect();
    let (mut out_frames, mut out_layers) = (Vec::new(), Vec::new());
    let mut next_end = 0;
    let close = |stage: &mut TrackStage, e: &RunEvent, out: &mut Vec<TrackLayer>| {
        let layer = e.layer.unwrap_or(0).max(0) as u32;
        let slice = slice_of(layer).unwrap_or(0);
        let previous = layer.checked_sub(1).and_then(slice_of);
        out.extend(stage.end_layer(e.t_ns, layer, slice, previous));
    };
    for f in &frames {
        while next_end < ends.len() && ends[next_end].t_ns < f.t_ns {
            close(&mut stage, ends[next_end], &mut out_layers);
            next_end += 1;
        }
        let (row, _) = stage.frame(f);
        out_frames.extend(row);
    }
    for e in &ends[next_end..] {
        close(&mut stage, e, &mut out_layers);
    }
    Ok((out_frames, out_layers, inputs))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Row {
        t_ns: i64,
        seq: u64,
        value: f64,
    }

    #[test]
    fn time_stamps_differ_by_a_nanosecond_and_floats_within_the_tolerance() {
        let t = 1_800_000_000_000_000_000;
        let a = [Row { t_ns: t, seq: u64::MAX, value: 1.0 }, Row { t_ns: t, seq: 7, value: 2.0 }];
        // One nanosecond later (the same f64), and a float within the tolerance.
        let b = [
            Row { t_ns: t + 1, seq: u64::MAX, value: 1.0 },
            Row { t_ns: t, seq: 7, value: 2.0 + 1e-12 },
        ];
        assert_eq!((t as f64), ((t + 1) as f64), "the case f64 cannot tell apart");
        let d = diff_rows("/x", &a, &b, 1e-9);
        assert_eq!((d.equal_rows, d.changed_rows), (1, 1));
        assert_eq!(d.fields.len(), 1);
        let f = &d.fields[0];
        assert_eq!((f.field.as_str(), f.changed, f.max_abs_diff), ("t_ns", 1, 1.0));
        // A tolerance of a microsecond takes it.
        assert_eq!(diff_rows("/x", &a, &b, 1e3).changed_rows, 0);
    }
}
