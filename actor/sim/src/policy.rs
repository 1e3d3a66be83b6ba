//! The policy seam and the one evaluation loop.
//!
//! [`Policy`] is what every picker implements: the random and heuristic baselines here, the
//! network policy in `pickfleet-actor`, and privileged pickers (the oracle) that query the
//! simulator itself. `act` gets the observation *and* the environment: ordinary policies read
//! only the observation; a privileged one may ask the [`Env`] what a cell would do.
//!
//! [`evaluate`] is the only episode loop of an evaluation: `pickfleet eval` (every `--policy`),
//! the periodic evaluation during training and the fleet's evaluator all call it, so a number
//! means the same thing wherever it was measured. Episode `i` is reset with seed `spec.seed + i`
//! and the policy's random draws come from [`stream::EVAL_POLICY`] of that seed, so every policy
//! meets the same bins. [`evaluate_observed`] is the same loop with an [`EvalObserver`] shown
//! every decision and step (what `pickfleet replay` and `eval --gallery` draw).

use crate::config::SimConfig;
use crate::env::{Env, Obs, Pixel, Step};
use crate::heuristics;
use crate::metrics::{EpisodeStats, Metrics};
use crate::rng::SimRng;
use crate::{SimError, Split};

/// An error a policy reports (a network that failed to run, a privileged query that failed).
pub type PolicyFailure = Box<dyn std::error::Error + Send + Sync>;

/// The labels of the random streams derived from a seed; one place for each, so no two uses
/// collide and every user of a stream draws the same numbers.
pub mod stream {
    /// A policy's draws during an evaluation episode (sampling, heuristic tie-breaks).
    pub const EVAL_POLICY: u64 = 0xe7a1;
    /// An actor's action sampler (`+ actor id`; see [`actor_sampler`]).
    pub const ACTOR_SAMPLER: u64 = 0xac70_0000;
    /// Multi-view capture: the camera poses of a static scene.
    pub const CAPTURE_POSES: u64 = 0x7e47;
    /// Multi-view capture: the textures of a static scene.
    pub const CAPTURE_TEXTURES: u64 = 0x51e3;
    /// The cells an actor's environment samples for the planner to label
    /// (`sim.grasp.label_sample`), derived from each episode's seed.
    pub const LABEL_SAMPLE: u64 = 0x1abe_15a3;

    /// The action sampler of environment `env` of actor `actor` (environment 0: the stream a
    /// single-environment actor always used). `env` < `ActorConfig::MAX_ENVS` (256) keeps the
    /// streams of different environments apart.
    pub fn actor_sampler(actor: u32, env: u32) -> u64 {
        ACTOR_SAMPLER + u64::from(actor) + (u64::from(env) << 32)
    }

    /// The episode seed stream of environment `env` of actor `actor` at its `reset`-th reset
    /// (environment 0: what a single-environment actor always used).
    pub fn actor_episode(actor: u32, env: u32, reset: u64) -> u64 {
        (u64::from(actor) << 40) ^ (u64::from(env) << 32) ^ reset
    }
}

/// What a policy decided for one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The action-map cell to pick at.
    pub pixel: Pixel,
    /// log π(pixel | obs), for policies that define a distribution (the network).
    pub log_prob: Option<f32>,
    /// The critic's value of `obs`, for actor-critic policies.
    pub value: Option<f32>,
    /// The distribution `pixel` came from, one probability per action-map cell (row-major):
    /// over the mask the policy acted on, which may be narrower than `obs.valid` (a greedy
    /// policy's retries, a safety head). For policies that define one (the network).
    pub probs: Option<Vec<f32>>,
}

impl Decision {
    /// A decision with no distribution or value behind it (baselines, oracle).
    pub fn at(pixel: Pixel) -> Self {
        Self { pixel, log_prob: None, value: None, probs: None }
    }
}

/// A picker. `env` is the environment `obs` came from; only privileged policies look at it.
pub trait Policy {
    /// The name reports use (`random`, `heuristic:flattest`, `oracle`, a checkpoint, …).
    fn name(&self) -> String;

    /// The decision for `obs`. `rng` is this episode's stream for the policy's own draws.
    fn act(&mut self, obs: &Obs, env: &Env, rng: &mut SimRng) -> Result<Decision, PolicyFailure>;

    /// Decisions for several environments at once (multi-env actors batch one inference over
    /// them). `rngs[i]` belongs to `envs[i]`. The default decides one after another.
    fn act_batch(
        &mut self,
        envs: &[&Env],
        rngs: &mut [SimRng],
    ) -> Result<Vec<Decision>, PolicyFailure> {
        envs.iter()
            .zip(rngs.iter_mut())
            .map(|(env, rng)| self.act(env.observation(), env, rng))
            .collect()
    }

    /// Called by [`evaluate`] when an episode has ended, with the environment as it ended
    /// (policies that keep per-episode diagnostics close them here). The default does nothing.
    fn end_episode(&mut self, env: &Env) {
        let _ = env;
    }
}

/// A uniformly random valid cell.
#[derive(Debug, Clone, Copy, Default)]
pub struct RandomPolicy;

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }
    fn act(&mut self, obs: &Obs, _env: &Env, rng: &mut SimRng) -> Result<Decision, PolicyFailure> {
        Ok(Decision::at(heuristics::random_valid(obs, rng)))
    }
}

