//! `pickfleet eval --policy CKPT`: the evaluation of a trained policy, which `eval.rs` hands
//! over to when `--policy` names a checkpoint directory (one checkpoint, or a checkpoint folder
//! whose newest whole checkpoint is used). The policy's shape and CODs file come from the
//! checkpoint's stored config; the simulator from this command's config. `--matrix` runs the
//! paper's table: train/test/novel × 20 and 30 objects × sampled and greedy actions.

use anyhow::{Context, Result};
use pickfleet_common::Config;
use pickfleet_learner::eval::{self, EvalSpec, heatmap};
use pickfleet_sim::{Env, SimRng, Split};
use std::path::{Path, PathBuf};
use tch::Device;

/// What `eval` asks of a checkpoint.
#[derive(Debug)]
pub struct CheckpointEval<'a> {
    pub checkpoint: &'a Path,
    pub split: Split,
    pub objects: usize,
    pub episodes: usize,
    pub greedy: bool,
    /// Write a picture of the first decision of the first episode here.
    pub heatmap: Option<PathBuf>,
    /// Every split × {20, 30} objects × {sampled, greedy} instead of one evaluation.
    pub matrix: bool,
}

fn row(loaded: &eval::LoadedPolicy, config: &Config, spec: EvalSpec) -> Result<serde_json::Value> {
    let m = eval::evaluate(&loaded.policy, &config.sim, spec)
        .with_context(|| format!("evaluating on {} with {} objects", spec.split, spec.objects))?;
    tracing::info!(
        split = %spec.split, objects = spec.objects, greedy = spec.greedy, completion = m.completion,
        avg_picked = m.avg_picked, success_rate = ?m.success_rate, "eval"
    );
    let mut value = serde_json::to_value(&m)?;
    value["split"] = serde_json::json!(spec.split.name());
    value["objects"] = serde_json::json!(spec.objects);
    value["greedy"] = serde_json::json!(spec.greedy);
    Ok(value)
}

/// Runs the evaluation; returns the JSON report.
pub fn run(request: &CheckpointEval<'_>, config: &Config) -> Result<serde_json::Value> {
    tch::set_num_threads(config.learner.threads as i32);
    let loaded = eval::load_checkpoint(request.checkpoint, Device::Cpu)
        .with_context(|| format!("--policy {}", request.checkpoint.display()))?;
    tracing::info!(
        "checkpoint {} (version {}, {} env steps): {}",
        loaded.path.display(),
        loaded.state.version,
        loaded.state.env_steps,
        loaded.policy.describe()
    );
    let spec = |split, objects, greedy| EvalSpec {
        split,
        objects,
        episodes: request.episodes,
        seed: config.seed,
        greedy,
    };
    if let Some(path) = &request.heatmap {
        let mut env = Env::new(&config.sim, request.split)?;
        let obs = env.reset_with(config.seed, request.objects);
        let u = f64::from(SimRng::derive(config.seed, 0xe7a1).unit());
        let d = heatmap::write(&loaded.policy, &obs, request.greedy, u, path)?;
        tracing::info!("heatmap of the pick at ({}, {}) written to {}", d.x, d.y, path.display());
    }
    let mut report = if request.matrix {
        let mut rows = Vec::new();
        for split in Split::ALL {
            for objects in [20, 30] {
                for greedy in [false, true] {
                    rows.push(row(&loaded, config, spec(split, objects, greedy))?);
                }
            }
        }
        serde_json::json!({ "rows": rows })
    } else {
        row(&loaded, config, spec(request.split, request.objects, request.greedy))?
    };
    report["policy"] = serde_json::json!(loaded.path);
    report["version"] = serde_json::json!(loaded.state.version);
    report["env_steps"] = serde_json::json!(loaded.state.env_steps);
    Ok(report)
}
