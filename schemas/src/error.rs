//! The crate's error type: every variant carries what a user needs to find the problem
//! (file, field or offset, what was expected, what was found).

use std::path::PathBuf;

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in schemas: configuration, rows, and the log codec.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A configuration file (or embedded default) is malformed or fails validation.
    #[error("{source_name}: {}{message}", if field.is_empty() { String::new() } else { format!("{field}: ") })]
    Config { source_name: String, field: String, message: String },

    /// An I/O operation on a named file failed.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },

    /// The file is not an MCAP file at all.
    #[error("{}: not an MCAP file (expected magic 89 4D 43 41 50 30 0D 0A, found {found})", path.display())]
    NotMcap { path: PathBuf, found: String },

    /// A record or field of an MCAP file is malformed.
    #[error("{}: at byte {offset}: {what}", path.display())]
    Corrupt { path: PathBuf, offset: u64, what: String },

    /// The file ends before its summary (a crash or a copy cut short).
    #[error("{}: truncated at byte {len}: {what}; `waam log recover` rebuilds it", path.display())]
    Truncated { path: PathBuf, len: u64, what: String },

    /// A channel names a schema this build does not know.
    #[error("{}: channel {topic}: schema {found} is not known to this build (known: {known})", path.display())]
    UnknownSchema { path: PathBuf, topic: String, found: String, known: String },

    /// A topic was asked for that the log does not hold.
    #[error("{}: no topic {topic} (topics: {known})", path.display())]
    NoSuchTopic { path: PathBuf, topic: String, known: String },

    /// Rows could not be converted to or from Arrow.
    #[error("{schema}: {message}")]
    Rows { schema: String, message: String },

    /// An Arrow operation failed.
    #[error("arrow: {0}")]
    Arrow(#[from] arrow_schema::ArrowError),

    /// The writer thread is gone (it failed earlier; the reason was returned then).
    #[error("log writer for {} has stopped: {reason}", path.display())]
    WriterStopped { path: PathBuf, reason: String },

    /// Bad argument to an API (a topic registered twice, an invalid run id, ...).
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// An [`Error::Rows`] for the schema `schema`.
    pub fn rows(schema: impl Into<String>, message: impl std::fmt::Display) -> Self {
        Error::Rows { schema: schema.into(), message: message.to_string() }
    }
}
