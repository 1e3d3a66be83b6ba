//! The learner loop over a [`LearnerTransport`]: Hellos answered and chunks checked by the
//! [`Admission`], trajectory chunks → batcher (lag check) →
//! update → versioned weights broadcast to every actor, checkpoints by count and by time (a
//! failed one logged and counted, training goes on: [`super::saves`]), and a report per update
//! for the caller (progress bar, evaluation, learning curve).

use super::batch::{Batcher, Offer};
use super::saves::{SaveMetrics, Saves};
use super::update::{Trainer, UpdateStats};
use crate::admission::{Admission, Admitted, learner_spec};
use pickfleet_config::Config;
use pickfleet_metrics::curve::CurvePoint;
use pickfleet_nets::PolicyError;
use pickfleet_nets::checkpoint::{Checkpoint, CheckpointError, CheckpointState, CheckpointStore};
use pickfleet_transport::wire::{Control, TrajectoryChunk};
use pickfleet_transport::{LearnerTransport, PeerEvent, TransportError, TransportMetrics};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the learner loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error("transport")]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("policy")]
    Policy(#[from] PolicyError),
    #[error("cannot restore checkpoint")]
    Restore(#[source] pickfleet_nets::WeightsError),
}

/// Running totals of the loop.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LearnerCounters {
    /// Weights version (one per update).
    pub version: u64,
    pub updates: u64,
    /// Environment steps received (accepted or dropped).
    pub env_steps: u64,
    /// Episodes that ended in the received chunks.
    pub episodes: u64,
    pub dropped_chunks: u64,
    pub dropped_steps: u64,
    /// Actors the transport reports alive.
    pub actors_alive: u64,
}

/// What the caller learns after every update.
#[derive(Debug, Clone)]
pub struct UpdateReport {
    pub counters: LearnerCounters,
    pub stats: UpdateStats,
    /// Mean return of the episodes that ended since the previous report (None if none did).
    pub mean_return: Option<f64>,
    /// Seconds the update took.
    pub update_secs: f64,
    /// Seconds publishing the new weights took (None: not published after this update, see
    /// `learner.broadcast_every`).
    pub broadcast_secs: Option<f64>,
    /// Policy lag (learner version − chunk version) of every chunk received since the
    /// previous report, kept or dropped.
    pub chunk_lags: Vec<u64>,
}

impl UpdateReport {
    /// This update's point of the learning curve (env steps, updates, training return, losses;
    /// no evaluation): what `curve.csv` records, in a fleet and in `pickfleet train` alike.
    pub fn curve_point(&self) -> CurvePoint {
        CurvePoint {
            env_steps: self.counters.env_steps,
            updates: self.counters.updates,
            train_return: self.mean_return,
            policy_loss: Some(self.stats.policy_loss),
            value_loss: Some(self.stats.value_loss),
            entropy: Some(self.stats.entropy),
            ..Default::default()
        }
    }
}

/// The learner: a trainer, a batcher, counters and where checkpoints go.
#[derive(Debug)]
pub struct LearnerLoop {
    pub trainer: Trainer,
    batcher: Batcher,
    config: Config,
    saves: Saves,
    counters: LearnerCounters,
    episode_returns: std::collections::BTreeMap<(u32, u64), f64>,
    admission: Admission,
}

/// What one receive brought.
enum Arrival {
    /// A chunk the admission let through.
    Chunk(TrajectoryChunk),
    /// A Hello answered, or a chunk dropped with a request to send to its actor.
    Answer(Control),
    /// A chunk dropped.
    Dropped,
}

impl LearnerLoop {
    /// A learner at version 0 writing checkpoints to `config.checkpoint.dir`.
    pub fn new(trainer: Trainer, config: &Config) -> Self {
        let l = &config.learner;
        let spec = learner_spec(&trainer.policy, &config.sim);
        Self {
            admission: Admission::new(spec, TransportMetrics::unregistered())
                .with_max_actors(config.transport.max_actors),
            trainer,
            batcher: Batcher::new(l.gamma, l.gae_lambda, l.max_policy_lag),
            saves: Saves::new(CheckpointStore::new(&config.checkpoint.dir, config.checkpoint.keep)),
            config: config.clone(),
            counters: LearnerCounters::default(),
            episode_returns: Default::default(),
        }
    }

    pub fn counters(&self) -> LearnerCounters {
        self.counters
    }

    /// Counts the handshake's refusals into `metrics` (the process's registered families).
    pub fn with_transport_metrics(mut self, metrics: TransportMetrics) -> Self {
        self.admission.set_metrics(metrics);
        self
    }

    /// Counts checkpoints written and failed saves into `metrics`.
    pub fn with_checkpoint_metrics(mut self, metrics: SaveMetrics) -> Self {
        self.saves.set_metrics(metrics);
        self
    }

