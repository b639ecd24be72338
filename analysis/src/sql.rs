//! Read-only SQL over recorded runs (DataFusion), or over their Parquet export.
//!
//! Tables: one per topic (`/weld/state` -> `weld_state`, see [`crate::table`]), the replays'
//! (`replay_track_frame`, ...), and `runs`, a row per run from its manifest. The same names
//! and columns come back from a Parquet export made by [`crate::export`], so a query runs
//! unchanged on either.
//!
//! Only queries run: one statement, `SELECT`/`WITH`/`VALUES`, `EXPLAIN` of one, `SHOW
//! TABLES`/`SHOW COLUMNS`. DDL, DML, `COPY`, `SET` and the like are refused before planning,
//! and DataFusion's own `SQLOptions` refuse them again after it.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use datafusion::arrow::array::{
    ArrayRef, Float64Array, RecordBatch, StringArray, TimestampMicrosecondArray, UInt32Array,
};
use datafusion::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use datafusion::datasource::MemTable;
use datafusion::datasource::file_format::parquet::ParquetFormat;
use datafusion::datasource::listing::{
    ListingOptions, ListingTable, ListingTableConfig, ListingTableUrl,
};
use datafusion::execution::SendableRecordBatchStream;
use datafusion::prelude::{SQLOptions, SessionConfig, SessionContext};
use datafusion::sql::parser::{DFParser, Statement as DfStatement};
use datafusion::sql::sqlparser::ast::Statement;
use futures::StreamExt;

use crate::catalog::{Catalog, Manifest};
use crate::table::{TopicTable, time_type};
use crate::{Error, Result};

/// The file an export leaves at its root, naming what it is (and how `waam sql` knows one).
pub const EXPORT_MARKER: &str = "waam-export.json";

/// Output formats of `waam sql`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Table,
    Csv,
    /// One JSON array of row objects.
    Json,
    /// JSON lines: an object per row, a line each (a stream a reader can take row by row).
    JsonLines,
    Parquet,
}

impl std::str::FromStr for Format {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "table" => Ok(Format::Table),
            "csv" => Ok(Format::Csv),
            "json" => Ok(Format::Json),
            "jsonl" => Ok(Format::JsonLines),
            "parquet" => Ok(Format::Parquet),
            _ => Err(Error::Invalid(format!(
                "--format {s:?}: expected table, csv, json, jsonl or parquet"
            ))),
        }
    }
}

/// A query's answer.
#[derive(Debug, Clone)]
pub struct Answer {
    pub schema: SchemaRef,
    pub batches: Vec<RecordBatch>,
}

impl Answer {
    pub fn num_rows(&self) -> usize {
        self.batches.iter().map(RecordBatch::num_rows).sum()
    }
}

/// A SQL session over runs (MCAP) or an export (Parquet).
pub struct SqlSession {
    ctx: SessionContext,
    /// `ctx` on one partition, made on first use ([`SqlSession::for_each_batch_in_order`]).
    in_order: std::sync::OnceLock<SessionContext>,
    rt: tokio::runtime::Runtime,
    catalog: Option<Arc<Catalog>>,
    tables: BTreeMap<String, SchemaRef>,
    /// What the tables read, for messages: "runs under X" or "the Parquet export at X".
    pub origin: String,
}

impl std::fmt::Debug for SqlSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqlSession")
            .field("origin", &self.origin)
            .field("tables", &self.tables.len())
            .finish()
    }
}

/// The cores this machine gives the process.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get)
}

fn context() -> SessionContext {
    // A partition per core: a scan of fewer logs than that cuts each log's chunks so that
    // every core reads (`TopicTable::scan`).
    let config = SessionConfig::new().with_target_partitions(cores()).with_information_schema(true);
    SessionContext::new_with_config(config)
}

/// A worker thread per core: DataFusion runs the partitions of a scan as tasks, and on one
/// thread they took turns (a query over 50 runs read them on one core).
fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cores())
        .thread_name("waam-sql")
        // Sockets and timers too: the Flight SQL server runs on it.
        .enable_all()
        .build()
        .map_err(|e| Error::Invalid(format!("cannot start the query runtime: {e}")))
}

impl SqlSession {
    /// Opens `path`: a Parquet export (it has [`EXPORT_MARKER`]) or runs (see
    /// [`Catalog::discover`]).
    pub fn open(path: &Path) -> Result<SqlSession> {
        if path.join(EXPORT_MARKER).is_file() {
            Self::over_export(path)
        } else {
            Self::over_runs(Catalog::discover(path)?, path)
        }
    }

