//! waam-analysis: questions over recorded runs. SQL (DataFusion), Rerun views, exports and
//! reports arrive with their issues; today it summarises a run per layer by streaming the
//! log chunk by chunk.

pub mod error;
pub mod layers;

pub use error::{Error, Result};
