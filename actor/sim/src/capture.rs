//! Multi-view capture for the CODs dataset: a settled scene rendered from
//! arbitrary camera poses, each frame with RGB, depth, segmentation and the object-local surface
//! point of every pixel (exact correspondences between views).

pub use crate::render::camera::{CameraPose, Intrinsics};

use crate::config::SimConfig;
use crate::objects::{ObjectModel, ObjectSet};
use crate::render::raster::{self, Buffers};
use crate::render::texture::Texture;
use crate::render::{self as rendering, StaticMeshes};
use crate::rng::SimRng;
use crate::scene::Scene;
use crate::{SimError, Split};
use rapier3d::math::Vec3;
use std::sync::Arc;

/// One rendered view.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's pose (camera → world).
    pub pose: CameraPose,
    /// H·W·3 interleaved RGB.
    pub rgb: Vec<u8>,
    /// H·W depth along the optical axis, metres; 0.0 where nothing was hit.
    pub depth: Vec<f32>,
    /// 0 = background (table, basket), k + 1 = object k of the scene.
    pub segmentation: Vec<u16>,
    /// Object-local surface point per pixel (zeros for background).
    pub surface: Vec<[f32; 3]>,
}

/// `count` indices below `n`, in random order, none repeated before all `n` have been drawn.
fn distinct_draws(n: usize, count: usize, rng: &mut SimRng) -> Vec<usize> {
    let mut drawn = Vec::with_capacity(count);
    while drawn.len() < count {
        let mut round: Vec<usize> = (0..n).collect();
        // Fisher–Yates, then as much of the round as is still wanted.
        for i in (1..n).rev() {
            round.swap(i, rng.below(i + 1));
        }
        round.truncate(count - drawn.len());
        drawn.extend(round);
    }
    drawn
}

/// A settled scene that is rendered from many poses.
pub struct StaticScene {
    scene: Scene,
    statics: StaticMeshes,
    config: SimConfig,
}

impl std::fmt::Debug for StaticScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StaticScene").field("scene", &self.scene).finish()
    }
}

impl StaticScene {
    /// Drops `num_objects` objects of `split` and settles. The objects are distinct instances,
    /// drawn by `seed`, as long as the split has enough: a physical object set holds each object
    /// once, and two copies of a shape under random textures could not be told apart by their
    /// descriptors. A scene larger than the split repeats instances, each at most once more
    /// than any other.
    pub fn new(
        config: &SimConfig,
        split: Split,
        seed: u64,
        num_objects: usize,
    ) -> Result<Self, SimError> {
        config.validate()?;
        let set = ObjectSet::load(&config.objects, split)?;
        let objects: Vec<Arc<ObjectModel>> = set.objects.into_iter().map(Arc::new).collect();
        let mut rng = SimRng::new(seed);
        let models: Vec<Arc<ObjectModel>> = distinct_draws(objects.len(), num_objects, &mut rng)
            .into_iter()
            .map(|i| objects[i].clone())
            .collect();
        let mut scene = Scene::new(config);
        scene.drop_objects(&models, &mut rng);
        let statics = StaticMeshes::of(&scene);
        let mut out = Self { scene, statics, config: config.clone() };
        out.randomize_textures(rng.next_u64());
        Ok(out)
    }

    /// Instance name of object k (k = segmentation id − 1), in drop order; objects lost during
    /// the drop are absent, so the list is indexed by [`StaticScene::object_index`].
    pub fn object_instances(&self) -> Vec<String> {
        let count = self.scene.objects.last().map_or(0, |o| o.index + 1);
        let mut names = vec![String::new(); count];
        for o in &self.scene.objects {
            names[o.index] = o.model.name.clone();
        }
        names
    }

    /// Segmentation ids (k + 1) of the objects present.
    pub fn object_index(&self) -> Vec<usize> {
        self.scene.objects.iter().map(|o| o.index).collect()
    }

    /// New random textures for every object and the table (and the basket).
    pub fn randomize_textures(&mut self, seed: u64) {
        let mut rng = SimRng::derive(seed, crate::policy::stream::CAPTURE_POSES);
        for o in &mut self.scene.objects {
            o.texture = Texture::random(&mut rng);
        }
        self.scene.table_texture = Texture::random(&mut rng);
        self.scene.basket_texture = Texture::random(&mut rng);
    }

    /// A random pose over the workspace looking at the bin: on a cap of the sphere about the
    /// basket centre (0.35–0.7 m away, up to 50° from vertical), aimed near the centre.
    pub fn random_view(&self, seed: u64) -> CameraPose {
        let mut rng = SimRng::derive(seed, crate::policy::stream::CAPTURE_TEXTURES);
        let distance = rng.range(0.35, 0.7);
        let tilt = rng.range(0.0, 50f32.to_radians());
        let azimuth = rng.range(0.0, std::f32::consts::TAU);
        let b = &self.config.basket;
        let target = Vec3::new(
            rng.range(-0.25, 0.25) * b.inner_x_m,
            rng.range(-0.25, 0.25) * b.inner_y_m,
            b.wall_thickness_m,
        );
        let eye = target
            + Vec3::new(tilt.sin() * azimuth.cos(), tilt.sin() * azimuth.sin(), tilt.cos())
                * distance;
        let up = Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 0.0).normalize_or(Vec3::Y);
        CameraPose::look_at(eye, target, up)
    }

    /// Renders the scene from `pose`.
    pub fn render(&self, pose: &CameraPose, intrinsics: &Intrinsics) -> Frame {
        let mut buffers = Buffers::default();
        let items = rendering::rasterize_scene(
            &self.scene,
            &self.statics,
            pose,
            intrinsics,
            &mut buffers,
            true,
        );
        let mut rgb = Vec::new();
        raster::shade(&buffers, &items, &mut rgb);
        let mut depth = Vec::new();
        rendering::depth_image(&buffers, &mut depth);
        Frame {
            intrinsics: *intrinsics,
            pose: *pose,
            rgb,
            depth,
            segmentation: rendering::segmentation(&buffers, &self.scene),
            surface: rendering::surface(&buffers),
        }
    }

    /// The world pose of object k, if present (for mapping surface points to the world).
    pub fn object_pose(&self, k: usize) -> Option<rapier3d::math::Pose> {
        let i = self.scene.objects.iter().position(|o| o.index == k)?;
        Some(self.scene.pose(i))
    }

    /// The underlying scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_distinct_until_the_split_runs_out() {
        let mut rng = SimRng::new(7);
        let mut few = distinct_draws(28, 15, &mut rng);
        few.sort_unstable();
        few.dedup();
        assert_eq!(few.len(), 15);
        // 30 of 13: every instance twice, four of them a third time.
        let many = distinct_draws(13, 30, &mut rng);
        assert_eq!(many.len(), 30);
        let counts: Vec<usize> =
            (0..13).map(|i| many.iter().filter(|&&j| j == i).count()).collect();
        assert!(counts.iter().all(|&c| c == 2 || c == 3), "{counts:?}");
        let mut first_round = many[..13].to_vec();
        first_round.sort_unstable();
        assert_eq!(first_round, (0..13).collect::<Vec<_>>());
    }
}
