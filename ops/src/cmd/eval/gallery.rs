//! `pickfleet eval --gallery DIR`: the failures of an evaluation on one page. For every episode
//! that did not complete, the picture of the step that ended it (`seed-K.png`: the observation
//! it was decided on, the chosen cell ringed, what the step did and why the episode ended
//! written on it; a network policy's probability map beside it), and `index.md`, a table of
//! them with their seeds and the `pickfleet replay` command that plays each again. With
//! `--matrix` every row gets its own folder and `DIR/index.md` lists the rows.

use super::Chosen;
use crate::cmd::replay::record::{self, Episode, Recorder};
use crate::plots::{frame, heatmap};
use anyhow::{Context, Result};
use pickfleet_config::EvalBins;
use pickfleet_sim::EvalSpec;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The observer of a row whose failures go into a gallery (it keeps each episode's last step).
pub fn recorder() -> Recorder {
    Recorder::new(true)
}

/// One row of an evaluation.
pub struct Cell<'a> {
    pub bins: &'a EvalBins,
    pub spec: EvalSpec,
    pub greedy: bool,
    pub chosen: &'a Chosen,
}

impl Cell<'_> {
    /// `test-20`, with `-greedy` or `-sampled` for a network policy.
    pub fn name(&self) -> String {
        let mode = match (self.chosen.stochastic, self.greedy) {
            (false, _) => "",
            (true, true) => "-greedy",
            (true, false) => "-sampled",
        };
        format!("{}-{}{mode}", self.spec.split, self.spec.objects)
    }

    /// What every picture's title says.
    fn title(&self, seed: u64) -> String {
        format!("{} · {} · eval.set {} seed {seed}", self.chosen.label, self.name(), self.bins.set)
    }

    /// The command that replays episode `seed` of this row.
    fn replay_command(&self, seed: u64) -> String {
        let greedy = if self.greedy && self.chosen.stochastic { " --greedy" } else { "" };
        format!(
            "pickfleet replay --policy {} --split {} --objects {} --seed {seed}{greedy} --set eval.set={} --out seed-{seed}.gif",
            self.chosen.label, self.spec.split, self.spec.objects, self.bins.set
        )
    }
}

/// What [`write`] wrote for one row.
#[derive(Debug)]
pub struct Written {
    pub name: String,
    pub folder: PathBuf,
    pub episodes: usize,
    pub failures: usize,
}

/// Writes the pictures of the episodes of `episodes` that did not complete, and their
/// `index.md`, to `folder`.
pub fn write(cell: &Cell<'_>, episodes: Vec<Episode>, folder: &Path) -> Result<Written> {
    std::fs::create_dir_all(folder)
        .with_context(|| format!("creating the gallery folder {}", folder.display()))?;
    let total = episodes.len();
    let mut failed: Vec<Episode> = episodes.into_iter().filter(|e| !e.stats.completed).collect();
    let mut table = String::new();
    for episode in &mut failed {
        let title = cell.title(episode.seed);
        let view = match episode.steps.len() {
            0 => record::end_view(episode, &title),
            n => record::step_view(episode, n - 1, &title),
        };
        let file = format!("seed-{}.png", episode.seed);
        let picture = frame::render(&view).map_err(anyhow::Error::msg)?;
        heatmap::write_png(&picture, &folder.join(&file))?;
        let ended = match episode.steps.last() {
            Some(step) => record::outcome(step).0,
            None => record::end_cause(episode.stats.end).to_string(),
        };
        let s = &episode.stats;
        let _ = writeln!(
            table,
            "| {} | {} | {} | {ended} | {} of {} | {} | [{file}]({file}) | `{}` |",
            episode.seed,
            episode.index,
            record::end_cause(s.end),
            s.successes,
            s.objects_start,
            s.attempts,
            cell.replay_command(episode.seed)
        );
    }
    let (first, last) =
        (cell.spec.seed, cell.spec.seed + cell.spec.episodes.saturating_sub(1) as u64);
    let mut index = format!(
        "# {}: the episodes that did not complete\n\n`{}` on {}, eval.set = {} (seeds {first}–{last}): \
         {} of {total} episodes did not complete. Each picture is the step that ended the episode: \
         the observation the policy decided on, the chosen cell ringed in red, what the step did \
         and why the episode ended.\n\n",
        cell.name(),
        cell.chosen.label,
        cell.name(),
        cell.bins.set,
        failed.len()
    );
    if failed.is_empty() {
        index.push_str("Every episode completed.\n");
    } else {
        index.push_str(
            "| seed | episode | ended by | last step | picked | attempts | picture | replay |\n\
             |---|---|---|---|---|---|---|---|\n",
        );
        index.push_str(&table);
    }
    let path = folder.join("index.md");
    std::fs::write(&path, index).with_context(|| format!("writing {}", path.display()))?;
    tracing::info!("gallery of {} failed episodes in {}", failed.len(), folder.display());
    Ok(Written {
        name: cell.name(),
        folder: folder.to_path_buf(),
        episodes: total,
        failures: failed.len(),
    })
}

/// `DIR/index.md` of a `--matrix` gallery: one line per row and its folder.
pub fn write_matrix_index(dir: &Path, rows: &[Written]) -> Result<()> {
    let mut index = String::from(
        "# The episodes that did not complete, per row\n\n| row | did not complete | gallery |\n|---|---|---|\n",
    );
    for row in rows {
        let folder =
            row.folder.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
        let _ = writeln!(
            index,
            "| {} | {} of {} | [{folder}/index.md]({folder}/index.md) |",
            row.name, row.failures, row.episodes
        );
    }
    let path = dir.join("index.md");
    std::fs::write(&path, index).with_context(|| format!("writing {}", path.display()))
}
