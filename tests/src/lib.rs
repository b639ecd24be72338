//! End-to-end tests of waam and the fixtures they share.
//!
//! - `src/bin/synth_writer.rs`: a child process that records the reference-cell workload
//!   live (paced at real time, never blocking) and reports every message it handed to the
//!   log on stdout; the crash test kills it with SIGKILL.
//! - `tests/crash.rs`: kill at 20 moments, recover, compare with what was sent.
//!
//! The `waam` binary's own command-line tests are `cli.rs` beside this crate (a test target
//! of the root package, which is the only place Cargo exposes the binary's path).

use std::io::BufRead;

/// One line of the child's report: a message it handed to the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    pub stream: usize,
    pub index: u64,
    pub log_time_ns: i64,
}

impl Sent {
    pub fn format(&self) -> String {
        format!("{} {} {}", self.stream, self.index, self.log_time_ns)
    }

    pub fn parse(line: &str) -> Option<Sent> {
        let mut it = line.split_whitespace();
        Some(Sent {
            stream: it.next()?.parse().ok()?,
            index: it.next()?.parse().ok()?,
            log_time_ns: it.next()?.parse().ok()?,
        })
    }
}

/// Reads every complete report line from `r` (a cut last line is ignored).
pub fn read_sent(r: impl std::io::Read) -> Vec<Sent> {
    std::io::BufReader::new(r)
        .lines()
        .map_while(Result::ok)
        .filter_map(|l| Sent::parse(&l))
        .collect()
}
