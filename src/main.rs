//! The `waam` command line: parses, wires the crates, prints. Logic lives in the crates.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use waam_schemas::config::MaterialTable;
use waam_schemas::log::LogReader;
use waam_schemas::log::inspect::{self, CatFormat, CatOptions};

/// `println!` that does not panic when stdout is a closed pipe (`waam ... | head`): the rest of
/// the output is dropped and the command finishes its work, so a log it writes is still
/// closed whole. Defined before the modules, it stands in for std's in all of them.
macro_rules! println {
    () => {
        println!("")
    };
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout().lock(), $($arg)*);
    }};
}

/// A status line on stderr (`wrote ...`), left out with `-q`.
macro_rules! status {
    ($($arg:tt)*) => {{
        if !$crate::quiet() {
            eprintln!($($arg)*);
        }
    }};
}

mod jobcheck;
mod ph;
mod query;
mod research;
mod stages;

#[derive(Parser, Debug)]
#[command(
    name = "waam",
    version,
    about = "Data logging and analytics for multi-robot WAAM cells",
    after_help = "Exit codes: 0 done; 1 a finding (`log check` found a problem, `replay` a \
                  difference, `program check` a job it cannot run, an evaluation that could not \
                  score the scan, a print the interlock stopped); 2 an error (a file that cannot \
                  be read, bad arguments or settings); 130 stopped by Ctrl-C.\n\
                  Shell completions: waam completions bash|zsh|fish|elvish|powershell"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log what happens on stderr: -v the run's events as they are recorded (faults as
    /// warnings), -vv the drivers' steps too, -vvv everything. `RUST_LOG` overrides it.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    /// Say nothing on stderr but errors and warnings: no progress bars, no status lines.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
}

/// A value of one of `values`, parsed by `T`'s own `FromStr`: clap lists the values in
/// `--help`, completes them, and names them when a value is not one of them.
fn one_of<T>(values: &'static [&'static str]) -> impl clap::builder::TypedValueParser<Value = T>
where
    T: std::str::FromStr + Clone + Send + Sync + 'static,
    T::Err: std::fmt::Display,
{
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(values)
        .try_map(|s: String| s.parse::<T>().map_err(|e| e.to_string()))
}

/// `-q` (-1), nothing (0) or the count of `-v`: set once, in `main`.
static VERBOSITY: std::sync::OnceLock<i8> = std::sync::OnceLock::new();

fn verbosity() -> i8 {
    VERBOSITY.get().copied().unwrap_or(0)
}

fn quiet() -> bool {
    verbosity() < 0
}

/// A progress bar of `len` steps (a spinner without), on stderr; hidden with `-q` and with
/// `-v` (the log lines are the progress then) and, by indicatif, when stderr is not a
/// terminal.
fn progress_bar(len: Option<u64>) -> indicatif::ProgressBar {
    match len {
        _ if verbosity() != 0 => indicatif::ProgressBar::hidden(),
        Some(n) => indicatif::ProgressBar::new(n),
        None => indicatif::ProgressBar::new_spinner(),
    }
}

/// A spinner with the elapsed time for a long step whose length is not known ahead (stderr,
/// drawn only on a terminal, hidden under -v/-q); `finish_and_clear` it when done.
fn busy(what: impl Into<std::borrow::Cow<'static, str>>) -> indicatif::ProgressBar {
    let bar = progress_bar(None);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} {msg} {elapsed}")
            .expect("valid progress template"),
    );
    bar.set_message(what);
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    bar
}

