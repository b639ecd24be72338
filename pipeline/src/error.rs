//! Errors of the pipeline stages. Every error names its source (a file, a part, a layer) and
//! what was expected, so the command line can print it as is.

use std::path::PathBuf;

/// A pipeline error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A mesh file could not be read or written.
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    /// A mesh is unusable; `source_name` is the file (or generator) it came from.
    #[error("{source_name}: {problem}")]
    Mesh { source_name: String, problem: MeshProblem },
    /// A data file (a recording, a calibration table) is unreadable at a line and field.
    #[error("{}{}: {field}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Data { path: PathBuf, line: Option<u64>, field: String, message: String },
    /// A configuration value is out of range.
    #[error("{field}: {message}")]
    Config { field: String, message: String },
    /// A stage could not produce a result.
    #[error("{stage}: {message}")]
    Stage { stage: &'static str, message: String },
    /// The event log failed.
    #[error(transparent)]
    Log(#[from] waam_schemas::Error),
}

/// What is wrong with a mesh.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshProblem {
    #[error("unsupported mesh format {0:?} (expected .stl, .obj or .ply)")]
    Format(String),
    #[error("cannot parse: {0}")]
    Parse(String),
    #[error("the mesh has no triangles")]
    Empty,
    #[error("vertex {index} has a non-finite coordinate {value:?}")]
    NonFinite { index: usize, value: [f64; 3] },
    #[error("triangle {index} references vertex {vertex}, but there are only {count} vertices")]
    BadIndex { index: usize, vertex: u32, count: usize },
    #[error("triangle {index} is degenerate (area {area_mm2:.3e} mm²)")]
    Degenerate { index: usize, area_mm2: f64 },
    #[error("triangles {first} and {second} are duplicates (same three vertices)")]
    Duplicate { first: usize, second: usize },
    #[error(
        "edge between vertices {a} and {b} is shared by {count} triangles (non-manifold; at most 2 allowed)"
    )]
    NonManifold { a: u32, b: u32, count: usize },
    #[error("the part is {extent_mm:.3} mm across, implausible for a WAAM part in {units}; {hint}")]
    Units { extent_mm: f64, units: &'static str, hint: &'static str },
}

/// Shorthand.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn mesh(source_name: impl Into<String>, problem: MeshProblem) -> Self {
        Error::Mesh { source_name: source_name.into(), problem }
    }

    pub(crate) fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config { field: field.into(), message: message.into() }
    }
}
