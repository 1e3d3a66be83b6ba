//! `pickfleet bench actor --envs 1,2,4,8 --json`: environment steps per second of one actor's
//! loop (`pickfleet_actor::process::build`, the code an actor process runs) with `actor.envs` = K,
//! for each K: K environments stepped in turn with one batched policy inference per step. The
//! learner is a thread on the `mem` transport that publishes the weights once, answers the
//! actor's Hello with the learner's own gate ([`Admission`]) and then only takes the chunks (no
//! updates), so the actor never waits for it. Rounds alternate over the K
//! values; the report has every round, the median per K and its ratio to the first K, and where
//! an env step's time went (medians over the rounds, ms per env step): the batched inference,
//! the environments' steps, episode starts and the transport. Each round's timed steps go on
//! with the episodes its warm-up started.

use crate::common_args::CommonArgs;
use anyhow::{Result, anyhow};
use clap::Args;
use pickfleet_config::TransportBackend;
use pickfleet_learner::admission::{Admission, Admitted, learner_spec};
use pickfleet_stats::median;
use pickfleet_transport::{LearnerTransport, TransportMetrics};
use pickfleet_transport_all::TransportFactory;
use serde_json::json;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct ActorBenchArgs {
    /// Environments per actor (`actor.envs`) to measure.
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 2, 4, 8])]
    envs: Vec<usize>,
    /// Environment steps timed per round and K (the last batched step may add up to K − 1).
    #[arg(long, default_value_t = 64)]
    steps: u64,
    /// Untimed environment steps before (first inference, first episodes).
    #[arg(long, default_value_t = 16)]
    warm_up_steps: u64,
    /// Rounds over all K values.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    #[command(flatten)]
    common: CommonArgs,
}

impl ActorBenchArgs {
    pub fn run(self) -> Result<()> {
        let mut config = self.common.load_config()?;
        // The untrained CODs stream goes to a private temporary folder, removed at the end.
        let dir =
            std::env::temp_dir().join(format!("pickfleet-bench-actor-{}", std::process::id()));
        config.checkpoint.dir = dir.join("checkpoints");
        let result = self.measure(config);
        let _ = std::fs::remove_dir_all(&dir);
        let report = result?;
        tracing::info!("bench actor: {report}");
        self.common.emit_json(&report);
        Ok(())
    }

