//! SQL over a fixture of recorded runs, every answer checked against values computed here
//! from the rows themselves (read with the log reader, not through DataFusion).
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use datafusion::arrow::array::{Array, AsArray, RecordBatch};
use datafusion::arrow::datatypes::{Float64Type, Int64Type, UInt32Type, UInt64Type};
use datafusion::arrow::util::display::{ArrayFormatter, FormatOptions};
use waam_analysis::export::export;
use waam_analysis::sql::{Answer, SqlSession};
use waam_ingest::synthetic::{SessionOptions, record_session};
use waam_schemas::config::{CellConfig, MaterialTable};
use waam_schemas::log::{LogReader, LogWriter, TimeRange, WriterOptions};
use waam_schemas::rows::{CurrentSample, RunEvent, RunEventKind, TrackLayer, WeldState};
use waam_schemas::workload::Stream;

/// (run id, session.mcap, part, material, layers).
type FixtureRun = (String, PathBuf, &'static str, &'static str, u32);

/// Three short runs (no IR: it would only make the fixture slow) and, in the first, a
/// replay output. Returns the folder and each run's (id, path, part, material, layers).
fn fixture() -> (tempfile::TempDir, Vec<FixtureRun>) {
    let dir = tempfile::tempdir().unwrap();
    let cell = CellConfig::reference();
    let materials = MaterialTable::reference();
    let mut runs = Vec::new();
    for (i, (part, material, layers, secs)) in
        [("blade", "ER4043", 3, 1.0), ("cup", "ER70S-6", 2, 1.0), ("blade", "ER316L", 4, 0.5)]
            .into_iter()
            .enumerate()
    {
        let opts = SessionOptions {
            runs_dir: dir.path().to_path_buf(),
            part: part.into(),
            material: material.into(),
            layers,
            layer_secs: secs,
            hop_secs: 0.25,
            seed: 10 + i as u64,
            streams: vec![Stream::Joints, Stream::Weld, Stream::Current, Stream::Audio],
            ..SessionOptions::default()
        };
        let r = record_session(&opts, &cell, &materials, |_| {}).unwrap();
        runs.push((r.run_id.to_string(), r.path.clone(), part, material, layers));
    }
    // A replay output of the first run: two decisions.
    let replay = runs[0].1.parent().unwrap().join("replay");
    std::fs::create_dir_all(&replay).unwrap();
    let log =
        LogWriter::create(replay.join("track-0123abcd.mcap"), WriterOptions::default()).unwrap();
    let p = log.publisher::<TrackLayer>().unwrap();
    for l in 0..2u32 {
        let row = TrackLayer {
            t_ns: 1_000 + i64::from(l),
            layer: l,
            increment_slices: 15 + l,
            ..Default::default()
        };
        p.publish_blocking(&[row], 1_000 + i64::from(l)).unwrap();
    }
    drop(p);
    log.close().unwrap();
    (dir, runs)
}

fn rows<R: waam_schemas::rows::Row>(path: &Path) -> Vec<R> {
    LogReader::open(path).unwrap().read_rows(TimeRange::ALL).unwrap()
}

fn col_str(a: &Answer, name: &str) -> Vec<String> {
    a.batches
        .iter()
        .flat_map(|b| {
            let c = b.column_by_name(name).unwrap();
            let f = ArrayFormatter::try_new(c.as_ref(), &FormatOptions::default()).unwrap();
            (0..c.len()).map(|i| f.value(i).to_string()).collect::<Vec<_>>()
        })
        .collect()
}

fn col_f64(a: &Answer, name: &str) -> Vec<f64> {
    a.batches
        .iter()
        .flat_map(|b| {
            let c = b.column_by_name(name).unwrap();
            match c.data_type() {
                datafusion::arrow::datatypes::DataType::Float64 => {
                    c.as_primitive::<Float64Type>().values().to_vec()
                }
                datafusion::arrow::datatypes::DataType::Int64 => {
                    c.as_primitive::<Int64Type>().values().iter().map(|v| *v as f64).collect()
                }
                datafusion::arrow::datatypes::DataType::UInt64 => {
                    c.as_primitive::<UInt64Type>().values().iter().map(|v| *v as f64).collect()
                }
                datafusion::arrow::datatypes::DataType::Int32 => c
                    .as_primitive::<datafusion::arrow::datatypes::Int32Type>()
                    .values()
                    .iter()
                    .map(|v| f64::from(*v))
                    .collect(),
                datafusion::arrow::datatypes::DataType::UInt32 => {
                    c.as_primitive::<UInt32Type>().values().iter().map(|v| f64::from(*v)).collect()
                }
                t => panic!("{name}: {t}"),
            }
        })
        .collect()
}

