//! Clock alignment of streams that share no epoch: arc-on and arc-off edges (the weld
//! source's current, the clamp current, the microphone's energy) and the start of motion
//! (joint recordings against raw pulses). An alignment is accepted only when the streams
//! agree beyond the edge that proposed it: every other edge must land on an edge of the
//! reference, and joints must follow the same trajectory; otherwise the stream is left
//! unaligned and the reason says why.

use waam_schemas::rows::{AudioChunk, JointState};

/// A change of the arc's state on a stream's own clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Edge {
    pub t_ns: i64,
    pub on: bool,
}

/// A stream's arc edges, how finely it resolves them and the span it covers.
#[derive(Debug, Clone, PartialEq)]
pub struct Edges {
    pub edges: Vec<Edge>,
    /// Half the interval an edge lies in (ns): half the sample period or analysis window.
    pub resolution_ns: i64,
    pub span: (i64, i64),
}

/// The arc current above which an arc burns (A): a CMT arc's background current is 30 A and
/// more, an idle clamp reads a few amperes of noise.
pub const ARC_CURRENT_A: f64 = 10.0;

/// How long a level must hold on its new side before the state changes (ns): the short
/// circuits of a CMT cycle dip the current for a few milliseconds without ending the arc.
pub const EDGE_HOLD_NS: i64 = 20_000_000;

/// The audio analysis window (ns).
pub const AUDIO_WINDOW_NS: i64 = 5_000_000;

/// How much louder the loud part of a recording must be than its quiet part (ratio of the
/// 90th to the 10th percentile of the window RMS) for a sound level to mark the arc.
pub const AUDIO_CONTRAST: f64 = 4.0;

/// Edges of a level crossing `threshold` in samples `(t_ns, value)` sorted by time: a state
/// changes when the level has held on the new side for `hold_ns` (or to the last sample);
/// the edge is the midpoint between the last sample before and the first after.
pub fn level_edges(samples: &[(i64, f64)], threshold: f64, hold_ns: i64) -> Edges {
    let span = (samples.first().map_or(0, |s| s.0), samples.last().map_or(0, |s| s.0));
    let mut steps: Vec<i64> = samples.windows(2).map(|w| w[1].0 - w[0].0).collect();
    let period = if steps.is_empty() {
        0
    } else {
        let mid = steps.len() / 2;
        *steps.select_nth_unstable(mid).1
    };
    let mut edges = Vec::new();
    let Some(first) = samples.first() else {
        return Edges { edges, resolution_ns: 0, span };
    };
    let mut on = first.1 > threshold;
    let mut i = 1;
    while i < samples.len() {
        if (samples[i].1 > threshold) == on {
            i += 1;
            continue;
        }
        // A run on the other side starts at i: does it hold?
        let start = samples[i].0;
        let mut j = i;
        while j < samples.len() && (samples[j].1 > threshold) != on {
            if samples[j].0 - start >= hold_ns {
                break;
            }
            j += 1;
        }
        let held = j == samples.len() || samples[j].0 - start >= hold_ns;
        if held {
            on = !on;
            edges.push(Edge { t_ns: (samples[i - 1].0 + start) / 2, on });
        }
        i = j.max(i + 1);
    }
    Edges { edges, resolution_ns: period / 2, span }
}

/// The window a fast current is averaged over before it is judged (ns): the short circuits
/// of a CMT cycle (a few ms near zero, tens of times a second) must not read as arc ends.
pub const CURRENT_WINDOW_NS: i64 = 10_000_000;

/// The arc edges of a current: weld source rows or clamp samples. Samples faster than
/// [`CURRENT_WINDOW_NS`] are averaged over it first.
pub fn current_edges(samples: &[(i64, f64)]) -> Edges {
    let span = (samples.first().map_or(0, |s| s.0), samples.last().map_or(0, |s| s.0));
    let fast =
        samples.len() > 1 && (span.1 - span.0) / (samples.len() as i64 - 1) < CURRENT_WINDOW_NS;
    if !fast {
        return level_edges(samples, ARC_CURRENT_A, EDGE_HOLD_NS);
    }
    let mut means: Vec<(i64, f64)> = vec![];
    let mut acc = (0.0, 0usize);
    let mut bin = 0;
    for &(t, v) in samples {
        let b = (t - span.0) / CURRENT_WINDOW_NS;
        if b != bin && acc.1 > 0 {
            means.push((
                span.0 + bin * CURRENT_WINDOW_NS + CURRENT_WINDOW_NS / 2,
                acc.0 / acc.1 as f64,
            ));
            acc = (0.0, 0);
        }
        bin = b;
        acc.0 += v;
        acc.1 += 1;
    }
    if acc.1 > 0 {
        means
            .push((span.0 + bin * CURRENT_WINDOW_NS + CURRENT_WINDOW_NS / 2, acc.0 / acc.1 as f64));
    }
    let mut e = level_edges(&means, ARC_CURRENT_A, EDGE_HOLD_NS);
    e.resolution_ns = e.resolution_ns.max(CURRENT_WINDOW_NS / 2);
    e.span = span;
    e
}

