//! A trained policy restored from its checkpoint: the network is rebuilt from the config stored
//! in the checkpoint, its CODs file must still have the SHA-256 recorded at training time
//! (`state.json`'s `cods_sha256`; checkpoints written before that field existed carry it as a
//! `# cods_sha256 = …` comment atop `config.toml`, which is still read), and the trainable
//! weights are assigned by name with every shape checked.

use super::{CheckpointError, CheckpointState, CheckpointStore};
use crate::{PolicyError, PolicyNet, PolicySpec, weights};
use pickfleet_config::{Config, ConfigError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor};

/// Why a checkpoint's policy could not be restored.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("no checkpoint in {0}")]
    NoCheckpoint(PathBuf),
    #[error("the config stored in checkpoint {path} does not load")]
    Config { path: PathBuf, source: ConfigError },
    #[error("policy")]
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
    let mut config = pickfleet_config::load_str(&checkpoint.config_toml, &origin, &[])
        .map_err(|source| LoadError::Config { path: dir.clone(), source })?;
    config.policy.cods_weights = locate_cods(&config.policy.cods_weights, &dir);
    let spec = PolicySpec::from_config(&config);
    let policy = PolicyNet::new(spec, &config.policy.cods_weights, device, config.seed)?;
    let recorded = Some(checkpoint.state.cods_sha256.clone()).filter(|h| !h.is_empty());
    if let Some(expected) = recorded.or_else(|| legacy_cods_hash(&checkpoint.config_toml))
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

/// Where a checkpoint's CODs file is: its stored path when that exists from the working directory
/// (or is absolute), else the first folder above the checkpoint that holds the stored relative
/// path — runs keep their checkpoints inside the clone whose `models/` they name, so `eval
/// --policy` works from any directory. The SHA-256 check after it refuses a different file.
fn locate_cods(stored: &Path, checkpoint_dir: &Path) -> PathBuf {
    if stored.is_absolute() || stored.exists() {
        return stored.to_path_buf();
    }
    let Ok(dir) = std::path::absolute(checkpoint_dir) else {
        return stored.to_path_buf();
    };
    dir.ancestors()
        .skip(1)
        .map(|folder| folder.join(stored))
        .find(|candidate| candidate.is_file())
        .unwrap_or_else(|| stored.to_path_buf())
}

/// The `# cods_sha256 = …` line that checkpoints written before `CheckpointState::cods_sha256`
/// existed have at the top of their stored config.
fn legacy_cods_hash(config_toml: &str) -> Option<String> {
    config_toml
        .lines()
        .find_map(|l| l.strip_prefix("# cods_sha256 = "))
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::{Checkpoint, NamedTensor};
    use crate::{CodsNet, PolicyNet, PolicySpec};

    /// A smoke-sized config whose CODs file lies in `dir`, and a checkpoint of its fresh
    /// policy in `dir/ckpts` (with the hash as a state field, or only as the old comment).
    fn checkpoint(dir: &Path, legacy: bool) -> (Config, PathBuf) {
        checkpoint_naming(dir, legacy, None)
    }

    /// As [`checkpoint`], the stored config naming the CODs file `stored` when given.
    fn checkpoint_naming(dir: &Path, legacy: bool, stored: Option<&Path>) -> (Config, PathBuf) {
        // At run time (cargo sets it for tests): a shared build folder keeps the compile-time
        // path of whichever checkout built this crate.
        let nets = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test"));
        let smoke = nets.join("../../config/smoke.toml");
        let mut config = pickfleet_config::load(Some(&smoke), &[]).expect("smoke config");
        let cods = dir.join("cods.safetensors");
        let (vs, _net) = CodsNet::seeded(config.cods.net.spec(), 1);
        weights::save_var_store(&vs, &cods).expect("write CODs");
        config.policy.cods_weights = cods;
        let policy = PolicyNet::new(
            PolicySpec::from_config(&config),
            &config.policy.cods_weights,
            Device::Cpu,
            1,
        )
        .expect("policy");
        let tensors = weights::named_variables(policy.trainable())
            .into_iter()
            .map(|(name, t)| NamedTensor {
                name,
                shape: t.size().iter().map(|&d| d as usize).collect(),
                data: Vec::<f32>::try_from(&t.flatten(0, -1)).expect("f32"),
            })
            .collect();
        let hash = policy.cods_hash().to_string();
        let mut stored_config = config.clone();
        if let Some(stored) = stored {
            stored_config.policy.cods_weights = stored.to_path_buf();
        }
        let (cods_sha256, config_toml) = if legacy {
            (String::new(), format!("# cods_sha256 = {hash}\n{}", stored_config.to_toml()))
        } else {
            (hash, stored_config.to_toml())
        };
        let store = CheckpointStore::new(dir.join("ckpts"), 2);
        let mut state = CheckpointState { version: 4, ..Default::default() };
        state.cods_sha256 = cods_sha256;
        let path = store
            .save(&Checkpoint { weights: tensors, optimizer: Vec::new(), state, config_toml })
            .expect("save");
        (config, path)
    }

    #[test]
    fn the_cods_hash_is_checked_from_the_state_and_from_old_checkpoints_comment() {
        for legacy in [false, true] {
            let dir = tempfile::tempdir().expect("tempdir");
            let (config, path) = checkpoint(dir.path(), legacy);
            let loaded = load_policy(&path, Device::Cpu).expect("the checkpoint loads");
            assert_eq!(loaded.state.version, 4);
            // Another CODs file under the same name: refused, naming both hashes.
            let (vs, _net) = CodsNet::seeded(config.cods.net.spec(), 2);
            weights::save_var_store(&vs, &config.policy.cods_weights).expect("overwrite CODs");
            let error = load_policy(&path, Device::Cpu).expect_err("another CODs file");
            assert!(matches!(error, LoadError::CodsChanged { .. }), "legacy {legacy}: {error}");
        }
    }

    /// A checkpoint naming its CODs file relative to a folder above it (a run inside a clone,
    /// `models/…`) loads from a working directory where that relative path does not exist.
    #[test]
    fn a_relative_cods_path_is_found_above_the_checkpoint() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (config, path) =
            checkpoint_naming(dir.path(), false, Some(Path::new("cods.safetensors")));
        assert!(!Path::new("cods.safetensors").exists(), "not in the crate's folder");
        let loaded = load_policy(&path, Device::Cpu).expect("found above the checkpoint");
        assert_eq!(loaded.config.policy.cods_weights, config.policy.cods_weights);

        std::fs::remove_file(&config.policy.cods_weights).expect("remove CODs");
        let error = load_policy(&path, Device::Cpu).expect_err("no CODs file anywhere");
        assert!(matches!(error, LoadError::Policy(_)), "{error}");
    }
}
