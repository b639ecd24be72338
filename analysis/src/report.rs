//! `waam report`: a run as Markdown with PNG plots, and several runs side by side.
//!
//! A run report (`<run>/artifacts/report/` unless told otherwise) has the manifest, the
//! metrics table in the shape of the published one (REFERENCE.md §9) next to the published
//! values for the same part and wire, a per-layer table (planned and estimated height, width
//! from the scan, stick-out, the tracker's next slice, pool temperature, arc time, current,
//! voltage) and plots of the layers, the weld source, the tracker's decisions and the width
//! along the build height. Everything is read with SQL through [`SqlSession`], so a report
//! says nothing a query could not; a section whose data the run lacks says so.
//!
//! The plots are drawn with plotters' bitmap backend; text uses DejaVu Sans Mono, bundled
//! (free to redistribute, its licence in `assets/DejaVu-LICENSE.txt`), so a report looks the
//! same on every machine and needs no system fonts.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use datafusion::arrow::array::{Array, AsArray, RecordBatch};
use datafusion::arrow::datatypes::{DataType, Float64Type};
use plotters::prelude::*;

use crate::sql::SqlSession;
use crate::{Error, Result};

/// REFERENCE.md §9, Artec Spider scans: (part, wire, e_avg mm, e_max mm, sigma/mu %).
pub const PUBLISHED: [(&str, &str, f64, f64, f64); 6] = [
    ("bell", "ER4043", 0.39, 1.22, 8.73),
    ("bell", "ER70S-6", 0.48, 1.60, 13.45),
    ("bell", "ER316L", 0.67, 1.46, 7.75),
    ("blade", "ER4043", 0.25, 1.69, 11.22),
    ("blade", "ER70S-6", 0.42, 2.24, 13.20),
    ("blade", "ER316L", 0.25, 1.65, 12.57),
];

const FONT: &[u8] = include_bytes!("../assets/DejaVuSansMono.ttf");

/// Registers the bundled font once per process.
fn font() -> Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if ok { Ok(()) } else { Err(Error::Invalid("the bundled plot font does not load".into())) }
}

/// One answer column as f64 (numbers of any width; NULL and non-numbers are NaN).
fn column(batches: &[RecordBatch], name: &str) -> Vec<f64> {
    let mut out = Vec::new();
    for b in batches {
        let Some(c) = b.column_by_name(name) else { continue };
        let c = datafusion::arrow::compute::cast(c, &DataType::Float64).unwrap_or_else(|_| {
            datafusion::arrow::array::new_null_array(&DataType::Float64, b.num_rows())
        });
        let f = c.as_primitive::<Float64Type>();
        out.extend((0..f.len()).map(|i| if f.is_null(i) { f64::NAN } else { f.value(i) }));
    }
    out
}

fn text_column(batches: &[RecordBatch], name: &str) -> Vec<String> {
    let mut out = Vec::new();
    for b in batches {
        let Some(c) = b.column_by_name(name) else { continue };
        let c = datafusion::arrow::compute::cast(c, &DataType::Utf8).ok();
        let Some(c) = c else { continue };
        let s = c.as_string::<i32>();
        out.extend(
            (0..s.len()).map(|i| if s.is_null(i) { String::new() } else { s.value(i).to_string() }),
        );
    }
    out
}

/// What a report wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReportFiles {
    pub markdown: PathBuf,
    pub plots: Vec<PathBuf>,
}

/// A run's numbers, as the report and the comparison use them.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RunFigures {
    pub run_id: String,
    pub part: String,
    pub material: String,
    pub status: String,
    pub layers: u32,
    pub duration_s: f64,
    pub e_avg_mm: Option<f64>,
    pub e_max_mm: Option<f64>,
    pub width_cv_percent: Option<f64>,
    pub width_mean_mm: Option<f64>,
    pub fitness: Option<f64>,
    pub mean_current_a: Option<f64>,
    pub mean_voltage_v: Option<f64>,
}

/// Per-layer rows of a run.
#[derive(Debug, Clone, Default, PartialEq)]
struct LayerRow {
    layer: i64,
    planned_mm: f64,
    estimated_mm: f64,
    stickout_mm: f64,
    next_slice: f64,
    increment: f64,
    pool_c: f64,
    /// Frames of the layer whose pool was outside the camera's calibrated range, and frames
    /// with a pool at all.
    pool_saturated: f64,
    pool_found: f64,
    width_mm: f64,
    arc_s: f64,
    current_a: f64,
    voltage_v: f64,
}