/// The log lines of `-v`: the waam crates' events at the level asked for, the dependencies'
/// left out (RUST_LOG, when set, is the whole filter instead).
fn init_logging(verbosity: i8) {
    use tracing_subscriber::EnvFilter;
    let env = std::env::var("RUST_LOG").ok().filter(|e| !e.is_empty());
    let level = match (verbosity, &env) {
        (..=-1, _) | (0, None) => return,
        (0, Some(_)) | (1, _) => "info",
        (2, _) => "debug",
        _ => "trace",
    };
    let ours =
        ["waam", "waam_schemas", "waam_codecs", "waam_pipeline", "waam_ingest", "waam_analysis"];
    let directives = ours.iter().map(|c| format!("{c}={level}")).collect::<Vec<_>>().join(",");
    let filter = EnvFilter::new(env.unwrap_or(format!("off,{directives}")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .without_time()
        .try_init();
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Print the blade on the virtual cell (3 layers by default), check the log, summarise it
    /// per layer, score the scan against the CAD and write the run's report; `--synthetic`
    /// records the synthetic reference-cell workload instead.
    #[command(
        after_help = "Examples:\n  waam demo\n  waam demo --part cup --layers 2 --no-ir\n  waam demo --synthetic --json"
    )]
    Demo(DemoArgs),
    /// Inspect, verify and repair event logs.
    #[command(subcommand)]
    Log(LogCommand),
    /// Query past runs with SQL (read-only): a table per topic, plus `runs`.
    Sql(query::SqlArgs),
    /// Serve the same read-only SQL catalogue to other programs: Arrow Flight SQL for
    /// pandas and polars (ADBC), DBeaver and BI tools (the Flight SQL JDBC driver).
    Serve(query::ServeArgs),
    /// Export runs as Hive-partitioned Parquet, one folder per table, or one run in the
    /// research tools' own formats (`waam export research <run> <folder>`).
    Export(query::ExportArgs),
    /// Import recordings made by other tools.
    #[command(subcommand)]
    Import(research::ImportCommand),
    /// Write a run's report (Markdown and PNG plots), or tabulate several runs (--compare).
    Report(query::ReportArgs),
    /// Show a run in Rerun (the cell from the recorded joints, planned and executed paths, IR
    /// frames with the tracker's overlays, signals, events, the scan coloured by error), or
    /// preview a plan file's motion: an .rrd file (default `<run>/artifacts/<run_id>.rrd`) or a
    /// running viewer (--connect).
    View(query::ViewArgs),
    /// Slice a mesh or a test part into dense non-planar layers (`/plan/slices`).
    #[command(
        after_help = "Examples:\n  waam slice blade --out slices.mcap\n  waam slice part.stl --units in --h 0.2 --spiral --out part-slices.mcap"
    )]
    Slice(SliceArgs),
    /// Print a part on the virtual cell: slice, plan, program, execute layer by layer, record
    /// every sample, scan; writes runs/<run_id>/session.mcap.
    Print(stages::PrintArgs),
    /// Register a scan to the part's CAD and score it (e_avg, e_max, width, sigma/mu):
    /// /metrology/* into evaluate.mcap beside the run.
    Evaluate(stages::EvaluateArgs),
    /// The IR tracker's tools.
    #[command(subcommand)]
    Track(TrackCommand),
    /// Re-run a stage (track, evaluate) on a run's recorded inputs and diff its outputs
    /// against the recorded ones; exit 1 when they differ.
    Replay(stages::ReplayArgs),
    /// Run the virtual cell alone for an external client: the controller's FTP job store, HSES
    /// host control and joint feedback, the weld source's Modbus TCP, the sensor streams and
    /// the scanner, on the cell.toml ports, on its own clock (`--speed`).
    Sim(stages::SimArgs),
    /// Record a cell that something else drives (the pendant, the lab's scripts): read-only
    /// drivers only (feedback, HSES status, Modbus function 4, sensor streams); Ctrl-C or
    /// --duration ends the recording with its log closed.
    Record(stages::RecordArgs),
    /// Plan coordinated motion from slices: placement, gravity-aligned positioner, welding
    /// and monitoring robots (`/plan/placement`, `/plan/layer_motion`).
    Plan(stages::PlanArgs),
    /// Generate robot programs from a plan, one per layer (INFORM, RAPID or FANUC TP).
    Program(stages::ProgramArgs),
    /// Estimate base-to-base poses (and the torch TCP) from motion capture; write cell.toml.
    Calibrate(stages::CalibrateArgs),
    /// The five test parts (blade, cup, bell, funnel, diamond).
    #[command(subcommand)]
    Part(PartCommand),
    /// Benchmarks; `--json` prints one JSON object.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Print a shell completion script: `waam completions bash > ~/.local/share/bash-completion/completions/waam`,
    /// `waam completions zsh > ~/.zfunc/_waam`, `waam completions fish > ~/.config/fish/completions/waam.fish`.
    ///
    /// Example: waam completions bash
    Completions {
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
}

#[derive(Args, Debug)]
struct SliceArgs {
    /// A mesh file (.stl, .obj, .ply) or a test part name.
    source: String,
    /// Layer separation along the increment direction (mm).
    #[arg(long, default_value_t = 0.1)]
    h: f64,
    /// Point spacing along a layer (mm).
    #[arg(long, default_value_t = 0.5)]
    spacing: f64,
    /// Mesh vertices of the local plane fit.
    #[arg(long, default_value_t = 50)]
    neighbours: usize,
    /// Units of the mesh file: mm or in.
    #[arg(long, default_value = "mm", value_parser = one_of::<waam_pipeline::mesh::Units>(&["mm", "in"]))]
    units: waam_pipeline::mesh::Units,
    /// Join consecutive closed layers into one continuous spiral.
    #[arg(long)]
    spiral: bool,
    /// Planar base layers of concentric circles (analytic parts).
    #[arg(long, default_value_t = 0)]
    base_layers: usize,
    /// Slice test parts of revolution with the projection slicer on their mesh.
    #[arg(long)]
    mesh_slicer: bool,
    /// Threads (default: all cores); the result does not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long, default_value = "slices.mcap")]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand, Debug)]
enum PartCommand {
    /// Write a test part's surface as a mesh (.stl binary, .obj, .ply; --ascii for ASCII STL).
    ///
    /// Example: waam part export cup --out cup.stl
    Export {
        name: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        ascii: bool,
    },
}

#[derive(Subcommand, Debug)]
enum TrackCommand {
    /// Cut the torch template from IR frame N of a run (its edge map and the contact tip),
    /// or make it from a research tool's template image (`--from torch_template.npy`).
    #[command(
        after_help = "Examples:\n  waam track template runs/<run_id> --frame 120 --out torch-template.bin\n  waam track template --from torch_template.npy --span-counts 1500"
    )]
    Template {
        /// A run folder or its session.mcap.
        #[arg(required_unless_present = "from")]
        run: Option<PathBuf>,
        /// The frame's sequence number (`waam log cat <run> --topic /ir/frame`).
        #[arg(long, required_unless_present = "from")]
        frame: Option<u32>,
        /// A template image as a NumPy array (rows x columns, any units): its bottom centre
        /// is the contact tip.
        #[arg(long, conflicts_with_all = ["run", "frame"])]
        from: Option<PathBuf>,
        /// The image's range of values in camera counts (with `--from`).
        #[arg(long, default_value_t = 1500.0)]
        span_counts: f64,
        #[arg(long, default_value = "torch-template.bin")]
        out: PathBuf,
    },
}

