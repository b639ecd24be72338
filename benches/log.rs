//! `cargo bench --bench log`: one second of the reference-cell workload written as a log with
//! each compression setting, and the same bytes written to a plain file, in one run.
//! `waam bench log` prints the same comparison as ratios (and per-topic compression).

use std::path::PathBuf;
use std::sync::LazyLock;

use divan::counter::BytesCount;
use waam_schemas::bench::{Prepared, prepare, write_log, write_plain};
use waam_schemas::topics::Compression;

static WORKLOAD: LazyLock<Prepared> = LazyLock::new(|| prepare(1.0).expect("workload encodes"));

fn main() {
    divan::main();
}

fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("waam-divan-{}-{name}", std::process::id()))
}

#[divan::bench(sample_count = 10)]
fn plain_file(b: divan::Bencher<'_, '_>) {
    let path = scratch("plain");
    b.counter(BytesCount::new(WORKLOAD.payload_bytes)).bench(|| {
        let _ = std::fs::remove_file(&path);
        write_plain(&WORKLOAD, &path).expect("plain write")
    });
    let _ = std::fs::remove_file(&path);
}

#[divan::bench(sample_count = 10, args = ["default", "none", "lz4", "zstd"])]
fn log(b: divan::Bencher<'_, '_>, compression: &str) {
    let c = match compression {
        "default" => None,
        other => Some(Compression::parse(other).expect("a compression name")),
    };
    let path = scratch(&format!("log-{compression}.mcap"));
    b.counter(BytesCount::new(WORKLOAD.payload_bytes)).bench(|| {
        let _ = std::fs::remove_file(&path);
        write_log(&WORKLOAD, &path, c, true).expect("log write")
    });
    let _ = std::fs::remove_file(&path);
}