/// The row of layer `l` (made when first seen; every value missing until filled).
fn row(rows: &mut BTreeMap<i64, LayerRow>, l: f64) -> Option<&mut LayerRow> {
    if !l.is_finite() {
        return None;
    }
    Some(rows.entry(l as i64).or_insert_with(|| LayerRow {
        layer: l as i64,
        planned_mm: f64::NAN,
        estimated_mm: f64::NAN,
        stickout_mm: f64::NAN,
        next_slice: f64::NAN,
        increment: f64::NAN,
        pool_c: f64::NAN,
        pool_saturated: f64::NAN,
        pool_found: f64::NAN,
        width_mm: f64::NAN,
        arc_s: f64::NAN,
        current_a: f64::NAN,
        voltage_v: f64::NAN,
    }))
}

fn has(session: &SqlSession, table: &str) -> bool {
    session.tables().contains_key(table)
}

fn figures(session: &SqlSession) -> Result<RunFigures> {
    let runs =
        session.query("SELECT run_id, part, material, status, layers, duration_s FROM runs")?;
    let b = &runs.batches;
    let mut f = RunFigures {
        run_id: text_column(b, "run_id").into_iter().next().unwrap_or_default(),
        part: text_column(b, "part").into_iter().next().unwrap_or_default(),
        material: text_column(b, "material").into_iter().next().unwrap_or_default(),
        status: text_column(b, "status").into_iter().next().unwrap_or_default(),
        layers: column(b, "layers").first().map_or(0, |v| *v as u32),
        duration_s: column(b, "duration_s").first().copied().unwrap_or(f64::NAN),
        ..Default::default()
    };
    if has(session, "metrology_summary") {
        let m = session.query(
            "SELECT e_avg_mm, e_max_mm, width_cv, width_mean_mm, fitness FROM metrology_summary \
             WHERE problem IS NULL ORDER BY t_ns DESC LIMIT 1",
        )?;
        let get = |c: &str| column(&m.batches, c).first().copied().filter(|v| v.is_finite());
        f.e_avg_mm = get("e_avg_mm");
        f.e_max_mm = get("e_max_mm");
        f.width_cv_percent = get("width_cv").map(|v| 100.0 * v);
        f.width_mean_mm = get("width_mean_mm");
        f.fitness = get("fitness");
    }
    if has(session, "weld_state") {
        let w = session.query(
            "SELECT AVG(current_a) AS a, AVG(voltage_v) AS v FROM weld_state WHERE current_a > 5",
        )?;
        f.mean_current_a = column(&w.batches, "a").first().copied().filter(|v| v.is_finite());
        f.mean_voltage_v = column(&w.batches, "v").first().copied().filter(|v| v.is_finite());
    }
    Ok(f)
}

/// Whether `table` has `column`.
fn has_column(session: &SqlSession, table: &str, column: &str) -> bool {
    session
        .query(&format!("SELECT * FROM {table} LIMIT 0"))
        .is_ok_and(|a| a.schema.column_with_name(column).is_some())
}

/// The height of a metrology point above the part's base: its own column, or (a run
/// evaluated before it was recorded) z above the lowest point measured.
fn height_column(session: &SqlSession) -> &'static str {
    if has_column(session, "metrology_point", "height_mm") {
        "height_mm"
    } else {
        "(z_mm - (SELECT MIN(z_mm) FROM metrology_point))"
    }
}