    /// Tables over the runs of `catalog`.
    pub fn over_runs(catalog: Catalog, path: &Path) -> Result<SqlSession> {
        let ctx = context();
        let mut tables = BTreeMap::new();
        for (name, (topic, replay)) in catalog.tables() {
            let table = TopicTable::new(&catalog, &name, &topic, replay)?;
            tables.insert(name.clone(), datafusion::catalog::TableProvider::schema(&table));
            ctx.register_table(name.as_str(), Arc::new(table))?;
        }
        let runs =
            runs_batch(&catalog.runs.iter().map(|r| r.manifest.clone()).collect::<Vec<_>>())?;
        tables.insert("runs".into(), runs.schema());
        ctx.register_table("runs", Arc::new(MemTable::try_new(runs.schema(), vec![vec![runs]])?))?;
        Ok(SqlSession {
            ctx,
            in_order: std::sync::OnceLock::new(),
            rt: runtime()?,
            catalog: Some(Arc::new(catalog)),
            tables,
            origin: format!("runs under {}", path.display()),
        })
    }

    /// Opens `location`: an object-store URL (`s3://bucket/prefix`: a Parquet export there,
    /// or runs, [`crate::remote`]) or a local path ([`SqlSession::open`]).
    pub fn open_location(location: &str) -> Result<SqlSession> {
        match crate::remote::Remote::parse(location)? {
            Some(remote) if remote.exists(EXPORT_MARKER)? => Self::over_remote_export(remote),
            Some(remote) => {
                let catalog = Catalog::discover_remote(&remote)?;
                Self::over_runs(catalog, Path::new(remote.url.trim_end_matches('/')))
            }
            None => Self::open(Path::new(location)),
        }
    }

    /// Tables over a Parquet export on object storage, read through ranged requests of the
    /// Parquet footers and the row groups a query needs.
    pub fn over_remote_export(remote: crate::remote::Remote) -> Result<SqlSession> {
        let ctx = context();
        let rt = runtime()?;
        ctx.register_object_store(&remote.root, remote.store.clone());
        if !remote.exists(EXPORT_MARKER)? {
            return Err(Error::Invalid(format!(
                "{}: no {EXPORT_MARKER}, so not a waam Parquet export (`waam export <runs> --parquet {}` writes one, its marker last; runs as MCAP files are read from local folders only)",
                remote.url, remote.url
            )));
        }
        let dirs = remote
            .folders()?
            .into_iter()
            .map(|name| (format!("{}{name}/", remote.url), name))
            .collect();
        Self::over_listing(ctx, rt, dirs, format!("the Parquet export at {}", remote.url))
    }

    /// Tables over a Parquet export: one listing table per folder, `run_id` from the Hive
    /// partition.
    pub fn over_export(path: &Path) -> Result<SqlSession> {
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        let dirs = dirs
            .iter()
            .map(|d| {
                let name = d.file_name().map(|n| n.to_string_lossy().into_owned());
                (format!("{}/", d.display()), name.unwrap_or_default())
            })
            .collect();
        let origin = format!("the Parquet export at {}", path.display());
        Self::over_listing(context(), runtime()?, dirs, origin)
    }

    /// A listing table per `(folder URL, table name)`.
    fn over_listing(
        ctx: SessionContext,
        rt: tokio::runtime::Runtime,
        dirs: Vec<(String, String)>,
        origin: String,
    ) -> Result<SqlSession> {
        let mut tables = BTreeMap::new();
        for (dir, name) in dirs {
            let url = ListingTableUrl::parse(&dir)?;
            let options = ListingOptions::new(Arc::new(ParquetFormat::default()))
                .with_file_extension(".parquet")
                .with_table_partition_cols(vec![("run_id".to_string(), DataType::Utf8)]);
            let state = ctx.state();
            let config = ListingTableConfig::new(url).with_listing_options(options);
            let config = rt.block_on(config.infer_schema(&state))?;
            let table = ListingTable::try_new(config)?;
            tables.insert(name.clone(), datafusion::catalog::TableProvider::schema(&table));
            ctx.register_table(name.as_str(), Arc::new(table))?;
        }
        if tables.is_empty() {
            return Err(Error::Invalid(format!("{origin}: the export holds no tables")));
        }
        Ok(SqlSession {
            ctx,
            in_order: std::sync::OnceLock::new(),
            rt,
            catalog: None,
            tables,
            origin,
        })
    }

