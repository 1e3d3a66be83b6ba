//! `pickfleet plot --run NAME=PATH … --out FILE.png`: the learning curves of several runs in one
//! picture, against env steps — periodic evaluation (completion, success rate per pick) and the
//! training return — for ablations and baselines side by side. PATH is the folder of a
//! `curve.csv` (or the file): `pickfleet train`'s `--out`, whose curve holds its evaluations, or
//! a fleet's `checkpoint.dir` (`pickfleet launch`), where the evaluator's `eval.csv` beside the
//! learner's curve is joined to it by weights version (the cell of `--cell`).

use crate::plots::curve;
use anyhow::{Context, Result, bail};
use clap::Args;
use pickfleet_metrics::curve::{EVAL_FILE, read_csv, read_eval_csv, with_evaluations};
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
    /// The evaluation cell drawn from a fleet's `eval.csv` (`split-objects`).
    #[arg(long, default_value = "test-20")]
    cell: String,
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
            let mut points = read_csv(&file).with_context(|| format!("--run {run}"))?;
            let evals = file.with_file_name(EVAL_FILE);
            if evals.is_file() {
                let rows = read_eval_csv(&evals).with_context(|| format!("--run {run}"))?;
                if !rows.iter().any(|r| r.cell() == self.cell) {
                    bail!(
                        "--run {run}: {} has no evaluation of --cell {}",
                        evals.display(),
                        self.cell
                    );
                }
                points = with_evaluations(points, &rows, &self.cell);
            }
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
