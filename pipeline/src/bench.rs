//! `waam bench slice`: the dense blade (projection slicer, h = 0.1 mm, 0.5 mm spacing) and the
//! cup (analytic and projection slicers), each on all threads and, as the baseline in the
//! same process, on one thread.

use serde::Serialize;

use crate::Result;
use crate::parts::{Part, Revolution};
use crate::slice::{SliceConfig, Slices, slice_mesh, slice_revolution};

/// One measured case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SliceCase {
    pub name: String,
    pub threads: usize,
    pub layers: usize,
    pub points: usize,
    /// Best of the repetitions (s).
    pub seconds: f64,
    pub layers_per_s: f64,
    pub points_per_s: f64,
    /// One-thread time over this time (1.0 for the one-thread rows).
    pub speedup_vs_one_thread: f64,
}

/// Everything `waam bench slice` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SliceBench {
    pub cases: Vec<SliceCase>,
    /// Target: the dense blade in under 1 s on this machine (all threads).
    pub blade_seconds: f64,
}

fn time(reps: usize, f: &dyn Fn() -> Result<Slices>) -> Result<(f64, Slices)> {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..reps.max(1) {
        let t = std::time::Instant::now();
        let s = f()?;
        best = best.min(t.elapsed().as_secs_f64());
        last = Some(s);
    }
    Ok((best, last.expect("at least one repetition")))
}

/// Runs the benchmark with `reps` repetitions per case.
pub fn bench_slice(reps: usize) -> Result<SliceBench> {
    let cfg = SliceConfig::default();
    let blade = Part::Blade.mesh();
    let cup = Part::Cup.mesh();
    let threads = rayon::current_num_threads();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| crate::Error::Stage { stage: "bench", message: e.to_string() })?;
    type Case<'a> = (&'a str, Box<dyn Fn() -> Result<Slices> + Sync + 'a>);
    let cases: Vec<Case<'_>> = vec![
        ("blade_mesh", Box::new(|| slice_mesh(&blade, "blade", &cfg, &mut |_| {}))),
        ("cup_mesh", Box::new(|| slice_mesh(&cup, "cup", &cfg, &mut |_| {}))),
        ("cup_analytic", Box::new(|| slice_revolution(Revolution::Cup, "cup", &cfg, &mut |_| {}))),
    ];
    let mut out = Vec::new();
    for (name, f) in &cases {
        let (t1, _) = one.install(|| time(reps, f.as_ref()))?;
        let (tn, s) = time(reps, f.as_ref())?;
        let points = s.layers.iter().map(|l| l.points()).sum::<usize>();
        for (threads, secs) in [(1, t1), (threads, tn)] {
            out.push(SliceCase {
                name: name.to_string(),
                threads,
                layers: s.layers.len(),
                points,
                seconds: secs,
                layers_per_s: s.layers.len() as f64 / secs,
                points_per_s: points as f64 / secs,
                speedup_vs_one_thread: t1 / secs,
            });
        }
    }
    let blade_seconds = out
        .iter()
        .filter(|c| c.name == "blade_mesh")
        .map(|c| c.seconds)
        .fold(f64::INFINITY, f64::min);
    Ok(SliceBench { cases: out, blade_seconds })
}
