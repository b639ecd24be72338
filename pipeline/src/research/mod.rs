//! The research testbed's own recording formats (`data/research/README.md` of the shared
//! folder; copies of the files the tests use are in `pipeline/tests/data/research/`):
//!
//! - [`read`]: a reader per format, errors naming the file, line and field;
//! - [`align`]: clock alignment of streams that start at their own zero;
//! - [`import`]: a recording folder into a normal run;
//! - [`export`]: a run back into the lab's CSV and WAV layout;
//! - [`testbed`]: the cell from the testbed's own configuration files.

pub mod align;
pub mod export;
pub mod import;
pub mod read;
pub mod testbed;
