//! `pickfleet eval --policy random|heuristic …`: runs episodes on a split and reports the paper's
//! metrics (completion, avg_picked, success_rate) plus IK failures, collisions and objects lost.

use crate::common_args::CommonArgs;
use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use pickfleet_sim::metrics::Metrics;
use pickfleet_sim::{Env, Obs, Pixel, SimRng, Split, heuristics};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum HeuristicKind {
    /// Lowest depth variance in a 5 × 5 patch.
    Flattest,
    /// Nearest the camera.
    Highest,
}

#[derive(Debug, Args)]
pub struct EvalCmd {
    /// `random` (random valid pixel), `heuristic`, or a checkpoint directory.
    #[arg(long)]
    policy: String,
    /// Which heuristic `--policy heuristic` runs.
    #[arg(long, value_enum, default_value = "flattest")]
    heuristic: HeuristicKind,
    /// Object split.
    #[arg(long, default_value = "test")]
    split: String,
    /// Objects per episode (default: sim.num_objects).
    #[arg(long)]
    objects: Option<usize>,
    /// Episodes.
    #[arg(long, default_value_t = 50)]
    episodes: usize,
    /// Checkpoint policies: take the most likely valid pixel instead of sampling.
    #[arg(long)]
    greedy: bool,
    /// Checkpoint policies: write a PNG of the first observation with the action heatmap and
    /// the chosen pixel.
    #[arg(long, value_name = "FILE")]
    heatmap: Option<std::path::PathBuf>,
    /// Checkpoint policies: every split × 20 and 30 objects × sampled and greedy.
    #[arg(long)]
    matrix: bool,
    #[command(flatten)]
    common: CommonArgs,
}

impl EvalCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        let split: Split = self.split.parse()?;
        let policy: fn(&Obs, &mut SimRng) -> Pixel = match self.policy.as_str() {
            "random" => heuristics::random_valid,
            "heuristic" => match self.heuristic {
                HeuristicKind::Flattest => heuristics::flattest_patch,
                HeuristicKind::Highest => heuristics::highest_point,
            },
            other if std::path::Path::new(other).is_dir() => {
                let request = super::eval_policy::CheckpointEval {
                    checkpoint: std::path::Path::new(other),
                    split,
                    objects: self.objects.unwrap_or(config.sim.num_objects),
                    episodes: self.episodes,
                    greedy: self.greedy,
                    heatmap: self.heatmap.clone(),
                    matrix: self.matrix,
                };
                let report = super::eval_policy::run(&request, &config)?;
                if self.common.json {
                    self.common.emit_json(&report);
                } else {
                    println!("{}", serde_json::to_string_pretty(&report)?);
                }
                return Ok(());
            }
            other => bail!("--policy `{other}`: not random, heuristic or a checkpoint directory"),
        };
        let objects = self.objects.unwrap_or(config.sim.num_objects);
        let mut env = Env::new(&config.sim, split)?;
        let mut episodes = Vec::with_capacity(self.episodes);
        for e in 0..self.episodes {
            let seed = config.seed.wrapping_add(e as u64);
            env.reset_with(seed, objects);
            let mut rng = SimRng::derive(seed, 0xe7a1);
            while !env.is_done() {
                let action = policy(env.observation(), &mut rng);
                env.step(action)?;
            }
            episodes.push(env.episode_stats().clone());
        }
        let m = Metrics::from_episodes(&episodes);
        tracing::info!(
            split = %split, objects, episodes = m.episodes, completion = m.completion,
            avg_picked = m.avg_picked, success_rate = ?m.success_rate, "eval"
        );
        let mut report = serde_json::to_value(&m)?;
        report["policy"] = serde_json::json!(match self.policy.as_str() {
            "heuristic" => format!("heuristic:{:?}", self.heuristic).to_lowercase(),
            p => p.to_string(),
        });
        report["split"] = serde_json::json!(split.name());
        report["objects"] = serde_json::json!(objects);
        if self.common.json {
            self.common.emit_json(&report);
        } else {
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Ok(())
    }
}
