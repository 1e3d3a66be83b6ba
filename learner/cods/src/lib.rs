//! CODs (dense object descriptors): exact correspondences between views of a
//! static scene, the pixelwise contrastive loss, training of the ResNet34-8s with checkpoints
//! and resume, and evaluation (matching error, accuracy, figures).

pub mod correspond;
pub mod data;
pub mod eval;
pub mod loss;
pub mod train;

pub use eval::{EvalReport, evaluate, load_network, write_figures};
pub use train::{TrainPaths, TrainProgress, TrainSummary, bench, new_network, train};

use pickfleet_dataset::FormatError;
use pickfleet_nets::WeightsError;
use std::path::PathBuf;

/// Why CODs training or evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum CodsError {
    /// A dataset file is missing or damaged (the message names it).
    #[error(transparent)]
    Dataset(#[from] FormatError),
    /// A weights or optimizer file is missing, damaged or does not fit (names file and tensor).
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// A split folder without any scene of at least two complete views.
    #[error("{0} has no scene with two complete views (run `pickfleet dataset` first)")]
    EmptySplit(PathBuf),
    /// Scenes of one split with different image sizes.
    #[error("{0}: image size differs from the split's other scenes")]
    MixedSizes(PathBuf),
    /// No correspondences found in many image pairs.
    #[error("no correspondences found between views of {0} (are the poses and depths consistent?)")]
    NoMatches(PathBuf),
    /// Training into a run folder that already has a checkpoint, without `--resume`.
    #[error(
        "{0} already holds a training run; pass --resume to continue it or choose another --out"
    )]
    RunExists(PathBuf),
    /// A checkpoint's state file does not fit this run.
    #[error("checkpoint {path} does not fit: {reason}")]
    BadCheckpoint { path: PathBuf, reason: String },
    /// Reading or writing a run file failed.
    #[error("{path}")]
    Io { path: PathBuf, source: std::io::Error },
}
