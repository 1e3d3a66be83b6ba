//! Lockstep (`learner.lockstep`): the actor and the learner take turns, so a whole run is
//! reproducible and a run stopped and resumed from its checkpoint ends exactly where an
//! uninterrupted one does. For weights version V the actor plays one chunk — an episode seeded by
//! (seed, actor, V), actions sampled from an RNG seeded the same way, at most `actor.chunk_steps`
//! steps — sends it and waits for version V + 1. Nothing but the weights version carries over
//! from one chunk to the next, so a restarted actor or learner picks up exactly where it was.
//!
//! While no newer weights come, the chunk is sent again every [`RESEND_AFTER`]: a learner that
//! was restarted lost it (the learner skips duplicates). The learner checkpoints every update in
//! lockstep before it publishes, so a restarted one is never behind the actor's version.

use super::slot::{Pending, SimParts};
use super::{ActorLoop, RolloutCounters, RolloutError};
use pickfleet_sim::SimRng;
use pickfleet_sim::policy::Policy;
use pickfleet_transport::ActorTransport;
use pickfleet_transport::wire::TrajectoryChunk;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long the actor waits for the next weights before sending its chunk again.
pub const RESEND_AFTER: Duration = Duration::from_secs(5);

/// Stream of the lockstep seeds (apart from the free-running actor's streams).
const LOCKSTEP_STREAM: u64 = 0x10c5_7e90_0000;

impl ActorLoop {
    /// The lockstep loop (weights are already there); see the module docs.
    pub(super) fn run_lockstep(
        &mut self,
        transport: &mut dyn ActorTransport,
        stop: &AtomicBool,
        max_steps: Option<u64>,
    ) -> Result<RolloutCounters, RolloutError> {
        while !stop.load(Ordering::Relaxed) && max_steps.is_none_or(|m| self.counters.env_steps < m)
        {
            let version = self.counters.version;
            let chunk = self.lockstep_chunk(version)?;
            if stop.load(Ordering::Relaxed) {
                break;
            }
            match self.timed_transport(|actor| actor.send_chunk(&chunk, transport)) {
                // Interrupted by the stop, or the learner stopped first: an orderly end.
                Err(_) if stop.load(Ordering::Relaxed) => break,
                other => other?,
            }
            let mut sent_at = Instant::now();
            while self.counters.version == version {
                if stop.load(Ordering::Relaxed) {
                    return Ok(self.counters);
                }
                let wait = Duration::from_millis(100);
                self.timed_transport(|actor| actor.refresh_weights(transport, wait))?;
                // A restarted learner dropped the chunk and asked for a Hello: send it again
                // now rather than after RESEND_AFTER.
                let announced = self.timed_transport(|actor| actor.answer_learner(transport))?;
                let resend = announced || sent_at.elapsed() >= RESEND_AFTER;
                if self.counters.version == version && resend {
                    tracing::debug!(version, "lockstep: no newer weights; chunk sent again");
                    self.timed_transport(|actor| actor.send_chunk(&chunk, transport))?;
                    sent_at = Instant::now();
                }
            }
        }
        Ok(self.counters)
    }

    /// The chunk of weights version `version`: a fresh episode and sampler seeded by (seed,
    /// actor, version), played until it ends or `actor.chunk_steps` steps. Lockstep has one
    /// environment (config validation refuses `actor.envs` > 1 with it).
    fn lockstep_chunk(&mut self, version: u64) -> Result<TrajectoryChunk, RolloutError> {
        let actor_stream = LOCKSTEP_STREAM + u64::from(self.actor_id);
        let mut seeds = SimRng::derive(SimRng::derive(self.seed, actor_stream).next_u64(), version);
        self.samplers[0] = SimRng::derive(seeds.next_u64(), 0);
        let reset_started = Instant::now();
        let slot = &mut self.slots[0];
        let mut parts = SimParts::default();
        loop {
            slot.begin_episode(seeds.next_u64());
            parts.add(SimParts::last_of(&slot.env));
            if !slot.env.is_done() {
                break;
            }
        }
        slot.episode_return = 0.0;
        slot.episode_id = version;
        slot.pending = Pending { version, ..Default::default() };
        self.add_env_time(reset_started.elapsed(), true, parts);
        // At least one step: actor.chunk_steps >= 2 in lockstep (config validation).
        for _ in 0..self.config.chunk_steps.max(1) {
            let step_started = Instant::now();
            let slot = &self.slots[0];
            let decision = self
                .policy
                .act(slot.env.observation(), &slot.env, &mut self.samplers[0])
                .map_err(RolloutError::Policy)?;
            self.add_inference_time(step_started.elapsed());
            let step = self.step(0, decision)?;
            if let Some(m) = &self.metrics {
                m.step_seconds.observe(step_started.elapsed().as_secs_f64());
            }
            if step.done {
                break;
            }
        }
        let chunk = self.slots[0].take_chunk(self.actor_id)?;
        Ok(chunk.expect("a lockstep chunk has at least one step"))
    }
}