fn layer_rows(session: &SqlSession) -> Result<Vec<LayerRow>> {
    let mut rows: BTreeMap<i64, LayerRow> = BTreeMap::new();
    if has(session, "plan_layer_motion") {
        let a = session.query(
            "SELECT layer, MAX(height_mm) AS h FROM plan_layer_motion GROUP BY layer ORDER BY layer",
        )?;
        for (l, h) in column(&a.batches, "layer").into_iter().zip(column(&a.batches, "h")) {
            if let Some(r) = row(&mut rows, l) {
                r.planned_mm = h;
            }
        }
    }
    if has(session, "track_layer") {
        // Every column, so a run recorded before a column existed still reports (missing).
        let a = session.query("SELECT * FROM track_layer ORDER BY layer")?;
        let b = &a.batches;
        let cols: Vec<Vec<f64>> = [
            "layer",
            "height_estimate_mm",
            "mean_stickout_mm",
            "next_slice",
            "increment_slices",
            "mean_pool_temperature_c",
            "pool_saturated_frames",
            "pool_found",
        ]
        .iter()
        .map(|c| column(b, c))
        .collect();
        let at = |c: usize, i: usize| cols[c].get(i).copied().unwrap_or(f64::NAN);
        for (i, &layer) in cols[0].iter().enumerate() {
            if let Some(r) = row(&mut rows, layer) {
                r.estimated_mm = at(1, i);
                r.stickout_mm = at(2, i);
                r.next_slice = at(3, i);
                r.increment = at(4, i);
                r.pool_c = at(5, i);
                r.pool_saturated = at(6, i);
                r.pool_found = at(7, i);
            }
        }
    }
    if has(session, "run_event") && has(session, "weld_state") {
        // Arc time and the weld source's means while the arc burns, per layer, from the
        // layer windows of the events.
        let a = session.query(
            "WITH l AS (SELECT s.layer, s.t_ns AS a, e.t_ns AS b FROM run_event s JOIN run_event e \
               ON s.layer = e.layer WHERE s.kind = 'layer_start' AND e.kind = 'layer_end') \
             SELECT l.layer, AVG(w.current_a) AS i, AVG(w.voltage_v) AS v, \
               COUNT(*) * 0.01 AS arc_s \
             FROM weld_state w JOIN l ON w.t_ns >= l.a AND w.t_ns < l.b \
             WHERE w.current_a > 5 GROUP BY l.layer ORDER BY l.layer",
        )?;
        let b = &a.batches;
        let (ls, is, vs, arcs) =
            (column(b, "layer"), column(b, "i"), column(b, "v"), column(b, "arc_s"));
        for (i, &layer) in ls.iter().enumerate() {
            if let Some(r) = row(&mut rows, layer) {
                r.current_a = is[i];
                r.voltage_v = vs[i];
                r.arc_s = arcs[i];
            }
        }
    }
    let mut out: Vec<LayerRow> = rows.into_values().collect();
    // Width per layer: scan points between the layer's planned height and the one below.
    if has(session, "metrology_point") && out.iter().any(|r| r.planned_mm.is_finite()) {
        let a = session.query(&format!(
            "SELECT {} AS h, width_mm FROM metrology_point WHERE width_mm > 0",
            height_column(session)
        ))?;
        let (z, w) = (column(&a.batches, "h"), column(&a.batches, "width_mm"));
        let z0 = if has_column(session, "metrology_point", "height_mm") {
            0.0
        } else {
            z.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let mut below = 0.0;
        for r in &mut out {
            if !r.planned_mm.is_finite() {
                continue;
            }
            let ws: Vec<f64> = z
                .iter()
                .zip(&w)
                .filter(|(z, _)| **z - z0 >= below && **z - z0 < r.planned_mm)
                .map(|(_, w)| *w)
                .collect();
            if !ws.is_empty() {
                r.width_mm = ws.iter().sum::<f64>() / ws.len() as f64;
            }
            below = r.planned_mm;
        }
    }
    Ok(out)
}

/// The pool temperature of a layer: the mean over its frames inside the camera's calibrated
/// range, with how many frames were out of it; "saturated" when none was inside.
fn pool_cell(r: &LayerRow) -> String {
    let saturated = r.pool_saturated.is_finite() && r.pool_saturated > 0.0;
    match (r.pool_c.is_finite(), saturated) {
        (true, true) => {
            format!("{:.0} ({} of {} frames saturated)", r.pool_c, r.pool_saturated, r.pool_found)
        }
        (true, false) => format!("{:.0}", r.pool_c),
        (false, true) => format!("saturated ({} frames)", r.pool_saturated),
        (false, false) => "-".into(),
    }
}

fn num(v: f64, digits: usize) -> String {
    if v.is_finite() { format!("{v:.digits$}") } else { "-".into() }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| num(v, digits))
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: plot not drawn: {e}", path.display()))
}

