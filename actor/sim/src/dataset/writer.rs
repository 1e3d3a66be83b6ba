//! Writes the CODs multi-view dataset (paper: 170 static scenes, 20 of them with one object and
//! 150 with 2–15, 80 views each from random camera poses, textures re-randomized before every
//! view). Everything is derived from the master seed, scene by scene and view by view, so an
//! interrupted run started again skips the complete views and writes exactly what the
//! uninterrupted run would have written.

use super::format::{self, FormatError, Pose, SceneMeta, View, ViewMeta};
use crate::capture::{self, StaticScene};
use crate::{SimConfig, SimError, Split};
use pickfleet_config::CodsDatasetConfig;
use pickfleet_stats::{GOLDEN_GAMMA, mix64};
use std::path::{Path, PathBuf};

/// Why the dataset could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Reading or writing a dataset file failed.
    #[error(transparent)]
    Format(#[from] FormatError),
    /// The simulator refused the scene.
    #[error("cannot build scene {scene}")]
    Sim { scene: PathBuf, source: SimError },
    /// A scene folder written with other settings (resuming would mix two datasets).
    #[error("{path} was written with other settings ({reason}); use another --out or delete it")]
    Mismatch { path: PathBuf, reason: String },
}

/// What to write.
#[derive(Debug, Clone)]
pub struct DatasetPlan {
    /// Scenes per split.
    pub scenes: usize,
    /// Views per scene.
    pub views: usize,
    /// Splits to write, each in `OUT/<split>/`.
    pub splits: Vec<Split>,
    /// Master seed.
    pub seed: u64,
}

/// Reported after every view.
#[derive(Debug, Clone, Copy)]
pub struct WriteProgress {
    /// Views complete (written now or found complete).
    pub done: usize,
    /// Views of the whole plan.
    pub total: usize,
    /// Of `done`, views found complete from an earlier run.
    pub skipped: usize,
}

/// A finished run.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct WriteSummary {
    pub scenes: usize,
    pub views_written: usize,
    pub views_skipped: usize,
}

/// Independent seeds from (seed, stream, index): SplitMix64's mixer over their combination.
fn derive(seed: u64, stream: u64, index: u64) -> u64 {
    mix64(seed ^ stream.wrapping_mul(GOLDEN_GAMMA) ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03))
}

/// Objects in scene `index` of `scenes`: the first `single_object_fraction` of the scenes have
/// one object, the rest `min_objects..=max_objects`, drawn from the scene seed.
pub fn objects_in_scene(
    config: &CodsDatasetConfig,
    scenes: usize,
    index: usize,
    scene_seed: u64,
) -> usize {
    let single = (config.single_object_fraction * scenes as f64).round() as usize;
    if index < single {
        return 1;
    }
    let span = (config.max_objects - config.min_objects + 1) as u64;
    config.min_objects + (derive(scene_seed, 3, 0) % span) as usize
}

fn split_stream(split: Split) -> u64 {
    match split {
        Split::Train => 1,
        Split::Test => 2,
        Split::Novel => 3,
    }
}

fn to_view(frame: capture::Frame) -> View {
    View {
        meta: ViewMeta {
            intrinsics: frame.intrinsics,
            pose: Pose { position: frame.pose.position, rotation: frame.pose.rotation },
        },
        rgb: frame.rgb,
        depth: frame.depth,
        segmentation: frame.segmentation,
        surface: frame.surface,
    }
}

/// Writes (or completes) the dataset of `plan` under `out`.
pub fn write_dataset(
    sim: &SimConfig,
    config: &CodsDatasetConfig,
    plan: &DatasetPlan,
    out: &Path,
    progress: &mut dyn FnMut(&WriteProgress),
) -> Result<WriteSummary, DatasetError> {
    let intrinsics = capture::Intrinsics::square(config.resolution, sim.camera.fov_deg);
    let total = plan.splits.len() * plan.scenes * plan.views;
    let mut state = WriteProgress { done: 0, total, skipped: 0 };
    for &split in &plan.splits {
        for index in 0..plan.scenes {
            let dir = format::scene_dir(out, split.name(), index);
            let scene_seed = derive(plan.seed, split_stream(split), index as u64);
            let missing: Vec<usize> =
                (0..plan.views).filter(|&v| !format::view_complete(&dir, v)).collect();
            let found = plan.views - missing.len();
            if dir.join("scene.json").exists() {
                check_scene(&dir, split, scene_seed, plan.views, config)?;
            }
            state.done += found;
            state.skipped += found;
            if missing.is_empty() {
                progress(&state);
                continue;
            }
            let objects = objects_in_scene(config, plan.scenes, index, scene_seed);
            let mut scene = StaticScene::new(sim, split, scene_seed, objects)
                .map_err(|source| DatasetError::Sim { scene: dir.clone(), source })?;
            let meta = SceneMeta {
                format: format::FORMAT.into(),
                split: split.name().into(),
                seed: scene_seed,
                objects: scene.object_instances(),
                views: plan.views,
                randomize_textures: config.randomize_textures,
                width: intrinsics.width,
                height: intrinsics.height,
            };
            format::write_scene_meta(&dir, &meta)?;
            for view in missing {
                let view_seed = derive(scene_seed, 7, view as u64);
                if config.randomize_textures {
                    scene.randomize_textures(view_seed);
                }
                let pose = scene.random_view(view_seed);
                format::write_view(&dir, view, &to_view(scene.render(&pose, &intrinsics)))?;
                state.done += 1;
                progress(&state);
            }
        }
    }
    Ok(WriteSummary {
        scenes: plan.splits.len() * plan.scenes,
        views_written: total - state.skipped,
        views_skipped: state.skipped,
    })
}

