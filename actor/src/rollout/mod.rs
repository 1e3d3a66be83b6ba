//! The actor loop (DESIGN §1): a simulator environment, the local copy of the policy, inference
//! under no-grad → trajectory chunks over an [`ActorTransport`]. Newer weights are swapped in
//! between steps (never during one); a chunk records the weights version it started with (the
//! oldest of its steps, so the learner's lag check is conservative) and every step's behaviour
//! log-probability, so the learner's ratio is exact even across a swap.
//!
//! Episode seeds come from the actor's own stream (`seed`, actor id, episode number), and action
//! sampling from a seeded RNG: one actor's run is reproducible for given weights. In lockstep
//! ([`lockstep`]) both are derived from the weights version instead, so a whole run is.
//!
//! Before its first chunk the actor introduces itself to the learner ([`handshake`]).

mod handshake;
mod lockstep;

pub use handshake::HELLO_AGAIN;

use crate::network::{NetworkPolicy, WeightsSource};
use pickfleet_config::ActorConfig;
use pickfleet_metrics::ActorMetrics;
use pickfleet_nets::PolicyError;
use pickfleet_sim::policy::{Policy, PolicyFailure, stream};
use pickfleet_sim::{Env, Obs, SimError, SimRng};
use pickfleet_transport::wire::{ImageDims, StepRecord, TrajectoryChunk, WireError};
use pickfleet_transport::{ActorTransport, TransportError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the actor loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error("transport")]
    Transport(#[from] TransportError),
    #[error("simulator")]
    Sim(#[from] SimError),
    #[error("weights from the learner do not fit this policy")]
    Weights(#[from] PolicyError),
    #[error("policy")]
    Policy(#[source] PolicyFailure),
    #[error("trajectory chunk")]
    Wire(#[from] WireError),
    /// The learner refused this actor's Hello: a permanent mismatch (restarting the actor with
    /// the same configuration would be refused again).
    #[error("refused by the learner ({reason}): {detail}")]
    Refused { reason: String, detail: String },
}

impl RolloutError {
    /// True for [`RolloutError::Refused`].
    pub fn is_refusal(&self) -> bool {
        matches!(self, RolloutError::Refused { .. })
    }
}

/// Totals of one actor's run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RolloutCounters {
    pub env_steps: u64,
    pub episodes: u64,
    pub chunks: u64,
    /// Chunks the learner did not take in time (it was away) and that were dropped.
    pub chunks_dropped: u64,
    pub picks: u64,
    /// Weights versions swapped in.
    pub weight_swaps: u64,
    /// Weights version in use.
    pub version: u64,
}

/// Steps collected for the next chunk.
#[derive(Debug, Default)]
struct Pending {
    version: u64,
    steps: Vec<StepRecord>,
    rgb: Vec<u8>,
    depth: Vec<f32>,
    valid: Vec<bool>,
}

/// One actor: environment, policy, RNGs, counters.
#[derive(Debug)]
pub struct ActorLoop {
    actor_id: u32,
    env: Env,
    policy: NetworkPolicy,
    config: ActorConfig,
    seed: u64,
    sampler: SimRng,
    counters: RolloutCounters,
    has_weights: bool,
    resets: u64,
    episode_return: f64,
    lockstep: bool,
    metrics: Option<ActorMetrics>,
}

impl ActorLoop {
    /// An actor over `env` with `net` (its trainable weights arrive from the learner), sampling
    /// its actions (or greedy, `actor.greedy`).
    pub fn new(
        actor_id: u32,
        env: Env,
        net: pickfleet_nets::PolicyNet,
        config: &ActorConfig,
        seed: u64,
    ) -> Self {
        Self {
            actor_id,
            env,
            policy: NetworkPolicy::new(net, config.greedy, format!("actor {actor_id}")),
            config: config.clone(),
            seed,
            sampler: SimRng::derive(seed, stream::ACTOR_SAMPLER + u64::from(actor_id)),
            counters: RolloutCounters::default(),
            has_weights: false,
            resets: 0,
            episode_return: 0.0,
            lockstep: false,
            metrics: None,
        }
    }

    /// Counts steps, picks, episodes, step and transport time into `metrics` while running.
    pub fn with_metrics(mut self, metrics: ActorMetrics) -> Self {
        self.metrics = Some(metrics);
        self
    }

    /// Runs in deterministic lockstep with the learner (`learner.lockstep`): see [`lockstep`].
    pub fn with_lockstep(mut self, lockstep: bool) -> Self {
        self.lockstep = lockstep;
        self
    }

    pub fn counters(&self) -> RolloutCounters {
        self.counters
    }

    /// Starts the next episode (seeded from the actor's stream), skipping any that end at once
    /// (every object fell out of the basket).
    fn reset(&mut self) -> Obs {
        loop {
            let stream = (u64::from(self.actor_id) << 40) ^ self.resets;
            self.resets += 1;
            let obs = self.env.reset(SimRng::derive(self.seed, stream).next_u64());
            if !self.env.is_done() {
                return obs;
            }
        }
    }

    /// Swaps in the newest weights if there are any newer than ours (waits up to `timeout`).
    fn refresh_weights(
        &mut self,
        transport: &mut dyn ActorTransport,
        timeout: Duration,
    ) -> Result<(), RolloutError> {
        let newer_than = self.has_weights.then_some(self.counters.version);
        let mut result = Ok(());
        let net = self.policy.net_mut();
        let got = transport.recv_weights_with(newer_than, timeout, &mut |view| {
            result = net.import_trainable(&WeightsSource(view));
        })?;
        result?;
        if let Some(version) = got {
            self.counters.version = version;
            self.counters.weight_swaps += 1;
            self.has_weights = true;
            if let Some(m) = &self.metrics {
                m.weight_version.set(version as i64);
            }
        }
        Ok(())
    }

    /// The collected steps as a chunk (`None` when there are none); empties `pending`.
    fn take_chunk(&self, pending: &mut Pending) -> Result<Option<TrajectoryChunk>, RolloutError> {
        if pending.steps.is_empty() {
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
        let taken = std::mem::take(pending);
        let chunk = TrajectoryChunk::new(
            self.actor_id,
            taken.version,
            dims,
            taken.steps,
            taken.rgb,
            taken.depth,
            taken.valid,
        )?;
        Ok(Some(chunk))
    }

    fn send(
        &mut self,
        pending: &mut Pending,
        transport: &mut dyn ActorTransport,
    ) -> Result<(), RolloutError> {
        match self.take_chunk(pending)? {
            Some(chunk) => self.send_chunk(&chunk, transport),
            None => Ok(()),
        }
    }

    /// Sends `chunk`; one the learner does not take in time is dropped and counted.
    fn send_chunk(
        &mut self,
        chunk: &TrajectoryChunk,
        transport: &mut dyn ActorTransport,
    ) -> Result<(), RolloutError> {
        match transport.send_trajectory(chunk) {
            Ok(()) => self.counters.chunks += 1,
            // The learner is away (restarting, or gone for a while): keep acting with the
            // weights we have; the chunk is lost and counted.
            Err(TransportError::SendTimeout { .. }) => {
                self.counters.chunks_dropped += 1;
                if let Some(m) = &self.metrics {
                    m.chunks_dropped.inc();
                }
                tracing::warn!(
                    "actor {}: the learner is not taking trajectories; chunk of {} steps dropped",
                    self.actor_id,
                    chunk.len()
                );
            }
            Err(e) => return Err(e.into()),
        }
        Ok(())
    }

    /// Runs `f`, adding its wall time to the transport-time metric.
    fn timed_transport<T>(&mut self, f: impl FnOnce(&mut Self) -> T) -> T {
        let started = Instant::now();
        let out = f(self);
        if let Some(m) = &self.metrics {
            m.transport_seconds.inc_by(started.elapsed().as_secs_f64());
        }
        out
    }

    /// One environment step from `obs` with the local policy, recorded into `pending` (as part
    /// of episode `episode_id`) and counted.
    fn act(
        &mut self,
        obs: &Obs,
        episode_id: u64,
        pending: &mut Pending,
    ) -> Result<pickfleet_sim::Step, RolloutError> {
        let d = self.policy.act(obs, &self.env, &mut self.sampler).map_err(RolloutError::Policy)?;
        let step = self.env.step(d.pixel)?;
        pending.rgb.extend_from_slice(&obs.rgb);
        pending.depth.extend_from_slice(&obs.depth);
        pending.valid.extend_from_slice(&obs.valid);
        pending.steps.push(StepRecord {
            episode_id,
            action_x: d.pixel.x as u32,
            action_y: d.pixel.y as u32,
            // The network policy always reports both.
            behaviour_log_prob: d.log_prob.unwrap_or_default(),
            value: d.value.unwrap_or_default(),
            reward: step.reward,
            done: step.done,
        });
        self.counters.env_steps += 1;
        self.counters.picks += u64::from(step.info.picked);
        self.episode_return += f64::from(step.reward);
        if let Some(m) = &self.metrics {
            m.env_steps.inc();
            m.picks.inc();
            m.pick_successes.inc_by(u64::from(step.info.picked));
            if step.done {
                m.episodes.inc();
                m.episode_return.observe(self.episode_return);
            }
        }
        if step.done {
            self.counters.episodes += 1;
            self.episode_return = 0.0;
        }
        Ok(step)
    }

    /// Waits for the first weights (until `stop`); false when stopped first.
    fn wait_for_first_weights(
        &mut self,
        transport: &mut dyn ActorTransport,
        stop: &AtomicBool,
    ) -> Result<bool, RolloutError> {
        while !self.has_weights {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            self.refresh_weights(transport, Duration::from_millis(200))?;
        }
        Ok(true)
    }

    /// Steps episodes until `stop` is set (or `max_steps` steps, if given), sending a chunk at
    /// every episode end and every `actor.chunk_steps` steps. Waits for the first weights.
    pub fn run(
        &mut self,
        transport: &mut dyn ActorTransport,
        stop: &AtomicBool,
        max_steps: Option<u64>,
    ) -> Result<RolloutCounters, RolloutError> {
        if !self.wait_for_first_weights(transport, stop)? || !self.handshake(transport, stop)? {
            return Ok(self.counters);
        }
        if self.lockstep {
            return self.run_lockstep(transport, stop, max_steps);
        }
        let mut pending = Pending { version: self.counters.version, ..Default::default() };
        let mut obs = self.reset();
        let mut episode_id = self.counters.episodes;
        while !stop.load(Ordering::Relaxed) && max_steps.is_none_or(|m| self.counters.env_steps < m)
        {
            let step_started = Instant::now();
            self.timed_transport(|actor| actor.answer_learner(transport))?;
            self.timed_transport(|actor| actor.refresh_weights(transport, Duration::ZERO))?;
            if pending.steps.is_empty() {
                pending.version = self.counters.version;
            }
            let step = self.act(&obs, episode_id, &mut pending)?;
            obs = step.obs;
            if step.done {
                self.timed_transport(|actor| actor.send(&mut pending, transport))?;
                obs = self.reset();
                episode_id = self.counters.episodes;
            } else if pending.steps.len() >= self.config.chunk_steps {
                self.timed_transport(|actor| actor.send(&mut pending, transport))?;
            }
            if let Some(m) = &self.metrics {
                m.step_seconds.observe(step_started.elapsed().as_secs_f64());
            }
        }
        // The learner may be gone already (the fleet is stopping): the last steps are lost then.
        if let Err(e) = self.send(&mut pending, transport) {
            let e: &(dyn std::error::Error + 'static) = &e;
            tracing::warn!(
                error = e,
                "actor {}: last chunk not sent while stopping",
                self.actor_id
            );
        }
        Ok(self.counters)
    }
}