/// Each row of an answer as text, sorted: a multiset to compare two answers by.
fn row_set(batches: &[RecordBatch], columns: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    for b in batches {
        let fmts: Vec<_> = columns
            .iter()
            .map(|c| {
                let a = b.column_by_name(c).unwrap_or_else(|| panic!("no column {c}"));
                ArrayFormatter::try_new(a.as_ref(), &FormatOptions::default()).unwrap()
            })
            .collect();
        for i in 0..b.num_rows() {
            out.push(fmts.iter().map(|f| f.value(i).to_string()).collect::<Vec<_>>().join("|"));
        }
    }
    out.sort();
    out
}

/// Layer windows (start, end) of a run from its events.
fn layer_windows(events: &[RunEvent]) -> BTreeMap<i32, (i64, i64)> {
    let mut w = BTreeMap::new();
    for e in events {
        if let Some(l) = e.layer {
            let entry = w.entry(l).or_insert((0, 0));
            match e.kind {
                RunEventKind::LayerStart => entry.0 = e.t_ns,
                RunEventKind::LayerEnd => entry.1 = e.t_ns,
                _ => {}
            }
        }
    }
    w
}

#[test]
fn sql_over_runs_answers_what_the_rows_say() {
    let (dir, runs) = fixture();
    let sql = SqlSession::open(dir.path()).unwrap();

    // Counts per run.
    let a = sql
        .query("SELECT run_id, COUNT(*) AS n FROM weld_state GROUP BY run_id ORDER BY run_id")
        .unwrap();
    let ids = col_str(&a, "run_id");
    let n = col_f64(&a, "n");
    let mut sorted = runs.clone();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    assert_eq!(ids, sorted.iter().map(|r| r.0.clone()).collect::<Vec<_>>());
    for (r, n) in sorted.iter().zip(&n) {
        assert_eq!(*n as usize, rows::<WeldState>(&r.1).len(), "{}", r.0);
    }

    // Per-layer mean current (the arc burning) by a join of the samples with the layer
    // windows of the run's events.
    let a = sql
        .query(
            "WITH l AS (
               SELECT s.run_id, s.layer, s.t_ns AS a, e.t_ns AS b
               FROM run_event s JOIN run_event e
                 ON s.run_id = e.run_id AND s.layer = e.layer
               WHERE s.kind = 'layer_start' AND e.kind = 'layer_end')
             SELECT l.run_id, l.layer, AVG(c.current_a) AS mean_a, COUNT(*) AS n
             FROM current_samples c JOIN l
               ON c.run_id = l.run_id AND c.t_ns >= l.a AND c.t_ns < l.b
             GROUP BY l.run_id, l.layer ORDER BY l.run_id, l.layer",
        )
        .unwrap();
    let (ids, layers, means, ns) =
        (col_str(&a, "run_id"), col_f64(&a, "layer"), col_f64(&a, "mean_a"), col_f64(&a, "n"));
    let mut k = 0;
    for r in &sorted {
        let samples: Vec<CurrentSample> = rows(&r.1);
        let windows = layer_windows(&rows::<RunEvent>(&r.1));
        assert_eq!(windows.len(), r.4 as usize);
        for (l, (s, e)) in windows {
            let v: Vec<f64> = samples
                .iter()
                .filter(|c| c.t_ns >= s && c.t_ns < e)
                .map(|c| f64::from(c.current_a))
                .collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            assert_eq!((ids[k].as_str(), layers[k] as i32), (r.0.as_str(), l));
            assert_eq!(ns[k] as usize, v.len());
            assert!((means[k] - mean).abs() < 1e-9 * mean.abs().max(1.0), "{} vs {mean}", means[k]);
            assert!(mean > 50.0, "the arc burns in a layer: {mean} A");
            k += 1;
        }
    }
    assert_eq!(k, ids.len());

    // A join between two topics on a time window: the clamp samples in the 10 ms after each
    // weld-source sample, and their mean, per run.
    let a = sql
        .query(
            "SELECT w.run_id, COUNT(*) AS n, AVG(c.current_a) AS mean_a
             FROM weld_state w JOIN current_samples c
               ON w.run_id = c.run_id AND c.t_ns >= w.t_ns AND c.t_ns < w.t_ns + 10000000
             GROUP BY w.run_id ORDER BY w.run_id",
        )
        .unwrap();
    let (ns, means) = (col_f64(&a, "n"), col_f64(&a, "mean_a"));
    for (i, r) in sorted.iter().enumerate() {
        let weld: Vec<WeldState> = rows(&r.1);
        let clamp: Vec<CurrentSample> = rows(&r.1);
        let mut count = 0usize;
        let mut sum = 0.0;
        for w in &weld {
            for c in clamp.iter().filter(|c| c.t_ns >= w.t_ns && c.t_ns < w.t_ns + 10_000_000) {
                count += 1;
                sum += f64::from(c.current_a);
            }
        }
        assert_eq!(ns[i] as usize, count, "{}", r.0);
        assert!(
            (means[i] - sum / count as f64).abs() < 1e-6,
            "{} vs {}",
            means[i],
            sum / count as f64
        );
    }

    // The runs table: one row per run, from the manifests.
    let a = sql
        .query("SELECT run_id, part, material, layers, status, faults, duration_s FROM runs ORDER BY run_id")
        .unwrap();
    assert_eq!(col_str(&a, "part"), sorted.iter().map(|r| r.2.to_string()).collect::<Vec<_>>());
    assert_eq!(col_str(&a, "material"), sorted.iter().map(|r| r.3.to_string()).collect::<Vec<_>>());
    assert_eq!(col_f64(&a, "layers"), sorted.iter().map(|r| f64::from(r.4)).collect::<Vec<_>>());
    assert!(col_str(&a, "status").iter().all(|s| s == "complete"));
    for (d, r) in col_f64(&a, "duration_s").iter().zip(&sorted) {
        let secs =
            if r.2 == "blade" && r.3 == "ER316L" { 0.75 * 4.0 } else { 1.25 * f64::from(r.4) };
        assert!((d - secs).abs() < 0.05, "{d} vs {secs}");
    }
    // A join of runs with a topic: rows per material.
    let a = sql
        .query("SELECT r.material, COUNT(*) AS n FROM runs r JOIN weld_state w ON r.run_id = w.run_id GROUP BY r.material ORDER BY r.material")
        .unwrap();
    let mut want: BTreeMap<&str, usize> = BTreeMap::new();
    for r in &runs {
        *want.entry(r.3).or_default() += rows::<WeldState>(&r.1).len();
    }
    assert_eq!(col_str(&a, "material"), want.keys().map(|s| s.to_string()).collect::<Vec<_>>());
    assert_eq!(col_f64(&a, "n"), want.values().map(|n| *n as f64).collect::<Vec<_>>());

    // The replay output is a table of its own, naming its file.
    let a = sql
        .query(
            "SELECT run_id, replay, layer, increment_slices FROM replay_track_layer ORDER BY layer",
        )
        .unwrap();
    assert_eq!(col_str(&a, "replay"), vec!["track-0123abcd"; 2]);
    assert_eq!(col_str(&a, "run_id"), vec![runs[0].0.clone(); 2]);
    assert_eq!(col_f64(&a, "increment_slices"), vec![15.0, 16.0]);

    // `t` is the row's t_ns as a microsecond timestamp.
    // (Compared as integers: a nanosecond time since 1970 does not fit an f64 exactly.)
    let a = sql.query("SELECT t_ns, CAST(t AS BIGINT) AS t_us FROM weld_state LIMIT 50").unwrap();
    let ints = |name: &str| -> Vec<i64> {
        a.batches
            .iter()
            .flat_map(|b| {
                b.column_by_name(name).unwrap().as_primitive::<Int64Type>().values().to_vec()
            })
            .collect()
    };
    let (ns, us) = (ints("t_ns"), ints("t_us"));
    assert_eq!(ns.len(), 50);
    for (ns, us) in ns.iter().zip(&us) {
        assert_eq!(ns.div_euclid(1000), *us);
    }
}