    /// Who may send chunks.
    pub fn admission(&self) -> &Admission {
        &self.admission
    }

    /// Waits up to `timeout` for a message: a Hello is answered, a chunk checked. Returns the
    /// chunk to train on, if one came and passed.
    fn receive(
        &mut self,
        transport: &mut dyn LearnerTransport,
        timeout: Duration,
    ) -> Result<Option<TrajectoryChunk>, LearnerError> {
        let admission = &mut self.admission;
        let mut arrival = None;
        transport.recv_with(timeout, &mut |incoming| {
            arrival = Some(match admission.admit(incoming) {
                Admitted::Chunk(view) => Arrival::Chunk(view.to_owned()),
                Admitted::Answer(answer) => Arrival::Answer(answer),
                Admitted::Dropped => Arrival::Dropped,
            });
        })?;
        match arrival {
            Some(Arrival::Chunk(chunk)) => Ok(Some(chunk)),
            Some(Arrival::Answer(answer)) => {
                // The actor asks again when an answer does not arrive: not worth stopping for.
                if let Err(e) = transport.send_control(&answer) {
                    tracing::warn!("could not answer actor {}: {e}", answer.to);
                }
                Ok(None)
            }
            Some(Arrival::Dropped) | None => Ok(None),
        }
    }

    /// Resumes from the newest whole checkpoint in the store, if any; returns its path.
    pub fn resume(&mut self) -> Result<Option<std::path::PathBuf>, LearnerError> {
        let Some(loaded) = self.saves.store.load_latest()? else { return Ok(None) };
        for skipped in &loaded.skipped {
            tracing::warn!("skipped damaged checkpoint: {skipped}");
        }
        let ck = &loaded.checkpoint;
        let counter = |k: &str| ck.state.counters.get(k).copied().unwrap_or(0);
        let rng = ck.state.rng.first().copied().unwrap_or(0);
        self.trainer
            .restore(&loaded.path, &ck.weights, &ck.optimizer, counter("adam_step") as i64, rng)
            .map_err(LearnerError::Restore)?;
        self.counters = LearnerCounters {
            version: ck.state.version,
            updates: ck.state.updates,
            env_steps: ck.state.env_steps,
            episodes: counter("episodes"),
            dropped_chunks: counter("dropped_chunks"),
            dropped_steps: counter("dropped_steps"),
            actors_alive: self.counters.actors_alive,
        };
        self.batcher.dropped_chunks = self.counters.dropped_chunks;
        self.batcher.dropped_steps = self.counters.dropped_steps;
        Ok(Some(loaded.path))
    }

    /// Writes a checkpoint of the current state; returns its directory.
    pub fn checkpoint(&self) -> Result<std::path::PathBuf, LearnerError> {
        Ok(self.saves.store.save(&self.checkpoint_data())?)
    }

    /// Writes a checkpoint of the current state as the loop does: a failure is logged and
    /// counted, not returned ([`Saves::save`]).
    fn save_checkpoint(&mut self) -> Option<std::path::PathBuf> {
        let data = self.checkpoint_data();
        self.saves.save(&data)
    }

    /// The current state in checkpoint form (copied out of the networks).
    fn checkpoint_data(&self) -> Checkpoint {
        let (optimizer, adam_step) = self.trainer.optimizer_state();
        let c = self.counters;
        let counters = [
            ("adam_step", adam_step as u64),
            ("episodes", c.episodes),
            ("dropped_chunks", c.dropped_chunks),
            ("dropped_steps", c.dropped_steps),
        ];
        Checkpoint {
            weights: self.trainer.weights(),
            optimizer,
            state: CheckpointState {
                version: c.version,
                updates: c.updates,
                env_steps: c.env_steps,
                counters: counters.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
                rng: vec![self.trainer.rng_state()],
                cods_sha256: self.trainer.policy.cods_hash().to_string(),
            },
            config_toml: self.config.to_toml(),
        }
    }

    fn publish(&self, transport: &mut dyn LearnerTransport) -> Result<(), LearnerError> {
        let weights =
            crate::broadcast::weights_message(&self.trainer.policy, self.counters.version)?;
        transport.publish_weights(&weights)?;
        Ok(())
    }

    /// Whether `chunk` is taken: in lockstep only a chunk made with the current weights is (a
    /// resent duplicate, or one from before a restart, is skipped without counting).
    fn wanted(&self, chunk: &pickfleet_transport::wire::TrajectoryChunk) -> bool {
        let current = chunk.policy_version == self.counters.version;
        if self.config.learner.lockstep && !current {
            tracing::debug!(
                actor = chunk.actor_id,
                chunk_version = chunk.policy_version,
                version = self.counters.version,
                "lockstep: skipped a chunk not made with the current weights"
            );
        }
        current || !self.config.learner.lockstep
    }

