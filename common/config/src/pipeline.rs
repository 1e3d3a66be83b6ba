//! `[pipeline]`: the stage budgets of `pickfleet pipeline` (dataset → CODs training → CODs
//! evaluation → fleet training → evaluation table), every output under `{runs_dir}/<name>/`.

use crate::InvalidValue;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[pipeline]`: how much work each stage of `pickfleet pipeline` does. The defaults fit a
/// 2-core machine: a from-scratch run takes about an hour and may span several invocations
/// (each resumes where the last stopped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Parent folder of the run folders: `pickfleet pipeline --name N` works in
    /// `{runs_dir}/N/`. Default `runs`.
    pub runs_dir: PathBuf,
    /// Dataset stage: scenes per object split. Default 60.
    pub dataset_scenes: usize,
    /// Dataset stage: views per scene (at least 2). Default 20.
    pub dataset_views: usize,
    /// CODs training stage: iterations (one image pair each). Default 8000.
    pub cods_iterations: u64,
    /// Fleet training stage: environment steps the learner receives in all (across
    /// invocations; `learner.total_env_steps` of the fleet). Default 180000: what the shipped
    /// policy trained on (about 80 minutes of the default fleet on a 2-core AMD EPYC at 36–40 env
    /// steps/s, 4 hours on a 2-core CPU without AVX-512 BF16 at 12–13).
    pub fleet_env_steps: u64,
    /// Evaluation table stage: episodes of each cell of `eval.cells`. Default 20.
    pub eval_episodes: usize,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            runs_dir: PathBuf::from("runs"),
            dataset_scenes: 60,
            dataset_views: 20,
            cods_iterations: 8000,
            fleet_env_steps: 180_000,
            eval_episodes: 20,
        }
    }
}

impl PipelineConfig {
    /// Checks ranges; keys are relative to `[pipeline]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.runs_dir.as_os_str().is_empty() {
            return Err(InvalidValue::new("runs_dir", "must not be empty"));
        }
        if self.dataset_scenes == 0 {
            return Err(InvalidValue::new("dataset_scenes", "must be at least 1"));
        }
        if self.dataset_views < 2 {
            return Err(InvalidValue::new("dataset_views", "must be at least 2 (pairs of views)"));
        }
        for (key, value) in [
            ("cods_iterations", self.cods_iterations),
            ("fleet_env_steps", self.fleet_env_steps),
            ("eval_episodes", self.eval_episodes as u64),
        ] {
            if value == 0 {
                return Err(InvalidValue::new(key, "must be at least 1"));
            }
        }
        Ok(())
    }
}
