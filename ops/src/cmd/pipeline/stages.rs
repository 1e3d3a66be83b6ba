//! The pipeline's run folder and its stage records: `stages/<stage>.json` holds, for every
//! stage that finished, the budget it met (scenes, iterations, env steps, …), its wall time and
//! its result. A stage is skipped when its record holds the budget asked for now; a larger
//! budget runs the stage again (it resumes from what is there). Records are written atomically
//! (temporary file, then rename), so an interrupted stage never looks finished.

use anyhow::{Context, Result};
use pickfleet_nets::checkpoint::CheckpointStore;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A stage's outcome: run now or skipped, its seconds (of the run that did it) and result.
#[derive(Debug, Clone)]
pub struct Record {
    pub skipped: bool,
    pub seconds: f64,
    pub result: serde_json::Value,
}

impl Record {
    /// The record as the pipeline's JSON report shows it.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({ "skipped": self.skipped, "seconds": self.seconds, "result": self.result })
    }
}

/// Whether a stage's output is whole, when the stage knows better than its record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Whole {
    /// Ask the record.
    ByRecord,
    /// The output is whole (skip).
    Yes,
    /// It is not (run).
    No,
}

/// `{pipeline.runs_dir}/<name>/`.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run folder `root`, created with its `stages/` folder.
    pub fn new(root: PathBuf) -> Result<Self> {
        let stages = root.join("stages");
        std::fs::create_dir_all(&stages)
            .with_context(|| format!("creating {}", stages.display()))?;
        Ok(Self { root })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn dataset(&self) -> PathBuf {
        self.root.join("dataset")
    }

    pub fn cods(&self) -> PathBuf {
        self.root.join("cods")
    }

    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    fn record_path(&self, stage: &str) -> PathBuf {
        self.root.join("stages").join(format!("{stage}.json"))
    }

    /// The record of `stage` when it met `budget`.
    fn finished(&self, stage: &str, budget: &serde_json::Value) -> Option<Record> {
        let text = std::fs::read_to_string(self.record_path(stage)).ok()?;
        let record: serde_json::Value = serde_json::from_str(&text).ok()?;
        (record["budget"] == *budget).then(|| Record {
            skipped: true,
            seconds: record["seconds"].as_f64().unwrap_or(0.0),
            result: record["result"].clone(),
        })
    }

    /// Runs `stage` unless it is whole for `budget`. `work` returns the result and whether the
    /// stage finished (an interrupted fleet did not); only a finished stage is recorded.
    pub fn stage(
        &self,
        stage: &str,
        budget: serde_json::Value,
        whole: Whole,
        work: impl FnOnce() -> Result<(serde_json::Value, bool)>,
    ) -> Result<Record> {
        let recorded = self.finished(stage, &budget);
        let skip = match whole {
            Whole::ByRecord => recorded.clone(),
            Whole::Yes => Some(recorded.unwrap_or(Record {
                skipped: true,
                seconds: 0.0,
                result: serde_json::json!({ "budget": budget }),
            })),
            Whole::No => None,
        };
        if let Some(record) = skip {
            tracing::info!("{stage}: skipped (done; it took {:.0} s)", record.seconds);
            return Ok(record);
        }
        tracing::info!("{stage}: running");
        let started = Instant::now();
        let (result, finished) = work().with_context(|| format!("pipeline stage {stage}"))?;
        let seconds = started.elapsed().as_secs_f64();
        if finished {
            let record = serde_json::json!({
                "stage": stage, "budget": budget, "seconds": seconds, "result": result,
            });
            write_json(&self.record_path(stage), &record)?;
            tracing::info!("{stage}: done in {seconds:.1} s");
        }
        Ok(Record { skipped: false, seconds, result })
    }
}

/// Writes `value` to `path` atomically.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// The newest whole checkpoint of `dir` (path and env steps), if any.
pub fn newest_checkpoint(dir: &Path, keep: usize) -> Result<Option<(PathBuf, u64)>> {
    if !dir.is_dir() {
        return Ok(None);
    }
    let store = CheckpointStore::new(dir, keep);
    let loaded = store.load_latest().with_context(|| format!("reading {}", dir.display()))?;
    Ok(loaded.map(|l| (l.path, l.checkpoint.state.env_steps)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_runs_once_per_budget_and_an_unfinished_one_is_not_recorded() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path().join("r")).unwrap();
        let budget = serde_json::json!({ "n": 1 });
        let mut runs = 0;
        let mut work = |finished: bool| {
            runs += 1;
            Ok((serde_json::json!({ "runs": runs }), finished))
        };
        assert!(!run.stage("s", budget.clone(), Whole::ByRecord, || work(false)).unwrap().skipped);
        let second = run.stage("s", budget.clone(), Whole::ByRecord, || work(true)).unwrap();
        assert!(!second.skipped, "an unfinished stage was recorded");
        let third = run.stage("s", budget.clone(), Whole::ByRecord, || work(true)).unwrap();
        assert!(third.skipped);
        assert_eq!(third.result["runs"], 2);
        let bigger = run.stage("s", serde_json::json!({ "n": 2 }), Whole::ByRecord, || work(true));
        assert!(!bigger.unwrap().skipped, "a larger budget did not run the stage again");
        assert!(run.stage("s", budget.clone(), Whole::No, || work(true)).is_ok_and(|r| !r.skipped));
        assert!(run.stage("t", budget, Whole::Yes, || work(true)).unwrap().skipped);
        assert_eq!(runs, 4);
    }
}
