//! One of an actor's environments: the simulator, its episode (id, return, resets so far) and the
//! steps of its next trajectory chunk.

use super::RolloutError;
use pickfleet_sim::policy::Decision;
use pickfleet_sim::{Env, Step};
use pickfleet_transport::wire::{ImageDims, StepRecord, TrajectoryChunk};

/// Steps collected for the next chunk.
#[derive(Debug, Default)]
pub(super) struct Pending {
    pub version: u64,
    pub steps: Vec<StepRecord>,
    pub rgb: Vec<u8>,
    pub depth: Vec<f32>,
    pub valid: Vec<bool>,
    /// The planner's safe-cell labels (empty when the environment makes none).
    pub safe: Vec<bool>,
}

/// An environment of the actor and what it is in the middle of.
#[derive(Debug)]
pub(super) struct EnvSlot {
    /// Index among the actor's environments (its RNG streams' label).
    pub index: u32,
    pub env: Env,
    /// Resets so far (the episode seed stream's position).
    pub resets: u64,
    /// Id of the episode being played.
    pub episode_id: u64,
    pub episode_return: f64,
    pub pending: Pending,
}

impl EnvSlot {
    pub fn new(index: u32, env: Env) -> Self {
        Self {
            index,
            env,
            resets: 0,
            episode_id: 0,
            episode_return: 0.0,
            pending: Pending::default(),
        }
    }

    /// Steps the environment at `decision` from its current observation and records the step
    /// (observation and its safe-cell labels if any, action, behaviour log-probability, value,
    /// reward) into the pending chunk.
    pub fn step(&mut self, decision: Decision) -> Result<Step, RolloutError> {
        let obs = self.env.observation();
        self.pending.rgb.extend_from_slice(&obs.rgb);
        self.pending.depth.extend_from_slice(&obs.depth);
        self.pending.valid.extend_from_slice(&obs.valid);
        self.pending.safe.extend_from_slice(&obs.safe);
        let step = self.env.step(decision.pixel)?;
        self.pending.steps.push(StepRecord {
            episode_id: self.episode_id,
            action_x: decision.pixel.x as u32,
            action_y: decision.pixel.y as u32,
            // The network policy always reports both.
            behaviour_log_prob: decision.log_prob.unwrap_or_default(),
            value: decision.value.unwrap_or_default(),
            reward: step.reward,
            done: step.done,
        });
        self.episode_return += f64::from(step.reward);
        Ok(step)
    }

    /// The collected steps as a chunk of actor `actor_id` (`None` when there are none);
    /// empties the pending chunk.
    pub fn take_chunk(&mut self, actor_id: u32) -> Result<Option<TrajectoryChunk>, RolloutError> {
        if self.pending.steps.is_empty() {
            return Ok(None);
        }
        let obs = self.env.observation();
        let (map_w, map_h) = self.env.action_size();
        let dims = ImageDims {
            height: obs.height as u32,
            width: obs.width as u32,
            map_height: map_h as u32,
            map_width: map_w as u32,
        };
        let taken = std::mem::take(&mut self.pending);
        let chunk = TrajectoryChunk::new(
            actor_id,
            taken.version,
            dims,
            taken.steps,
            taken.rgb,
            taken.depth,
            taken.valid,
        )?;
        let chunk = if taken.safe.is_empty() { chunk } else { chunk.with_safe(taken.safe)? };
        Ok(Some(chunk))
    }
}