    /// Table names and schemas.
    pub fn tables(&self) -> &BTreeMap<String, SchemaRef> {
        &self.tables
    }

    /// Chunks of MCAP read so far (0 over an export).
    pub fn chunks_read(&self) -> u64 {
        self.catalog.as_ref().map_or(0, |c| c.chunks_read())
    }

    /// DataFusion's default catalogue and schema, which hold the tables (for clients that
    /// list them by catalogue, such as Flight SQL's).
    pub fn default_catalog_and_schema(&self) -> (String, String) {
        let state = self.ctx.state();
        let c = &state.config_options().catalog;
        (c.default_catalog.clone(), c.default_schema.clone())
    }

    /// The catalogue, over runs.
    pub fn catalog(&self) -> Option<&Catalog> {
        self.catalog.as_deref()
    }

    /// Runs one read-only query to completion.
    pub fn query(&self, sql: &str) -> Result<Answer> {
        let mut stream = self.stream(sql)?;
        let schema = stream.schema();
        let batches = self.rt.block_on(async {
            let mut out = Vec::new();
            while let Some(b) = stream.next().await {
                out.push(b?);
            }
            Ok::<_, datafusion::error::DataFusionError>(out)
        });
        let batches = batches.map_err(|e| self.explain(e))?;
        Ok(Answer { schema, batches })
    }

    /// Runs one read-only query, handing each batch to `f` as it comes (bounded memory).
    pub fn for_each_batch(
        &self,
        sql: &str,
        f: impl FnMut(&RecordBatch) -> Result<()>,
    ) -> Result<SchemaRef> {
        self.drain(self.stream(sql)?, f)
    }

    /// Hands each batch of `stream` to `f`; the stream's schema.
    fn drain(
        &self,
        mut stream: SendableRecordBatchStream,
        mut f: impl FnMut(&RecordBatch) -> Result<()>,
    ) -> Result<SchemaRef> {
        let schema = stream.schema();
        self.rt.block_on(async {
            while let Some(b) = stream.next().await {
                f(&b.map_err(|e| self.explain(e))?)?;
            }
            Ok::<_, Error>(())
        })?;
        Ok(schema)
    }

    /// [`SqlSession::for_each_batch`] on one partition: a scan of one log hands its batches
    /// on in log-time order (on several, a log's windows are read at once and their batches
    /// interleave). The Parquet export writes this way, so that its row groups keep the
    /// recording's order and a time window prunes them by their statistics.
    pub fn for_each_batch_in_order(
        &self,
        sql: &str,
        f: impl FnMut(&RecordBatch) -> Result<()>,
    ) -> Result<SchemaRef> {
        let ctx = self.in_order.get_or_init(|| {
            let state = self.ctx.state();
            // (Not a new default catalog: that would hide the tables registered in this one.)
            let config = state
                .config()
                .clone()
                .with_target_partitions(1)
                .with_create_default_catalog_and_schema(false);
            let state = datafusion::execution::SessionStateBuilder::new_from_existing(state)
                .with_config(config)
                .build();
            SessionContext::new_with_state(state)
        });
        self.drain(self.stream_in(ctx, sql)?, f)
    }

    fn stream(&self, sql: &str) -> Result<SendableRecordBatchStream> {
        self.stream_in(&self.ctx, sql)
    }

    fn stream_in(&self, ctx: &SessionContext, sql: &str) -> Result<SendableRecordBatchStream> {
        check_read_only(sql)?;
        self.rt.block_on(async {
            let df = Self::plan_in(ctx, sql).await.map_err(|e| self.explain(e))?;
            df.execute_stream().await.map_err(|e| self.explain(e))
        })
    }

    /// Plans one read-only query without running it, for a caller already on the session's
    /// runtime ([`SqlSession::block_on`]): the Flight SQL server, which answers a query's
    /// schema first and its rows on a second call.
    pub async fn plan(&self, sql: &str) -> Result<datafusion::dataframe::DataFrame> {
        check_read_only(sql)?;
        Self::plan_in(&self.ctx, sql).await.map_err(|e| self.explain(e))
    }

    /// The query's rows as a stream, from a plan of [`SqlSession::plan`].
    pub async fn execute(
        &self,
        df: datafusion::dataframe::DataFrame,
    ) -> Result<SendableRecordBatchStream> {
        df.execute_stream().await.map_err(|e| self.explain(e))
    }

