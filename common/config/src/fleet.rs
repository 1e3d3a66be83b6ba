//! `[fleet]`: how `pickfleet launch` supervises the learner and actor processes.

use crate::InvalidValue;
use serde::{Deserialize, Serialize};

/// `[fleet]`: supervision of the processes `pickfleet launch` starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FleetConfig {
    /// Actor processes `launch` starts (`--actors` overrides); `train` runs this many actor
    /// threads. Default 1 (with `actor.envs` = 4: the fastest fleet on 2 cores,
    /// docs/results/throughput.md).
    pub actors: usize,
    /// Delay before restarting a crashed process, in ms; doubles per crash. Default 500.
    pub restart_initial_ms: u64,
    /// Longest restart delay, in ms. Default 10000.
    pub restart_max_ms: u64,
    /// A process that ran this long before crashing restarts after the initial delay again, in
    /// seconds. Default 30.
    pub healthy_after_secs: u64,
    /// How long processes get to stop (the learner checkpoints) after Ctrl-C before they are
    /// killed, in seconds. Default 60.
    pub shutdown_grace_secs: u64,
    /// `launch` prints a status line (env steps, updates, returns, lag, evaluation) every this
    /// many seconds (0 = never). Default 10.
    pub status_every_secs: u64,
    /// Evaluator processes `launch` starts (`pickfleet evaluator`: the paper's metrics of the
    /// newest weights on `eval.cells`), at most 4. Default 1.
    pub evaluators: usize,
    /// How much lower the evaluators' CPU priority is than the rest of the fleet's (added to
    /// their nice value, 0–19). Default 10.
    pub evaluator_nice: i32,
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            actors: 1,
            restart_initial_ms: 500,
            restart_max_ms: 10_000,
            healthy_after_secs: 30,
            shutdown_grace_secs: 60,
            status_every_secs: 10,
            evaluators: 1,
            evaluator_nice: 10,
        }
    }
}

impl FleetConfig {
    /// Checks ranges; the key is relative to `[fleet]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if !(1..=256).contains(&self.actors) {
            return Err(InvalidValue::new("actors", "must be between 1 and 256"));
        }
        if self.restart_initial_ms == 0 || self.restart_max_ms < self.restart_initial_ms {
            return Err(InvalidValue::new(
                "restart_max_ms",
                "must be at least restart_initial_ms, which must be at least 1",
            ));
        }
        if self.evaluators > 4 {
            return Err(InvalidValue::new("evaluators", "must be at most 4"));
        }
        if !(0..=19).contains(&self.evaluator_nice) {
            return Err(InvalidValue::new("evaluator_nice", "must be between 0 and 19"));
        }
        if self.shutdown_grace_secs == 0 {
            return Err(InvalidValue::new("shutdown_grace_secs", "must be at least 1"));
        }
        Ok(())
    }
}
