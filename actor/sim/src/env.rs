//! The environment (DESIGN §4): `reset(seed)` drops the objects and renders the top camera;
//! `step(pixel)` turns an action-map pixel into a grasp, plans the UR5 approach, tries the
//! suction cup, removes a held object, re-settles, and scores the step with the paper's reward
//! table and terminal rules.

use crate::arm::{Approach, Arm};
use crate::config::SimConfig;
use crate::grasp::{self, Grasp};
use crate::metrics::EpisodeStats;
use crate::objects::{ObjectModel, ObjectSet};
use crate::render::camera::{self, CameraPose, Intrinsics};
use crate::render::raster::Buffers;
use crate::render::texture::Texture;
use crate::render::{self as rendering, Background, StaticMeshes};
use crate::rng::SimRng;
use crate::scene::Scene;
use crate::{SimError, Split, suction};
use rapier3d::math::Vec3;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// An action: a cell of the action map (x to the right, y down).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Pixel {
    /// Column.
    pub x: usize,
    /// Row.
    pub y: usize,
}

/// What the policy sees: the top camera (row-major, H × W) and the valid mask (action-map size).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Obs {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// H·W·3 interleaved RGB.
    pub rgb: Vec<u8>,
    /// H·W depth, metres from the camera plane (0 where nothing was hit).
    pub depth: Vec<f32>,
    /// Action-map-sized mask (see [`Env::action_size`]), true = pickable.
    pub valid: Vec<bool>,
}

/// What happened in a step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepInfo {
    /// An object was picked and removed.
    pub picked: bool,
    /// No IK solution within the joint limits on the approach (ends the episode).
    pub ik_failure: bool,
    /// The arm or cup touched the basket or the table (ends the episode).
    pub collision: bool,
    /// Objects still in the basket.
    pub objects_left: usize,
    /// Objects lost (left the basket) since the reset, including during the drop.
    pub objects_lost: usize,
    /// Actions taken in this episode, this one included.
    pub actions: usize,
    /// Instance name of the picked object.
    pub picked_object: Option<String>,
    /// The grasp point and clipped normal, when the pixel showed a surface.
    pub grasp: Option<([f32; 3], [f32; 3])>,
    /// Physics steps of the re-settle after a pick.
    pub settle_steps: usize,
    /// The episode ended with every object picked.
    pub completed: bool,
}

/// One step's result.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The new observation.
    pub obs: Obs,
    /// Reward of this step.
    pub reward: f32,
    /// The episode is over.
    pub done: bool,
    /// Details.
    pub info: StepInfo,
}

/// Wall-clock time of the stages of the last `step` (for `sim bench`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimings {
    /// Rendering the new observation.
    pub render: Duration,
    /// Grasp point, normal and suction rays.
    pub grasp: Duration,
    /// IK and collision checks.
    pub arm: Duration,
    /// Re-settling after a pick.
    pub settle: Duration,
}

/// One simulated bin.
pub struct Env {
    config: SimConfig,
    objects: Vec<Arc<ObjectModel>>,
    scene: Scene,
    statics: StaticMeshes,
    arm: Arm,
    intrinsics: Intrinsics,
    camera: CameraPose,
    buffers: Buffers,
    background: Background,
    empty_depth: Vec<f32>,
    obs: Obs,
    stats: EpisodeStats,
    done: bool,
    timings: StepTimings,
    split: Split,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env").field("split", &self.split).field("scene", &self.scene).finish()
    }
}

impl Env {
    /// An environment over `split`'s objects; call [`Env::reset`] before stepping.
    pub fn new(config: &SimConfig, split: Split) -> Result<Env, SimError> {
        config.validate()?;
        let set = ObjectSet::load(&config.objects, split)?;
        let scene = Scene::new(config);
        let statics = StaticMeshes::of(&scene);
        let home = Vec3::new(0.0, 0.0, config.basket.wall_height_m + 0.15);
        let arm = Arm::new(&config.arm, config.suction.cup_radius_m, scene.statics.clone(), home);
        let intrinsics = Intrinsics::square(config.camera.resolution, config.camera.fov_deg);
        let mut env = Env {
            config: config.clone(),
            objects: set.objects.into_iter().map(Arc::new).collect(),
            scene,
            statics,
            arm,
            intrinsics,
            camera: camera::top_camera(&config.camera, None),
            buffers: Buffers::default(),
            background: Background::default(),
            empty_depth: Vec::new(),
            obs: Obs::default(),
            stats: EpisodeStats::default(),
            done: true,
            timings: StepTimings::default(),
            split,
        };
        env.render_empty();
        env.render_obs();
        Ok(env)
    }

