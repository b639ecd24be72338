//! Human- and machine-readable views of a log for `waam log info|cat`.

use std::io::Write;

use arrow_array::{Array, BooleanArray, Int64Array, ListArray, RecordBatch};
use arrow_cast::display::{ArrayFormatter, FormatOptions};

use crate::log::reader::{LogReader, TimeRange, TopicInfo};
use crate::{Error, Result, Timestamp};

/// How `cat` prints rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CatFormat {
    /// Aligned columns; long lists are summarised.
    Table,
    /// One JSON object per row, every value in full.
    JsonLines,
}

/// What `cat` prints.
#[derive(Debug, Clone)]
pub struct CatOptions {
    pub topic: String,
    pub limit: Option<usize>,
    pub range: TimeRange,
    pub format: CatFormat,
    /// Lists longer than this print as `[n values: first ... last]` in tables.
    pub max_list: usize,
}

/// Resolves a `--from`/`--to` value: a number with a unit (`1.5s`, `200ms`) is relative to
/// `log_start_ns`; a bare integer is absolute ns since the epoch.
pub fn resolve_time(spec: &str, log_start_ns: i64) -> Option<i64> {
    let t = spec.trim();
    let relative = t.ends_with('s');
    let ns = Timestamp::parse_ns(t)?;
    Some(if relative { log_start_ns.saturating_add(ns) } else { ns })
}

/// `--from`/`--to` as a window of row time: each relative (`1.5s`, `200ms` after the log's
/// first timed row, [`start_of`]) or absolute (ns since the epoch). The error names the flag.
pub fn row_window(reader: &LogReader, from: Option<&str>, to: Option<&str>) -> Result<TimeRange> {
    let start = start_of(&reader.topics()?).unwrap_or(0);
    let resolve = |flag: &str, v: Option<&str>| -> Result<Option<i64>> {
        v.map(|s| {
            resolve_time(s, start).ok_or_else(|| {
                Error::Invalid(format!(
                    "{flag} {s:?}: expected e.g. 1.5s, 250ms or ns since the epoch"
                ))
            })
        })
        .transpose()
    };
    Ok(TimeRange { start_ns: resolve("--from", from)?, end_ns: resolve("--to", to)? })
}

/// A size in bytes: `500MB`, `2GB`, `100kB`, `4096` (decimal units).
pub fn parse_size(text: &str) -> Option<u64> {
    let t = text.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
    let (n, unit) = t.split_at(split);
    let scale = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kb" | "k" => 1e3,
        "mb" | "m" => 1e6,
        "gb" | "g" => 1e9,
        _ => return None,
    };
    let bytes = n.parse::<f64>().ok()? * scale;
    (bytes >= 1.0 && bytes.is_finite()).then_some(bytes as u64)
}

/// Prints rows of one topic; returns how many were printed.
pub fn cat(reader: &LogReader, opts: &CatOptions, out: &mut dyn Write) -> Result<u64> {
    let io = |e: std::io::Error| Error::io("<stdout>", e);
    let mut printed = 0u64;
    let limit = opts.limit.map_or(u64::MAX, |l| l as u64);
    let mut json = None;
    let mut header_done = false;
    // Messages are chosen by log time (when received), rows by their own `t_ns`: the chunk
    // index's window is the rows' widened by the topic's recorded lag and lead.
    let messages = match reader.topics()?.iter().find(|t| t.topic == opts.topic) {
        Some(info) => reader.log_window(info, opts.range),
        None => TimeRange::ALL,
    };
    for batch in reader.batches(&opts.topic, messages)? {
        if printed >= limit {
            break;
        }
        let batch = rows_in(&batch?, opts.range)?;
        if batch.num_rows() == 0 {
            continue;
        }
        let take = (batch.num_rows() as u64).min(limit - printed) as usize;
        let batch = batch.slice(0, take);
        match opts.format {
            CatFormat::JsonLines => {
                let w =
                    json.get_or_insert_with(|| arrow_json::LineDelimitedWriter::new(Vec::new()));
                w.write(&batch)?;
                out.write_all(w.get_mut()).map_err(io)?;
                w.get_mut().clear();
            }
            CatFormat::Table => {
                let lines = table_lines(&batch, opts.max_list, !header_done)?;
                header_done = true;
                for l in lines {
                    writeln!(out, "{l}").map_err(io)?;
                }
            }
        }
        printed += take as u64;
    }
    if let Some(mut w) = json {
        w.finish()?;
        out.write_all(w.get_mut()).map_err(io)?;
    }
    Ok(printed)
}

/// The rows of `batch` whose `t_ns` lies in `range` (all rows of a batch without `t_ns`).
fn rows_in(batch: &RecordBatch, range: TimeRange) -> Result<RecordBatch> {
    let Some(t) =
        batch.column_by_name("t_ns").and_then(|c| c.as_any().downcast_ref::<Int64Array>())
    else {
        return Ok(batch.clone());
    };
    if range == TimeRange::ALL {
        return Ok(batch.clone());
    }
    let keep: BooleanArray = t
        .values()
        .iter()
        .map(|v| {
            Some(range.start_ns.is_none_or(|s| *v >= s) && range.end_ns.is_none_or(|e| *v < e))
        })
        .collect();
    Ok(arrow_select::filter::filter_record_batch(batch, &keep)?)
}

