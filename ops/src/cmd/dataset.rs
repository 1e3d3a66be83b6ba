//! `pickfleet dataset --scenes S --views V --out DIR`: renders static scenes from random camera
//! poses into the CODs dataset format (`pickfleet_dataset`), one folder per object
//! split. Resumable: run it again with the same arguments to finish an interrupted run.

use crate::cmd::progress::Progress;
use crate::common_args::CommonArgs;
use anyhow::Result;
use clap::Args;
use pickfleet_sim::Split;
use pickfleet_sim::dataset::{DatasetPlan, write_dataset};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct DatasetCmd {
    /// Scenes per split (default: cods.dataset.scenes).
    #[arg(long)]
    scenes: Option<usize>,
    /// Views per scene (default: cods.dataset.views).
    #[arg(long)]
    views: Option<usize>,
    /// Output folder; `train/`, `test/`, `novel/` go below it.
    #[arg(long)]
    out: PathBuf,
    /// `train`, `test`, `novel` or `all` (repeatable).
    #[arg(long = "split", default_value = "all")]
    splits: Vec<String>,
    #[command(flatten)]
    common: CommonArgs,
}

impl DatasetCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        let mut splits = Vec::new();
        for name in &self.splits {
            if name == "all" {
                splits.extend(Split::ALL);
            } else {
                splits.push(name.parse::<Split>()?);
            }
        }
        splits.dedup();
        let plan = DatasetPlan {
            scenes: self.scenes.unwrap_or(config.cods.dataset.scenes),
            views: self.views.unwrap_or(config.cods.dataset.views),
            splits,
            seed: config.seed,
        };
        anyhow::ensure!(plan.scenes >= 1, "--scenes must be at least 1");
        anyhow::ensure!(plan.views >= 2, "--views must be at least 2 (pairs of views)");
        let total = plan.splits.len() * plan.scenes * plan.views;
        let mut bar = Progress::new("dataset views", total as u64);
        let clock = std::time::Instant::now();
        let summary =
            write_dataset(&config.sim, &config.cods.dataset, &plan, &self.out, &mut |p| {
                bar.set(p.done as u64, &format!("{} resumed", p.skipped));
            })?;
        bar.finish();
        let seconds = clock.elapsed().as_secs_f64();
        tracing::info!(
            scenes = summary.scenes,
            written = summary.views_written,
            resumed = summary.views_skipped,
            seconds,
            "dataset written to {}",
            self.out.display()
        );
        let mut report = serde_json::to_value(summary)?;
        report["out"] = serde_json::json!(self.out);
        report["seconds"] = serde_json::json!(seconds);
        self.common.emit_json(&report);
        Ok(())
    }
}