    /// Runs until `stop` is set, `learner.total_env_steps` (if not 0) have been received or
    /// `learner.max_secs` (if not 0) have passed, calling `on_update` after every update.
    /// Weights go out at the start and after every `learner.broadcast_every` updates;
    /// checkpoints by count and time, and at the end.
    pub fn run(
        &mut self,
        transport: &mut dyn LearnerTransport,
        stop: &AtomicBool,
        on_update: &mut dyn FnMut(&LearnerLoop, &UpdateReport),
    ) -> Result<LearnerCounters, LearnerError> {
        let total = self.config.learner.total_env_steps;
        let ck = self.config.checkpoint.clone();
        let mut last_checkpoint = Instant::now();
        let started_at = Instant::now();
        let max_secs = self.config.learner.max_secs;
        let lockstep = self.config.learner.lockstep;
        let out_of_time = || max_secs > 0 && started_at.elapsed().as_secs() >= max_secs;
        let mut since_report = (0.0f64, 0u64);
        let mut chunk_lags = Vec::new();
        self.publish(transport)?;
        while !stop.load(Ordering::Relaxed)
            && (total == 0 || self.counters.env_steps < total)
            && !out_of_time()
        {
            for event in transport.poll_peers()? {
                tracing::debug!(?event, "actor");
                match event {
                    PeerEvent::Joined(_) => self.counters.actors_alive += 1,
                    PeerEvent::Left(id) => {
                        self.admission.left(id);
                        self.counters.actors_alive = self.counters.actors_alive.saturating_sub(1)
                    }
                }
            }
            let Some(chunk) = self.receive(transport, Duration::from_millis(100))? else {
                continue;
            };
            if !self.wanted(&chunk) {
                continue;
            }
            self.counters.env_steps += chunk.len() as u64;
            for step in &chunk.steps {
                let key = (chunk.actor_id, step.episode_id);
                *self.episode_returns.entry(key).or_default() += f64::from(step.reward);
                if step.done {
                    self.counters.episodes += 1;
                    since_report.0 += self.episode_returns.remove(&key).unwrap_or(0.0);
                    since_report.1 += 1;
                }
            }
            chunk_lags.push(self.counters.version.saturating_sub(chunk.policy_version));
            if let Offer::TooOld { lag } = self.batcher.offer(chunk, self.counters.version) {
                tracing::debug!(lag, "dropped a lagging chunk");
            }
            self.counters.dropped_chunks = self.batcher.dropped_chunks;
            self.counters.dropped_steps = self.batcher.dropped_steps;
            // Lockstep trains on each chunk as it comes (the actor waits for the result).
            let batch_steps = if lockstep { 1 } else { self.config.learner.batch_steps };
            let Some(batch) = self.batcher.take(batch_steps) else { continue };
            let started = Instant::now();
            // A stop abandons the update between minibatches (an update takes seconds): the
            // final checkpoint then holds the state from before it, the last finished update.
            let before = self.checkpoint_data();
            let Some(stats) = self.trainer.update_until(&batch, stop) else {
                tracing::info!(
                    "stopping: the update in progress was abandoned; checkpoint at version {}",
                    self.counters.version
                );
                self.saves.save(&before);
                return Ok(self.counters);
            };
            self.counters.updates += 1;
            self.counters.version += 1;
            let update_secs = started.elapsed().as_secs_f64();
            // Lockstep checkpoints every update, before the actor sees the new weights: a
            // learner killed at any point resumes at the actor's version or one ahead of it.
            if lockstep {
                self.save_checkpoint();
                last_checkpoint = Instant::now();
            }
            let broadcast_secs =
                if self.counters.updates.is_multiple_of(self.config.learner.broadcast_every) {
                    let broadcast_started = Instant::now();
                    self.publish(transport)?;
                    Some(broadcast_started.elapsed().as_secs_f64())
                } else {
                    None
                };
            let by_count =
                ck.every_updates > 0 && self.counters.updates.is_multiple_of(ck.every_updates);
            let by_time = ck.every_secs > 0 && last_checkpoint.elapsed().as_secs() >= ck.every_secs;
            if !lockstep && (by_count || by_time) {
                if let Some(path) = self.save_checkpoint() {
                    tracing::debug!(path = %path.display(), "checkpoint");
                }
                last_checkpoint = Instant::now();
            }
            let mean_return = (since_report.1 > 0).then(|| since_report.0 / since_report.1 as f64);
            since_report = (0.0, 0);
            let report = UpdateReport {
                counters: self.counters,
                stats,
                mean_return,
                update_secs,
                broadcast_secs,
                chunk_lags: std::mem::take(&mut chunk_lags),
            };
            on_update(self, &report);
        }
        self.save_checkpoint();
        Ok(self.counters)
    }
}
