//! Reading a dataset split written by `pickfleet dataset` (format in
//! `pickfleet_dataset`), choosing image pairs, and turning views into network
//! input for an [`InputMode`].

use super::CodsError;
use pickfleet_dataset::{self as format, View};
use pickfleet_nets::InputMode;
use pickfleet_stats::SplitMix64;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::Tensor;

/// One scene of a split: its folder, image size and complete views.
#[derive(Debug, Clone)]
struct Scene {
    dir: PathBuf,
    width: usize,
    height: usize,
    views: Vec<usize>,
}

/// A split of a dataset (`DIR/<split>/scene_*`), with the views it has read kept in memory.
#[derive(Debug)]
pub struct Split {
    root: PathBuf,
    scenes: Vec<Scene>,
    cache: HashMap<(usize, usize), Arc<View>>,
}

impl Split {
    /// Opens `root/<split>`: every `scene_*` folder with a `scene.json` and at least two complete
    /// views. A damaged `scene.json` is an error naming it.
    pub fn open(root: &Path, split: &str) -> Result<Self, CodsError> {
        let dir = root.join(split);
        let entries = std::fs::read_dir(&dir).map_err(|source| {
            CodsError::Dataset(format::FormatError::Io { path: dir.clone(), source })
        })?;
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| {
                p.is_dir()
                    && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("scene_"))
            })
            .collect();
        dirs.sort();
        let mut scenes = Vec::new();
        for scene_dir in dirs {
            let meta = format::read_scene_meta(&scene_dir)?;
            let views: Vec<usize> =
                (0..meta.views).filter(|&v| format::view_complete(&scene_dir, v)).collect();
            if views.len() >= 2 {
                scenes.push(Scene {
                    dir: scene_dir,
                    width: meta.width,
                    height: meta.height,
                    views,
                });
            }
        }
        if scenes.is_empty() {
            return Err(CodsError::EmptySplit(dir));
        }
        let (width, height) = (scenes[0].width, scenes[0].height);
        if let Some(other) = scenes.iter().find(|s| (s.width, s.height) != (width, height)) {
            return Err(CodsError::MixedSizes(other.dir.join("scene.json")));
        }
        Ok(Self { root: dir, scenes, cache: HashMap::new() })
    }

    /// The split's folder.
    pub fn dir(&self) -> &Path {
        &self.root
    }

    /// Scenes with at least two complete views.
    pub fn scene_count(&self) -> usize {
        self.scenes.len()
    }

    /// Image width and height.
    pub fn image_size(&self) -> (usize, usize) {
        (self.scenes[0].width, self.scenes[0].height)
    }

    /// View `view` of scene `scene` (positions in this split's lists), read once and cached.
    pub fn view(&mut self, scene: usize, view: usize) -> Result<Arc<View>, CodsError> {
        if let Some(v) = self.cache.get(&(scene, view)) {
            return Ok(v.clone());
        }
        let s = &self.scenes[scene];
        let loaded = Arc::new(format::read_view(&s.dir, s.views[view], s.width, s.height)?);
        self.cache.insert((scene, view), loaded.clone());
        Ok(loaded)
    }

    /// A random scene and two distinct random views of it.
    pub fn random_pair(
        &mut self,
        rng: &mut SplitMix64,
    ) -> Result<(Arc<View>, Arc<View>), CodsError> {
        let scene = rng.below(self.scenes.len());
        let count = self.scenes[scene].views.len();
        let first = rng.below(count);
        let second = (first + 1 + rng.below(count - 1)) % count;
        Ok((self.view(scene, first)?, self.view(scene, second)?))
    }
}

/// `[C, H, W]` network input of a view: the channels of `mode` out of the one normalization
/// every network input goes through (`pickfleet_nets::input`).
pub fn input_tensor(view: &View, mode: InputMode) -> Tensor {
    let (w, h) = (view.width() as i64, view.height() as i64);
    let mut planes = Vec::new();
    pickfleet_nets::input::normalized_rgbd(&view.rgb, &view.depth, &mut planes);
    let rgbd = Tensor::from_slice(&planes).reshape([4, h, w]);
    match mode {
        InputMode::Rgbd => rgbd,
        InputMode::Rgb => rgbd.narrow(0, 0, 3),
        InputMode::Depth => rgbd.narrow(0, 3, 1),
    }
}