    fn measure(&self, mut config: pickfleet_config::Config) -> Result<serde_json::Value> {
        config.transport.backend = TransportBackend::Mem;
        config.transport.max_actors = 1;
        config.learner.lockstep = false;
        config.policy.cods_weights = pickfleet_learner::process::resolve_cods_weights(&config)?;
        tch::set_num_threads(config.actor.threads as i32);
        pickfleet_nets::device::flush_denormals();
        let (weights, peer_spec) = {
            let spec = pickfleet_nets::PolicySpec::from_config(&config);
            let cods = &config.policy.cods_weights;
            let net = pickfleet_nets::PolicyNet::new(spec, cods, tch::Device::Cpu, config.seed)?;
            let peer_spec = learner_spec(&net, &config.sim);
            (pickfleet_learner::broadcast::weights_message(&net, 1)?, peer_spec)
        };
        let mut per_k: Vec<Vec<f64>> = vec![Vec::new(); self.envs.len()];
        // Per K, per round: [inference, env steps, resets, transport] ms per env step.
        let mut parts_k: Vec<Vec<[f64; 6]>> = vec![Vec::new(); self.envs.len()];
        for round in 0..self.rounds.max(1) {
            for (i, &k) in self.envs.iter().enumerate() {
                let mut config = config.clone();
                config.actor.envs = k;
                config.validate().map_err(|e| anyhow!("actor.envs = {k}: {e}"))?;
                let factory =
                    TransportFactory::new(&config.transport, TransportMetrics::unregistered());
                let mut learner = factory.learner()?;
                let mut transport = factory.actor(0)?;
                learner.publish_weights(&weights)?;
                let stop = Arc::new(AtomicBool::new(false));
                let admission = Admission::new(peer_spec.clone(), TransportMetrics::unregistered());
                let drain = drain_chunks(learner, admission, Arc::clone(&stop));
                let mut actor = pickfleet_actor::process::build(&config, 0)?;
                let never = AtomicBool::new(false);
                actor.run(transport.as_mut(), &never, Some(self.warm_up_steps))?;
                let before = actor.counters().env_steps;
                let times_before = actor.times();
                let started = Instant::now();
                actor.run(transport.as_mut(), &never, Some(before + self.steps))?;
                let secs = started.elapsed().as_secs_f64();
                let steps = actor.counters().env_steps - before;
                let (now, was) = (actor.times(), times_before);
                let per_step = |now: Duration, was: Duration| {
                    (now - was).as_secs_f64() * 1e3 / steps.max(1) as f64
                };
                parts_k[i].push([
                    per_step(now.inference, was.inference),
                    per_step(now.env_steps, was.env_steps),
                    per_step(now.resets, was.resets),
                    per_step(now.transport, was.transport),
                    per_step(now.physics, was.physics),
                    per_step(now.labels, was.labels),
                ]);
                stop.store(true, Ordering::Relaxed);
                drop(transport);
                drain.join().map_err(|_| anyhow!("the draining thread panicked"))??;
                let rate = steps as f64 / secs;
                tracing::info!(round, envs = k, steps, secs, "bench actor: {rate:.2} env steps/s");
                per_k[i].push(rate);
            }
        }
        let medians: Vec<f64> = per_k.iter_mut().map(|v| median(&mut v.clone())).collect();
        let part_median = |rounds: &[[f64; 6]], p: usize| {
            median(&mut rounds.iter().map(|r| r[p]).collect::<Vec<_>>())
        };
        let rows: Vec<serde_json::Value> = self
            .envs
            .iter()
            .zip(&per_k)
            .zip(&medians)
            .zip(&parts_k)
            .map(|(((k, all), m), parts)| {
                json!({
                    "envs": k,
                    "env_steps_per_s_median": m,
                    "env_steps_per_s": all,
                    "ratio_to_first": m / medians[0],
                    "ms_per_env_step_median": {
                        "inference": part_median(parts, 0),
                        "env_steps": part_median(parts, 1),
                        "resets": part_median(parts, 2),
                        "transport": part_median(parts, 3),
                        // Of env_steps and resets: the physics and the planner's labels.
                        "physics": part_median(parts, 4),
                        "labels": part_median(parts, 5),
                    },
                })
            })
            .collect();
        Ok(json!({
            "resolution": config.sim.camera.resolution,
            "threads": config.actor.threads,
            "env_threads": config.actor.env_threads,
            "precision": config.actor.precision.name(),
            "rounds": self.rounds.max(1),
            "steps_per_round": self.steps,
            "results": rows,
        }))
    }
}

/// The bench's learner: answers Hellos with `admission` and takes every chunk, until `stop`.
fn drain_chunks(
    mut learner: Box<dyn LearnerTransport>,
    mut admission: Admission,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<Result<()>> {
    std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            let mut answers = Vec::new();
            learner.recv_with(Duration::from_millis(20), &mut |incoming| {
                if let Admitted::Answer(answer) = admission.admit(incoming) {
                    answers.push(answer);
                }
            })?;
            for answer in &answers {
                learner.send_control(answer)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::ActorBenchArgs;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: ActorBenchArgs,
    }

    /// The bench's learner answers the actor's Hello (the bench hung on it once) and every K
    /// gets a rate; not timed: only that it runs and reports.
    #[test]
    fn actor_bench_runs_on_the_smoke_config() {
        // At run time (cargo sets it for tests): a build folder shared by checkouts at other
        // paths keeps the compile-time value of the checkout that built it.
        let ops = std::env::var("CARGO_MANIFEST_DIR").expect("run by cargo test");
        let smoke = format!("{ops}/../config/smoke.toml");
        let argv = ["bench", "--envs", "1,2", "--steps", "4", "--warm-up-steps", "2"];
        let more = ["--rounds", "1", "--config", smoke.as_str()];
        let cli = Cli::try_parse_from(argv.iter().chain(&more)).expect("flags parse");
        let mut config = cli.args.common.load_config().expect("smoke config");
        let dir = tempfile::tempdir().expect("tempdir");
        config.checkpoint.dir = dir.path().join("checkpoints");
        let report = cli.args.measure(config).expect("the bench runs");
        let rows = report["results"].as_array().expect("results");
        assert_eq!(rows.len(), 2, "{report}");
        for row in rows {
            assert!(row["env_steps_per_s_median"].as_f64().unwrap_or(0.0) > 0.0, "{report}");
        }
    }
}
