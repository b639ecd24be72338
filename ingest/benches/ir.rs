//! `cargo bench -p waam-ingest --bench ir`: one IR frame of a tall wall (60 rings of a cup,
//! the camera 500 mm away at the top, as the planner aims it), every element drawn as discs
//! (`all_discs`, the reference) against the cold part cached as capsules (`cached`, what the
//! virtual camera runs). The two run in the same invocation: read their ratio.

use waam_ingest::sim::ir::IrCamera;
use waam_ingest::sim::ir::scenes::{ring_wall, wall_view};
use waam_schemas::config::CellConfig;

fn main() {
    divan::main();
}

const LAYERS: u32 = 60;

fn frame(b: divan::Bencher<'_, '_>, exact: bool) {
    let cfg = CellConfig::reference().devices.ir_camera;
    let beads = ring_wall(LAYERS, 2000.0);
    let scene = wall_view(&beads, 2000.0, 1.6 * LAYERS as f64, 500.0);
    let mut cam = IrCamera::new(&cfg, 1);
    if exact {
        cam = cam.all_discs();
    }
    // The first frame builds the cache.
    cam.render(&scene);
    b.bench_local(|| cam.render(&scene));
}

#[divan::bench(sample_count = 30)]
fn all_discs(b: divan::Bencher<'_, '_>) {
    frame(b, true);
}

#[divan::bench(sample_count = 30)]
fn cached(b: divan::Bencher<'_, '_>) {
    frame(b, false);
}
