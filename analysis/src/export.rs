//! `waam export`: every table of a catalogue as Hive-partitioned Parquet,
//! `<out>/<table>/run_id=<id>/part-0.parquet` (DESIGN.md §5), readable by DuckDB, Spark,
//! Trino and DataFusion alike. `t` is a microsecond UTC timestamp and `t_ns` stays an
//! integer; `run_id` lives in the path, not in the files. The `runs` table is exported the
//! same way.
//!
//! The export is built in `<out>.part-<pid>` and renamed to `<out>` when complete: a failed
//! export leaves nothing behind, and an existing `<out>` is never overwritten.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use datafusion::arrow::record_batch::RecordBatch;
use datafusion::parquet::arrow::ArrowWriter;
use datafusion::parquet::basic::{Compression, ZstdLevel};
use datafusion::parquet::file::properties::WriterProperties;

use crate::catalog::Source;
use crate::sql::{EXPORT_MARKER, SqlSession};
use crate::{Error, Result};

/// Parquet settings of every file waam writes: zstd level 3 and 64k-row groups.
pub fn parquet_properties() -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).unwrap_or_default()))
        .set_max_row_group_row_count(Some(65_536))
        .build()
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportReport {
    pub dir: PathBuf,
    pub runs: usize,
    pub tables: usize,
    pub files: usize,
    pub rows: u64,
    pub bytes: u64,
}

/// A run id as a Hive partition value: the characters run ids are made of, nothing that
/// would need escaping in a path.
fn partition_value(run_id: &str) -> Result<&str> {
    if !run_id.is_empty()
        && run_id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && run_id != "."
        && run_id != ".."
    {
        Ok(run_id)
    } else {
        Err(Error::Invalid(format!(
            "run id {run_id:?} cannot be a partition folder (letters, digits, '-', '_', '.' only)"
        )))
    }
}

/// Exports every table of `session` (over runs) to `location`: a local folder ([`export`]) or
/// an object-store prefix (`s3://bucket/prefix`, which must hold nothing yet): written to a
/// local scratch folder, then uploaded file by file with the marker last, so that a reader
/// never takes a half-uploaded prefix for an export; on a failure what was uploaded is
/// removed.
pub fn export_to(session: &SqlSession, location: &str) -> Result<ExportReport> {
    let Some(remote) = crate::remote::Remote::parse(location)? else {
        return export(session, Path::new(location));
    };
    // Two exports started at once onto one empty prefix both pass this check (S3 has no
    // rename to make the marker's write exclusive): one prefix per export.
    if !remote.is_empty()? {
        let what = if remote.exists(EXPORT_MARKER)? {
            "an export"
        } else {
            "objects but no marker (an export cut off before its end? remove them)"
        };
        return Err(Error::Invalid(format!(
            "{}: already holds {what}; export into a new prefix (nothing was written)",
            remote.url
        )));
    }
    let scratch = tempfile::tempdir()
        .map_err(|e| Error::Invalid(format!("a scratch folder for the export: {e}")))?;
    let result = (|| {
        let local = scratch.path().join("lake");
        let mut report = export(session, &local)?;
        let mut files = crate::remote::files_under(&local)?;
        files.retain(|f| f != EXPORT_MARKER);
        files.push(EXPORT_MARKER.to_string());
        remote.upload(&local, &files)?;
        report.dir = PathBuf::from(&remote.url);
        Ok(report)
    })();
    drop(scratch);
    result
}

/// Exports every table of `session` (over runs) to `out`.
pub fn export(session: &SqlSession, out: &Path) -> Result<ExportReport> {
    let catalog = session
        .catalog()
        .ok_or_else(|| Error::Invalid(format!("{} is already an export", session.origin)))?;
    if out.exists() {
        return Err(Error::Invalid(format!(
            "{}: already exists; export into a new folder (nothing was written)",
            out.display()
        )));
    }
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = out.with_file_name(format!("{name}.part-{}", std::process::id()));
    let result = export_into(session, &tmp);
    match result {
        Ok(mut report) => {
            std::fs::rename(&tmp, out)
                .map_err(|e| Error::Invalid(format!("{}: {e}", out.display())))?;
            report.dir = out.to_path_buf();
            report.runs = catalog.runs.len();
            Ok(report)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

fn export_into(session: &SqlSession, dir: &Path) -> Result<ExportReport> {
    let catalog = session.catalog().ok_or_else(|| Error::Invalid("not over runs".into()))?;
    let mut report =
        ExportReport { dir: dir.to_path_buf(), runs: 0, tables: 0, files: 0, rows: 0, bytes: 0 };
    let mut tables = catalog.tables();
    tables.insert("runs".into(), (String::new(), false));
    for (table, (topic, replay)) in &tables {
        report.tables += 1;
        for run in &catalog.runs {
            let id = &run.manifest.run_id;
            let has = table == "runs"
                || run.logs.iter().any(|l| {
                    matches!(l.source, Source::Replay(_)) == *replay
                        && l.topics.iter().any(|t| &t.topic == topic)
                });
            if !has {
                continue;
            }
            let folder = dir.join(table).join(format!("run_id={}", partition_value(id)?));
            std::fs::create_dir_all(&folder)
                .map_err(|e| Error::Invalid(format!("{}: {e}", folder.display())))?;
            let path = folder.join("part-0.parquet");
            let (rows, bytes) = write_partition(session, table, id, &path)?;
            report.files += 1;
            report.rows += rows;
            report.bytes += bytes;
        }
    }
    let marker = serde_json::json!({
        "format": "waam export",
        "version": 1,
        "layout": "<table>/run_id=<id>/part-0.parquet",
        "source": session.origin,
        "runs": catalog.runs.iter().map(|r| r.manifest.run_id.clone()).collect::<Vec<_>>(),
        "tables": tables.keys().collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&marker).map_err(|e| Error::Invalid(e.to_string()))?;
    std::fs::write(dir.join(EXPORT_MARKER), text)
        .map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
    Ok(report)
}

/// One run's rows of one table, without the `run_id` column (the folder holds it).
fn write_partition(
    session: &SqlSession,
    table: &str,
    run_id: &str,
    path: &Path,
) -> Result<(u64, u64)> {
    let sql = format!("SELECT * FROM \"{table}\" WHERE run_id = '{run_id}'");
    let schema = session
        .tables()
        .get(table)
        .cloned()
        .ok_or_else(|| Error::Invalid(format!("no table {table}")))?;
    let keep: Vec<usize> =
        (0..schema.fields().len()).filter(|i| schema.field(*i).name() != "run_id").collect();
    let file_schema = Arc::new(schema.project(&keep).map_err(|e| Error::Invalid(e.to_string()))?);
    let err = |e: &dyn std::fmt::Display| Error::Invalid(format!("{}: {e}", path.display()));
    let file = std::fs::File::create(path).map_err(|e| err(&e))?;
    let mut writer = ArrowWriter::try_new(file, file_schema.clone(), Some(parquet_properties()))
        .map_err(|e| err(&e))?;
    let mut rows = 0u64;
    session.for_each_batch_in_order(&sql, |b: &RecordBatch| {
        let b = b.project(&keep).map_err(|e| err(&e))?;
        // Same columns; the schema object of the scan may differ in metadata only.
        let b =
            RecordBatch::try_new(file_schema.clone(), b.columns().to_vec()).map_err(|e| err(&e))?;
        rows += b.num_rows() as u64;
        writer.write(&b).map_err(|e| err(&e))
    })?;
    writer.close().map_err(|e| err(&e))?;
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok((rows, bytes))
}
