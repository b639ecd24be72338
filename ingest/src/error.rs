//! Errors of ingest.

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong while recording.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The log or configuration failed (the inner error names the file and field).
    #[error(transparent)]
    Schemas(#[from] waam_schemas::Error),
    #[error("{}: {source}", path.display())]
    Io { path: std::path::PathBuf, source: std::io::Error },
    #[error("{0}")]
    Invalid(String),
    /// A (virtual or real) device refused or failed; `device` names it.
    #[error("{device}: {message}")]
    Device { device: String, message: String },
    /// A pipeline stage failed.
    #[error(transparent)]
    Pipeline(#[from] waam_pipeline::Error),
}
