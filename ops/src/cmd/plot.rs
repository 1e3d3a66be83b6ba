//! `pickfleet plot --run NAME=PATH … --out FILE.png`: the learning curves of several runs in one
//! picture, against env steps — periodic evaluation (completion, success rate per pick) and the
//! training return — for ablations and baselines side by side. PATH is a `curve.csv` that
//! `pickfleet train` wrote, or the folder holding it.

use crate::plots::curve;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct PlotCmd {
    /// A run to draw, as NAME=PATH (PATH: a curve.csv or its folder); repeatable, in legend order.
    #[arg(long = "run", required = true)]
    runs: Vec<String>,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// Points the training return is averaged over (a trailing moving average).
    #[arg(long, default_value_t = 10)]
    smooth: usize,
}

/// NAME and the curve file of one `--run NAME=PATH`.
fn parse_run(run: &str) -> Result<(String, PathBuf)> {
    let Some((name, path)) = run.split_once('=').filter(|(n, p)| !n.is_empty() && !p.is_empty())
    else {
        bail!("--run `{run}`: expected NAME=PATH (PATH: a curve.csv or the folder holding it)");
    };
    let path = Path::new(path);
    let file = if path.is_dir() { path.join("curve.csv") } else { path.to_path_buf() };
    Ok((name.to_string(), file))
}

impl PlotCmd {
    pub fn run(self) -> Result<()> {
        if self.runs.len() > curve::MAX_COMPARED_RUNS {
            bail!("--run: at most {} runs in one picture", curve::MAX_COMPARED_RUNS);
        }
        let mut runs = Vec::new();
        for run in &self.runs {
            let (name, file) = parse_run(run)?;
            let points = curve::read_csv(&file).with_context(|| format!("--run {run}"))?;
            runs.push((name, points));
        }
        curve::write_comparison_png(&runs, self.smooth, &self.out)?;
        eprintln!("wrote {}", self.out.display());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_name_equals_path() {
        let (name, file) = parse_run("shao=runs/p/curve.csv").unwrap();
        assert_eq!((name.as_str(), file), ("shao", PathBuf::from("runs/p/curve.csv")));
        let dir = tempfile::tempdir().unwrap();
        let (_, file) = parse_run(&format!("x={}", dir.path().display())).unwrap();
        assert_eq!(file, dir.path().join("curve.csv"));
        for bad in ["shao", "=a.csv", "shao="] {
            assert!(parse_run(bad).is_err(), "{bad}");
        }
    }
}
