//! The actor loop (docs/architecture.md, "Data flow"): `actor.envs` simulator environments, the
//! local copy of the policy, one batched inference under no-grad for all of them per step →
//! trajectory chunks over an [`ActorTransport`]. The environments are stepped in turn, or on `actor.env_threads`
//! threads (each free thread taking the next; counting, chunks and episode ids stay on the
//! actor's thread, in environment order, so the chunks are the same on any number); each has its
//! own episodes, its own action sampler and its own chunks. Newer weights are swapped in between
//! steps (never during one); a chunk records the weights version it started with (the oldest of
//! its steps, so the learner's lag check is conservative) and every step's behaviour
//! log-probability, so the learner's ratio is exact even across a swap.
//!
//! Episode seeds come from each environment's own stream (`seed`, actor id, environment, reset
//! number; [`stream::actor_episode`]), and action sampling from a seeded RNG per environment
//! ([`stream::actor_sampler`]): one actor's run is reproducible for given weights. In lockstep
//! ([`lockstep`], one environment) both are derived from the weights version instead, so a whole
//! run is.
//!
//! Before it takes the first weights the actor introduces itself to the learner ([`handshake`]).

mod handshake;
mod labels;
mod lockstep;
mod slot;

pub use handshake::HELLO_AGAIN;

use crate::policy::{NetworkPolicy, WeightsSource};
use pickfleet_config::ActorConfig;
use pickfleet_metrics::ActorMetrics;
use pickfleet_nets::PolicyError;
use pickfleet_sim::metrics::EpisodeStats;
use pickfleet_sim::parallel::for_each_on_threads;
use pickfleet_sim::policy::{Decision, Policy, PolicyFailure, stream};
use pickfleet_sim::{Env, SimError, SimRng};
use pickfleet_transport::wire::{TrajectoryChunk, WireError};
use pickfleet_transport::{ActorTransport, TransportError};
use slot::{EnvSlot, SimParts, Stepped};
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

/// Where one actor's run spent its time, summed over the run's steps (environment steps and
/// episode starts per environment, so on several `actor.env_threads` more than the wall clock):
/// what `pickfleet bench actor` reports per environment step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LoopTimes {
    /// The batched policy inference (observations to decisions).
    pub inference: Duration,
    /// Environment steps (physics, rendering, the planner's labels), recording included.
    pub env_steps: Duration,
    /// Episode starts (the drop, the first observation and its labels).
    pub resets: Duration,
    /// Of `env_steps` and `resets`: the rigid-body physics (the re-settle after a pick, the drop).
    pub physics: Duration,
    /// Of `env_steps` and `resets`: the planner's labels of every observation
    /// (`sim.grasp.plan_labels`, or its mask).
    pub labels: Duration,
    /// Sending chunks, taking weights, answering the learner.
    pub transport: Duration,
}

/// One actor: environments, policy, RNGs, counters.
#[derive(Debug)]
pub struct ActorLoop {
    actor_id: u32,
    slots: Vec<EnvSlot>,
    /// `samplers[k]` draws the actions of `slots[k]` (one slice, as `Policy::act_batch` takes).
    samplers: Vec<SimRng>,
    policy: NetworkPolicy,
    config: ActorConfig,
    seed: u64,
    counters: RolloutCounters,
    has_weights: bool,
    /// Episodes started so far: the next episode's id (unique within the actor).
    next_episode_id: u64,
    lockstep: bool,
    metrics: Option<ActorMetrics>,
    times: LoopTimes,
}

