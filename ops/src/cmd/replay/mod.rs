//! `pickfleet replay --policy CKPT|oracle|heuristic|random --split S --objects N --seed K --out
//! FILE`: one episode, step by step, as `pickfleet eval` plays it — the same bins (`eval.set`:
//! its object instances; seed K is eval's episode K − first seed), the same policy draws and
//! `--greedy` as eval's, through the same loop (`pickfleet_sim::evaluate_observed` with a
//! [`record::Recorder`]). Each `--out` is written by its extension: `.gif`, an animated GIF
//! with a labelled frame per action ([`gif`]). A rerun recording (`.rrd`) is refused with the
//! reason: the rerun SDK is not a dependency (its build cost, docs/replay.md).

pub mod gif;
pub mod record;

use super::eval::PolicyArgs;
use crate::common_args::CommonArgs;
use anyhow::{Context, Result, bail};
use clap::Args;
use pickfleet_config::SEEDS_PER_SET;
use pickfleet_sim::{EvalSpec, evaluate_observed};
use record::{Episode, Recorder};
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct ReplayCmd {
    #[command(flatten)]
    what: PolicyArgs,
    /// The episode's seed, as `pickfleet eval` numbers them (its episode i plays the set's
    /// first seed + eval.seed + i); default: its first episode.
    #[arg(long)]
    seed: Option<u64>,
    /// Checkpoint policies: take the most likely valid cell instead of sampling (as eval's).
    #[arg(long)]
    greedy: bool,
    /// Where to write the replay: `.gif` (animated, a frame per action); repeat for several
    /// files from one run.
    #[arg(long, value_name = "FILE", required = true)]
    out: Vec<PathBuf>,
    #[command(flatten)]
    common: CommonArgs,
}

/// The outputs an extension names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    Gif,
}

fn output_of(path: &Path) -> Result<Output> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("gif") => Ok(Output::Gif),
        Some("rrd") => bail!(
            "--out {}: rerun recordings are not built into pickfleet (the rerun SDK's build cost, \
             docs/replay.md); write a .gif",
            path.display()
        ),
        _ => bail!("--out {}: expected a .gif file", path.display()),
    }
}

/// One episode recorded: the bins of `eval.set`, episode `seed` with `objects` objects of
/// `split`, played by `chosen`'s policy (a network policy's steps carry the distributions
/// their cells were drawn from).
pub fn record_episode(
    chosen: &super::eval::Chosen,
    sim: &pickfleet_sim::SimConfig,
    spec: EvalSpec,
    greedy: bool,
) -> Result<Episode> {
    let mut policy = chosen.policy(greedy)?;
    let mut recorder = Recorder::new(false);
    evaluate_observed(policy.as_mut(), sim, &spec, &mut recorder, |_, _| {}).with_context(
        || format!("replaying seed {} of {}-{}", spec.seed, spec.split, spec.objects),
    )?;
    recorder.finished.pop().context("the episode did not end")
}

impl ReplayCmd {
    pub fn run(self) -> Result<()> {
        let outputs = self.out.iter().map(|p| output_of(p)).collect::<Result<Vec<_>>>()?;
        let config = self.common.load_config()?;
        let bins = config.eval_bins(1)?;
        let seed = self.seed.unwrap_or(bins.first_seed);
        let block = bins.set.block_start()..bins.set.block_start() + SEEDS_PER_SET;
        if !block.contains(&seed) {
            bail!(
                "--seed {seed} is not a bin of eval.set = {} (its seeds are {}–{}): pass one of \
                 them, or the --set eval.set=… the seed belongs to",
                bins.set,
                block.start,
                block.end - 1
            );
        }
        let (split, objects, chosen) = self.what.resolve(&config, &bins)?;
        let spec = EvalSpec { split, objects, episodes: 1, seed };
        let episode = record_episode(&chosen, &bins.sim, spec, self.greedy)?;
        let mode = match (chosen.stochastic, self.greedy) {
            (false, _) => "",
            (true, true) => " greedy",
            (true, false) => " sampled",
        };
        let title = format!(
            "{}{mode} · {split}-{objects} · eval.set {} seed {seed}",
            chosen.label, bins.set
        );
        let mut written = Vec::new();
        for (path, output) in self.out.iter().zip(outputs) {
            match output {
                Output::Gif => {
                    gif::write(&episode, &title, path)?;
                }
            }
            let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
            tracing::info!("wrote {} ({bytes} bytes)", path.display());
            written.push(serde_json::json!({ "path": path, "bytes": bytes }));
        }
        let s = &episode.stats;
        let summary = format!(
            "{title}: {} in {} attempts, picked {} of {}",
            record::end_cause(s.end),
            s.attempts,
            s.successes,
            s.objects_start
        );
        if self.common.json {
            self.common.emit_json(&serde_json::json!({
                "set": bins.set.name(), "seed": seed, "split": split.name(), "objects": objects,
                "policy": chosen.label, "greedy": self.greedy, "episode": s, "outputs": written,
                "steps": episode.steps.iter().map(|st| serde_json::json!({
                    "x": st.pixel.x, "y": st.pixel.y, "outcome": record::outcome(st).0,
                    "reward": st.reward,
                })).collect::<Vec<_>>(),
            }));
        } else {
            println!("{summary}");
            for (i, step) in episode.steps.iter().enumerate() {
                let (x, y) = (step.pixel.x, step.pixel.y);
                println!("  step {:>2}: cell ({x}, {y}): {}", i + 1, record::outcome(step).0);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
