//! pickfleet-config: the configuration schema — one typed struct per `[section]`, each field
//! documenting its default, and the [`InvalidValue`] refusal every section's `validate` gives.
//! No rapier, no torch: every crate may read the config. `config/default.toml` spells the defaults out in full (a test keeps the two equal).
//! Loading, `--set` overrides and the error messages live in [`load`].

mod cods;
mod eval_set;
mod fleet;
mod load;
mod pipeline;
mod policy;
mod sections;
pub mod sim;
mod transport;

pub use cods::{
    CodsConfig, CodsDatasetConfig, CodsEvalConfig, CodsNetConfig, CodsNetSpec, CodsTrainConfig,
    InputMode,
};
pub use eval_set::{EvalBins, EvalSet, SEEDS_PER_SET, VALIDATION_FAMILY_SEED};
pub use fleet::FleetConfig;
pub use load::{ConfigError, load, load_str};
pub use pipeline::PipelineConfig;
pub use policy::{
    ActorConfig, EvalCell, EvalConfig, LearnerConfig, PolicyConfig, PolicyNorm, PolicyVariant,
    Precision, StreamInput,
};
pub use sections::{CheckpointConfig, MetricsConfig};
pub use sim::SimConfig;
pub use transport::{
    ShmConfig, TransportBackend, TransportConfig, ZenohConfig, ZenohMode, ZenohTlsConfig,
};

use serde::{Deserialize, Serialize};

/// The whole configuration of a pickfleet process.
/// Every section's `Default` is its documented default; the master seed defaults to 0.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Master seed; every process derives its own streams from it. Default 0.
    pub seed: u64,
    /// `[sim]`: the simulated bin, camera and objects.
    pub sim: SimConfig,
    /// `[metrics]`: the Prometheus `/metrics` endpoint of every process.
    pub metrics: MetricsConfig,
    /// `[checkpoint]`: where and how often training state is saved.
    pub checkpoint: CheckpointConfig,
    /// `[cods]`: the descriptor network, its dataset, training and evaluation.
    pub cods: CodsConfig,
    /// `[policy]`: the two-stream picking policy network.
    pub policy: PolicyConfig,
    /// `[learner]`: the clipped actor-critic update.
    pub learner: LearnerConfig,
    /// `[actor]`: the actor loop.
    pub actor: ActorConfig,
    /// `[eval]`: the evaluation harness.
    pub eval: EvalConfig,
    /// `[transport]`: how trajectories and weights travel between learner and actors.
    pub transport: TransportConfig,
    /// `[fleet]`: how `pickfleet launch` supervises the processes.
    pub fleet: FleetConfig,
    /// `[pipeline]`: the stage budgets of `pickfleet pipeline`.
    pub pipeline: PipelineConfig,
}

impl Config {
    /// Checks what serde cannot (ranges, consistency between fields). The error names the full
    /// dotted key.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        let prefixed = |section: &str, e: InvalidValue| {
            InvalidValue::new(format!("{section}.{}", e.key), e.reason)
        };
        self.sim.validate().map_err(|e| prefixed("sim", e))?;
        self.metrics.validate().map_err(|e| prefixed("metrics", e))?;
        self.checkpoint.validate().map_err(|e| prefixed("checkpoint", e))?;
        self.cods.validate().map_err(|e| prefixed("cods", e))?;
        self.policy.validate().map_err(|e| prefixed("policy", e))?;
        self.learner.validate().map_err(|e| prefixed("learner", e))?;
        self.actor.validate().map_err(|e| prefixed("actor", e))?;
        self.eval.validate().map_err(|e| prefixed("eval", e))?;
        self.transport.validate().map_err(|e| prefixed("transport", e))?;
        self.fleet.validate().map_err(|e| prefixed("fleet", e))?;
        self.pipeline.validate().map_err(|e| prefixed("pipeline", e))?;
        self.validate_family_seed()?;
        for (key, coef) in [
            ("learner.safety_coef", self.learner.safety_coef),
            ("learner.safety_margin_coef", self.learner.safety_margin_coef),
            (
                "learner.safety_head_coef",
                if self.policy.safety_head { self.learner.safety_head_coef } else { 0.0 },
            ),
        ] {
            if coef > 0.0 && !self.sim.grasp.plan_labels {
                return Err(InvalidValue::new(
                    key,
                    format!(
                        "needs the planner's labels: set sim.grasp.plan_labels = true, or {key} = 0 \
                         for the paper's loss"
                    ),
                ));
            }
        }
        if self.learner.lockstep {
            if self.fleet.actors != 1 {
                return Err(InvalidValue::new(
                    "learner.lockstep",
                    "needs exactly one actor (fleet.actors = 1)",
                ));
            }
            if self.actor.envs != 1 {
                return Err(InvalidValue::new(
                    "actor.envs",
                    "must be 1 when learner.lockstep = true (lockstep plays one episode at a time)",
                ));
            }
            if self.actor.chunk_steps < 2 {
                return Err(InvalidValue::new(
                    "actor.chunk_steps",
                    "must be at least 2 when learner.lockstep = true",
                ));
            }
        }
        Ok(())
    }

    /// The config as TOML text (what `pickfleet config` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serializes to TOML")
    }
}

/// A config value that parsed but is out of range: `key` is relative to the section.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` {reason}")]
pub struct InvalidValue {
    /// Dotted key path inside the section, e.g. `camera.resolution`.
    pub key: String,
    /// What is wrong with it.
    pub reason: String,
}

impl InvalidValue {
    /// A refusal of `key` for `reason`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { key: key.into(), reason: reason.into() }
    }
}

#[cfg(test)]
mod tests;
