//! Per-layer summary of a run: arc time, weld-source and clamp current, voltage, IR frames,
//! from the `/run/event` layer boundaries. Streams each topic once.

use waam_schemas::log::{LogReader, TimeRange};
use waam_schemas::rows::{CurrentSample, Row, RunEvent, RunEventKind, WeldState};

use crate::Result;

/// One layer of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LayerSummary {
    pub layer: i32,
    pub start_ns: i64,
    pub end_ns: i64,
    pub arc_secs: f64,
    pub weld_rows: u64,
    pub mean_current_a: f64,
    pub mean_voltage_v: f64,
    pub clamp_rows: u64,
    pub clamp_mean_current_a: f64,
    pub ir_frames: u64,
}

/// Layers from `layer_start`/`layer_end` events, their arc time from `arc_on`/`arc_off`
/// events, and the means of the weld and clamp samples taken while the arc burned.
pub fn layer_summary(reader: &LogReader) -> Result<Vec<LayerSummary>> {
    let events: Vec<RunEvent> = reader.read_rows(TimeRange::ALL)?;
    let mut layers: Vec<LayerSummary> = Vec::new();
    let mut arcs: Vec<(i64, i64)> = Vec::new();
    let mut arc_start = None;
    for e in &events {
        match (e.kind, e.layer) {
            (RunEventKind::LayerStart, Some(l)) => layers.push(LayerSummary {
                layer: l,
                start_ns: e.t_ns,
                end_ns: i64::MAX,
                arc_secs: 0.0,
                weld_rows: 0,
                mean_current_a: 0.0,
                mean_voltage_v: 0.0,
                clamp_rows: 0,
                clamp_mean_current_a: 0.0,
                ir_frames: 0,
            }),
            (RunEventKind::LayerEnd, Some(l)) => {
                if let Some(s) = layers.iter_mut().rev().find(|s| s.layer == l) {
                    s.end_ns = e.t_ns;
                }
            }
            (RunEventKind::ArcOn, _) => arc_start = Some(e.t_ns),
            (RunEventKind::ArcOff, _) => {
                if let Some(a) = arc_start.take() {
                    arcs.push((a, e.t_ns));
                }
            }
            _ => {}
        }
    }
    layers.sort_by_key(|l| l.start_ns);
    arcs.sort_unstable();
    // Samples count towards a layer's means only while the arc burns.
    let burning = |t: i64| {
        let i = arcs.partition_point(|a| a.0 <= t);
        i > 0 && t < arcs[i - 1].1
    };
    for l in &mut layers {
        l.arc_secs = arcs
            .iter()
            .map(|(a, b)| ((*b).min(l.end_ns) - (*a).max(l.start_ns)).max(0) as f64 * 1e-9)
            .sum();
    }
    let find = |layers: &[LayerSummary], t: i64| -> Option<usize> {
        let i = layers.partition_point(|l| l.start_ns <= t);
        (i > 0 && t < layers[i - 1].end_ns).then(|| i - 1)
    };
    let has = |topic: &str| reader.channels.values().any(|c| c.topic == topic);
    if has(WeldState::TOPIC.name) {
        for b in reader.batches(WeldState::TOPIC.name, TimeRange::ALL)? {
            for r in WeldState::from_batch(&b?)? {
                if let Some(i) = find(&layers, r.t_ns).filter(|_| burning(r.t_ns)) {
                    let l = &mut layers[i];
                    l.weld_rows += 1;
                    l.mean_current_a += f64::from(r.current_a);
                    l.mean_voltage_v += f64::from(r.voltage_v);
                }
            }
        }
    }
    if has(CurrentSample::TOPIC.name) {
        for b in reader.batches(CurrentSample::TOPIC.name, TimeRange::ALL)? {
            for r in CurrentSample::from_batch(&b?)? {
                if let Some(i) = find(&layers, r.t_ns).filter(|_| burning(r.t_ns)) {
                    layers[i].clamp_rows += 1;
                    layers[i].clamp_mean_current_a += f64::from(r.current_a);
                }
            }
        }
    }
    if has(waam_schemas::topics::IR_FRAME.name) {
        // Frames are counted by message time alone: no need to decode 150 kB of counts.
        for m in reader.messages(&[waam_schemas::topics::IR_FRAME.name], TimeRange::ALL)? {
            let t = i64::try_from(m?.header.publish_time).unwrap_or(i64::MAX);
            if let Some(i) = find(&layers, t) {
                layers[i].ir_frames += 1;
            }
        }
    }
    for l in &mut layers {
        if l.weld_rows > 0 {
            l.mean_current_a /= l.weld_rows as f64;
            l.mean_voltage_v /= l.weld_rows as f64;
        }
        if l.clamp_rows > 0 {
            l.clamp_mean_current_a /= l.clamp_rows as f64;
        }
    }
    Ok(layers)
}