impl ActorLoop {
    /// An actor over `envs` (at least one; `actor.envs` of them) with `net` (its trainable
    /// weights arrive from the learner), sampling its actions (or greedy, `actor.greedy`).
    pub fn new(
        actor_id: u32,
        envs: Vec<Env>,
        net: pickfleet_nets::PolicyNet,
        config: &ActorConfig,
        seed: u64,
    ) -> Self {
        assert!(!envs.is_empty(), "an actor needs at least one environment");
        let samplers = (0..envs.len() as u32)
            .map(|k| SimRng::derive(seed, stream::actor_sampler(actor_id, k)))
            .collect();
        let slots = envs.into_iter().enumerate().map(|(k, env)| EnvSlot::new(k as u32, env));
        Self {
            actor_id,
            slots: slots.collect(),
            samplers,
            policy: NetworkPolicy::new(net, config.greedy, format!("actor {actor_id}")),
            config: config.clone(),
            seed,
            counters: RolloutCounters::default(),
            has_weights: false,
            next_episode_id: 0,
            lockstep: false,
            metrics: None,
            times: LoopTimes::default(),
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

    /// Where the runs so far spent their time.
    pub fn times(&self) -> LoopTimes {
        self.times
    }

    /// Starts the next episode of environment `k` (seeded from its stream), skipping any that
    /// end at once (every object fell out of the basket).
    fn reset(&mut self, k: usize) {
        let started = Instant::now();
        let parts = self.slots[k].restart(self.seed, self.actor_id);
        self.add_env_time(started.elapsed(), true, parts);
        self.number_episode(k);
    }

    /// Counts one environment's step, or episode start (`start`), that took `time`, with the
    /// simulator's account of it, into the loop's times and the metrics.
    fn add_env_time(&mut self, time: Duration, start: bool, parts: SimParts) {
        if start {
            self.times.resets += time;
        } else {
            self.times.env_steps += time;
        }
        self.times.physics += parts.physics;
        self.times.labels += parts.labels;
        if let Some(m) = &self.metrics {
            m.env_seconds.inc_by(time.as_secs_f64());
            m.physics_seconds.inc_by(parts.physics.as_secs_f64());
            m.labels_seconds.inc_by(parts.labels.as_secs_f64());
        }
    }

    /// Counts a policy inference that took `time`.
    fn add_inference_time(&mut self, time: Duration) {
        self.times.inference += time;
        if let Some(m) = &self.metrics {
            m.inference_seconds.inc_by(time.as_secs_f64());
        }
    }

    /// Gives environment `k`'s new episode the actor's next episode id.
    fn number_episode(&mut self, k: usize) {
        self.slots[k].episode_id = self.next_episode_id;
        self.next_episode_id += 1;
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

    /// Sends environment `k`'s collected steps as a chunk, if it has any.
    fn send(&mut self, k: usize, transport: &mut dyn ActorTransport) -> Result<(), RolloutError> {
        match self.slots[k].take_chunk(self.actor_id)? {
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
        let elapsed = started.elapsed();
        self.times.transport += elapsed;
        if let Some(m) = &self.metrics {
            m.transport_seconds.inc_by(elapsed.as_secs_f64());
        }
        out
    }

    /// Steps environment `k` with `decision` (drawn from the policy's first acted mask, see
    /// [`NetworkPolicy::acted_masks`]), records the step into its chunk and counts it.
    fn step(&mut self, k: usize, decision: Decision) -> Result<pickfleet_sim::Step, RolloutError> {
        let started = Instant::now();
        let mask = self.policy.acted_masks().first().cloned().flatten();
        let step = self.slots[k].step(&decision, mask.as_deref())?;
        self.add_env_time(started.elapsed(), false, SimParts::last_of(&self.slots[k].env));
        let finished = step
            .done
            .then(|| (self.slots[k].episode_return, self.slots[k].env.episode_stats().clone()));
        self.count(&step, finished.as_ref());
        Ok(step)
    }

    /// Steps every environment with its decision (on `actor.env_threads` threads), starting the
    /// next episode of each that ended; nothing else is touched until all are done.
    fn step_all(&mut self, decisions: Vec<Decision>) -> Result<Vec<Stepped>, RolloutError> {
        let (seed, actor_id) = (self.seed, self.actor_id);
        let mut masks = self.policy.acted_masks().to_vec();
        masks.resize(decisions.len(), None);
        let mut work: Vec<_> = self
            .slots
            .iter_mut()
            .zip(decisions)
            .zip(masks)
            .map(|((s, d), m)| (s, d, m, None))
            .collect();
        for_each_on_threads(
            &mut work,
            self.config.env_threads,
            |_, (slot, decision, mask, out)| {
                *out = Some(slot.step_and_restart(decision, mask.as_deref(), seed, actor_id)?);
                Ok::<(), RolloutError>(())
            },
        )?;
        let stepped: Vec<Stepped> = work.into_iter().filter_map(|(_, _, _, out)| out).collect();
        for s in &stepped {
            self.add_env_time(s.step_time, false, s.step_parts);
            if s.step.done {
                self.add_env_time(s.restart_time, true, s.restart_parts);
            }
        }
        Ok(stepped)
    }

    /// Counts one environment step (and the episode it ended, with its return and statistics).
    fn count(&mut self, step: &pickfleet_sim::Step, finished: Option<&(f64, EpisodeStats)>) {
        self.counters.env_steps += 1;
        self.counters.picks += u64::from(step.info.picked);
        if let Some(m) = &self.metrics {
            m.env_steps.inc();
            m.picks.inc();
            m.pick_successes.inc_by(u64::from(step.info.picked));
            if let Some((episode_return, stats)) = finished {
                m.episodes.inc();
                m.episode_return.observe(*episode_return);
                m.objects_lost_in_drop.inc_by(stats.lost_in_drop as u64);
                m.objects_lost_in_picking.inc_by(stats.lost_in_picking as u64);
            }
        }
        if step.done {
            self.counters.episodes += 1;
        }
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
            match self.refresh_weights(transport, Duration::from_millis(200)) {
                Err(RolloutError::Transport(_)) if stop.load(Ordering::Relaxed) => {
                    return Ok(false);
                }
                other => other?,
            }
        }
        Ok(true)
    }

    /// Steps episodes until `stop` is set (or about `max_steps` steps, if given: the last batched
    /// step may add up to `actor.envs` − 1 more), sending an environment's chunk at each of its
    /// episode ends and every `actor.chunk_steps` of its steps. Introduces itself to the
    /// learner, then waits for the first weights.
    pub fn run(
        &mut self,
        transport: &mut dyn ActorTransport,
        stop: &AtomicBool,
        max_steps: Option<u64>,
    ) -> Result<RolloutCounters, RolloutError> {
        // The Hello first: weights of another policy shape would not import.
        if !self.handshake(transport, stop)? || !self.wait_for_first_weights(transport, stop)? {
            return Ok(self.counters);
        }
        if self.lockstep {
            return self.run_lockstep(transport, stop, max_steps);
        }
        // A later call goes on with the episodes the last one left (the bench times the loop
        // this way, after its warm-up): only an environment with no episode under way starts one.
        for k in 0..self.slots.len() {
            self.slots[k].pending.version = self.counters.version;
            if self.slots[k].resets == 0 || self.slots[k].env.is_done() {
                self.reset(k);
            }
        }
        'run: while !stop.load(Ordering::Relaxed)
            && max_steps.is_none_or(|m| self.counters.env_steps < m)
        {
            let step_started = Instant::now();
            self.timed_transport(|actor| actor.answer_learner(transport))?;
            self.timed_transport(|actor| actor.refresh_weights(transport, Duration::ZERO))?;
            for slot in &mut self.slots {
                if slot.pending.steps.is_empty() {
                    slot.pending.version = self.counters.version;
                }
            }
            // One inference for every environment.
            let inference_started = Instant::now();
            let envs: Vec<&Env> = self.slots.iter().map(|s| &s.env).collect();
            let decisions =
                self.policy.act_batch(&envs, &mut self.samplers).map_err(RolloutError::Policy)?;
            self.add_inference_time(inference_started.elapsed());
            let stepped = self.step_all(decisions)?;
            for (k, s) in stepped.iter().enumerate() {
                self.count(&s.step, s.finished.as_ref());
                if s.step.done {
                    self.number_episode(k);
                }
            }
            // Chunks go out in environment order, after every environment has stepped.
            for (k, s) in stepped.iter().enumerate() {
                let full =
                    s.step.done || self.slots[k].pending.steps.len() >= self.config.chunk_steps;
                if full && !self.send_unless_stopping(k, transport, stop)? {
                    break 'run;
                }
            }
            if let Some(m) = &self.metrics {
                let per_step = step_started.elapsed().as_secs_f64() / self.slots.len() as f64;
                for _ in 0..self.slots.len() {
                    m.step_seconds.observe(per_step);
                }
            }
        }
        // Stopping, the learner may be gone already: the last steps are not sent (they would
        // wait for a learner that is not coming).
        for k in 0..self.slots.len() {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            if let Err(e) = self.send(k, transport) {
                let e: &(dyn std::error::Error + 'static) = &e;
                tracing::warn!(error = e, "actor {}: last chunk not sent", self.actor_id);
            }
        }
        Ok(self.counters)
    }

    /// Sends environment `k`'s pending chunk unless the actor is stopping; false when it is. A send that a
    /// stop interrupts (Ctrl-C wakes a send blocked on the learner's full queue, which iceoryx2
    /// reports as an internal error), or that fails because the learner stopped first, is the
    /// fleet's orderly end, not an error: the chunk is dropped.
    fn send_unless_stopping(
        &mut self,
        k: usize,
        transport: &mut dyn ActorTransport,
        stop: &AtomicBool,
    ) -> Result<bool, RolloutError> {
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        match self.timed_transport(|actor| actor.send(k, transport)) {
            Ok(()) => Ok(true),
            Err(e) if stop.load(Ordering::Relaxed) => {
                tracing::debug!("actor {}: stopping; chunk dropped: {e}", self.actor_id);
                Ok(false)
            }
            Err(e) => Err(e),
        }
    }
}