#[test]
fn only_queries_run_and_mistakes_say_what_exists() {
    let (dir, _) = fixture();
    let sql = SqlSession::open(dir.path()).unwrap();
    for q in [
        "CREATE TABLE x AS SELECT 1",
        "CREATE EXTERNAL TABLE x STORED AS PARQUET LOCATION '/tmp/x'",
        "INSERT INTO weld_state SELECT * FROM weld_state",
        "COPY weld_state TO '/tmp/waam-copy.parquet'",
        "SET datafusion.execution.batch_size = 1",
        "DROP TABLE weld_state",
        "SELECT 1; SELECT 2",
        "DELETE FROM runs",
    ] {
        let e = sql.query(q).unwrap_err().to_string();
        assert!(e.contains("refused") || e.contains("one statement"), "{q}: {e}");
    }
    assert!(!Path::new("/tmp/waam-copy.parquet").exists());
    // Queries do run, EXPLAIN and SHOW TABLES too.
    assert_eq!(sql.query("SELECT 1 AS one").unwrap().num_rows(), 1);
    assert!(sql.query("EXPLAIN SELECT * FROM weld_state").unwrap().num_rows() > 0);
    assert!(sql.query("SHOW TABLES").unwrap().num_rows() > 5);
    let e = sql.query("SELECT * FROM weld_sate").unwrap_err().to_string();
    assert!(e.contains("weld_sate") && e.contains("weld_state") && e.contains("runs"), "{e}");
    let e = sql.query("SELECT curent_a FROM weld_state").unwrap_err().to_string();
    assert!(e.contains("curent_a") && e.contains("current_a"), "{e}");
    let e = sql.query("SELEC 1").unwrap_err().to_string();
    assert!(e.contains("parse"), "{e}");
}

