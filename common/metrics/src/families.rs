//! The metric families of the actor, learner and evaluator processes. Each process
//! registers its family set once in its registry and updates the handles (cheap clones of
//! atomics) from its loop. The transport's own counters are in `pickfleet_transport::TransportMetrics`.

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use std::sync::atomic::AtomicU64;

/// A gauge holding an f64 (losses, seconds).
pub type FloatGauge = Gauge<f64, AtomicU64>;

/// `pickfleet_actor_*`: what one actor process did.
#[derive(Debug, Clone)]
pub struct ActorMetrics {
    /// `pickfleet_actor_env_steps_total`: environment steps taken.
    pub env_steps: Counter,
    /// `pickfleet_actor_picks_total`: pick attempts (every step is one).
    pub picks: Counter,
    /// `pickfleet_actor_pick_successes_total`: picks that lifted an object out.
    pub pick_successes: Counter,
    /// `pickfleet_actor_episodes_total`: episodes finished.
    pub episodes: Counter,
    /// `pickfleet_actor_episode_return`: return of each finished episode.
    pub episode_return: Histogram,
    /// `pickfleet_actor_step_seconds`: wall time of one env step with policy inference.
    pub step_seconds: Histogram,
    /// `pickfleet_actor_transport_seconds_total`: time spent sending chunks and taking weights.
    pub transport_seconds: Counter<f64, AtomicU64>,
    /// `pickfleet_actor_inference_seconds_total`: time in the batched policy inference.
    pub inference_seconds: Counter<f64, AtomicU64>,
    /// `pickfleet_actor_env_seconds_total`: time in the environments' steps and episode starts,
    /// summed over environments (more than the wall clock on several `actor.env_threads`).
    pub env_seconds: Counter<f64, AtomicU64>,
    /// `pickfleet_actor_physics_seconds_total`: of the environments' time, the rigid-body
    /// physics (the drop of an episode start, the re-settle after a pick).
    pub physics_seconds: Counter<f64, AtomicU64>,
    /// `pickfleet_actor_labels_seconds_total`: of the environments' time, the planner's labels
    /// (or valid mask) of every observation.
    pub labels_seconds: Counter<f64, AtomicU64>,
    /// `pickfleet_actor_weight_version`: the weights version in use.
    pub weight_version: Gauge,
    /// `pickfleet_actor_chunks_dropped_total`: chunks the learner did not take in time.
    pub chunks_dropped: Counter,
    /// `pickfleet_actor_objects_lost_in_drop_total`: objects that left the basket while the
    /// episode's objects were dropped (counted when the episode ends).
    pub objects_lost_in_drop: Counter,
    /// `pickfleet_actor_objects_lost_in_picking_total`: objects that left the basket while
    /// picking (a re-settle pushed them out; counted when the episode ends).
    pub objects_lost_in_picking: Counter,
}

