//! waam-analysis: questions over recorded runs, the only crate that knows DataFusion and
//! Rerun.
//!
//! - [`catalog`]: the runs under a folder, their logs and manifests.
//! - [`table`]: a DataFusion table per topic across runs, with run, time and projection
//!   pushdown through the MCAP chunk index.
//! - [`sql`]: the read-only SQL session over runs or over their Parquet export.
//! - [`export`]: Hive-partitioned Parquet per topic.
//! - [`media`]: the microphone as WAV, IR frames as PNG.
//! - [`flight`]: the same session over Arrow Flight SQL (`waam serve --flight-sql`).
//! - [`report`]: a run's report (Markdown, PNG plots) and a comparison of runs.
//! - [`view`]: a run or a plan as a Rerun recording (`.rrd` or a live viewer).

pub mod bench;
pub mod catalog;
pub mod error;
pub mod export;
pub mod flight;
pub mod media;
pub mod remote;
pub mod report;
pub mod sql;
pub mod table;
pub mod view;

pub use error::{Error, Result};
