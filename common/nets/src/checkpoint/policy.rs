//! A trained policy restored from its checkpoint: the network is rebuilt from the config stored
//! in the checkpoint, its CODs file must still have the SHA-256 recorded at training time, and
//! the trainable weights are assigned by name with every shape checked.

use super::{CheckpointError, CheckpointState, CheckpointStore};
use crate::{PolicyError, PolicyNet, PolicySpec, weights};
use pickfleet_config::{Config, ConfigError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor};

/// Why a checkpoint's policy could not be restored.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] CheckpointError),
    #[error("no checkpoint in {0}")]
    NoCheckpoint(PathBuf),
    #[error("the config stored in checkpoint {path} does not load: {source}")]
    Config { path: PathBuf, source: ConfigError },
    #[error("policy: {0}")]
    Policy(#[from] PolicyError),
    #[error("checkpoint {path}: {reason}")]
    Weights { path: PathBuf, reason: String },
    #[error(
        "checkpoint {path} was trained with CODs weights of SHA-256 {expected}, but {file} now has {found}"
    )]
    CodsChanged { path: PathBuf, file: PathBuf, expected: String, found: String },
}

/// A policy restored from a checkpoint, with the config it was trained with.
#[derive(Debug)]
pub struct LoadedPolicy {
    pub policy: PolicyNet,
    /// The training run's config (policy shape, CODs weights file, sim).
    pub config: Config,
    pub state: CheckpointState,
    /// The checkpoint directory used.
    pub path: PathBuf,
}

/// Loads a checkpoint: `path` is one checkpoint directory (with its `MANIFEST.json`) or a store
/// folder, of which the newest whole checkpoint is used. The policy is rebuilt from the stored
/// config; its CODs file must still have the SHA-256 recorded at training time.
pub fn load_policy(path: &Path, device: Device) -> Result<LoadedPolicy, LoadError> {
    let (dir, checkpoint) = if path.join("MANIFEST.json").exists() {
        let parent = path.parent().unwrap_or(Path::new("."));
        (path.to_path_buf(), CheckpointStore::new(parent, usize::MAX).load(path)?)
    } else {
        let loaded = CheckpointStore::new(path, usize::MAX)
            .load_latest()?
            .ok_or_else(|| LoadError::NoCheckpoint(path.to_path_buf()))?;
        for skipped in &loaded.skipped {
            tracing::warn!("skipped damaged checkpoint: {skipped}");
        }
        (loaded.path, loaded.checkpoint)
    };
    let origin = dir.join("config.toml").display().to_string();
    let config = pickfleet_config::load_str(&checkpoint.config_toml, &origin, &[])
        .map_err(|source| LoadError::Config { path: dir.clone(), source })?;
    let spec = PolicySpec::from_config(&config);
    let policy = PolicyNet::new(spec, &config.policy.cods_weights, device, config.seed)?;
    if let Some(expected) = checkpoint_cods_hash(&checkpoint.config_toml)
        && expected != policy.cods_hash()
    {
        return Err(LoadError::CodsChanged {
            path: dir,
            file: config.policy.cods_weights.clone(),
            expected,
            found: policy.cods_hash().to_string(),
        });
    }
    let source: HashMap<String, Tensor> = checkpoint
        .weights
        .iter()
        .map(|t| {
            let shape: Vec<i64> = t.shape.iter().map(|&d| d as i64).collect();
            (t.name.clone(), Tensor::from_slice(&t.data).reshape(&shape))
        })
        .collect();
    let mut targets = weights::named_variables(policy.trainable());
    weights::assign_checked(&dir, &mut targets, &source)
        .map_err(|e| LoadError::Weights { path: dir.clone(), reason: e.to_string() })?;
    Ok(LoadedPolicy { policy, config, state: checkpoint.state, path: dir })
}

/// The `# cods_sha256 = …` line `pickfleet train` puts at the top of the stored config.
fn checkpoint_cods_hash(config_toml: &str) -> Option<String> {
    config_toml
        .lines()
        .find_map(|l| l.strip_prefix("# cods_sha256 = "))
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
}

/// The config text to store in a checkpoint: `config` as TOML, headed by the CODs file's hash.
pub fn config_with_cods_hash(config: &Config, cods_hash: &str) -> String {
    format!("# cods_sha256 = {cods_hash}\n{}", config.to_toml())
}