    /// Starts an episode with `config.num_objects` objects.
    pub fn reset(&mut self, seed: u64) -> Obs {
        self.reset_with(seed, self.config.num_objects)
    }

    /// Starts an episode with `num_objects` objects drawn (with replacement) from the split.
    pub fn reset_with(&mut self, seed: u64, num_objects: usize) -> Obs {
        let mut rng = SimRng::new(seed);
        let models: Vec<Arc<ObjectModel>> =
            (0..num_objects).map(|_| self.objects[rng.below(self.objects.len())].clone()).collect();
        self.scene = Scene::new(&self.config);
        if self.config.texture.randomize {
            self.scene.table_texture = Texture::random(&mut rng);
            self.scene.basket_texture = Texture::random(&mut rng);
        }
        self.camera = camera::top_camera(&self.config.camera, Some(&mut rng));
        self.scene.drop_objects(&models, &mut rng);
        self.stats = EpisodeStats {
            objects_start: self.scene.objects.len(),
            lost: self.scene.lost,
            ..EpisodeStats::default()
        };
        self.done = self.scene.objects.is_empty();
        self.render_empty();
        self.render_obs();
        self.obs.clone()
    }

    /// Takes one action. An out-of-range pixel, or a step after the end, is an error.
    pub fn step(&mut self, action: Pixel) -> Result<Step, SimError> {
        let (width, height) = self.action_size();
        if action.x >= width || action.y >= height {
            return Err(SimError::PixelOutOfRange { x: action.x, y: action.y, width, height });
        }
        if self.done {
            return Err(SimError::EpisodeOver);
        }
        self.timings = StepTimings::default();
        self.stats.attempts += 1;
        let mut info = StepInfo::default();
        let started = Instant::now();
        let (ix, iy) = grasp::image_pixel(action.x, action.y, self.config.camera.action_stride);
        let target = grasp::grasp_at(
            &self.obs.depth,
            &self.intrinsics,
            &self.camera,
            ix,
            iy,
            &self.config.grasp,
        );
        self.timings.grasp = started.elapsed();
        if let Some(g) = target {
            info.grasp = Some((g.point.to_array(), g.normal.to_array()));
            self.try_pick(&g, &mut info);
        }
        let c = &self.config.reward;
        let mut reward = if info.picked { c.pick_success } else { c.pick_failure };
        if info.picked {
            self.stats.successes += 1;
        }
        info.objects_left = self.scene.objects.len();
        self.stats.lost = self.scene.lost;
        info.objects_lost = self.scene.lost;
        info.actions = self.stats.attempts;
        let budget = (self.stats.objects_start as f32 * c.max_actions_per_object).ceil() as usize;
        let unsafe_arm = info.ik_failure || info.collision;
        info.completed = info.objects_left == 0 && self.stats.successes == self.stats.objects_start;
        self.done = unsafe_arm || info.objects_left == 0 || self.stats.attempts >= budget;
        if self.done && !info.completed {
            reward = c.terminal_failure;
        }
        self.stats.ik_failures += usize::from(info.ik_failure);
        self.stats.collisions += usize::from(info.collision);
        self.stats.episode_return += reward;
        self.stats.completed = info.completed;
        let render_start = Instant::now();
        self.render_obs();
        self.timings.render = render_start.elapsed();
        Ok(Step { obs: self.obs.clone(), reward, done: self.done, info })
    }

    /// Approach, suction, removal and re-settle for one grasp.
    fn try_pick(&mut self, g: &Grasp, info: &mut StepInfo) {
        let arm_start = Instant::now();
        let approach = self.arm.approach(g.point, g.normal);
        self.timings.arm = arm_start.elapsed();
        match approach {
            Approach::IkFailure => info.ik_failure = true,
            Approach::Collision => info.collision = true,
            Approach::Clear(_) => {
                let suction_start = Instant::now();
                let result = suction::attempt(&self.scene, g.point, g.normal, &self.config.suction);
                self.timings.grasp += suction_start.elapsed();
                if let Some(held) = result.held {
                    let settle_start = Instant::now();
                    let object = self.scene.remove_object(held);
                    info.picked = true;
                    info.picked_object = Some(object.model.name.clone());
                    info.settle_steps = self.scene.settle(self.config.physics.max_settle_steps);
                    self.scene.remove_lost();
                    self.timings.settle = settle_start.elapsed();
                }
            }
        }
    }