/// A line plot of named series over x.
fn line_plot(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> Result<bool> {
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    if pts.is_empty() {
        return Ok(false);
    }
    font()?;
    let (x0, x1) =
        pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (y0, y1) =
        pts.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    let pad = |a: f64, b: f64| {
        let d = ((b - a) * 0.05).max(1e-6);
        (a - d, b + d)
    };
    let ((x0, x1), (y0, y1)) = (pad(x0, x1), pad(y0, y1));
    let root = BitMapBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| plot_err(path, e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| plot_err(path, e))?;
    let colours = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    for (i, (name, data)) in series.iter().enumerate() {
        let c = colours[i % colours.len()];
        let data: Vec<(f64, f64)> =
            data.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
        chart
            .draw_series(LineSeries::new(data, c.stroke_width(2)))
            .map_err(|e| plot_err(path, e))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(true)
}

/// A line plot of a query's columns against its `x` column: (title, x label, y label), and
/// (series name, column) pairs.
fn query_plot(
    session: &SqlSession,
    sql: &str,
    path: &Path,
    (title, x_desc, y_desc): (&str, &str, &str),
    series: &[(&str, &str)],
) -> Result<bool> {
    let a = session.query(sql)?;
    let x = column(&a.batches, "x");
    let data: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(name, c)| (*name, x.iter().copied().zip(column(&a.batches, c)).collect()))
        .collect();
    line_plot(path, title, x_desc, y_desc, &data)
}

/// Writes the report of the run at `run` into `out` (default `<run>/artifacts/report`).
/// `run` may be a run on object storage (`s3://bucket/prefix/<run>`, read by ranged
/// requests); its report then needs `out`, a local folder.
pub fn report(run: &Path, out: Option<&Path>) -> Result<ReportFiles> {
    let location = run.to_string_lossy();
    let remote = crate::remote::Remote::parse(&location)?.is_some();
    if remote && out.is_none() {
        return Err(Error::Invalid(format!(
            "{location}: a run on object storage: give the report a local folder with --out"
        )));
    }
    let session = SqlSession::open_location(&location)?;
    let runs = session.catalog().map_or(0, |c| c.runs.len());
    if runs != 1 {
        return Err(Error::Invalid(format!(
            "{}: holds {runs} runs; a report is of one run (waam report --compare for several)",
            run.display()
        )));
    }
    let dir = match out {
        Some(d) => d.to_path_buf(),
        None => {
            let session_dir = session
                .catalog()
                .and_then(|c| c.runs[0].manifest.path.parent().map(Path::to_path_buf))
                .unwrap_or_else(|| run.to_path_buf());
            session_dir.join("artifacts").join("report")
        }
    };
    std::fs::create_dir_all(&dir).map_err(|e| Error::Invalid(format!("{}: {e}", dir.display())))?;
    let f = figures(&session)?;
    let layers = layer_rows(&session)?;
    let mut md = String::new();
    let _ = writeln!(md, "# Run {}\n", f.run_id);
    let _ = writeln!(
        md,
        "{} in {}, {} layer(s), {} s, status **{}**.\n",
        f.part,
        f.material,
        f.layers,
        num(f.duration_s, 1),
        f.status
    );
    let _ = writeln!(md, "## Accuracy (REFERENCE.md §9)\n");
    let _ = writeln!(
        md,
        "| part | wire | e_avg mm | e_max mm | sigma(w)/mu(w) % | mu(w) mm | ICP fitness |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    let _ = writeln!(
        md,
        "| {} | {} | {} | {} | {} | {} | {} |",
        f.part,
        f.material,
        opt(f.e_avg_mm, 2),
        opt(f.e_max_mm, 2),
        opt(f.width_cv_percent, 2),
        opt(f.width_mean_mm, 2),
        opt(f.fitness, 3)
    );
    match PUBLISHED.iter().find(|p| p.0 == f.part && p.1 == f.material) {
        Some(p) => {
            let _ = writeln!(
                md,
                "| {} | {} (published) | {:.2} | {:.2} | {:.2} | - | - |",
                p.0, p.1, p.2, p.3, p.4
            );
        }
        None => {
            let _ = writeln!(md, "\n(no published figures for {} in {})", f.part, f.material);
        }
    }
    if f.e_avg_mm.is_none() {
        let _ = writeln!(
            md,
            "\nNo evaluation recorded: `waam evaluate {}` scores the scan.",
            run.display()
        );
    }
    let _ = writeln!(md, "\n## Layers\n");
    let _ = writeln!(
        md,
        "| layer | planned height mm | estimated layer mm | width mm | stick-out mm | next slice (+n) | pool °C | arc s | current A | voltage V |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in &layers {
        let next = if r.next_slice.is_finite() {
            format!("{} (+{})", r.next_slice as i64, r.increment as i64)
        } else {
            "-".into()
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {next} | {} | {} | {} | {} |",
            r.layer,
            num(r.planned_mm, 2),
            num(r.estimated_mm, 3),
            num(r.width_mm, 2),
            num(r.stickout_mm, 2),
            pool_cell(r),
            num(r.arc_s, 1),
            num(r.current_a, 1),
            num(r.voltage_v, 2)
        );
    }
    let mut plots = Vec::new();
    let xs = |f: &dyn Fn(&LayerRow) -> f64| -> Vec<(f64, f64)> {
        layers.iter().map(|r| (r.layer as f64, f(r))).collect()
    };
    let mut add = |md: &mut String, name: &str, alt: &str, drawn: bool| {
        if drawn {
            let _ = writeln!(md, "\n![{alt}]({name})");
            plots.push(dir.join(name));
        }
    };
    let p = dir.join("layers.png");
    let drawn = line_plot(
        &p,
        "Layer heights",
        "layer",
        "mm",
        &[
            ("estimated layer height (tracker)", xs(&|r| r.estimated_mm)),
            ("width from the scan", xs(&|r| r.width_mm)),
        ],
    )?;
    add(&mut md, "layers.png", "layer heights and widths", drawn);
    let p = dir.join("tracker.png");
    let drawn = line_plot(
        &p,
        "Tracker decisions",
        "layer",
        "",
        &[
            ("next increment (slices)", xs(&|r| r.increment)),
            ("stick-out (mm)", xs(&|r| r.stickout_mm)),
        ],
    )?;
    add(&mut md, "tracker.png", "tracker decisions", drawn);
    if has(&session, "weld_state") {
        let _ = writeln!(md, "\n## Weld source\n");
        let drawn = query_plot(
            &session,
            "SELECT (t_ns - (SELECT MIN(t_ns) FROM weld_state)) / 1000000000 AS x, \
             AVG(current_a) AS i, AVG(voltage_v) AS v FROM weld_state GROUP BY 1 ORDER BY 1",
            &dir.join("weld.png"),
            ("Current (A) and voltage (V), 1 s means", "s", ""),
            &[("current A", "i"), ("voltage V", "v")],
        )?;
        add(&mut md, "weld.png", "current and voltage", drawn);
        let _ = writeln!(
            md,
            "\nMean while welding: {} A, {} V.",
            opt(f.mean_current_a, 1),
            opt(f.mean_voltage_v, 2)
        );
    }
    if has(&session, "metrology_point") {
        let drawn = query_plot(
            &session,
            &format!(
                "SELECT ROUND({}) AS x, AVG(width_mm) AS w, AVG(error_mm) AS e \
                 FROM metrology_point WHERE width_mm > 0 GROUP BY 1 ORDER BY 1",
                height_column(&session)
            ),
            &dir.join("width.png"),
            ("Bead width and error along the build height", "height above the plate mm", "mm"),
            &[("width", "w"), ("error", "e")],
        )?;
        add(&mut md, "width.png", "width along z", drawn);
    }
    let _ = writeln!(
        md,
        "\n---\nWritten by waam {} from {}.",
        env!("CARGO_PKG_VERSION"),
        session.origin
    );
    let markdown = dir.join("report.md");
    write_atomic(&markdown, md.as_bytes())?;
    Ok(ReportFiles { markdown, plots })
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let part = path.with_extension("md.part");
    std::fs::write(&part, bytes).map_err(|e| Error::Invalid(format!("{}: {e}", part.display())))?;
    std::fs::rename(&part, path).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

/// `waam report --compare`: one row per run.
pub fn compare(runs: &[PathBuf]) -> Result<(String, Vec<RunFigures>)> {
    let mut all = Vec::new();
    for r in runs {
        let session = SqlSession::open(r)?;
        let n = session.catalog().map_or(0, |c| c.runs.len());
        if n == 1 {
            all.push(figures(&session)?);
        } else {
            // A folder of runs: each on its own.
            let catalog = session
                .catalog()
                .ok_or_else(|| Error::Invalid(format!("{}: not runs", r.display())))?;
            for run in &catalog.runs {
                all.push(figures(&SqlSession::open(&run.manifest.path)?)?);
            }
        }
    }
    let mut md = String::new();
    let _ = writeln!(
        md,
        "| run | part | wire | status | layers | duration s | e_avg mm | e_max mm | sigma(w)/mu(w) % | mu(w) mm | current A | voltage V |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for f in &all {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            f.run_id,
            f.part,
            f.material,
            f.status,
            f.layers,
            num(f.duration_s, 1),
            opt(f.e_avg_mm, 2),
            opt(f.e_max_mm, 2),
            opt(f.width_cv_percent, 2),
            opt(f.width_mean_mm, 2),
            opt(f.mean_current_a, 1),
            opt(f.mean_voltage_v, 2)
        );
    }
    Ok((md, all))
}