#[derive(Args, Debug)]
struct DemoArgs {
    /// Where runs/<run_id>/ is created.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    #[arg(long, default_value = "blade")]
    part: String,
    #[arg(long, default_value = "ER4043")]
    material: String,
    #[arg(long, default_value_t = 3)]
    layers: u32,
    /// The cell's clock as a multiple of real time (default: 5 on the embedded virtual cell).
    #[arg(long)]
    speed: Option<f64>,
    /// Record the synthetic reference-cell workload instead of printing on the virtual cell.
    #[arg(long)]
    synthetic: bool,
    /// Do not render IR frames (the costliest sensor).
    #[arg(long)]
    no_ir: bool,
    /// Drive the cell this file points at (default: a virtual cell in this process).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

/// The schemas `waam log convert` writes.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum ConvertTo {
    /// Foxglove's own (protobuf messages of the `foxglove` crate, JSON signals).
    Foxglove,
}

#[derive(Subcommand, Debug)]
enum LogCommand {
    /// Topics with message and row counts, rates and time spans.
    ///
    /// Example: waam log info runs/<run_id>/session.mcap --json
    Info {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Print rows of a topic as a table or JSON lines.
    #[command(
        after_help = "Examples:\n  waam log cat run.mcap --topic /weld/state --from 10s --to 12s\n  waam log cat run.mcap --topic /run/event --json"
    )]
    Cat {
        file: PathBuf,
        /// Topic to print (may be omitted when the log has only one).
        #[arg(long)]
        topic: Option<String>,
        /// At most this many rows.
        #[arg(long)]
        limit: Option<usize>,
        /// Start: `1.5s`/`200ms` after the first message, or absolute ns since the epoch.
        #[arg(long)]
        from: Option<String>,
        /// End (exclusive), as for --from.
        #[arg(long)]
        to: Option<String>,
        /// JSON lines, every value in full.
        #[arg(long)]
        json: bool,
    },
    /// Verify every record, CRC, index and payload; exit 1 if anything is wrong.
    ///
    /// Example: waam log check runs/<run_id>/session.mcap
    Check {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// List a log's attachments (the run's cell.toml, materials, part mesh, settings), or
    /// write them out with --extract: `waam log attachments run.mcap --extract cfg/ --name cell.toml`.
    #[command(
        after_help = "Examples:\n  waam log attachments run.mcap\n  waam log attachments run.mcap --extract cfg/ --name cell.toml"
    )]
    Attachments {
        file: PathBuf,
        /// Write the attachments into this folder (made if missing), each under its name.
        #[arg(long, value_name = "DIR")]
        extract: Option<PathBuf>,
        /// Only these attachments (repeatable); default all.
        #[arg(long, requires = "extract")]
        name: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Some topics and a window of row time as a log of its own, attachments kept:
    /// `waam log filter run.mcap --topic /weld/state --topic /run/event --from 10s --to 20s --out w.mcap`.
    ///
    /// Example: waam log filter run.mcap --topic /weld/state --from 10s --to 20s --out w.mcap
    Filter {
        file: PathBuf,
        /// A topic kept (repeatable; default every topic).
        #[arg(long)]
        topic: Vec<String>,
        /// Rows from: `1.5s`/`200ms` after the log's first row, or absolute ns since the epoch.
        #[arg(long)]
        from: Option<String>,
        /// Rows to (exclusive), as for --from.
        #[arg(long)]
        to: Option<String>,
        /// The log written (refused if it exists).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// A log cut into windows of row time (--every 60s) or pieces of about a size (--size 500MB),
    /// each a log of its own with every topic and attachment: `waam log split run.mcap --every 60s --out pieces/`.
    #[command(
        after_help = "Examples:\n  waam log split run.mcap --every 60s --out pieces/\n  waam log split run.mcap --size 500MB --out pieces/"
    )]
    Split {
        file: PathBuf,
        /// The length of each piece's window: `60s`, `500ms`.
        #[arg(long, conflicts_with = "size", required_unless_present = "size")]
        every: Option<String>,
        /// About this much a piece: `500MB`, `2GB`, `100kB` (cut at chunk boundaries).
        #[arg(long)]
        size: Option<String>,
        /// The folder written (must not exist): <stem>_0000.mcap, ...
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Logs put together in log-time order (a topic keeps one schema; attachments once each):
    /// `waam log merge a.mcap b.mcap --out ab.mcap`.
    ///
    /// Example: waam log merge a.mcap b.mcap --out ab.mcap
    Merge {
        #[arg(required = true, num_args = 1..)]
        files: Vec<PathBuf>,
        /// The log written (refused if it exists).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// The run in another tool's schemas: `waam log convert runs/<id> --to foxglove --out run.foxglove.mcap`
    /// writes the cell's frames from the recorded joints, the paths, IR images, point clouds,
    /// events and the weld and tracker signals in Foxglove's own schemas.
    ///
    /// Example: waam log convert runs/<run_id> --to foxglove --out run.foxglove.mcap
    Convert {
        /// The run's folder or its session.mcap.
        run: PathBuf,
        /// The target's schemas.
        #[arg(long, value_enum, default_value_t = ConvertTo::Foxglove)]
        to: ConvertTo,
        /// The file written (through <out>.part).
        #[arg(long)]
        out: PathBuf,
        /// Robot poses a second on /tf and /cell (the feedback comes at 250 Hz).
        #[arg(long, default_value_t = 50.0)]
        joint_hz: f64,
        /// IR frames as raw 16-bit counts (mono16), or 8-bit RGB through a colour map over the
        /// run's range of counts.
        #[arg(long, value_enum, default_value_t = query::ColormapArg::Raw)]
        colormap: query::ColormapArg,
        #[arg(long)]
        json: bool,
    },
    /// Rebuild a cut-off or damaged log from its complete chunks (the input is kept).
    ///
    /// Example: waam log recover runs/<run_id>/session.mcap.part
    Recover {
        file: PathBuf,
        /// Output (default: x.mcap.part -> x.mcap, x.mcap -> x.recovered.mcap).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// Write the reference-cell workload as fast as possible; compare with a plain file.
    ///
    /// Example: waam bench log --seconds 10 --json
    Log {
        /// Seconds of cell data to write.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Repetitions per phase (the fastest counts).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Keep the log written with the default settings.
        #[arg(long)]
        keep: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Import a folder of the research tools' recordings into a scratch folder of runs;
    /// rows/s, against reading the same files' bytes and counting their lines.
    ///
    /// Example: waam bench import pipeline/tests/data/research/recordings --json
    Import {
        folder: PathBuf,
        #[arg(long, default_value_t = 5)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// Slice the dense blade and the cup; layers/s and points/s, against one thread.
    ///
    /// Example: waam bench slice --reps 3 --json
    Slice {
        #[arg(long, default_value_t = 3)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// Print layers of a part on the virtual cell with every sensor: the multiple of real time,
    /// the recorder's CPU share, resident memory through the print.
    #[command(
        after_help = "Examples:\n  waam bench print --part cup --layers 3 --speed 20\n  waam bench print --hours 1 --sim-process --json"
    )]
    Print {
        /// A test part or a mesh file (a tall one for an hour of printing).
        #[arg(long, default_value = "cup")]
        part: String,
        #[arg(long, default_value_t = 3)]
        layers: usize,
        /// Print a cup stretched in height to about this many hours of cell time (every
        /// layer of it; replaces --part and --layers): 1 hour is 215 layers, 3,710 s.
        #[arg(long, conflicts_with_all = ["part", "layers"])]
        hours: Option<f64>,
        /// The cell's clock as a multiple of real time: the print keeps up or the cell
        /// reports how far it fell behind.
        #[arg(long, default_value_t = 20.0)]
        speed: f64,
        /// Run the virtual cell as `waam sim` in a child process (on free loopback ports), so
        /// that the resident memory measured is the recorder's own process alone.
        #[arg(long)]
        sim_process: bool,
        #[arg(long)]
        json: bool,
    },
    /// Replays of the tracker on virtual prints of two lengths, each replay in a child
    /// process: its peak resident memory (flat in the run's length when it streams), its
    /// speed, and whether live and replay agree bit for bit.
    ///
    /// Example: waam bench replay --part cup --layers 4 --layers 16 --json
    Replay {
        #[arg(long, default_value = "cup")]
        part: String,
        /// The prints' lengths in layers (give it twice or more).
        #[arg(long, default_values_t = [4, 16])]
        layers: Vec<usize>,
        #[arg(long, default_value_t = 40.0)]
        speed: f64,
        #[arg(long)]
        json: bool,
    },
    /// `waam evaluate` of a whole printed part (its virtual scan; IR off, the scan is all it
    /// reads), against reading that scan from the log, in the same process.
    ///
    /// Example: waam bench evaluate --part cup --json
    Evaluate {
        #[arg(long, default_value = "cup")]
        part: String,
        /// Layers printed (default: all).
        #[arg(long)]
        layers: Option<usize>,
        #[arg(long, default_value_t = 40.0)]
        speed: f64,
        #[arg(long, default_value_t = 1)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// Tracker frames per second on recorded 320x240 IR frames (one core), against a pass
    /// that only reads every pixel; ICP and scoring of a 100k-point scan against its CAD.
    ///
    /// Example: waam bench track --json
    Track {
        #[arg(long, default_value_t = 3)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// SQL over synthetic runs: a per-run aggregate from MCAP and from its Parquet export
    /// (against the bare log reader), and a 10-second window of one run.
    ///
    /// Example: waam bench sql --runs 50 --minutes 10 --json
    Sql {
        #[arg(long, default_value_t = 50)]
        runs: usize,
        #[arg(long, default_value_t = 10.0)]
        minutes: f64,
        #[arg(long, default_value_t = 3)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
    /// The closed loop against the open loop (the planner's own schedule) on virtual prints:
    /// every part x wire x seed, each printed in every mode; the layer-height RMS error of
    /// each against the truth log, and the median change.
    ///
    /// Example: waam bench closed-loop --parts cup,bell --materials ER4043 --seeds 3 --flame-speed
    ClosedLoop {
        #[arg(long, value_delimiter = ',', default_values_t = ["cup".to_string(), "bell".into(), "blade".into()])]
        parts: Vec<String>,
        #[arg(long, value_delimiter = ',', default_values_t = ["ER4043".to_string(), "ER70S-6".into()])]
        materials: Vec<String>,
        /// Seeds 1..=N of the virtual cell's random processes.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        #[arg(long, default_value_t = 10)]
        layers: usize,
        #[arg(long, default_value_t = 10.0)]
        speed: f64,
        /// Also print each case closed loop with the flame-speed adaptation.
        #[arg(long)]
        flame_speed: bool,
        /// Keep the runs in this folder (else a temporary one, removed).
        #[arg(long)]
        keep: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// IK solves per second against FK; plan and emit the dense blade and the cup.
    ///
    /// Example: waam bench plan --json
    Plan {
        #[arg(long, default_value_t = 3)]
        reps: usize,
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    waam_schemas::log::ipc::quiet_guarded_panics();
    let cli = Cli::parse();
    let verbosity = if cli.quiet { -1 } else { cli.verbose.min(3) as i8 };
    let _ = VERBOSITY.set(verbosity);
    init_logging(verbosity);
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            // The crates' messages already carry their causes; print a cause only when it
            // adds something.
            let mut text = String::new();
            for cause in e.chain() {
                let c = cause.to_string();
                if !text.contains(&c) {
                    if !text.is_empty() {
                        text.push_str(": ");
                    }
                    text.push_str(&c);
                }
            }
            eprintln!("waam: error: {text}");
            // 0 ok, 1 a finding (a log check problem, a replay difference), 2 an error.
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Demo(args) => demo(args),
        Command::Log(cmd) => log(cmd),
        Command::Sql(args) => query::sql_cmd(args),
        Command::Serve(args) => query::serve_cmd(args),
        Command::Completions { shell } => {
            let mut out = Vec::new();
            clap_complete::generate(
                shell,
                &mut <Cli as clap::CommandFactory>::command(),
                "waam",
                &mut out,
            );
            // A closed pipe is the reader's choice.
            let _ = std::io::Write::write_all(&mut std::io::stdout().lock(), &out);
            Ok(ExitCode::SUCCESS)
        }
        Command::Export(args) => query::export_cmd(args),
        Command::Import(cmd) => research::import_cmd(cmd),
        Command::Report(args) => query::report_cmd(args),
        Command::View(args) => query::view_cmd(args),
        Command::Bench(BenchCommand::Sql { runs, minutes, reps, json }) => {
            query::bench_sql_cmd(runs, minutes, reps, json)
        }
        Command::Slice(args) => slice(args),
        Command::Plan(args) => stages::plan_cmd(args),
        Command::Print(args) => stages::print_cmd(args),
        Command::Sim(args) => stages::sim_cmd(args),
        Command::Record(args) => stages::record_cmd(args),
        Command::Evaluate(args) => stages::evaluate_cmd(args),
        Command::Replay(args) => stages::replay_cmd(args),
        Command::Track(TrackCommand::Template { run, frame, from, span_counts, out }) => {
            match (from, run, frame) {
                (Some(npy), _, _) => stages::track_template_npy_cmd(&npy, span_counts, &out),
                (None, Some(run), Some(frame)) => stages::track_template_cmd(&run, frame, &out),
                _ => Err(anyhow::anyhow!("track template: give a run and --frame, or --from")),
            }
        }
        Command::Program(args) => stages::program_cmd(args),
        Command::Calibrate(args) => stages::calibrate_cmd(args),
        Command::Bench(BenchCommand::Plan { reps, json }) => stages::bench_plan_cmd(reps, json),
        Command::Bench(BenchCommand::ClosedLoop {
            parts,
            materials,
            seeds,
            layers,
            speed,
            flame_speed,
            keep,
            json,
        }) => stages::bench_closed_loop_cmd(
            &parts,
            &materials,
            seeds,
            layers,
            speed,
            flame_speed,
            keep.as_deref(),
            json,
        ),
        Command::Bench(BenchCommand::Track { reps, json }) => stages::bench_track_cmd(reps, json),
        Command::Bench(BenchCommand::Print { part, layers, hours, speed, sim_process, json }) => {
            stages::bench_print_cmd(&part, layers, hours, speed, sim_process, json)
        }
        Command::Bench(BenchCommand::Replay { part, layers, speed, json }) => {
            stages::bench_replay_cmd(&part, &layers, speed, json)
        }
        Command::Bench(BenchCommand::Evaluate { part, layers, speed, reps, json }) => {
            stages::bench_evaluate_cmd(&part, layers, speed, reps, json)
        }
        Command::Part(PartCommand::Export { name, out, ascii }) => {
            let part = waam_pipeline::parts::Part::from_name(&name).with_context(|| {
                format!("unknown part {name:?} (expected blade, cup, bell, funnel or diamond)")
            })?;
            let format = match waam_pipeline::mesh::Format::from_path(&out)? {
                waam_pipeline::mesh::Format::StlBinary if ascii => {
                    waam_pipeline::mesh::Format::StlAscii
                }
                f => f,
            };
            let mesh = part.mesh();
            mesh.write(&out, format)?;
            println!(
                "{}: {} vertices, {} triangles -> {}",
                part.name(),
                mesh.vertices.len(),
                mesh.triangles.len(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench(BenchCommand::Slice { reps, json }) => {
            stages::show(&waam_pipeline::bench::bench_slice(reps, &stages::monotonic_s)?, json)
        }
        Command::Bench(BenchCommand::Import { folder, reps, json }) => {
            research::bench_import_cmd(&folder, reps, json)
        }
        Command::Bench(BenchCommand::Log { seconds, reps, keep, json }) => {
            if !(seconds > 0.0 && seconds.is_finite()) {
                bail!("--seconds: expected a positive number of seconds, found {seconds}");
            }
            let report = waam_schemas::bench::bench_log(
                &waam_schemas::bench::BenchOptions { seconds, reps, keep, dir: None },
                &stages::monotonic_s,
            )?;
            stages::show(&report, json)
        }
    }
}

fn slice(args: SliceArgs) -> Result<ExitCode> {
    use waam_pipeline::slice::{
        SliceConfig, SliceSummary, slice_source, spiral_warp, write_slices,
    };
    let units = args.units;
    let cfg = SliceConfig {
        h_mm: args.h,
        spacing_mm: args.spacing,
        neighbours: args.neighbours,
        spiral: args.spiral,
        base_layers: args.base_layers,
        ..Default::default()
    };
    cfg.validate().map_err(|e| anyhow::anyhow!("--{}", e.to_string().replace("_mm", "")))?;
    let pool = rayon_pool(args.threads)?;
    let bar = progress_bar(None);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} slicing {msg} {elapsed}")
            .expect("valid progress template"),
    );
    let mut count = 0usize;
    let (slices, mesh) = pool.install(|| {
        slice_source(&args.source, units, &cfg, args.mesh_slicer, &mut |layer| {
            count += 1;
            if count.is_multiple_of(10) {
                bar.set_message(format!("layer {count}, height {:.1} mm", layer.height_mm));
                bar.tick();
            }
        })
    })?;
    bar.finish_and_clear();
    let slices = if cfg.spiral { spiral_warp(&slices) } else { slices };
    let summary: SliceSummary = write_slices(&args.out, &slices, Some(&mesh))?;
    stages::show(&summary, args.json)?;
    if !args.json {
        println!("wrote {}", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn rayon_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        if n == 0 {
            bail!("--threads: expected at least 1");
        }
        b = b.num_threads(n);
    }
    Ok(b.build()?)
}

fn demo(args: DemoArgs) -> Result<ExitCode> {
    let cell = stages::load_cell(args.cell.as_deref())?;
    let materials = MaterialTable::reference();
    if !args.synthetic {
        return stages::print_and_report(
            &waam_ingest::print::PrintOptions {
                part: args.part.clone(),
                material: args.material.clone(),
                runs_dir: args.runs.clone(),
                max_layers: Some(args.layers as usize),
                ir: !args.no_ir,
                speed: args.speed,
                target: if args.cell.is_some() {
                    waam_ingest::print::CellTarget::External
                } else {
                    waam_ingest::print::CellTarget::Embedded(waam_ingest::print::Ports::Ephemeral)
                },
                stop: Some(stages::stop_on_ctrl_c()?),
                ..Default::default()
            },
            &cell,
            &materials,
            args.json,
            true,
        );
    }
    let opts = waam_ingest::synthetic::SessionOptions {
        runs_dir: args.runs.clone(),
        part: args.part.clone(),
        material: args.material.clone(),
        layers: args.layers,
        speed: args.speed,
        ..Default::default()
    };
    let bar = progress_bar(Some(1000));
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} recording [{bar:40}] {percent}% {elapsed}",
        )
        .expect("valid progress template")
        .progress_chars("=> "),
    );
    let report = waam_ingest::synthetic::record_session(&opts, &cell, &materials, |f| {
        bar.set_position((f * 1000.0) as u64)
    })?;
    bar.finish_and_clear();
    let summary =
        waam_schemas::log::layers::RunSummary::of(&report.run_id.to_string(), &report.log, &[])?;
    stages::show(&summary, args.json)?;
    Ok(if summary.check_ok { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn log(cmd: LogCommand) -> Result<ExitCode> {
    match cmd {
        LogCommand::Info { file, json } => {
            stages::show(&inspect::info(&LogReader::open(&file)?)?, json)
        }
        LogCommand::Cat { file, topic, limit, from, to, json } => {
            let reader = LogReader::open(&file)?;
            let topic = match topic {
                Some(t) => t,
                None => {
                    let topics: Vec<&str> =
                        reader.channels.values().map(|c| c.topic.as_str()).collect();
                    match topics.as_slice() {
                        [one] => one.to_string(),
                        _ => bail!(
                            "{}: choose a topic with --topic (topics: {})",
                            file.display(),
                            topics.join(", ")
                        ),
                    }
                }
            };
            let range = inspect::row_window(&reader, from.as_deref(), to.as_deref())?;
            let opts = CatOptions {
                topic,
                limit,
                range,
                format: if json { CatFormat::JsonLines } else { CatFormat::Table },
                max_list: 8,
            };
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            match inspect::cat(&reader, &opts, &mut out) {
                Ok(_) => {}
                // A closed pipe (`| head`) is not an error.
                Err(waam_schemas::Error::Io { source, .. })
                    if source.kind() == std::io::ErrorKind::BrokenPipe => {}
                Err(e) => return Err(e.into()),
            }
            let _ = out.flush();
            Ok(ExitCode::SUCCESS)
        }
        LogCommand::Check { file, json } => {
            let report = waam_schemas::log::check(&file)?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                println!("{report}");
            }
            Ok(if report.ok { ExitCode::SUCCESS } else { ExitCode::FAILURE })
        }
        LogCommand::Attachments { file, extract, name, json } => {
            let reader = LogReader::open(&file)?;
            match extract {
                Some(dir) => {
                    let done =
                        waam_schemas::log::inspect::extract_attachments(&reader, &dir, &name)?;
                    for e in &done {
                        if json {
                            println!("{}", serde_json::to_string(e)?);
                        } else {
                            println!(
                                "{} ({}, {} bytes) -> {}",
                                e.name,
                                e.media_type,
                                e.bytes,
                                e.path.display()
                            );
                        }
                    }
                }
                None => {
                    for a in &waam_schemas::log::inspect::attachments(&reader) {
                        if json {
                            println!("{}", serde_json::to_string(a)?);
                        } else {
                            println!("{} ({}, {} bytes)", a.name, a.media_type, a.bytes);
                        }
                    }
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        LogCommand::Filter { file, topic, from, to, out, json } => {
            let rows =
                inspect::row_window(&LogReader::open(&file)?, from.as_deref(), to.as_deref())?;
            let opts = waam_schemas::log::FilterOptions { topics: topic, rows };
            stages::show(&waam_schemas::log::filter(&file, &out, &opts)?, json)
        }
        LogCommand::Split { file, every, size, out, json } => {
            use waam_schemas::log::SplitBy;
            let by = match (every, size) {
                (Some(e), _) => SplitBy::Duration(
                    waam_schemas::Timestamp::parse_ns(&e)
                        .filter(|ns| *ns > 0 && e.trim().ends_with('s'))
                        .with_context(|| format!("--every {e:?}: expected e.g. 60s or 500ms"))?,
                ),
                (None, Some(s)) => {
                    SplitBy::Bytes(inspect::parse_size(&s).with_context(|| {
                        format!("--size {s:?}: expected e.g. 500MB, 2GB or 100kB")
                    })?)
                }
                (None, None) => bail!("give --every or --size"),
            };
            stages::show(&waam_schemas::log::split(&file, &out, by)?, json)
        }
        LogCommand::Merge { files, out, json } => {
            stages::show(&waam_schemas::log::merge(&files, &out)?, json)
        }
        LogCommand::Convert { run, to: _, out, joint_hz, colormap, json } => {
            if !(joint_hz > 0.0 && joint_hz.is_finite()) {
                anyhow::bail!("--joint-hz {joint_hz}: expected a positive rate");
            }
            let opts = waam_analysis::view::foxglove::FoxgloveOptions {
                joint_hz,
                colormap: colormap.into(),
            };
            let bar = busy(format!("converting {} to Foxglove's schemas", run.display()));
            let r = waam_analysis::view::foxglove::convert_to_foxglove(&run, &out, &opts);
            bar.finish_and_clear();
            stages::show(&r?, json)
        }
        LogCommand::Recover { file, out, json } => {
            stages::show(&waam_schemas::log::recover(&file, out.as_deref())?, json)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::{CommandFactory, Parser};

    /// Every command a user runs (leaves, and groups that take arguments of their own) with
    /// its path of names and its long help.
    fn commands(cmd: &clap::Command, path: &[String], out: &mut Vec<(Vec<String>, String)>) {
        for sub in cmd.get_subcommands().filter(|s| s.get_name() != "help") {
            let mut path = path.to_vec();
            path.push(sub.get_name().to_string());
            let own_args = sub
                .get_arguments()
                .any(|a| !a.is_global_set() && !["help", "version"].contains(&a.get_id().as_str()));
            if sub.get_subcommands().next().is_none() || own_args {
                // Unwrapped: an example too long for a terminal's 100 columns is caught below.
                let help = sub.clone().term_width(10_000).render_long_help().to_string();
                out.push((path.clone(), help));
            }
            commands(sub, &path, out);
        }
    }

    /// The shell words of an example line: quoted words kept whole, leading `VAR=value`
    /// assignments dropped, and nothing from a comment (`  #`), a redirection or a pipe on.
    fn words(line: &str) -> Vec<String> {
        let line = line.split("  #").next().unwrap_or(line);
        let (mut out, mut word, mut quote, mut any) = (Vec::new(), String::new(), None, false);
        for c in line.chars() {
            match (quote, c) {
                (Some(q), c) if c == q => quote = None,
                (Some(_), c) => word.push(c),
                (None, '"' | '\'') => (quote, any) = (Some(c), true),
                (None, c) if c.is_whitespace() => {
                    if any || !word.is_empty() {
                        out.push(std::mem::take(&mut word));
                    }
                    any = false;
                }
                (None, c) => word.push(c),
            }
        }
        if any || !word.is_empty() {
            out.push(word);
        }
        let cut = out.iter().position(|w| [">", "|", "<", "&&"].contains(&w.as_str()));
        out.truncate(cut.unwrap_or(out.len()));
        let start = out.iter().position(|w| w == "waam").unwrap_or(out.len());
        out.split_off(start)
    }

    /// Every command's `--help` shows how it is run, and every example there parses, to the
    /// command whose help shows it: an option renamed or removed breaks this test, not a
    /// user's first try.
    #[test]
    fn every_command_has_an_example_that_parses_to_it() {
        let mut cli = Cli::command();
        cli.build();
        let mut all = Vec::new();
        commands(&cli, &[], &mut all);
        assert!(all.len() > 30, "{} commands", all.len());
        let mut missing = Vec::new();
        for (path, help) in &all {
            // Not the usage block (`Usage: waam x [OPTIONS]`, one line per form, to a blank).
            let mut in_usage = false;
            let lines = help.lines().filter(|l| {
                in_usage = l.starts_with("Usage:") || (in_usage && !l.trim().is_empty());
                !in_usage
            });
            let examples: Vec<Vec<String>> = lines
                .filter(|l| {
                    let w = words(l);
                    w.len() > path.len() && w[1..=path.len()] == path[..]
                })
                .map(|l| {
                    let wraps = l.trim_end().chars().count() > 100;
                    assert!(
                        !wraps,
                        "`waam {} --help`: an example wider than 100 columns: {l}",
                        path.join(" ")
                    );
                    words(l)
                })
                .collect();
            if examples.is_empty() {
                missing.push(path.join(" "));
            }
            for w in examples {
                if let Err(e) = Cli::try_parse_from(&w) {
                    panic!(
                        "the example `{}` in `waam {} --help` does not parse: {e}",
                        w.join(" "),
                        path.join(" ")
                    );
                }
            }
        }
        assert!(missing.is_empty(), "no example in the --help of: {}", missing.join(", "));
    }

    /// Every option (and positional) that lists its values: `(command path, --long or None,
    /// values)`.
    fn listed(
        cmd: &clap::Command,
        path: &[String],
        out: &mut Vec<(Vec<String>, Option<String>, Vec<String>)>,
    ) {
        for a in cmd.get_arguments().filter(|a| a.get_action().takes_values()) {
            let values: Vec<String> =
                a.get_possible_values().iter().map(|v| v.get_name().to_string()).collect();
            if !values.is_empty() {
                out.push((path.to_vec(), a.get_long().map(str::to_string), values));
            }
        }
        for sub in cmd.get_subcommands().filter(|s| s.get_name() != "help") {
            let mut path = path.to_vec();
            path.push(sub.get_name().to_string());
            listed(sub, &path, out);
        }
    }

    /// Every value an option lists in `--help` is one its parser takes (the list and the
    /// type's own `FromStr` agree), and a value not listed is refused naming those that are.
    #[test]
    fn every_listed_value_of_every_option_parses_and_others_are_refused() {
        use clap::error::ErrorKind;
        let mut cli = Cli::command();
        cli.build();
        let mut all = Vec::new();
        listed(&cli, &[], &mut all);
        let names: Vec<_> = all.iter().map(|(p, l, _)| format!("{} {l:?}", p.join(" "))).collect();
        assert!(all.len() >= 8, "{names:?}");
        let argv = |path: &[String], long: &Option<String>, v: &str| {
            let mut a = vec!["waam".to_string()];
            a.extend(path.iter().cloned());
            a.extend(long.iter().map(|l| format!("--{l}")));
            a.push(v.to_string());
            a
        };
        for (path, long, values) in &all {
            for v in values {
                if let Err(e) = Cli::try_parse_from(argv(path, long, v))
                    && matches!(e.kind(), ErrorKind::InvalidValue | ErrorKind::ValueValidation)
                {
                    panic!("waam {} {long:?} {v}: {e}", path.join(" "));
                }
            }
            let e = Cli::try_parse_from(argv(path, long, "nope")).expect_err("nope refused");
            assert_eq!(e.kind(), ErrorKind::InvalidValue, "{e}");
            let text = e.to_string();
            assert!(values.iter().all(|v| text.contains(v.as_str())), "{text}");
        }
    }

    #[test]
    fn example_lines_split_as_a_shell_would() {
        let w = words(r#"  WAAM_X=1 waam sql "SELECT 1" --runs 'a b' > out.csv  # a comment"#);
        assert_eq!(w, ["waam", "sql", "SELECT 1", "--runs", "a b"]);
        assert_eq!(words("Example: waam log info run.mcap"), ["waam", "log", "info", "run.mcap"]);
        assert!(words("no command here").is_empty());
    }
}
