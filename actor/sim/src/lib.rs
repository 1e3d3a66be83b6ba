//! pickfleet-sim: the cluttered-bin simulator. It never depends on torch, so it builds
//! and tests on its own.
//!
//! The pipeline, one module per stage:
//! [`objects`] (procedural families and the OBJ/URDF importer, split into train / test / novel) →
//! [`scene`] (table, basket, rapier drop and settle) → [`render`] (software rasterizer: RGB, depth,
//! segmentation, surface coordinates; texture randomization) → [`grasp`] (valid mask, point, PCA
//! normal, 60° clip) → [`suction`] (7-ray rule, optional seal model) → [`arm`] (UR5 FK/IK and
//! approach collision checks; [`plan_mask`] clears the cells it cannot plan) → [`env`](mod@env)
//! (episodes; the reward and terminal rules are [`episode`]'s pure `score`) → [`metrics`]
//! (completion, average picked, success rate, losses, end causes). [`heuristics`] are the
//! baseline policies, [`policy`] the seam every picker implements and the one [`evaluate`] loop,
//! [`oracle`] the privileged upper bound, [`pickability`] the drop-alone check of object sets;
//! [`capture`] renders settled scenes from many poses and [`dataset`] stores them for CODs (in
//! `pickfleet-dataset`'s format); [`parallel`] steps many environments on a few threads. The
//! `[sim]` config section lives in `pickfleet-config` and is re-exported as [`config`].
//!
//! The API others build on:
//! - [`Env`]: `new(config, split)`, `reset(seed)`, `reset_with(seed, n)`,
//!   `reset_with_models(seed, models)`, `step(pixel)`, `predict(pixel)` (what `step` would
//!   report, without moving anything), `observation()`, `action_size()`, `skipped_objects()`.
//! - [`Split`], [`Pixel`], [`Obs`], [`Step`], [`StepInfo`], [`Prediction`],
//!   [`metrics::EpisodeStats`], [`metrics::Metrics`], [`metrics::EndCause`].
//! - [`Policy`], [`evaluate`] and [`evaluate_observed`] (the same loop with an [`EvalObserver`]); [`Oracle`], [`OracleConfig`], [`OracleDiagnostics`] and
//!   [`evaluate_oracle`] (metrics and diagnostics of one oracle evaluation).
//! - [`heuristics`]: `random_valid`, `highest_point`, `flattest_patch`.
//! - [`capture`]: `Intrinsics`, `CameraPose`, `Frame`, `StaticScene`.
//!
//! Same seed and config → the same episode, bit for bit (single-threaded rapier, the crate's own
//! seeded [`rng::SimRng`], no hash-map iteration).

pub mod arm;
pub mod capture;
pub use pickfleet_config::sim as config;
pub mod dataset;
pub mod env;
pub mod episode;
pub mod grasp;
pub mod heuristics;
pub mod image;
pub mod mesh;
pub mod metrics;
pub mod objects;
pub mod oracle;
pub mod parallel;
pub mod pickability;
pub mod plan_mask;
pub mod policy;
pub mod render;
pub mod rng;
pub mod scene;
pub mod suction;

pub use config::SimConfig;
pub use env::{Env, Obs, Pixel, Prediction, Step, StepInfo};
pub use oracle::{Oracle, OracleConfig, OracleDiagnostics, evaluate_oracle};
pub use policy::{Decision, EvalObserver, EvalSpec, Policy, evaluate, evaluate_observed};
pub use rng::SimRng;

use std::path::PathBuf;

/// Which object set an environment draws from (train 28, test 47 unseen instances of
/// the train families, novel 13 of held-out families).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training objects.
    Train,
    /// Unseen instances of the training families.
    Test,
    /// Instances of families never used in training.
    Novel,
}

impl Split {
    /// All three, in order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Test, Split::Novel];

    /// `train`, `test` or `novel`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
            Split::Novel => "novel",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Split {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            "novel" => Ok(Split::Novel),
            other => Err(SimError::BadSplit(other.to_string())),
        }
    }
}

/// Everything the simulator refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The configuration is out of range.
    #[error("invalid sim config")]
    Config(#[from] pickfleet_config::InvalidValue),
    /// An action outside the action map.
    #[error("pixel ({x}, {y}) is outside the {width} × {height} action map")]
    PixelOutOfRange { x: usize, y: usize, width: usize, height: usize },
    /// `step` after the episode ended (call `reset`).
    #[error("the episode is over; call reset")]
    EpisodeOver,
    /// Not `train`, `test` or `novel`.
    #[error("unknown split `{0}` (expected train, test or novel)")]
    BadSplit(String),
    /// A mesh that cannot be used (degenerate, non-finite, flat, too large).
    #[error("bad mesh: {0}")]
    BadMesh(String),
    /// A malformed object file.
    #[error("bad object file {0}: {1}")]
    BadFile(PathBuf, String),
    /// A file or folder that cannot be read or written.
    #[error("cannot access {0}: {1}")]
    Io(PathBuf, String),
    /// An empty object set.
    #[error("no objects: {0}")]
    NoObjects(String),
}