impl ActorMetrics {
    /// Registers the actor families in `registry`.
    pub fn register(registry: &mut Registry) -> Self {
        let metrics = Self {
            env_steps: Counter::default(),
            picks: Counter::default(),
            pick_successes: Counter::default(),
            episodes: Counter::default(),
            episode_return: Histogram::new([-1.5, -1.0, -0.5, 0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0]),
            step_seconds: Histogram::new(exponential_buckets(0.0005, 2.0, 14)),
            transport_seconds: Counter::default(),
            inference_seconds: Counter::default(),
            env_seconds: Counter::default(),
            physics_seconds: Counter::default(),
            labels_seconds: Counter::default(),
            weight_version: Gauge::default(),
            chunks_dropped: Counter::default(),
            objects_lost_in_drop: Counter::default(),
            objects_lost_in_picking: Counter::default(),
        };
        let r = registry;
        r.register(
            "pickfleet_actor_objects_lost_in_drop",
            "Objects that left the basket while an episode's objects were dropped",
            metrics.objects_lost_in_drop.clone(),
        );
        r.register(
            "pickfleet_actor_objects_lost_in_picking",
            "Objects that left the basket while picking",
            metrics.objects_lost_in_picking.clone(),
        );
        r.register(
            "pickfleet_actor_chunks_dropped",
            "Trajectory chunks dropped because the learner did not take them in time",
            metrics.chunks_dropped.clone(),
        );
        r.register(
            "pickfleet_actor_env_steps",
            "Environment steps taken",
            metrics.env_steps.clone(),
        );
        r.register("pickfleet_actor_picks", "Pick attempts", metrics.picks.clone());
        r.register(
            "pickfleet_actor_pick_successes",
            "Picks that lifted an object out",
            metrics.pick_successes.clone(),
        );
        r.register("pickfleet_actor_episodes", "Episodes finished", metrics.episodes.clone());
        r.register(
            "pickfleet_actor_episode_return",
            "Return of each finished episode",
            metrics.episode_return.clone(),
        );
        r.register(
            "pickfleet_actor_step_seconds",
            "Wall time of one environment step including policy inference",
            metrics.step_seconds.clone(),
        );
        r.register(
            "pickfleet_actor_transport_seconds",
            "Seconds spent in the transport (sending chunks, taking weights)",
            metrics.transport_seconds.clone(),
        );
        r.register(
            "pickfleet_actor_inference_seconds",
            "Seconds spent in the batched policy inference",
            metrics.inference_seconds.clone(),
        );
        r.register(
            "pickfleet_actor_env_seconds",
            "Seconds spent in the environments' steps and episode starts (summed over environments)",
            metrics.env_seconds.clone(),
        );
        r.register(
            "pickfleet_actor_physics_seconds",
            "Of the environments' seconds, the rigid-body physics (drop, re-settle)",
            metrics.physics_seconds.clone(),
        );
        r.register(
            "pickfleet_actor_labels_seconds",
            "Of the environments' seconds, the arm planner's per-cell labels",
            metrics.labels_seconds.clone(),
        );
        r.register(
            "pickfleet_actor_weight_version",
            "Weights version the actor acts with",
            metrics.weight_version.clone(),
        );
        metrics
    }
}

/// `pickfleet_learner_*`: what the learner process did.
#[derive(Debug, Clone)]
pub struct LearnerMetrics {
    /// `pickfleet_learner_updates_total`: gradient updates (one per batch).
    pub updates: Counter,
    /// `pickfleet_learner_env_steps_total`: environment steps received from actors.
    pub env_steps: Counter,
    /// `pickfleet_learner_samples_dropped_total`: steps dropped for exceeding `max_policy_lag`.
    pub samples_dropped: Counter,
    /// `pickfleet_learner_policy_loss`, `…_value_loss`, `…_entropy`: of the last update.
    pub policy_loss: FloatGauge,
    /// See `policy_loss`.
    pub value_loss: FloatGauge,
    /// See `policy_loss`.
    pub entropy: FloatGauge,
    /// `pickfleet_learner_unsafe_mass`: the probability the policy gives to the cells the
    /// planner labels unsafe, mean over the last update's labelled samples (0 without labels;
    /// with sampled labels its unbiased estimate, which may exceed 1 in a step).
    pub unsafe_mass: FloatGauge,
    /// `pickfleet_learner_safety_margin_inside`: the share of the last update's labelled samples
    /// whose most likely unsafe cell is within `learner.safety_margin` of their most likely safe
    /// one (0 without labels).
    pub safety_margin_inside: FloatGauge,
    /// `pickfleet_learner_safety_head_loss`, `…_precision`, `…_recall`: the safety head's
    /// cross-entropy over the last update's labelled height-valid cells, and the precision and
    /// recall of its "unsafe" at `policy.safety_threshold` (0 without the head or labels).
    pub safety_head_loss: FloatGauge,
    /// See `safety_head_loss`.
    pub safety_head_precision: FloatGauge,
    /// See `safety_head_loss`.
    pub safety_head_recall: FloatGauge,
    /// `pickfleet_learner_policy_lag`: learner version minus chunk version, per chunk.
    pub policy_lag: Histogram,
    /// `pickfleet_learner_weight_version`: the newest weights version.
    pub weight_version: Gauge,
    /// `pickfleet_learner_broadcast_seconds`: time to publish one weights message.
    pub broadcast_seconds: Histogram,
    /// `pickfleet_learner_update_seconds`: time of one update.
    pub update_seconds: Histogram,
    /// `pickfleet_learner_actors_alive`: actors the transport reports alive.
    pub actors_alive: Gauge,
    /// `pickfleet_learner_checkpoints_total`: checkpoints written.
    pub checkpoints: Counter,
    /// `pickfleet_learner_checkpoint_failures_total{kind}`: checkpoint saves that failed, by
    /// kind (`disk_full`, `quota`, `read_only`, `permission`, `io`, …); training went on.
    pub checkpoint_failures: Family<CellLabels, Counter>,
}

