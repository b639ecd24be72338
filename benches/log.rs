//! `cargo bench --bench log`: the log writer against a plain file, on one second of the
//! reference-cell workload. `waam bench log` prints the same comparison with more phases.

use waam_schemas::bench::{BenchOptions, bench_log};

fn main() {
    divan::main();
}

/// One full comparison run (plain file, IPC encode, writer with default, none, lz4, zstd).
#[divan::bench(sample_count = 3)]
fn reference_cell_one_second() -> f64 {
    let report = bench_log(&BenchOptions { seconds: 1.0, reps: 1, ..Default::default() })
        .expect("bench runs");
    divan::black_box(report.x_realtime_default)
}