    /// Plans a query [`check_read_only`] let through, DataFusion refusing writes again.
    async fn plan_in(
        ctx: &SessionContext,
        sql: &str,
    ) -> std::result::Result<datafusion::dataframe::DataFrame, datafusion::error::DataFusionError>
    {
        let options = SQLOptions::new()
            .with_allow_ddl(false)
            .with_allow_dml(false)
            .with_allow_statements(false);
        ctx.sql_with_options(sql, options).await
    }

    /// Runs `f` to completion on the session's runtime (its worker per core).
    pub fn block_on<F: std::future::Future>(&self, f: F) -> F::Output {
        self.rt.block_on(f)
    }

    /// DataFusion's error, with what exists when a table is unknown.
    fn explain(&self, e: datafusion::error::DataFusionError) -> Error {
        let msg = e.to_string();
        if msg.contains("not found") && msg.contains("table") {
            let names: Vec<&str> = self.tables.keys().map(String::as_str).collect();
            return Error::Sql(format!(
                "{msg}\ntables over {}: {} (waam sql --schema lists their columns)",
                self.origin,
                names.join(", ")
            ));
        }
        if msg.contains("No field named") {
            return Error::Sql(format!("{msg}\n(waam sql --schema lists every table's columns)"));
        }
        Error::Sql(msg)
    }
}

/// Refuses anything but one query: DDL, DML, COPY, SET, several statements.
pub fn check_read_only(sql: &str) -> Result<()> {
    let statements = DFParser::parse_sql(sql)
        .map_err(|e| Error::Sql(format!("the query does not parse: {e}")))?;
    let what = |s: &str| {
        let words: Vec<String> = s.split_whitespace().take(2).map(str::to_uppercase).collect();
        words.join(" ")
    };
    match statements.len() {
        0 => return Err(Error::Sql("empty query".into())),
        1 => {}
        n => {
            return Err(Error::Sql(format!(
                "one statement at a time: found {n} (waam sql is read-only and runs a single query)"
            )));
        }
    }
    let ok = match &statements[0] {
        DfStatement::Statement(s) => matches!(
            s.as_ref(),
            Statement::Query(_) | Statement::ShowTables { .. } | Statement::ShowColumns { .. }
        ),
        DfStatement::Explain(e) => matches!(
            e.statement.as_ref(),
            DfStatement::Statement(s) if matches!(s.as_ref(), Statement::Query(_))
        ),
        _ => false,
    };
    if !ok {
        return Err(Error::Sql(format!(
            "{} is refused: waam sql is read-only (SELECT, WITH, VALUES, EXPLAIN, SHOW TABLES)",
            what(sql)
        )));
    }
    Ok(())
}

/// The `runs` table: one row per run.
pub fn runs_batch(runs: &[Manifest]) -> Result<RecordBatch> {
    let s = |f: &dyn Fn(&Manifest) -> String| -> ArrayRef {
        Arc::new(StringArray::from(runs.iter().map(f).collect::<Vec<_>>()))
    };
    let ts = |f: &dyn Fn(&Manifest) -> Option<i64>| -> ArrayRef {
        let a: TimestampMicrosecondArray =
            runs.iter().map(|m| f(m).map(|t| t.div_euclid(1000))).collect();
        Arc::new(a.with_timezone("UTC"))
    };
    let schema = Arc::new(Schema::new(vec![
        Field::new("run_id", DataType::Utf8, false),
        Field::new("part", DataType::Utf8, false),
        Field::new("material", DataType::Utf8, false),
        Field::new("start", time_type(), true),
        Field::new("end", time_type(), true),
        Field::new("duration_s", DataType::Float64, true),
        Field::new("status", DataType::Utf8, false),
        Field::new("layers", DataType::UInt32, false),
        Field::new("faults", DataType::UInt32, false),
        Field::new("waam_version", DataType::Utf8, false),
        Field::new("stages", DataType::Utf8, false),
        Field::new("path", DataType::Utf8, false),
    ]));
    let columns: Vec<ArrayRef> = vec![
        s(&|m| m.run_id.clone()),
        s(&|m| m.part.clone()),
        s(&|m| m.material.clone()),
        ts(&|m| m.start_ns),
        ts(&|m| m.end_ns),
        Arc::new(Float64Array::from(runs.iter().map(|m| m.duration_s).collect::<Vec<_>>())),
        s(&|m| m.status.clone()),
        Arc::new(UInt32Array::from(runs.iter().map(|m| m.layers).collect::<Vec<_>>())),
        Arc::new(UInt32Array::from(runs.iter().map(|m| m.faults).collect::<Vec<_>>())),
        s(&|m| m.waam_version.clone()),
        s(&|m| m.stages.clone()),
        s(&|m| m.path.display().to_string()),
    ];
    RecordBatch::try_new(schema, columns).map_err(|e| Error::Invalid(format!("runs table: {e}")))
}