impl LearnerMetrics {
    /// Registers the learner families in `registry`.
    pub fn register(registry: &mut Registry) -> Self {
        let metrics = Self {
            updates: Counter::default(),
            env_steps: Counter::default(),
            samples_dropped: Counter::default(),
            policy_loss: FloatGauge::default(),
            value_loss: FloatGauge::default(),
            entropy: FloatGauge::default(),
            unsafe_mass: FloatGauge::default(),
            safety_margin_inside: FloatGauge::default(),
            safety_head_loss: FloatGauge::default(),
            safety_head_precision: FloatGauge::default(),
            safety_head_recall: FloatGauge::default(),
            policy_lag: Histogram::new([0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 32.0]),
            weight_version: Gauge::default(),
            broadcast_seconds: Histogram::new(exponential_buckets(0.0001, 2.0, 16)),
            update_seconds: Histogram::new(exponential_buckets(0.01, 2.0, 12)),
            actors_alive: Gauge::default(),
            checkpoints: Counter::default(),
            checkpoint_failures: Family::default(),
        };
        let r = registry;
        r.register("pickfleet_learner_updates", "Gradient updates", metrics.updates.clone());
        r.register(
            "pickfleet_learner_env_steps",
            "Environment steps received from actors",
            metrics.env_steps.clone(),
        );
        r.register(
            "pickfleet_learner_samples_dropped",
            "Steps dropped for exceeding learner.max_policy_lag",
            metrics.samples_dropped.clone(),
        );
        r.register(
            "pickfleet_learner_policy_loss",
            "Clipped policy loss of the last update",
            metrics.policy_loss.clone(),
        );
        r.register(
            "pickfleet_learner_value_loss",
            "Smooth-L1 value loss of the last update",
            metrics.value_loss.clone(),
        );
        r.register(
            "pickfleet_learner_entropy",
            "Policy entropy of the last update",
            metrics.entropy.clone(),
        );
        r.register(
            "pickfleet_learner_unsafe_mass",
            "Probability the policy gives to cells the planner labels unsafe, last update",
            metrics.unsafe_mass.clone(),
        );
        r.register(
            "pickfleet_learner_safety_margin_inside",
            "Share of labelled samples whose best unsafe cell is within the safety margin of \
             their best safe one, last update",
            metrics.safety_margin_inside.clone(),
        );
        r.register(
            "pickfleet_learner_safety_head_loss",
            "Safety head cross-entropy over the labelled height-valid cells, last update",
            metrics.safety_head_loss.clone(),
        );
        r.register(
            "pickfleet_learner_safety_head_precision",
            "Share of the cells the safety head predicts unsafe that the planner labels unsafe, \
             last update",
            metrics.safety_head_precision.clone(),
        );
        r.register(
            "pickfleet_learner_safety_head_recall",
            "Share of the cells the planner labels unsafe that the safety head predicts unsafe, \
             last update",
            metrics.safety_head_recall.clone(),
        );
        r.register(
            "pickfleet_learner_policy_lag",
            "Learner version minus the version a chunk was collected with",
            metrics.policy_lag.clone(),
        );
        r.register(
            "pickfleet_learner_weight_version",
            "Newest weights version",
            metrics.weight_version.clone(),
        );
        r.register(
            "pickfleet_learner_broadcast_seconds",
            "Time to publish one weights message",
            metrics.broadcast_seconds.clone(),
        );
        r.register(
            "pickfleet_learner_update_seconds",
            "Time of one learner update",
            metrics.update_seconds.clone(),
        );
        r.register(
            "pickfleet_learner_actors_alive",
            "Actors the transport reports alive",
            metrics.actors_alive.clone(),
        );
        r.register(
            "pickfleet_learner_checkpoints",
            "Checkpoints written",
            metrics.checkpoints.clone(),
        );
        r.register(
            "pickfleet_learner_checkpoint_failures",
            "Checkpoint saves that failed, by kind (training went on)",
            metrics.checkpoint_failures.clone(),
        );
        metrics
    }
}

/// The labels of one evaluation cell: `split` (train, test, novel) and `objects`.
pub type CellLabels = Vec<(String, String)>;

