//! `pickfleet train`: one learner and `fleet.actors` actor threads in one process over the `mem`
//! transport — the quickest way to train on one small machine. The learner and every actor are
//! built by the same builders as the `learner` and `actor` processes
//! (`pickfleet_learner::process::build`, `pickfleet_actor::process::build`); only the transport
//! differs. Shows progress, evaluates the live policy every `eval.every_updates` updates (test
//! split, `sim.num_objects` objects, the one `evaluate` loop), writes checkpoints to
//! `checkpoint.dir` and the learning curve (CSV + PNG) to `--out`.

use crate::cmd::progress::Progress;
use crate::common_args::CommonArgs;
use crate::plots::curve as picture;
use anyhow::{Context, Result};
use clap::Args;
use pickfleet_actor::policy::NetworkPolicy;
use pickfleet_config::TransportBackend;
use pickfleet_learner::ac::{LearnerLoop, UpdateReport};
use pickfleet_learner::process::LearnerOptions;
use pickfleet_metrics::curve;
use pickfleet_nets::{PolicyNet, PolicySpec};
use pickfleet_sim::{EvalSpec, Split, evaluate};
use pickfleet_transport::TransportMetrics;
use pickfleet_transport_all::TransportFactory;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(Debug, Args)]
pub struct TrainCmd {
    /// Folder for the learning curve (curve.csv, curve.png); default: the checkpoint folder's
    /// parent.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue from the newest checkpoint in checkpoint.dir.
    #[arg(long)]
    resume: bool,
    /// Warm start from this policy checkpoint's trainable weights (a checkpoint folder, or a
    /// folder of them: its newest) when no checkpoint is resumed; a safety head
    /// (policy.safety_head) it lacks starts from its seeded initialization. Every other tensor
    /// must match this config's network (the error names the one that does not).
    #[arg(long, value_name = "CKPT")]
    init_policy: Option<PathBuf>,
    /// Do not train: time policy inference (ms per step, median of N) and learner updates
    /// (samples/s, median of 3 updates of learner.batch_steps real observations) at the
    /// configured sizes, and print them.
    #[arg(long, value_name = "N")]
    bench: Option<usize>,
    #[command(flatten)]
    common: CommonArgs,
}

