//! `cargo bench -p waam-pipeline --bench slice`: the dense blade (h = 0.1 mm, 0.5 mm spacing)
//! and the cup through the projection slicer, and the cup through the analytic slicer as the
//! in-process baseline. `waam bench slice` prints the same cases with layers/s and points/s.

use waam_pipeline::parts::{Part, Revolution};
use waam_pipeline::slice::{SliceConfig, slice_mesh, slice_revolution};

fn main() {
    divan::main();
}

#[divan::bench(sample_count = 5)]
fn blade_mesh(b: divan::Bencher<'_, '_>) {
    let mesh = Part::Blade.mesh();
    let cfg = SliceConfig::default();
    b.bench(|| slice_mesh(&mesh, "blade", &cfg, &mut |_| {}).map(|s| s.layers.len()));
}

#[divan::bench(sample_count = 5)]
fn cup_mesh(b: divan::Bencher<'_, '_>) {
    let mesh = Part::Cup.mesh();
    let cfg = SliceConfig::default();
    b.bench(|| slice_mesh(&mesh, "cup", &cfg, &mut |_| {}).map(|s| s.layers.len()));
}

#[divan::bench(sample_count = 5)]
fn cup_analytic(b: divan::Bencher<'_, '_>) {
    let cfg = SliceConfig::default();
    b.bench(|| slice_revolution(Revolution::Cup, "cup", &cfg, &mut |_| {}).map(|s| s.layers.len()));
}