/// `pickfleet_eval_*`: what the fleet's evaluator measured, per cell of `eval.cells`.
#[derive(Debug, Clone)]
pub struct EvalMetrics {
    /// `pickfleet_eval_completion{split,objects}`: share of episodes that cleared the bin.
    pub completion: Family<CellLabels, FloatGauge>,
    /// `pickfleet_eval_avg_picked{split,objects}`: objects picked per episode.
    pub avg_picked: Family<CellLabels, FloatGauge>,
    /// `pickfleet_eval_success_rate{split,objects}`: successful picks / picks over completion
    /// episodes (the paper's), NaN when no episode completed.
    pub success_rate: Family<CellLabels, FloatGauge>,
    /// `pickfleet_eval_success_rate_all{split,objects}`: successful picks / picks over every
    /// episode (defined before any episode completes).
    pub success_rate_all: Family<CellLabels, FloatGauge>,
    /// `pickfleet_eval_weight_version`: the weights version the values above belong to.
    pub weight_version: Gauge,
    /// `pickfleet_eval_runs_total`: evaluations finished (one per weights version evaluated).
    pub runs: Counter,
    /// `pickfleet_eval_seconds`: wall time of the last evaluation (every cell).
    pub seconds: FloatGauge,
}

impl EvalMetrics {
    /// The labels of cell (`split`, `objects`).
    pub fn cell(split: &str, objects: usize) -> CellLabels {
        vec![("split".into(), split.into()), ("objects".into(), objects.to_string())]
    }

    /// Registers the evaluator families in `registry`.
    pub fn register(registry: &mut Registry) -> Self {
        let metrics = Self {
            completion: Family::default(),
            avg_picked: Family::default(),
            success_rate: Family::default(),
            success_rate_all: Family::default(),
            weight_version: Gauge::default(),
            runs: Counter::default(),
            seconds: FloatGauge::default(),
        };
        let r = registry;
        r.register(
            "pickfleet_eval_completion",
            "Share of evaluation episodes that cleared the bin",
            metrics.completion.clone(),
        );
        r.register(
            "pickfleet_eval_avg_picked",
            "Objects picked per evaluation episode",
            metrics.avg_picked.clone(),
        );
        r.register(
            "pickfleet_eval_success_rate",
            "Successful picks / picks over the evaluation episodes that cleared the bin",
            metrics.success_rate.clone(),
        );
        r.register(
            "pickfleet_eval_success_rate_all",
            "Successful picks / picks over every evaluation episode",
            metrics.success_rate_all.clone(),
        );
        r.register(
            "pickfleet_eval_weight_version",
            "Weights version the evaluation values belong to",
            metrics.weight_version.clone(),
        );
        r.register("pickfleet_eval_runs", "Evaluations finished", metrics.runs.clone());
        r.register(
            "pickfleet_eval_seconds",
            "Wall time of the last evaluation over every cell",
            metrics.seconds.clone(),
        );
        metrics
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn families_render_under_their_documented_names() {
        let mut registry = Registry::default();
        let actor = ActorMetrics::register(&mut registry);
        let learner = LearnerMetrics::register(&mut registry);
        let eval = EvalMetrics::register(&mut registry);
        eval.completion.get_or_create(&EvalMetrics::cell("test", 20)).set(0.25);
        actor.env_steps.inc_by(3);
        actor.step_seconds.observe(0.002);
        actor.labels_seconds.inc_by(0.5);
        learner.policy_loss.set(-0.25);
        learner.policy_lag.observe(2.0);
        let text = crate::render(&registry);
        for needle in [
            "pickfleet_actor_env_steps_total 3",
            "pickfleet_actor_step_seconds_count 1",
            "pickfleet_learner_policy_loss -0.25",
            "pickfleet_learner_policy_lag_bucket",
            "pickfleet_learner_updates_total 0",
            "pickfleet_actor_transport_seconds_total",
            "pickfleet_actor_inference_seconds_total 0",
            "pickfleet_actor_env_seconds_total 0",
            "pickfleet_actor_physics_seconds_total 0",
            "pickfleet_actor_labels_seconds_total 0.5",
            "pickfleet_eval_completion{split=\"test\",objects=\"20\"} 0.25",
            "pickfleet_eval_runs_total 0",
        ] {
            assert!(text.contains(needle), "missing {needle} in\n{text}");
        }
    }
}