/// The arc edges of a microphone: the RMS of 5 ms windows against a level between the
/// recording's quiet and loud parts; none unless the loud part is [`AUDIO_CONTRAST`] times
/// louder (a recording made entirely while the arc burns has no edge).
pub fn audio_edges(chunks: &[AudioChunk]) -> Edges {
    let Some(rate) = chunks.first().map(|c| c.sample_rate_hz) else {
        return Edges { edges: vec![], resolution_ns: 0, span: (0, 0) };
    };
    let per_window = ((rate * AUDIO_WINDOW_NS as f64 * 1e-9).round() as usize).max(1);
    let t0 = chunks[0].t_ns;
    let first0 = chunks[0].first_sample;
    let mut env = Vec::new();
    let mut acc = (0.0f64, 0usize, 0u64);
    for c in chunks {
        for (k, s) in c.samples.iter().enumerate() {
            if acc.1 == 0 {
                acc.2 = c.first_sample + k as u64;
            }
            acc.0 += f64::from(*s).powi(2);
            acc.1 += 1;
            if acc.1 == per_window {
                let mid = (acc.2 - first0) as f64 + per_window as f64 / 2.0;
                env.push((t0 + (mid * 1e9 / rate).round() as i64, (acc.0 / acc.1 as f64).sqrt()));
                acc = (0.0, 0, 0);
            }
        }
    }
    let mut levels: Vec<f64> = env.iter().map(|e| e.1).collect();
    levels.sort_by(f64::total_cmp);
    let pct =
        |p: f64| levels.get(((levels.len() as f64 - 1.0) * p) as usize).copied().unwrap_or(0.0);
    let (quiet, loud) = (pct(0.1), pct(0.9));
    let span = (env.first().map_or(0, |e| e.0), env.last().map_or(0, |e| e.0));
    if loud.partial_cmp(&(AUDIO_CONTRAST * quiet.max(1e-9))) != Some(std::cmp::Ordering::Greater) {
        return Edges { edges: vec![], resolution_ns: AUDIO_WINDOW_NS / 2, span };
    }
    let mut e = level_edges(&env, (quiet * loud).sqrt(), EDGE_HOLD_NS);
    e.resolution_ns = e.resolution_ns.max(AUDIO_WINDOW_NS / 2);
    e
}

/// An offset found: add it to a stream's own times to put them on the reference's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offset {
    pub offset_ns: i64,
    /// Its uncertainty (ns): the two streams' edge resolutions, or the motion fit's step.
    pub error_ns: i64,
    /// How many edges (or joint samples) agreed.
    pub matched: usize,
}

/// The offset that puts the edges of `b` on those of `a`: each pairing of an edge of `b`
/// with an edge of `a` of the same kind proposes one; a proposal holds when every edge of
/// `b` that falls inside `a`'s span lands on an edge of `a`, and at least two do (one, if
/// a stream has only one). The proposal that matches most wins; a tie between different
/// offsets is ambiguous, and so no alignment.
pub fn match_edges(a: &Edges, b: &Edges) -> Result<Offset, String> {
    if a.edges.is_empty() || b.edges.is_empty() {
        return Err(format!(
            "no arc edge in {} (the arc burns, or is off, all through)",
            if a.edges.is_empty() { "the reference" } else { "this stream" }
        ));
    }
    let tol = 2 * (a.resolution_ns + b.resolution_ns) + 5_000_000;
    let mut best: Option<(usize, i64, Vec<i64>)> = None;
    let mut tie = false;
    let mut rejected = 0usize;
    for ea in &a.edges {
        for eb in b.edges.iter().filter(|eb| eb.on == ea.on) {
            let d = ea.t_ns - eb.t_ns;
            let mut diffs = Vec::new();
            let mut unmatched = 0;
            for e in &b.edges {
                let t = e.t_ns + d;
                if t < a.span.0 - tol || t > a.span.1 + tol {
                    continue;
                }
                match a
                    .edges
                    .iter()
                    .filter(|x| x.on == e.on)
                    .map(|x| x.t_ns - t)
                    .min_by_key(|r| r.abs())
                {
                    Some(r) if r.abs() <= tol => diffs.push(r + d),
                    _ => unmatched += 1,
                }
            }
            if unmatched > 0 {
                rejected += 1;
                continue;
            }
            let n = diffs.len();
            match &best {
                Some((m, bd, _)) if n < *m || (n == *m && (bd - d).abs() <= tol) => {}
                Some((m, _, _)) if n == *m => tie = true,
                _ => {
                    tie = false;
                    best = Some((n, d, diffs));
                }
            }
        }
    }
    // One edge is a coincidence when either stream has more: at least two must agree.
    let need = a.edges.len().min(b.edges.len()).min(2);
    let best = best.filter(|(n, _, _)| *n >= need);
    let Some((n, _, diffs)) = best else {
        return Err(format!(
            "the arc edges do not agree ({} here, {} in the reference; {rejected} pairings tried)",
            b.edges.len(),
            a.edges.len()
        ));
    };
    if tie {
        return Err(format!("ambiguous: {n} edge(s) fit at more than one offset"));
    }
    let mean = diffs.iter().map(|d| *d as f64).sum::<f64>() / n as f64;
    Ok(Offset {
        offset_ns: mean.round() as i64,
        error_ns: a.resolution_ns + b.resolution_ns,
        matched: n,
    })
}