/// One run of 24 layers of 4 s (about 100 s): weld state, current and joints.
fn long_run(dir: &Path) -> waam_ingest::synthetic::SessionReport {
    let opts = SessionOptions {
        runs_dir: dir.to_path_buf(),
        layers: 24,
        layer_secs: 4.0,
        hop_secs: 1.0,
        streams: vec![Stream::Weld, Stream::Current, Stream::Joints],
        ..SessionOptions::default()
    };
    record_session(&opts, &CellConfig::reference(), &MaterialTable::reference(), |_| {}).unwrap()
}

#[test]
fn a_narrow_time_window_reads_few_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let r = long_run(dir.path());
    let samples: Vec<CurrentSample> = rows(&r.path);
    let t0 = samples[0].t_ns;
    let (a, b) = (t0 + 50_000_000_000, t0 + 60_000_000_000);
    let want = samples.iter().filter(|s| s.t_ns >= a && s.t_ns < b).count();
    let reader = LogReader::open(&r.path).unwrap();
    let channel = reader.channel("/current/samples").unwrap().id;
    let total = reader
        .chunk_indexes
        .iter()
        .filter(|c| c.message_index_offsets.contains_key(&channel))
        .count() as u64;

    // (Opening reads the manifest's topics, /run/config and /run/event: count from there.)
    let whole = SqlSession::open(dir.path()).unwrap();
    let opened = whole.chunks_read();
    let n = whole.query("SELECT COUNT(*) AS n FROM current_samples").unwrap();
    assert_eq!(col_f64(&n, "n")[0] as usize, samples.len());
    let full = whole.chunks_read() - opened;
    assert!(full >= total, "a full scan reads every chunk of the topic: {full} < {total}");

    for q in [
        format!(
            "SELECT COUNT(*) AS n, SUM(current_a) AS s FROM current_samples WHERE t_ns >= {a} AND t_ns < {b}"
        ),
        format!(
            "SELECT COUNT(*) AS n, SUM(current_a) AS s FROM current_samples WHERE t >= to_timestamp_nanos({a}) AND t < to_timestamp_nanos({b})"
        ),
    ] {
        let sql = SqlSession::open(dir.path()).unwrap();
        let opened = sql.chunks_read();
        let ans = sql.query(&q).unwrap();
        assert_eq!(col_f64(&ans, "n")[0] as usize, want, "{q}");
        let read = sql.chunks_read() - opened;
        println!(
            "10 s of a {:.0} s run: {read} of {total} chunks read ({:.1}%)",
            (samples.last().unwrap().t_ns - t0) as f64 * 1e-9,
            100.0 * read as f64 / total as f64
        );
        assert!(read > 0 && (read as f64) < 0.15 * total as f64, "{read} of {total}: {q}");
    }
    // One run is read by every core: its chunks are cut into a partition per core, and the
    // answer is the rows'.
    let sql = SqlSession::open(&r.path).unwrap();
    let plan = sql.query("EXPLAIN SELECT SUM(current_a) AS s FROM current_samples").unwrap();
    let text = format!("{:?}", plan.batches);
    let cores = std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get);
    assert!(text.contains(&format!("partition_sizes={cores},")), "{text}");
    let ans = sql.query("SELECT COUNT(*) AS n, SUM(current_a) AS s FROM current_samples").unwrap();
    let sum: f64 = samples.iter().map(|s| f64::from(s.current_a)).sum();
    assert_eq!(col_f64(&ans, "n")[0] as usize, samples.len());
    assert!(
        (col_f64(&ans, "s")[0] - sum).abs() < 1e-6 * sum.abs(),
        "{} vs {sum}",
        col_f64(&ans, "s")[0]
    );
    // The export of that one run, read by every core, keeps its order.
    let lake = dir.path().join("lake");
    waam_analysis::export::export(&sql, &lake).unwrap();
    assert_in_time_order(&lake);
    // A window on one run reads nothing of another: a run_id filter skips its logs.
    let sql = SqlSession::open(dir.path()).unwrap();
    let opened = sql.chunks_read();
    let ans =
        sql.query("SELECT COUNT(*) AS n FROM current_samples WHERE run_id = 'not-a-run'").unwrap();
    assert_eq!(col_f64(&ans, "n")[0], 0.0);
    assert_eq!(sql.chunks_read(), opened);
}