    /// The current observation.
    pub fn observation(&self) -> &Obs {
        &self.obs
    }

    /// (width, height) of the action map.
    pub fn action_size(&self) -> (usize, usize) {
        let s = self.config.camera.action_stride;
        (self.intrinsics.width / s, self.intrinsics.height / s)
    }

    /// Whether the episode is over.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Counters of the current (or just finished) episode.
    pub fn episode_stats(&self) -> &EpisodeStats {
        &self.stats
    }

    /// Stage timings of the last step.
    pub fn last_timings(&self) -> StepTimings {
        self.timings
    }

    /// The scene (objects, poses, textures).
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The scene, mutably (benchmarks and tests that move objects themselves; the observation is
    /// only refreshed by the next `step` or `reset`).
    pub fn scene_mut(&mut self) -> &mut Scene {
        &mut self.scene
    }

    /// The top camera of this episode (jittered at reset) and its intrinsics.
    pub fn camera(&self) -> (&CameraPose, &Intrinsics) {
        (&self.camera, &self.intrinsics)
    }

    /// The split's objects.
    pub fn object_models(&self) -> &[Arc<ObjectModel>] {
        &self.objects
    }

    /// The grasp (point, PCA normal, clipped normal) an action would use, if its pixel shows a
    /// surface.
    pub fn grasp_for(&self, action: Pixel) -> Option<Grasp> {
        let (ix, iy) = grasp::image_pixel(action.x, action.y, self.config.camera.action_stride);
        grasp::grasp_at(&self.obs.depth, &self.intrinsics, &self.camera, ix, iy, &self.config.grasp)
    }

    /// Segmentation of the current view (0 = background, k + 1 = object k of the drop).
    pub fn segmentation(&mut self) -> Vec<u16> {
        rendering::rasterize_scene(
            &self.scene,
            &self.statics,
            &self.camera,
            &self.intrinsics,
            &mut self.buffers,
            true,
        );
        rendering::segmentation(&self.buffers, &self.scene)
    }

    /// Renders the current observation again and returns the time it took (for benchmarks).
    pub fn rerender(&mut self) -> Duration {
        let start = Instant::now();
        self.render_obs();
        start.elapsed()
    }

    /// Approximate bytes of memory held by this environment.
    pub fn approx_heap_bytes(&self) -> usize {
        let meshes: usize = self.objects.iter().map(|o| o.mesh.heap_bytes() + 2048).sum();
        meshes
            + self.buffers.heap_bytes()
            + self.background.buffers.heap_bytes()
            + self.background.rgb.capacity()
            + self.obs.rgb.capacity()
            + self.obs.depth.capacity() * 4
            + self.obs.valid.capacity()
            + self.empty_depth.capacity() * 4
            + self.scene.approx_heap_bytes()
            + self.statics.table.heap_bytes()
            + self.statics.basket.heap_bytes()
    }

    /// Renders table and basket for the episode's camera: the cached background of every frame
    /// and the empty-basket depth of the valid mask.
    fn render_empty(&mut self) {
        rendering::render_background(
            &self.scene,
            &self.statics,
            &self.camera,
            &self.intrinsics,
            &mut self.background,
        );
        rendering::depth_image(&self.background.buffers, &mut self.empty_depth);
    }

    fn render_obs(&mut self) {
        rendering::render_over_background(
            &self.scene,
            &self.statics,
            &self.camera,
            &self.intrinsics,
            &self.background,
            &mut self.buffers,
            &mut self.obs.rgb,
        );
        rendering::depth_image(&self.buffers, &mut self.obs.depth);
        self.obs.width = self.intrinsics.width;
        self.obs.height = self.intrinsics.height;
        self.obs.valid = grasp::valid_mask(
            &self.obs.depth,
            &self.empty_depth,
            self.intrinsics.width,
            self.config.camera.action_stride,
            self.config.grasp.valid_height_m,
        );
    }
}