/// Refuses to complete a scene folder written with other settings.
fn check_scene(
    dir: &Path,
    split: Split,
    seed: u64,
    views: usize,
    config: &CodsDatasetConfig,
) -> Result<(), DatasetError> {
    let meta = format::read_scene_meta(dir)?;
    let mismatch = |reason: String| DatasetError::Mismatch { path: dir.join("scene.json"), reason };
    if meta.split != split.name() || meta.seed != seed {
        return Err(mismatch(format!(
            "split {} seed {}, now split {} seed {seed}",
            meta.split,
            meta.seed,
            split.name()
        )));
    }
    if meta.views != views {
        return Err(mismatch(format!("{} views, now {views}", meta.views)));
    }
    if (meta.width, meta.height) != (config.resolution, config.resolution) {
        return Err(mismatch(format!(
            "{}×{} pixels, now {}",
            meta.width, meta.height, config.resolution
        )));
    }
    if meta.randomize_textures != config.randomize_textures {
        return Err(mismatch(format!(
            "randomize_textures {}, now {}",
            meta.randomize_textures, config.randomize_textures
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> (SimConfig, CodsDatasetConfig) {
        let sim = SimConfig::default();
        let config = CodsDatasetConfig { resolution: 24, max_objects: 3, ..Default::default() };
        (sim, config)
    }

    /// The seeds the writer derived before it used pickfleet-stats' mixer: every scene, object
    /// count and camera pose of a dataset stays the same.
    #[test]
    fn derived_seeds_keep_their_known_values() {
        assert_eq!(derive(11, 1, 4), 16_055_653_128_467_169_581);
        assert_eq!(derive(0, 3, 0), 487_617_019_471_545_679);
    }

    #[test]
    fn writes_resumes_and_refuses_other_settings() {
        let dir = tempfile::tempdir().unwrap();
        let (sim, config) = small();
        let plan = DatasetPlan { scenes: 2, views: 3, splits: vec![Split::Test], seed: 4 };
        let first = write_dataset(&sim, &config, &plan, dir.path(), &mut |_| {}).unwrap();
        assert_eq!((first.views_written, first.views_skipped), (6, 0));
        let scene = format::scene_dir(dir.path(), "test", 1);
        let view = format::read_view(&scene, 2, 24, 24).unwrap();
        assert!(view.segmentation.iter().any(|&s| s != 0), "the scene shows an object");
        assert!(view.depth.iter().any(|&d| d > 0.0));
        for s in 0..2 {
            let mut names =
                format::read_scene_meta(&format::scene_dir(dir.path(), "test", s)).unwrap().objects;
            let count = names.len();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), count, "scene {s} repeats an instance");
        }

        // Interrupt: drop one view and a half-written temporary file; the rerun restores both.
        std::fs::remove_file(format::view_meta_path(&scene, 2)).unwrap();
        std::fs::write(scene.join(".view_0002_rgb.png.tmp"), b"half").unwrap();
        let mut reports = Vec::new();
        let second =
            write_dataset(&sim, &config, &plan, dir.path(), &mut |p| reports.push(p.done)).unwrap();
        assert_eq!((second.views_written, second.views_skipped), (1, 5));
        assert_eq!(reports.last(), Some(&6));
        assert_eq!(
            format::read_view(&scene, 2, 24, 24).unwrap(),
            view,
            "the resumed view is identical"
        );

        let other = CodsDatasetConfig { randomize_textures: false, ..config };
        let error = write_dataset(&sim, &other, &plan, dir.path(), &mut |_| {}).unwrap_err();
        assert!(error.to_string().contains("scene.json"), "{error}");
    }

    #[test]
    fn the_share_of_single_object_scenes_follows_the_paper() {
        let config = CodsDatasetConfig::default();
        let counts: Vec<usize> =
            (0..170).map(|i| objects_in_scene(&config, 170, i, derive(0, 1, i as u64))).collect();
        assert_eq!(counts.iter().filter(|&&n| n == 1).count(), 20);
        assert!(counts[20..].iter().all(|&n| (2..=15).contains(&n)));
        assert!(counts.contains(&15) && counts.contains(&2));
    }
}