#[test]
fn every_row_comes_back_from_the_parquet_export() {
    let (dir, _) = fixture();
    let runs = SqlSession::open(dir.path()).unwrap();
    let out = dir.path().join("lake");
    let report = export(&runs, &out).unwrap();
    assert!(report.files > 10 && report.rows > 1000, "{report:?}");
    // Exporting again onto it is refused, and leaves it as it was.
    assert!(export(&runs, &out).unwrap_err().to_string().contains("already exists"));
    let lake = SqlSession::open(&out).unwrap();
    assert_eq!(lake.tables().keys().collect::<Vec<_>>(), runs.tables().keys().collect::<Vec<_>>());
    let mut total = 0;
    for (name, schema) in runs.tables() {
        let cols: Vec<String> = schema.fields().iter().map(|f| f.name().clone()).collect();
        let list = cols.iter().map(|c| format!("\"{c}\"")).collect::<Vec<_>>().join(", ");
        let q = format!("SELECT {list} FROM \"{name}\"");
        let a = runs.query(&q).unwrap();
        let b = lake.query(&q).unwrap();
        let (ra, rb) = (row_set(&a.batches, &cols), row_set(&b.batches, &cols));
        assert_eq!(ra.len(), rb.len(), "{name}");
        assert!(ra == rb, "{name}: values differ");
        total += ra.len();
    }
    assert_eq!(total as u64, report.rows);
    assert_in_time_order(&out);
    // The same SQL runs on both and answers alike.
    let q = "SELECT run_id, COUNT(*) AS n, AVG(current_a) AS a FROM current_samples WHERE t_ns % 2 = 0 GROUP BY run_id ORDER BY run_id";
    let (a, b) = (runs.query(q).unwrap(), lake.query(q).unwrap());
    assert_eq!(col_str(&a, "run_id"), col_str(&b, "run_id"));
    assert_eq!(col_f64(&a, "n"), col_f64(&b, "n"));
    for (x, y) in col_f64(&a, "a").iter().zip(col_f64(&b, "a")) {
        assert!((x - y).abs() < 1e-9);
    }
}

/// The scan decodes only the columns a query asks for: every column asked alone, two
/// columns in reverse table order, `t` alone with and without a time window, and no column
/// at all (a count) answer what the whole rows say, table by table.
#[test]
fn each_column_asked_alone_answers_as_in_the_whole_rows() {
    let (dir, _) = fixture();
    let runs = SqlSession::open(dir.path()).unwrap();
    for (name, schema) in runs.tables() {
        let cols: Vec<String> = schema.fields().iter().map(|f| f.name().clone()).collect();
        let list = cols.iter().map(|c| format!("\"{c}\"")).collect::<Vec<_>>().join(", ");
        let whole = runs.query(&format!("SELECT {list} FROM \"{name}\"")).unwrap();
        // The whole rows' column(s) `pick`, as a multiset.
        let of_whole = |pick: &[String]| row_set(&whole.batches, pick);
        for c in &cols {
            let a = runs.query(&format!("SELECT \"{c}\" FROM \"{name}\"")).unwrap();
            let pick = [c.clone()];
            assert_eq!(row_set(&a.batches, &pick), of_whole(&pick), "{name}.{c}");
        }
        let pair = [cols[cols.len() - 1].clone(), cols[0].clone()];
        let q = format!("SELECT \"{}\", \"{}\" FROM \"{name}\"", pair[0], pair[1]);
        assert_eq!(row_set(&runs.query(&q).unwrap().batches, &pair), of_whole(&pair), "{name}");
        let n = runs.query(&format!("SELECT COUNT(*) AS n FROM \"{name}\"")).unwrap();
        assert_eq!(col_f64(&n, "n"), vec![whole.num_rows() as f64], "{name}");
        // A window on t: the rows of the whole answer inside it.
        let t = [String::from("t")];
        if !cols.contains(&t[0]) {
            continue;
        }
        let times = of_whole(&t);
        if times.len() > 2 {
            let mid = &times[times.len() / 2];
            let q = format!("SELECT t FROM \"{name}\" WHERE t >= '{mid}'");
            let a = runs.query(&q).unwrap();
            // Compared as times, not as text: the display drops trailing zeros of the
            // fraction (`.347Z` is before `.347695Z`, but sorts after it as text).
            let key = |s: &str| {
                let s = s.trim_end_matches('Z');
                let (whole, frac) = s.split_once('.').unwrap_or((s, ""));
                format!("{whole}.{frac:0<9}")
            };
            let want: Vec<String> = times.iter().filter(|x| key(x) >= key(mid)).cloned().collect();
            assert_eq!(row_set(&a.batches, &t), want, "{name}: {q}");
        }
    }
}

