//! Pictures the commands write: the learning curve of `pickfleet train` ([`curve`]) and the
//! action heatmap of one decision ([`heatmap`]). Charts are drawn with `plotters` and the
//! embedded font of [`fonts`].

pub mod curve;
pub mod fonts;
pub mod heatmap;

use std::path::PathBuf;

/// A picture or table that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {0}: {1}")]
pub struct WriteError(pub PathBuf, pub String);
