//! The event log: MCAP files whose messages are Arrow IPC record batches (DESIGN.md §2).
//!
//! - [`LogWriter`]: a writer thread behind a bounded channel; producers encode their rows
//!   and never block (a full channel counts a drop and the writer records a gap event).
//!   Chunks close every `chunk_flush_ms` (default 50 ms) or `chunk_max_bytes` (4 MiB);
//!   the file is `*.mcap.part` until a clean close renames it.
//! - [`LogReader`]: summary, topics, and time-ordered streams of messages or batches that
//!   read one chunk at a time, seeking through the chunk index.
//! - [`recover()`]: rebuilds a file cut off at any byte from its complete chunks.
//! - [`check()`]: verifies every record, CRC, index and Arrow payload of a file.
//!
//! MCAP is written by our own sans-IO record encoder (`records`, `sink`) rather than the
//! `mcap` crate's writer because waam needs chunks grouped by compression class (noisy IR
//! counts go uncompressed while joint states go through zstd), chunk boundaries on a timer
//! for crash safety, and pre-encoded payloads; the `mcap` crate is what the tests read our
//! files back with.

pub mod check;
pub mod filter;
pub mod inspect;
pub mod ipc;
pub mod layers;
pub mod reader;
pub mod records;
pub mod recover;
pub mod sink;
pub mod tail;
pub mod writer;

pub use check::{CheckReport, check};
pub use filter::{
    FilterOptions, FilterReport, MergeReport, SplitBy, SplitReport, filter, merge, split,
};
pub use reader::{LogReader, MessageRef, Messages, MessagesOf, Source, TimeRange, TopicInfo};
pub use recover::{RecoverReport, recover};
pub use writer::{CloseReport, LogWriter, Publish, Publisher, RawPublisher, WriterOptions};

/// The MCAP `profile` of waam logs.
pub const PROFILE: &str = "waam";
/// Schema and message encoding of Arrow payloads (draft MCAP registry proposal, PR #1748).
pub const ARROW_ENCODING: &str = "arrow";
/// Channel metadata key marking the encoding as provisional.
pub const ARROW_ENCODING_KEY: &str = "arrow_encoding";
/// Its value.
pub const ARROW_ENCODING_DRAFT: &str = "draft-1748";
/// Name of the metadata record with per-topic row counts and time spans.
pub const TOPIC_STATS_METADATA: &str = "waam.topic_stats";