#[test]
fn a_corrupt_log_is_an_error_naming_it() {
    let (dir, runs) = fixture();
    let bad = dir.path().join("20261214T000000Z-blade-ER4043-0001");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("session.mcap"), b"not an mcap file at all").unwrap();
    let e = SqlSession::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("20261214T000000Z-blade-ER4043-0001") && e.contains("session.mcap"), "{e}");
    // One good run on its own still opens, by folder or by file.
    assert!(SqlSession::open(runs[0].1.parent().unwrap()).is_ok());
    let one = SqlSession::open(&runs[1].1).unwrap();
    let a = one.query("SELECT DISTINCT run_id FROM weld_state").unwrap();
    assert_eq!(col_str(&a, "run_id"), vec![runs[1].0.clone()]);
    let empty = tempfile::tempdir().unwrap();
    assert!(SqlSession::open(empty.path()).unwrap_err().to_string().contains("no runs"));
}

/// Each file of an export's `current_samples` keeps the recording's order (its row groups
/// then prune by time): the samples of every run's file come in time order.
fn assert_in_time_order(lake: &Path) {
    for entry in std::fs::read_dir(lake.join("current_samples")).unwrap() {
        let file = std::fs::File::open(entry.unwrap().path().join("part-0.parquet")).unwrap();
        let reader =
            datafusion::parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
                file,
            )
            .unwrap();
        let mut last = i64::MIN;
        for b in reader.build().unwrap() {
            let b = b.unwrap();
            let t = b.column_by_name("t_ns").unwrap().as_primitive::<Int64Type>().clone();
            for v in t.values() {
                assert!(*v >= last, "{v} after {last}: the export's rows are out of order");
                last = *v;
            }
        }
        assert!(last > i64::MIN);
    }
}

/// A Flight SQL server over the fixture on an ephemeral loopback port, with `token` if given;
/// the address and a sender that stops it. The server thread is joined when the guard drops.
struct Served {
    addr: std::net::SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<waam_analysis::Result<()>>>,
}

impl Drop for Served {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            t.join().unwrap().unwrap();
        }
    }
}

fn serve_flight(path: &Path, token: Option<&str>) -> Served {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let session = SqlSession::open(path).unwrap();
    let token = token.map(str::to_string);
    let thread = std::thread::spawn(move || {
        waam_analysis::flight::serve(session, listener, token, async {
            let _ = rx.await;
        })
    });
    Served { addr, stop: Some(tx), thread: Some(thread) }
}

type FlightClient = arrow_flight::sql::client::FlightSqlServiceClient<tonic::transport::Channel>;

async fn flight_client(addr: std::net::SocketAddr, token: Option<&str>) -> FlightClient {
    let channel = tonic::transport::Endpoint::new(format!("http://{addr}"))
        .unwrap()
        .connect_timeout(std::time::Duration::from_secs(5))
        .timeout(std::time::Duration::from_secs(60))
        .connect()
        .await
        .unwrap();
    let mut c = arrow_flight::sql::client::FlightSqlServiceClient::new(channel);
    if let Some(t) = token {
        c.set_token(t.to_string());
    }
    c
}

/// Every batch of every endpoint of `info`.
async fn flight_rows(
    c: &mut FlightClient,
    info: arrow_flight::FlightInfo,
) -> Result<Vec<RecordBatch>, String> {
    use futures::StreamExt;
    let mut out = Vec::new();
    for ep in info.endpoint {
        let mut s = c.do_get(ep.ticket.unwrap()).await.map_err(|e| e.to_string())?;
        while let Some(b) = s.next().await {
            out.push(b.map_err(|e| e.to_string())?);
        }
    }
    Ok(out)
}

async fn flight_query(c: &mut FlightClient, sql: &str) -> Result<Vec<RecordBatch>, String> {
    let info = c.execute(sql.to_string(), None).await.map_err(|e| e.to_string())?;
    flight_rows(c, info).await
}

