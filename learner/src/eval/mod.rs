//! The evaluation harness (DESIGN §3, §4): a policy — from a checkpoint, or the learner's live
//! one — plays episodes on a split with a given object count, sampled or greedy, and the
//! simulator's episode statistics become the paper's metrics (completion, average picked,
//! success rate). [`heatmap`] draws an observation with the action probabilities and the chosen
//! pixel.

pub mod curve;
pub mod heatmap;

use pickfleet_actor::rollout::pick_obs;
use pickfleet_common::checkpoint::{CheckpointError, CheckpointState, CheckpointStore};
use pickfleet_common::nets::{PolicyError, PolicyNet, PolicySpec, weights};
use pickfleet_common::{Config, ConfigError};
use pickfleet_sim::metrics::Metrics;
use pickfleet_sim::{Env, Pixel, SimConfig, SimError, SimRng, Split};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Device, Tensor};

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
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
    #[error("cannot write {0}: {1}")]
    Write(PathBuf, String),
}

/// What one evaluation is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalSpec {
    pub split: Split,
    pub objects: usize,
    pub episodes: usize,
    /// Episode i uses seed + i.
    pub seed: u64,
    /// Most likely pixel instead of a sample.
    pub greedy: bool,
}

/// Plays `spec.episodes` episodes with `policy` and aggregates the paper's metrics.
pub fn evaluate(policy: &PolicyNet, sim: &SimConfig, spec: EvalSpec) -> Result<Metrics, EvalError> {
    let mut env = Env::new(sim, spec.split)?;
    let mut episodes = Vec::with_capacity(spec.episodes);
    for e in 0..spec.episodes {
        let seed = spec.seed.wrapping_add(e as u64);
        let mut obs = env.reset_with(seed, spec.objects);
        let mut rng = SimRng::derive(seed, 0xe7a1);
        while !env.is_done() {
            let u = f64::from(rng.unit());
            let (d, _) = policy.act(&[pick_obs(&obs)], spec.greedy, &[u]);
            obs = env.step(Pixel { x: d[0].x as usize, y: d[0].y as usize })?.obs;
        }
        episodes.push(env.episode_stats().clone());
    }
    Ok(Metrics::from_episodes(&episodes))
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
pub fn load_checkpoint(path: &Path, device: Device) -> Result<LoadedPolicy, EvalError> {
    let (dir, checkpoint) = if path.join("MANIFEST.json").exists() {
        let parent = path.parent().unwrap_or(Path::new("."));
        (path.to_path_buf(), CheckpointStore::new(parent, usize::MAX).load(path)?)
    } else {
        let loaded = CheckpointStore::new(path, usize::MAX)
            .load_latest()?
            .ok_or_else(|| EvalError::NoCheckpoint(path.to_path_buf()))?;
        for skipped in &loaded.skipped {
            tracing::warn!("skipped damaged checkpoint: {skipped}");
        }
        (loaded.path, loaded.checkpoint)
    };
    let origin = dir.join("config.toml").display().to_string();
    let config = pickfleet_common::config::load_str(&checkpoint.config_toml, &origin, &[])
        .map_err(|source| EvalError::Config { path: dir.clone(), source })?;
    let spec = PolicySpec::from_config(&config, action_map(&config.sim));
    let policy = PolicyNet::new(spec, &config.policy.cods_weights, device, config.seed)?;
    if let Some(expected) = checkpoint_cods_hash(&checkpoint.config_toml)
        && expected != policy.cods_hash()
    {
        return Err(EvalError::CodsChanged {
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
        .map_err(|e| EvalError::Weights { path: dir.clone(), reason: e.to_string() })?;
    Ok(LoadedPolicy { policy, config, state: checkpoint.state, path: dir })
}

/// `(height, width)` of the simulator's action map (as `Env::action_size`, without building an
/// environment): the image size divided by `sim.camera.action_stride`.
pub fn action_map(sim: &SimConfig) -> (i64, i64) {
    let side = (sim.camera.resolution / sim.camera.action_stride) as i64;
    (side, side)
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