/// The largest joint error (rad RMS) at which two recordings count as the same motion.
pub const SAME_MOTION_RAD: f64 = 0.005;

/// When a recording's joints first move by more than 1 mrad from where they started.
fn motion_start(rows: &[JointState], joints: &impl Fn(&JointState) -> Vec<f64>) -> Option<i64> {
    let q0 = joints(rows.first()?);
    rows.iter()
        .find(|r| joints(r).iter().zip(&q0).any(|(a, b)| (a - b).abs() > 1e-3))
        .map(|r| r.t_ns)
}

/// The RMS joint difference of `b` shifted by `d` against `a` (interpolated), over the
/// samples of `b` inside `a`'s span, and how many there were.
fn motion_rms(
    a: &[JointState],
    b: &[JointState],
    d: i64,
    joints: &impl Fn(&JointState) -> Vec<f64>,
) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0usize);
    let mut k = 0;
    for r in b {
        let t = r.t_ns + d;
        while k + 1 < a.len() && a[k + 1].t_ns < t {
            k += 1;
        }
        if k + 1 >= a.len() || t < a[k].t_ns {
            continue;
        }
        let (p, q) = (&a[k], &a[k + 1]);
        let w = if q.t_ns > p.t_ns { (t - p.t_ns) as f64 / (q.t_ns - p.t_ns) as f64 } else { 0.0 };
        let (jp, jq, jr) = (joints(p), joints(q), joints(r));
        for i in 0..jr.len() {
            let e = jp[i] + w * (jq[i] - jp[i]) - jr[i];
            sum += e * e;
        }
        n += 1;
    }
    if n == 0 { (f64::INFINITY, 0) } else { ((sum / (n as f64 * 6.0)).sqrt(), n) }
}

/// The offset that puts joint recording `b` on `a` (both of the welding robot R1): their
/// motion starts propose it, a search over a few sample periods around that refines it,
/// and it holds only if the joints then agree within [`SAME_MOTION_RAD`].
pub fn match_motion(a: &[JointState], b: &[JointState]) -> Result<Offset, String> {
    let joints = |r: &JointState| r.r1_rad.clone();
    if a.iter().chain(b).any(|r| r.r1_rad.len() != 6) {
        return Err("the welding robot's joints are not in both recordings".into());
    }
    let (sa, sb) = (motion_start(a, &joints), motion_start(b, &joints));
    let (Some(sa), Some(sb)) = (sa, sb) else {
        let which = if sa.is_none() { "the reference" } else { "this recording" };
        return Err(format!("the welding robot does not move by 1 mrad in {which}"));
    };
    let period = |r: &[JointState]| {
        if r.len() < 2 { 0 } else { (r[r.len() - 1].t_ns - r[0].t_ns) / (r.len() as i64 - 1) }
    };
    let window = 3 * period(a).max(period(b));
    let step = (window / 60).max(100_000);
    let d0 = sa - sb;
    let (mut best_d, mut best) = (d0, motion_rms(a, b, d0, &joints));
    let mut d = d0 - window;
    while d <= d0 + window {
        let m = motion_rms(a, b, d, &joints);
        if m.1 * 2 >= best.1 && m.0 < best.0 {
            (best_d, best) = (d, m);
        }
        d += step;
    }
    if best.0 > SAME_MOTION_RAD || best.1 < 10 {
        return Err(format!(
            "not the same motion: the joints differ by {:.4} rad RMS over {} samples when their motion starts are aligned",
            best.0, best.1
        ));
    }
    Ok(Offset { offset_ns: best_d, error_ns: step, matched: best.1 })
}