/// The same catalogue over Arrow Flight SQL, queried by `arrow-flight`'s own client (another
/// process's view: a socket, its protocol, no shared state): the per-run and per-layer
/// aggregates and a join give the rows `waam sql` gives, as statements and as prepared
/// statements; the tables are listed with their schemas; writes are refused and nothing is
/// written; parameters are refused.
#[test]
fn flight_sql_answers_as_waam_sql_does() {
    let (dir, runs) = fixture();
    let local = SqlSession::open(dir.path()).unwrap();
    let served = serve_flight(dir.path(), None);
    let queries = [
        // Exact aggregates only: a float sum's last bits follow the partitions' order.
        "SELECT run_id, COUNT(*) AS n, MAX(current_a) AS peak, MAX(t_ns) AS last
         FROM current_samples GROUP BY run_id",
        "SELECT run_id, layer, COUNT(*) AS n, MIN(t_ns) AS a, MAX(t_ns) AS b
         FROM run_event GROUP BY run_id, layer",
        "SELECT r.part, r.material, COUNT(*) AS n FROM weld_state w
         JOIN runs r ON w.run_id = r.run_id GROUP BY r.part, r.material",
        "SELECT * FROM current_samples WHERE current_a > 100",
    ];
    // `waam sql`'s answers first: its session runs on its own runtime, not inside this one.
    let wants: Vec<Answer> = queries.iter().map(|q| local.query(q).unwrap()).collect();
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut c = flight_client(served.addr, None).await;
        for (q, want) in queries.into_iter().zip(wants) {
            let columns: Vec<String> =
                want.schema.fields().iter().map(|f| f.name().clone()).collect();
            let got = flight_query(&mut c, q).await.unwrap();
            let n: usize = got.iter().map(RecordBatch::num_rows).sum();
            assert!(n > 0, "{q}");
            assert_eq!(n, want.num_rows(), "{q}");
            assert_eq!(got[0].schema().fields().len(), columns.len(), "{q}");
            assert_eq!(row_set(&got, &columns), row_set(&want.batches, &columns), "{q}");
            // And prepared: the handle the server gives back runs the same query.
            let mut p = c.prepare(q.to_string(), None).await.unwrap();
            let names: Vec<String> =
                p.dataset_schema().unwrap().fields().iter().map(|f| f.name().clone()).collect();
            assert_eq!(names, columns, "{q}");
            let info = p.execute().await.unwrap();
            let got = flight_rows(&mut c, info).await.unwrap();
            assert_eq!(row_set(&got, &columns), row_set(&want.batches, &columns), "{q}");
            p.close().await.unwrap();
        }
        // The per-run counts against the rows read by the log reader, not DataFusion.
        let got =
            flight_query(&mut c, "SELECT run_id, COUNT(*) AS n FROM weld_state GROUP BY run_id")
                .await
                .unwrap();
        let mut counted = 0;
        for b in &got {
            let ids = b.column_by_name("run_id").unwrap().as_string::<i32>();
            let n = b.column_by_name("n").unwrap().as_primitive::<Int64Type>();
            for i in 0..b.num_rows() {
                let r = runs.iter().find(|r| r.0 == ids.value(i)).unwrap();
                assert_eq!(n.value(i) as usize, rows::<WeldState>(&r.1).len());
                counted += 1;
            }
        }
        assert_eq!(counted, runs.len());
        // The tables, with their schemas, as `waam sql` has them.
        let request =
            arrow_flight::sql::CommandGetTables { include_schema: true, ..Default::default() };
        let info = c.get_tables(request).await.unwrap();
        let got = flight_rows(&mut c, info).await.unwrap();
        let mut names: Vec<String> = got
            .iter()
            .flat_map(|b| {
                let a = b.column_by_name("table_name").unwrap().as_string::<i32>();
                (0..b.num_rows()).map(|i| a.value(i).to_string()).collect::<Vec<_>>()
            })
            .collect();
        names.sort();
        let mut want: Vec<String> = local.tables().keys().cloned().collect();
        want.sort();
        assert_eq!(names, want);
        assert!(names.iter().any(|n| n == "current_samples") && names.iter().any(|n| n == "runs"));
        // Writes are refused, through every door.
        let copy = dir.path().join("copied.parquet");
        for q in [
            format!("COPY weld_state TO '{}'", copy.display()),
            "DROP TABLE weld_state".to_string(),
            "INSERT INTO weld_state SELECT * FROM weld_state".to_string(),
            "SELECT 1; SELECT 2".to_string(),
        ] {
            let e = flight_query(&mut c, &q).await.unwrap_err();
            assert!(e.contains("refused") || e.contains("one statement"), "{q}: {e}");
            let e = c.execute_update(q.clone(), None).await.unwrap_err().to_string();
            assert!(e.contains("read-only"), "{q}: {e}");
        }
        assert!(!copy.exists());
        // A mistake says what exists, as on the command line.
        let e = flight_query(&mut c, "SELECT * FROM weld_sate").await.unwrap_err();
        assert!(e.contains("weld_sate") && e.contains("weld_state"), "{e}");
    });
    // The client's connection closes with its runtime; the server's graceful stop waits for it.
    drop(rt);
    drop(served);
}

