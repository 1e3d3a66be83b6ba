//! One of an actor's environments: the simulator, its episode (id, return, resets so far) and the
//! steps of its next trajectory chunk.

use super::RolloutError;
use super::labels::LabelSample;
use pickfleet_sim::env::StepTimings;
use pickfleet_sim::metrics::EpisodeStats;
use pickfleet_sim::policy::{Decision, stream};
use pickfleet_sim::{Env, SimRng, Step};
use pickfleet_transport::wire::{ImageDims, StepRecord, TrajectoryChunk};
use std::time::{Duration, Instant};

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
    /// With sampled labels (`sim.grasp.label_top`, `label_sample`): the cells labelled, and of
    /// them the ones drawn uniformly (both empty otherwise).
    pub labelled: Vec<bool>,
    pub sampled: Vec<bool>,
    /// The height-valid cells the policy left out before choosing, every step (all false where
    /// it left out none); the chunk carries them only when some is set.
    pub masked_out: Vec<bool>,
}

/// The simulator's own account of some of its work: the rigid-body physics (the drop of an
/// episode start, the re-settle after a pick) and the planner's labels.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct SimParts {
    pub physics: Duration,
    pub labels: Duration,
}

impl SimParts {
    /// The parts of `env`'s last step or episode start.
    pub fn last_of(env: &Env) -> Self {
        let t: StepTimings = env.last_timings();
        Self { physics: t.physics(), labels: t.plan_mask }
    }

    pub fn add(&mut self, other: Self) {
        self.physics += other.physics;
        self.labels += other.labels;
    }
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
    /// Draws the cells sampled for labels (`sim.grasp.label_sample`), from the episode's seed.
    label_rng: SimRng,
}

/// One environment's part of a batched step ([`EnvSlot::step_and_restart`]): what the actor
/// counts and sends afterwards, in environment order.
#[derive(Debug)]
pub(super) struct Stepped {
    pub step: Step,
    /// The episode that step ended: its return and statistics (read before the next began).
    pub finished: Option<(f64, EpisodeStats)>,
    /// Time in the step and in starting the next episode.
    pub step_time: Duration,
    pub restart_time: Duration,
    /// The simulator's account of the step and of the next episode's start.
    pub step_parts: SimParts,
    pub restart_parts: SimParts,
}

impl EnvSlot {
    /// Starts this environment's next episode, seeded from its own stream (`seed`, actor,
    /// environment, reset number), skipping any that end at once (every object fell out of the
    /// basket). The episode's id is the actor's to give. Returns the simulator's account of the
    /// starts.
    pub fn restart(&mut self, seed: u64, actor_id: u32) -> SimParts {
        let mut parts = SimParts::default();
        loop {
            let stream = stream::actor_episode(actor_id, self.index, self.resets);
            self.resets += 1;
            self.begin_episode(SimRng::derive(seed, stream).next_u64());
            parts.add(SimParts::last_of(&self.env));
            if !self.env.is_done() {
                break;
            }
        }
        self.episode_return = 0.0;
        parts
    }

    /// [`Self::step`], and at the episode's end [`Self::restart`]: everything of a batched step
    /// that touches this environment alone, so environments can take it on separate threads.
    pub fn step_and_restart(
        &mut self,
        decision: &Decision,
        acted_mask: Option<&[bool]>,
        seed: u64,
        actor_id: u32,
    ) -> Result<Stepped, RolloutError> {
        let started = Instant::now();
        let step = self.step(decision, acted_mask)?;
        let step_time = started.elapsed();
        let step_parts = SimParts::last_of(&self.env);
        let (mut finished, mut restart_time) = (None, Duration::ZERO);
        let mut restart_parts = SimParts::default();
        if step.done {
            finished = Some((self.episode_return, self.env.episode_stats().clone()));
            let started = Instant::now();
            restart_parts = self.restart(seed, actor_id);
            restart_time = started.elapsed();
        }
        Ok(Stepped { step, finished, step_time, restart_time, step_parts, restart_parts })
    }

    pub fn new(index: u32, env: Env) -> Self {
        Self {
            index,
            env,
            resets: 0,
            episode_id: 0,
            episode_return: 0.0,
            pending: Pending::default(),
            label_rng: SimRng::new(0),
        }
    }

    /// Resets the environment with `episode_seed`; the cells sampled for labels this episode
    /// come from the same seed.
    pub fn begin_episode(&mut self, episode_seed: u64) {
        self.env.reset(episode_seed);
        self.label_rng = SimRng::derive(episode_seed, stream::LABEL_SAMPLE);
    }

    /// Steps the environment at `decision` from its current observation and records the step
    /// (observation and its safe-cell labels if any, action, behaviour log-probability, value,
    /// reward) into the pending chunk. `acted_mask` is the mask the decision was drawn from when
    /// the policy narrowed the observation's ([`crate::policy::NetworkPolicy::acted_masks`]):
    /// it is recorded as the step's valid mask, the cells it left out beside it.
    pub fn step(
        &mut self,
        decision: &Decision,
        acted_mask: Option<&[bool]>,
    ) -> Result<Step, RolloutError> {
        let obs = self.env.observation();
        self.pending.rgb.extend_from_slice(&obs.rgb);
        self.pending.depth.extend_from_slice(&obs.depth);
        self.pending.safe.extend_from_slice(&obs.safe);
        // An observation without a valid cell ends its episode; its mask stays as it is.
        match acted_mask.filter(|m| m.len() == obs.valid.len() && obs.valid.iter().any(|&v| v)) {
            Some(mask) => {
                let kept = obs.valid.iter().zip(mask).map(|(&v, &m)| v && m);
                self.pending.valid.extend(kept);
                let left_out = obs.valid.iter().zip(mask).map(|(&v, &m)| v && !m);
                self.pending.masked_out.extend(left_out);
            }
            None => {
                self.pending.valid.extend_from_slice(&obs.valid);
                self.pending.masked_out.extend(std::iter::repeat_n(false, obs.valid.len()));
            }
        }
        let grasp = &self.env.config().grasp;
        if grasp.labels_sampled() {
            // The step's recorded mask: the one the decision was drawn from.
            let start = self.pending.valid.len() - obs.valid.len();
            let valid = self.pending.valid[start..].to_vec();
            self.label_sample(&valid, decision);
        }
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

    /// Labels the cells [`LabelSample::choose`] picks among `valid` (the mask `decision` was
    /// drawn from) and records them.
    fn label_sample(&mut self, valid: &[bool], decision: &Decision) {
        let grasp = &self.env.config().grasp;
        let (top, sample) = (grasp.label_top, grasp.label_sample);
        let chosen =
            LabelSample::choose(valid, decision.probs.as_deref(), top, sample, &mut self.label_rng);
        let cells = chosen.cells();
        let answers = self.env.label_cells(&cells);
        let start = self.pending.safe.len();
        let map_cells = valid.len();
        for flags in [&mut self.pending.safe, &mut self.pending.labelled, &mut self.pending.sampled]
        {
            flags.resize(start + map_cells, false);
        }
        for (&cell, safe) in cells.iter().zip(answers) {
            self.pending.safe[start + cell] = safe;
            self.pending.labelled[start + cell] = true;
        }
        for &cell in &chosen.sampled {
            self.pending.sampled[start + cell] = true;
        }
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
        let chunk = if taken.labelled.is_empty() {
            chunk
        } else {
            chunk.with_label_sample(taken.labelled, taken.sampled)?
        };
        let chunk = if taken.masked_out.iter().any(|&m| m) {
            chunk.with_masked_out(taken.masked_out)?
        } else {
            chunk
        };
        Ok(Some(chunk))
    }
}