fn table_lines(batch: &RecordBatch, max_list: usize, header: bool) -> Result<Vec<String>> {
    let options = FormatOptions::default().with_null("null");
    let schema = batch.schema();
    let mut cols: Vec<Vec<String>> = Vec::new();
    for (i, col) in batch.columns().iter().enumerate() {
        let mut cells = Vec::with_capacity(batch.num_rows() + 1);
        cells.push(schema.field(i).name().clone());
        if let Some(list) = col.as_any().downcast_ref::<ListArray>() {
            let f = ArrayFormatter::try_new(list.values().as_ref(), &options)?;
            for r in 0..list.len() {
                let (start, end) =
                    (list.value_offsets()[r] as usize, list.value_offsets()[r + 1] as usize);
                let n = end - start;
                let show = |j: usize| f.value(start + j).to_string();
                cells.push(if n <= max_list {
                    format!("[{}]", (0..n).map(show).collect::<Vec<_>>().join(", "))
                } else {
                    let head = (0..3).map(show).collect::<Vec<_>>().join(", ");
                    format!("[{n} values: {head}, ..., {}]", show(n - 1))
                });
            }
        } else {
            let f = ArrayFormatter::try_new(col.as_ref(), &options)?;
            for r in 0..col.len() {
                cells.push(f.value(r).to_string());
            }
        }
        cols.push(cells);
    }
    let widths: Vec<usize> =
        cols.iter().map(|c| c.iter().map(|s| s.chars().count()).max().unwrap_or(0)).collect();
    let first = if header { 0 } else { 1 };
    Ok((first..=batch.num_rows())
        .map(|r| {
            cols.iter()
                .zip(&widths)
                .map(|(c, w)| format!("{:<w$}", c[r], w = *w))
                .collect::<Vec<_>>()
                .join("  ")
                .trim_end()
                .to_string()
        })
        .collect())
}

fn relative(t: i64, start: i64) -> String {
    format!("+{:.3}s", (t - start) as f64 * 1e-9)
}

/// The earliest time of any timed topic (what `info` shows times relative to, and what
/// relative `--from`/`--to` count from).
pub fn start_of(topics: &[TopicInfo]) -> Option<i64> {
    // Timeless rows (a plan's, stamped 0) are not when the log starts: without them a run's
    // times would count from 1970.
    let timed = || topics.iter().filter(|t| t.last_ns != Some(0)).filter_map(|t| t.first_ns);
    timed().min().or_else(|| topics.iter().filter_map(|t| t.first_ns).min())
}

/// How each device's clock maps onto the run's: the last `/clock/sync` row of each device,
/// in the order the devices first appear. A row with `error_ns < 0` is a stream that could
/// not be aligned.
pub fn clocks(reader: &LogReader) -> Result<Vec<crate::rows::ClockSync>> {
    if !reader.channels.values().any(|c| c.topic == crate::topics::CLOCK_SYNC.name) {
        return Ok(vec![]);
    }
    let rows: Vec<crate::rows::ClockSync> = reader.read_rows(TimeRange::ALL)?;
    let mut out: Vec<crate::rows::ClockSync> = vec![];
    for r in rows {
        match out.iter_mut().find(|o| o.device == r.device) {
            Some(o) => *o = r,
            None => out.push(r),
        }
    }
    Ok(out)
}

/// One line per clock for `log info`: the device, the error of its mapping (or NOT
/// ALIGNED) and how it was mapped.
pub fn clock_lines(clocks: &[crate::rows::ClockSync]) -> Vec<String> {
    clocks
        .iter()
        .map(|c| {
            let error = if c.error_ns < 0 {
                "NOT ALIGNED".to_string()
            } else {
                format!("±{:.3} ms", c.error_ns as f64 * 1e-6)
            };
            format!("  {:<18} {error:<12} {}", c.device, c.domain)
        })
        .collect()
}

/// The `info` table of topics; times relative to the earliest.
pub fn topics_table(topics: &[TopicInfo]) -> Vec<String> {
    let start = start_of(topics).unwrap_or(0);
    let mut rows = vec![[
        "topic".to_string(),
        "schema".into(),
        "messages".into(),
        "rows".into(),
        "rate_hz".into(),
        "first".into(),
        "last".into(),
    ]];
    for t in topics {
        rows.push([
            t.topic.clone(),
            t.schema.clone(),
            t.messages.to_string(),
            t.rows.map_or("-".into(), |r| r.to_string()),
            t.rate_hz.map_or("-".into(), |r| format!("{r:.1}")),
            t.first_ns.map_or("-".into(), |v| relative(v, start)),
            t.last_ns.map_or("-".into(), |v| relative(v, start)),
        ]);
    }
    let mut widths = [0usize; 7];
    for r in &rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(c.len());
        }
    }
    rows.iter()
        .map(|r| {
            r.iter()
                .zip(widths)
                .map(|(c, w)| format!("{c:<w$}"))
                .collect::<Vec<_>>()
                .join("  ")
                .trim_end()
                .to_string()
        })
        .collect()
}