/// A server given a token answers only calls that carry it.
#[test]
fn flight_sql_with_a_token_refuses_calls_without_it() {
    let (dir, _) = fixture();
    let served = serve_flight(dir.path(), Some("lab-token-7"));
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        for token in [None, Some("lab-token-8")] {
            let mut c = flight_client(served.addr, token).await;
            let e = flight_query(&mut c, "SELECT 1 AS one").await.unwrap_err();
            assert!(e.to_lowercase().contains("token"), "{token:?}: {e}");
        }
        let mut c = flight_client(served.addr, Some("lab-token-7")).await;
        let got = flight_query(&mut c, "SELECT COUNT(*) AS n FROM runs").await.unwrap();
        assert_eq!(got[0].column(0).as_primitive::<Int64Type>().value(0), 3);
    });
    // The client's connection closes with its runtime; the server's graceful stop waits for it.
    drop(rt);
    drop(served);
}

/// Runs on object storage (issue 18.2): a recorded run folder uploaded (by the export's own
/// multipart upload) to object_store's in-memory store, which serves the same API as S3's,
/// then discovered and queried there: the same answers as from the local files, and a 10 s
/// window fetches the footer, the summary and that window's chunks only, a small share of the
/// log's bytes (ranged reads, never the whole object). The same against an S3 server is
/// `tests/cli.rs::a_parquet_lake_and_runs_on_s3_answer_as_the_local_ones`.
#[test]
fn runs_on_object_storage_answer_as_local_ones_through_ranged_reads() {
    use waam_analysis::catalog::Catalog;
    use waam_analysis::remote::{Remote, files_under};
    use waam_analysis::sql::{Format, write_text};
    let dir = tempfile::tempdir().unwrap();
    let r = long_run(dir.path());
    let store = std::sync::Arc::new(object_store::memory::InMemory::new());
    let remote = Remote::with_store("s3://lab/cell-1/runs", store).unwrap();
    assert!(remote.is_empty().unwrap());
    let files = files_under(dir.path()).unwrap();
    assert!(files.iter().any(|f| f.ends_with("/session.mcap")), "{files:?}");
    remote.upload(dir.path(), &files).unwrap();

    let catalog = Catalog::discover_remote(&remote).unwrap();
    assert_eq!(catalog.runs.len(), 1);
    assert_eq!(catalog.runs[0].manifest.run_id, r.run_id.to_string());
    let there = SqlSession::over_runs(catalog, Path::new(&remote.url)).unwrap();
    let here = SqlSession::open(dir.path()).unwrap();
    let samples: Vec<CurrentSample> = rows(&r.path);
    let t0 = samples[0].t_ns;
    let (a, b) = (t0 + 50_000_000_000, t0 + 60_000_000_000);
    let window = format!(
        "SELECT COUNT(*) AS n, MIN(current_a) AS lo, MAX(current_a) AS hi FROM current_samples WHERE t_ns >= {a} AND t_ns < {b}"
    );
    let csv = |s: &SqlSession, q: &str| {
        let mut out = Vec::new();
        write_text(&s.query(q).unwrap(), Format::Csv, &mut out).unwrap();
        String::from_utf8(out).unwrap()
    };
    // The window first, on a cold cache: only its chunks (and the summary) are fetched.
    let before = remote.bytes_fetched();
    let answer = csv(&there, &window);
    let fetched = remote.bytes_fetched() - before;
    assert_eq!(answer, csv(&here, &window));
    let want = samples.iter().filter(|s| s.t_ns >= a && s.t_ns < b).count();
    assert!(answer.contains(&format!("\n{want},")), "{answer}");
    let size = std::fs::metadata(&r.path).unwrap().len();
    println!("a 10 s window: {fetched} of the log's {size} bytes fetched");
    assert!(fetched > 0 && fetched < size / 5, "{fetched} of {size} bytes");
    for q in [
        "SELECT run_id, part, material, status, layers FROM runs",
        "SELECT COUNT(*) AS n, MIN(t_ns) AS a, MAX(t_ns) AS b, MAX(current_a) AS hi FROM current_samples",
        "SELECT layer, kind, COUNT(*) AS n FROM run_event GROUP BY layer, kind ORDER BY layer, kind",
    ] {
        assert_eq!(csv(&there, q), csv(&here, q), "{q}");
    }
    // The same window again: its chunks come from the block cache, nothing is fetched.
    let (before, hits) = (remote.bytes_fetched(), remote.cache_hits());
    assert_eq!(csv(&there, &window), answer);
    assert_eq!(remote.bytes_fetched(), before, "a range read twice was fetched twice");
    assert!(remote.cache_hits() > hits);
    // A prefix with neither runs nor an export's marker is named.
    let empty = Remote::with_store(
        "s3://lab/none",
        std::sync::Arc::new(object_store::memory::InMemory::new()),
    )
    .unwrap();
    let e = Catalog::discover_remote(&empty).unwrap_err().to_string();
    assert!(e.contains("s3://lab/none/") && e.contains("no runs here"), "{e}");
}