/// Writes an answer as a table, CSV or JSON (an array of objects) to `out`.
pub fn write_text(answer: &Answer, format: Format, out: &mut dyn Write) -> Result<()> {
    let io = |e: std::io::Error| Error::Invalid(format!("writing the answer: {e}"));
    match format {
        Format::Table => {
            let table = datafusion::arrow::util::pretty::pretty_format_batches(&answer.batches)
                .map_err(|e| Error::Invalid(e.to_string()))?;
            writeln!(out, "{table}").map_err(io)?;
            writeln!(out, "{} row(s)", answer.num_rows()).map_err(io)?;
        }
        Format::Csv => {
            let mut w = datafusion::arrow::csv::WriterBuilder::new().with_header(true).build(out);
            if answer.batches.is_empty() {
                w.write(&RecordBatch::new_empty(answer.schema.clone()))
                    .map_err(|e| Error::Invalid(e.to_string()))?;
            }
            for b in &answer.batches {
                w.write(b).map_err(|e| Error::Invalid(e.to_string()))?;
            }
        }
        Format::Json => {
            let mut w = datafusion::arrow::json::ArrayWriter::new(out);
            for b in &answer.batches {
                w.write(b).map_err(|e| Error::Invalid(e.to_string()))?;
            }
            w.finish().map_err(|e| Error::Invalid(e.to_string()))?;
        }
        Format::JsonLines => {
            let mut w = datafusion::arrow::json::LineDelimitedWriter::new(out);
            for b in &answer.batches {
                w.write(b).map_err(|e| Error::Invalid(e.to_string()))?;
            }
            w.finish().map_err(|e| Error::Invalid(e.to_string()))?;
        }
        Format::Parquet => {
            return Err(Error::Invalid("--format parquet needs --out <file.parquet>".into()));
        }
    }
    Ok(())
}

/// Writes an answer to `path` in `format`: to `path.part`, renamed when complete, so a
/// failure leaves nothing half-written.
pub fn write_file(answer: &Answer, format: Format, path: &Path) -> Result<()> {
    let part = path.with_extension(format!(
        "{}.part",
        path.extension().map(|e| e.to_string_lossy().into_owned()).unwrap_or_default()
    ));
    let io = |e: std::io::Error| Error::Invalid(format!("{}: {e}", part.display()));
    let result = (|| -> Result<()> {
        let mut file = std::io::BufWriter::new(std::fs::File::create(&part).map_err(io)?);
        if format == Format::Parquet {
            let props = crate::export::parquet_properties();
            let mut w = datafusion::parquet::arrow::ArrowWriter::try_new(
                &mut file,
                answer.schema.clone(),
                Some(props),
            )
            .map_err(|e| Error::Invalid(format!("{}: {e}", part.display())))?;
            for b in &answer.batches {
                w.write(b).map_err(|e| Error::Invalid(format!("{}: {e}", part.display())))?;
            }
            w.close().map_err(|e| Error::Invalid(format!("{}: {e}", part.display())))?;
        } else {
            write_text(answer, format, &mut file)?;
        }
        file.flush().map_err(io)?;
        Ok(())
    })();
    match result {
        Ok(()) => std::fs::rename(&part, path)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display()))),
        Err(e) => {
            let _ = std::fs::remove_file(&part);
            Err(e)
        }
    }
}

/// `waam sql --schema`: every table with its columns and types.
pub fn schema_text(session: &SqlSession) -> String {
    let mut out = format!("tables over {}:\n", session.origin);
    for (name, schema) in session.tables() {
        out.push_str(&format!("\n{name}\n"));
        for f in schema.fields() {
            let null = if f.is_nullable() { "" } else { " not null" };
            out.push_str(&format!("  {:<28} {}{null}\n", f.name(), f.data_type()));
        }
    }
    out
}
