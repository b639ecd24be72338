//! Child process for the crash test: `synth_writer <out.mcap> <seed> <t0_ns>` records the
//! reference-cell workload at real time with non-blocking publishes, printing
//! `stream index log_time_ns` for every message the log accepted. Runs until killed (or 60 s).

use std::io::Write;
use std::time::{Duration, Instant};

use waam_schemas::log::{LogWriter, Publish, WriterOptions};
use waam_schemas::workload::{Publishers, Stream, Workload, log_time_of};
use waam_tests::Sent;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() == 4, "usage: synth_writer <out.mcap> <seed> <t0_ns>");
    let seed: u64 = args[2].parse()?;
    let t0: i64 = args[3].parse()?;
    let log = LogWriter::create(&args[1], WriterOptions::default())?;
    let publishers = Publishers::register(&log)?;
    let mut w = Workload::new(seed, t0);
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let start = Instant::now();
    loop {
        let (stream, index, t) = w.next_slot();
        let log_time = log_time_of(stream, t);
        let due = Duration::from_nanos((log_time - t0).max(0) as u64);
        if due > Duration::from_secs(60) {
            break;
        }
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
        let m = w.message(stream, index);
        if publishers.publish(&m, log_time)? == Publish::Sent {
            let i = Stream::ALL.iter().position(|s| *s == stream).expect("a workload stream");
            writeln!(out, "{}", Sent { stream: i, index, log_time_ns: log_time }.format())?;
            out.flush()?;
        }
    }
    drop(publishers);
    log.close()?;
    Ok(())
}