/// An attachment of a log, as `waam log info` lists it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AttachmentInfo {
    pub name: String,
    pub media_type: String,
    pub bytes: u64,
}

/// The log's attachments, from its summary (nothing else is read).
pub fn attachments(reader: &LogReader) -> Vec<AttachmentInfo> {
    reader
        .attachment_indexes
        .iter()
        .map(|a| AttachmentInfo {
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            bytes: a.data_size,
        })
        .collect()
}

/// What `waam log attachments --extract` wrote: each attachment's name and file.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Extracted {
    pub name: String,
    pub media_type: String,
    pub bytes: u64,
    pub path: std::path::PathBuf,
}

/// Writes the log's attachments (all, or those in `names`) into `dir` (made if missing), each
/// under its own name, CRC-checked, through a `.part` file and a rename. A name that would
/// leave `dir` (a path separator, `..`) or that the log lacks is an error naming it, before
/// anything is written.
pub fn extract_attachments(
    reader: &LogReader,
    dir: &std::path::Path,
    names: &[String],
) -> Result<Vec<Extracted>> {
    let log = reader.path().display();
    for n in names {
        if !reader.attachment_indexes.iter().any(|a| &a.name == n) {
            let have: Vec<&str> =
                reader.attachment_indexes.iter().map(|a| a.name.as_str()).collect();
            return Err(Error::Invalid(format!(
                "{log}: no attachment {n:?} (it has: {})",
                if have.is_empty() { "none".to_string() } else { have.join(", ") }
            )));
        }
    }
    let chosen: Vec<_> = reader
        .attachment_indexes
        .iter()
        .filter(|a| names.is_empty() || names.contains(&a.name))
        .collect();
    for a in &chosen {
        let safe = !a.name.is_empty()
            && a.name != "."
            && a.name != ".."
            && !a.name.contains(['/', '\\', '\0']);
        if !safe {
            return Err(Error::Invalid(format!(
                "{log}: attachment name {:?} is not a plain file name: not extracted",
                a.name
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    for a in chosen {
        let Some(att) = reader.attachment(&a.name)? else { continue };
        let path = dir.join(&a.name);
        crate::files::write_whole(&path, &att.data)?;
        out.push(Extracted {
            name: a.name.clone(),
            media_type: att.media_type,
            bytes: att.data.len() as u64,
            path,
        });
    }
    Ok(out)
}

/// What `waam log info` says of a log: its size and writer, its statistics, attachments,
/// topics and clock mappings (`--json`: this object).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LogInfo {
    pub path: std::path::PathBuf,
    pub bytes: u64,
    pub profile: String,
    pub library: String,
    pub messages: Option<u64>,
    pub chunks: usize,
    pub attachments: Vec<AttachmentInfo>,
    pub topics: Vec<TopicInfo>,
    pub clocks: Vec<crate::rows::ClockSync>,
    /// The statistics' chunk count and time span (s), for the text.
    #[serde(skip)]
    pub span: Option<(u32, f64)>,
}

/// [`LogInfo`] of an opened log (its schemas verified first).
pub fn info(reader: &LogReader) -> Result<LogInfo> {
    reader.verify_schemas()?;
    let s = reader.statistics.as_ref();
    Ok(LogInfo {
        path: reader.path().to_path_buf(),
        bytes: reader.len_bytes(),
        profile: reader.profile.clone(),
        library: reader.library.clone(),
        messages: s.map(|s| s.message_count),
        chunks: reader.chunk_indexes.len(),
        attachments: attachments(reader),
        topics: reader.topics()?,
        clocks: clocks(reader)?,
        span: s.map(|s| {
            let span = s.message_end_time.saturating_sub(s.message_start_time) as f64 * 1e-9;
            (s.chunk_count, span)
        }),
    })
}

impl std::fmt::Display for LogInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: {:.1} MB, profile {:?}, written by {}",
            self.path.display(),
            self.bytes as f64 / 1e6,
            self.profile,
            self.library
        )?;
        if let (Some(messages), Some((chunks, span))) = (self.messages, self.span) {
            writeln!(f, "{messages} messages in {chunks} chunks over {span:.3} s")?;
        }
        if let Some(start) = start_of(&self.topics) {
            writeln!(
                f,
                "starts {} (times below are relative to it)",
                crate::time::utc_rfc3339_ms(Timestamp(start))
            )?;
        }
        for a in &self.attachments {
            writeln!(f, "attachment {} ({}, {} bytes)", a.name, a.media_type, a.bytes)?;
        }
        writeln!(f)?;
        let table = topics_table(&self.topics);
        write!(f, "{}", table.join("\n"))?;
        if !self.clocks.is_empty() {
            write!(f, "\n\nclocks (the last mapping of each onto the run's):")?;
            for l in clock_lines(&self.clocks) {
                write!(f, "\n{l}")?;
            }
        }
        Ok(())
    }
}
