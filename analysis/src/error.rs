//! Errors of analysis.

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong analysing a run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Schemas(#[from] waam_schemas::Error),
    #[error("{0}")]
    Invalid(String),
    /// A query that is refused or fails: the message says why and what exists.
    #[error("{0}")]
    Sql(String),
}

impl From<datafusion::error::DataFusionError> for Error {
    fn from(e: datafusion::error::DataFusionError) -> Self {
        Error::Sql(e.to_string())
    }
}