/// `[2, C, H, W]` input of an image pair.
pub fn pair_input(a: &View, b: &View, mode: InputMode) -> Tensor {
    Tensor::stack(&[input_tensor(a, mode), input_tensor(b, mode)], 0)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::correspond::tests::plane_view;
    use pickfleet_dataset::{FORMAT, SceneMeta};

    pub(crate) fn write_plane_dataset(
        root: &Path,
        split: &str,
        scenes: usize,
        views: usize,
        size: usize,
    ) {
        for s in 0..scenes {
            let dir = format::scene_dir(root, split, s);
            let meta = SceneMeta {
                format: FORMAT.into(),
                split: split.into(),
                seed: s as u64,
                objects: vec!["plane".into()],
                views,
                randomize_textures: false,
                width: size,
                height: size,
            };
            format::write_scene_meta(&dir, &meta).unwrap();
            for v in 0..views {
                let view =
                    plane_view(size, 0.5 + 0.02 * v as f32, 0.01 * (v as f32 - s as f32), false);
                format::write_view(&dir, v, &view).unwrap();
            }
        }
    }

    #[test]
    fn opens_a_split_and_draws_distinct_views() {
        let dir = tempfile::tempdir().unwrap();
        write_plane_dataset(dir.path(), "train", 2, 3, 16);
        let mut split = Split::open(dir.path(), "train").unwrap();
        assert_eq!(split.scene_count(), 2);
        assert_eq!(split.image_size(), (16, 16));
        let mut rng = SplitMix64::new(0);
        for _ in 0..20 {
            let (a, b) = split.random_pair(&mut rng).unwrap();
            assert_ne!(a.meta.pose, b.meta.pose);
        }
        let x = pair_input(&split.view(0, 0).unwrap(), &split.view(0, 1).unwrap(), InputMode::Rgbd);
        assert_eq!(x.size(), vec![2, 4, 16, 16]);
        assert_eq!(
            input_tensor(&split.view(0, 0).unwrap(), InputMode::Depth).size(),
            vec![1, 16, 16]
        );
        assert_eq!(
            input_tensor(&split.view(0, 0).unwrap(), InputMode::Rgb).size(),
            vec![3, 16, 16]
        );
    }

    /// CODs training and evaluation see exactly what the policy sees (actor and learner both
    /// build their input with `PolicyInput::from_obs`): no train/serve skew.
    #[test]
    fn cods_input_equals_the_policy_input_bit_for_bit() {
        let mut view = plane_view(16, 0.55, 0.02, true);
        view.depth[3] = 0.0; // a pixel that hit nothing
        let obs = pickfleet_nets::PickObs {
            width: 16,
            height: 16,
            rgb: &view.rgb,
            depth: &view.depth,
            valid: &[true; 64],
        };
        let policy = pickfleet_nets::PolicyInput::from_obs(&[obs], tch::Device::Cpu).rgbd;
        let cods = input_tensor(&view, InputMode::Rgbd).unsqueeze(0);
        let a = Vec::<f32>::try_from(policy.flatten(0, -1)).unwrap();
        let b = Vec::<f32>::try_from(cods.flatten(0, -1)).unwrap();
        assert_eq!(a.len(), b.len());
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        let depth = input_tensor(&view, InputMode::Depth);
        assert!(depth.equal(&cods.get(0).narrow(0, 3, 1)));
    }

    #[test]
    fn missing_splits_and_damaged_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let error = Split::open(dir.path(), "novel").unwrap_err().to_string();
        assert!(error.contains("novel"), "{error}");
        write_plane_dataset(dir.path(), "train", 1, 2, 8);
        let scene = format::scene_dir(dir.path(), "train", 0);
        std::fs::write(scene.join("view_0001_depth.png"), b"broken").unwrap();
        let mut split = Split::open(dir.path(), "train").unwrap();
        let error = split.view(0, 1).unwrap_err().to_string();
        assert!(error.contains("view_0001_depth.png"), "{error}");
        std::fs::write(scene.join("scene.json"), b"{").unwrap();
        let error = Split::open(dir.path(), "train").unwrap_err().to_string();
        assert!(error.contains("scene.json"), "{error}");
    }
}