impl TrainCmd {
    pub fn run(self) -> Result<()> {
        let mut config = self.common.load_config()?;
        let run_dir = config.checkpoint.dir.parent().map(Path::to_path_buf).unwrap_or_default();
        let out = self.out.clone().unwrap_or_else(|| run_dir.clone());
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        config.transport.backend = TransportBackend::Mem;
        // The mem hub buffers trajectory_queue × max_actors chunks: sized for the actors that
        // exist, an actor cannot run far ahead of the learner (chunks that would only be
        // dropped for lag later).
        config.transport.max_actors = config.fleet.actors;
        // Its periodic evaluation runs in this process: no evaluator processes.
        config.fleet.evaluators = 0;
        tch::set_num_threads(config.learner.threads as i32);
        pickfleet_nets::device::flush_denormals();
        if let Some(iterations) = self.bench {
            let cods = pickfleet_learner::process::resolve_cods_weights(&config)?;
            let spec = PolicySpec::from_config(&config);
            let policy = PolicyNet::new(spec, &cods, tch::Device::Cpu, config.seed)?;
            tracing::info!("{}", policy.describe());
            let report = super::bench::train::run(policy, &config, iterations.max(1))?;
            tracing::info!("train bench: {report}");
            self.common.emit_json(&report);
            return Ok(());
        }
        let options = LearnerOptions { resume: self.resume, init_policy: self.init_policy.clone() };
        let (mut learner, config) = pickfleet_learner::process::build(&config, options)?;

        let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
        let mut learner_end = factory.learner()?;
        let stop = Arc::new(AtomicBool::new(false));
        let mut actors = Vec::new();
        for id in 0..config.fleet.actors as u32 {
            let mut transport = factory.actor(id)?;
            let mut actor = pickfleet_actor::process::build(&config, id)?;
            let stop = stop.clone();
            actors.push(std::thread::spawn(move || {
                pickfleet_nets::device::flush_denormals();
                let result = actor.run(transport.as_mut(), &stop, None);
                (id, result)
            }));
        }

        let total = config.learner.total_env_steps;
        let mut progress = Progress::new("train", total.max(1));
        let mut points = if self.resume {
            curve::resumed_curve(&out.join(curve::CURVE_FILE), learner.counters().updates)
        } else {
            Vec::new()
        };
        let mut last_eval = None;
        let mut last_update = None;
        // Every update's p_unsafe summed, and this run's updates (a resumed run's counters
        // start at its checkpoint's), for the run's mean.
        let (mut unsafe_mass_sum, mut updates_this_run) = (0.0, 0u64);
        let mut eval_error = None;
        let eval_every = config.eval.every_updates;
        // The same bins every time (those of eval.set, validation by default), as the fleet's
        // evaluator: versions are compared on the same bins.
        let eval_bins = config.eval_bins(config.eval.train_episodes)?;
        let eval_spec = EvalSpec {
            split: Split::Test,
            objects: config.sim.num_objects,
            episodes: config.eval.train_episodes,
            seed: eval_bins.first_seed,
        };
        if eval_every > 0 {
            tracing::info!(
                "periodic evaluation every {eval_every} updates: {} episodes of test-{} on the {} \
                 set (seeds {}…)",
                config.eval.train_episodes,
                config.sim.num_objects,
                eval_bins.set,
                eval_bins.first_seed
            );
        }
        let mut on_update = |l: &LearnerLoop, r: &UpdateReport| {
            let c = r.counters;
            last_update = Some(r.stats);
            unsafe_mass_sum += r.stats.unsafe_mass;
            updates_this_run += 1;
            let mut point = r.curve_point();
            if eval_every > 0 && c.updates.is_multiple_of(eval_every) {
                let mut live = NetworkPolicy::new(&l.trainer.policy, config.eval.greedy, "live");
                match evaluate(&mut live, &eval_bins.sim, &eval_spec, |_, _| {}) {
                    Ok(m) => {
                        point.eval_success_rate = Some(m.success_rate_all);
                        point.eval_completion = Some(m.completion);
                        point.eval_avg_picked = Some(m.avg_picked);
                        tracing::info!(
                            env_steps = c.env_steps,
                            updates = c.updates,
                            completion = m.completion,
                            success_rate = m.success_rate_all,
                            avg_picked = m.avg_picked,
                            "eval"
                        );
                        if config.policy.safety_head {
                            tracing::info!(
                                updates = c.updates,
                                loss = r.stats.safety_head_loss,
                                precision = r.stats.safety_head_precision,
                                recall = r.stats.safety_head_recall,
                                unsafe_mass = r.stats.unsafe_mass,
                                "safety head"
                            );
                        }
                        last_eval = Some(m);
                    }
                    Err(e) => eval_error = Some(e),
                }
                let _ = curve::write_csv(&points, &out.join(curve::CURVE_FILE));
                let _ = picture::write_png(&points, &out.join("curve.png"));
            }
            points.push(point);
            progress.set(
                c.env_steps.min(total.max(1)),
                &format!(
                    "v{} ret {:.3} pl {:.4} vl {:.4} H {:.2} drop {}",
                    c.version,
                    r.mean_return.unwrap_or(f64::NAN),
                    r.stats.policy_loss,
                    r.stats.value_loss,
                    r.stats.entropy,
                    c.dropped_chunks
                ),
            );
        };
        let result = learner.run(learner_end.as_mut(), &stop, &mut on_update);
        stop.store(true, Ordering::Relaxed);
        // Closing the learner's end makes a send that waits for room fail at once.
        drop(learner_end);
        progress.finish();
        let mut actor_steps = 0;
        for handle in actors {
            let (id, outcome) =
                handle.join().map_err(|_| anyhow::anyhow!("an actor thread panicked"))?;
            match outcome {
                Ok(c) => actor_steps += c.env_steps,
                // After the learner stops, an actor's send may fail: not worth failing the run.
                Err(e) => {
                    let e: &(dyn std::error::Error + 'static) = &e;
                    tracing::debug!(actor = id, error = e, "actor stopped");
                }
            }
        }
        let counters = result?;
        if let Some(e) = eval_error {
            return Err(e).context("periodic evaluation");
        }
        curve::write_csv(&points, &out.join(curve::CURVE_FILE))?;
        picture::write_png(&points, &out.join("curve.png"))?;
        let summary = serde_json::json!({
            "env_steps": counters.env_steps,
            "actor_env_steps": actor_steps,
            "updates": counters.updates,
            "version": counters.version,
            "episodes": counters.episodes,
            "dropped_chunks": counters.dropped_chunks,
            "dropped_steps": counters.dropped_steps,
            "checkpoint_dir": config.checkpoint.dir,
            "curve_png": out.join("curve.png"),
            "last_eval": last_eval.map(|m| serde_json::to_value(m).unwrap_or_default()),
            "last_update": last_update.map(|s| serde_json::to_value(s).unwrap_or_default()),
            "unsafe_mass_mean": unsafe_mass_sum / updates_this_run.max(1) as f64,
        });
        tracing::info!("train: {summary}");
        self.common.emit_json(&summary);
        Ok(())
    }
}