/// The heuristic baselines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heuristic {
    /// Lowest depth variance in a cup-sized window (ARC 2017 suction baseline).
    Flattest,
    /// Nearest the camera.
    Highest,
}

impl Policy for Heuristic {
    fn name(&self) -> String {
        match self {
            Heuristic::Flattest => "heuristic:flattest".into(),
            Heuristic::Highest => "heuristic:highest".into(),
        }
    }
    fn act(&mut self, obs: &Obs, _env: &Env, rng: &mut SimRng) -> Result<Decision, PolicyFailure> {
        Ok(Decision::at(match self {
            Heuristic::Flattest => heuristics::flattest_patch(obs, rng),
            Heuristic::Highest => heuristics::highest_point(obs, rng),
        }))
    }
}

/// One evaluation: `episodes` bins of `objects` objects from `split`, seeds `seed..`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalSpec {
    /// Object split.
    pub split: Split,
    /// Objects dropped per episode.
    pub objects: usize,
    /// Episodes.
    pub episodes: usize,
    /// Episode `i` uses seed `seed + i`.
    pub seed: u64,
}

/// Why an evaluation stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The environment could not be built or refused a step.
    #[error("simulator")]
    Sim(#[from] SimError),
    /// The policy failed.
    #[error("policy {policy}")]
    Policy {
        /// The policy's name.
        policy: String,
        /// What it reported.
        #[source]
        source: PolicyFailure,
    },
}

/// What [`evaluate_observed`] shows around every step of its episodes: replays, galleries of
/// failures. The loop calls it; it cannot change what the loop does. Every method does nothing
/// by default.
pub trait EvalObserver {
    /// Episode `episode` was reset with `seed`; `env` shows its first observation.
    fn episode_started(&mut self, episode: usize, seed: u64, env: &Env) {
        let _ = (episode, seed, env);
    }
    /// The policy chose `decision` on `env`'s current observation (before the step).
    fn decided(&mut self, env: &Env, decision: &Decision) {
        let _ = (env, decision);
    }
    /// `env` took the step and reported `step` (`env` is after the step).
    fn stepped(&mut self, env: &Env, step: &Step) {
        let _ = (env, step);
    }
}

/// Observes nothing.
impl EvalObserver for () {}

/// Plays `spec.episodes` episodes with `policy` and aggregates the paper's metrics.
/// `on_episode(i, stats)` is called after each episode (progress bars, logs).
pub fn evaluate(
    policy: &mut dyn Policy,
    sim: &SimConfig,
    spec: &EvalSpec,
    on_episode: impl FnMut(usize, &EpisodeStats),
) -> Result<Metrics, EvalError> {
    evaluate_observed(policy, sim, spec, &mut (), on_episode)
}

/// [`evaluate`], with `observer` shown every reset, decision and step.
pub fn evaluate_observed(
    policy: &mut dyn Policy,
    sim: &SimConfig,
    spec: &EvalSpec,
    observer: &mut dyn EvalObserver,
    mut on_episode: impl FnMut(usize, &EpisodeStats),
) -> Result<Metrics, EvalError> {
    let mut env = Env::new(sim, spec.split)?;
    let mut episodes = Vec::with_capacity(spec.episodes);
    for e in 0..spec.episodes {
        let seed = spec.seed.wrapping_add(e as u64);
        env.reset_with(seed, spec.objects);
        observer.episode_started(e, seed, &env);
        let mut rng = SimRng::derive(seed, stream::EVAL_POLICY);
        while !env.is_done() {
            let decision = policy
                .act(env.observation(), &env, &mut rng)
                .map_err(|source| EvalError::Policy { policy: policy.name(), source })?;
            observer.decided(&env, &decision);
            let step = env.step(decision.pixel)?;
            observer.stepped(&env, &step);
        }
        policy.end_episode(&env);
        on_episode(e, env.episode_stats());
        episodes.push(env.episode_stats().clone());
    }
    Ok(Metrics::from_episodes(&episodes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> SimConfig {
        let mut c = SimConfig::default();
        c.camera.resolution = 32;
        c.num_objects = 2;
        c
    }

    #[test]
    fn evaluation_is_deterministic_and_counts_every_episode() {
        let spec = EvalSpec { split: Split::Train, objects: 2, episodes: 3, seed: 7 };
        let mut seen = 0;
        let a = evaluate(&mut Heuristic::Flattest, &tiny(), &spec, |_, _| seen += 1).unwrap();
        let b = evaluate(&mut Heuristic::Flattest, &tiny(), &spec, |_, _| {}).unwrap();
        assert_eq!(seen, 3);
        assert_eq!(a.episodes, 3);
        assert_eq!(a, b);
    }

    #[test]
    fn a_failing_policy_is_reported_by_name() {
        struct Broken;
        impl Policy for Broken {
            fn name(&self) -> String {
                "broken".into()
            }
            fn act(&mut self, _: &Obs, _: &Env, _: &mut SimRng) -> Result<Decision, PolicyFailure> {
                Err("no weights".into())
            }
        }
        let spec = EvalSpec { split: Split::Train, objects: 1, episodes: 1, seed: 0 };
        let err = evaluate(&mut Broken, &tiny(), &spec, |_, _| {}).unwrap_err();
        assert!(matches!(err, EvalError::Policy { ref policy, .. } if policy == "broken"));
    }
}
