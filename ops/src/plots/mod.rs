//! Pictures the commands write: the learning curve of `pickfleet train` ([`curve`]), the labelled
//! picture of one decision ([`frame`], on the [`colormap`]) that replays, galleries and the
//! action heatmap ([`heatmap`]) are made of. Text is drawn with `plotters` and the embedded font
//! of [`fonts`].

pub mod colormap;
pub mod curve;
pub mod fonts;
pub mod frame;
pub mod heatmap;

use std::path::PathBuf;

/// A picture or table that could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {0}: {1}")]
pub struct WriteError(pub PathBuf, pub String);
