//! The environment: `reset(seed)` drops the objects and renders the top camera;
//! `step(pixel)` turns an action-map pixel into a grasp, plans the UR5 approach, tries the
//! suction cup, removes a held object, re-settles, and scores the step with the paper's reward
//! table and terminal rules ([`crate::episode::score`]). [`Env::predict`] is what a step at a cell would report, computed
//! without moving anything; `step` acts on that same prediction, so the two cannot drift.

use crate::arm::{Approach, Arm};
use crate::config::SimConfig;
use crate::episode::{self, StepOutcome};
use crate::grasp::{self, Grasp, WorldPoints};
use crate::metrics::{EndCause, EpisodeStats};
use crate::objects::{ObjectModel, ObjectSet};
use crate::plan_mask::PlanCache;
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
    /// The height-valid cells whose approach the arm plans clear, action-map-sized; empty unless
    /// `sim.grasp.plan_mask` or `sim.grasp.plan_labels` is on.
    pub safe: Vec<bool>,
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
    /// Objects that left the basket in this step (pushed out by the re-settle).
    pub lost_this_step: usize,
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

/// What [`Env::step`] would report for a cell of the current scene ([`Env::predict`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prediction {
    /// The cell's pixel shows no surface: a failed pick, nothing moves.
    NoSurface,
    /// No IK solution within the joint limits on the approach (ends the episode).
    IkFailure(Grasp),
    /// The arm or cup would touch the basket or the table (ends the episode).
    Collision(Grasp),
    /// The approach is clear but the seven rays do not all see one object: a failed pick,
    /// nothing moves.
    Miss(Grasp),
    /// The approach is clear and the cup holds `object` (its position in
    /// [`Scene::objects`](crate::scene::Scene::objects)): it is picked and the rest re-settle.
    Hold {
        /// The grasp.
        grasp: Grasp,
        /// The held object's position in the scene's object list.
        object: usize,
    },
}

impl Prediction {
    /// The grasp, when the pixel shows a surface.
    pub fn grasp(&self) -> Option<&Grasp> {
        match self {
            Prediction::NoSurface => None,
            Prediction::IkFailure(g) | Prediction::Collision(g) | Prediction::Miss(g) => Some(g),
            Prediction::Hold { grasp, .. } => Some(grasp),
        }
    }

    /// The object the cup would hold.
    pub fn held(&self) -> Option<usize> {
        match self {
            Prediction::Hold { object, .. } => Some(*object),
            _ => None,
        }
    }

    /// An IK failure or a collision: the step would end the episode.
    pub fn is_unsafe(&self) -> bool {
        matches!(self, Prediction::IkFailure(_) | Prediction::Collision(_))
    }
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

/// Wall-clock time of the stages of the last `step` or episode start (for `sim bench` and the
/// actor's account of where its steps go). A start fills `drop` and `plan_mask` (its first
/// observation's plan) and leaves the rest zero.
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
    /// Dropping the episode's objects and letting them settle (an episode start).
    pub drop: Duration,
    /// Planning every valid cell's approach for the valid mask or its labels
    /// (`sim.grasp.plan_mask`, `sim.grasp.plan_labels`; part of `render`), or, with sampled
    /// labels, the cells asked for before the step ([`Env::label_cells`]; not part of `render`).
    pub plan_mask: Duration,
}

impl StepTimings {
    /// The rigid-body physics: the re-settle after a pick and the drop of an episode start.
    pub fn physics(&self) -> Duration {
        self.settle + self.drop
    }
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
    /// Time in [`Env::label_cells`] since the last step (it goes into that step's timings).
    label_time: Duration,
    split: Split,
    lost_in_drop: usize,
    skipped: Vec<(std::path::PathBuf, String)>,
    plan_cache: PlanCache,
    /// The observation's depth unprojected, for the planner's grasps (filled when it plans).
    world_points: WorldPoints,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env").field("split", &self.split).field("scene", &self.scene).finish()
    }
}

impl Env {
    /// An environment over `split`'s objects; call [`Env::reset`] before stepping. It never
    /// makes the planner's training labels (`grasp.plan_labels`): only [`Env::for_learner`] does.
    pub fn new(config: &SimConfig, split: Split) -> Result<Env, SimError> {
        let mut config = config.clone();
        config.grasp.plan_labels = false;
        config.grasp.label_picks = false;
        (config.grasp.label_top, config.grasp.label_sample) = (0, 0);
        Self::for_learner(&config, split)
    }

    /// [`Env::new`] with the planner's training labels in every observation (`Obs::safe`) when
    /// `grasp.plan_labels` is on, or with `grasp.label_top` / `grasp.label_sample` for the cells
    /// asked ([`Env::label_cells`]): for the actors, whose steps a learner reads.
    pub fn for_learner(config: &SimConfig, split: Split) -> Result<Env, SimError> {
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
            skipped: set.skipped,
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
            label_time: Duration::ZERO,
            split,
            lost_in_drop: 0,
            plan_cache: PlanCache::default(),
            world_points: WorldPoints::default(),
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
        self.start(models, rng)
    }

    /// Starts an episode with exactly `models` dropped, in that order (any models, not only the
    /// split's: pickability checks drop one instance alone). The seed fixes textures, camera
    /// jitter and drop poses.
    pub fn reset_with_models(&mut self, seed: u64, models: &[Arc<ObjectModel>]) -> Obs {
        self.start(models.to_vec(), SimRng::new(seed))
    }

    fn start(&mut self, models: Vec<Arc<ObjectModel>>, mut rng: SimRng) -> Obs {
        self.scene = Scene::new(&self.config);
        if self.config.texture.randomize {
            self.scene.table_texture = Texture::random(&mut rng);
            self.scene.basket_texture = Texture::random(&mut rng);
        }
        self.camera = camera::top_camera(&self.config.camera, Some(&mut rng));
        self.plan_cache.forget();
        self.timings = StepTimings::default();
        self.label_time = Duration::ZERO;
        let drop_start = Instant::now();
        self.scene.drop_objects(&models, &mut rng);
        self.timings.drop = drop_start.elapsed();
        self.lost_in_drop = self.scene.lost;
        self.stats = EpisodeStats {
            objects_start: self.scene.objects.len(),
            lost: self.scene.lost,
            lost_in_drop: self.scene.lost,
            ..EpisodeStats::default()
        };
        self.done = self.scene.objects.is_empty();
        if self.done {
            self.stats.end = Some(EndCause::EmptyAfterDrop);
        }
        self.render_empty();
        self.render_obs();
        self.obs.clone()
    }

    /// Takes one action. An out-of-range pixel, or a step after the end, is an error.
    pub fn step(&mut self, action: Pixel) -> Result<Step, SimError> {
        self.check_pixel(action)?;
        if self.done {
            return Err(SimError::EpisodeOver);
        }
        let (prediction, timings) = self.predict_timed(action);
        self.timings = timings;
        // The labels asked for the observation acted on ([`Env::label_cells`]).
        self.timings.plan_mask = std::mem::take(&mut self.label_time);
        self.stats.attempts += 1;
        let mut info = StepInfo {
            grasp: prediction.grasp().map(|g| (g.point.to_array(), g.normal.to_array())),
            ik_failure: matches!(prediction, Prediction::IkFailure(_)),
            collision: matches!(prediction, Prediction::Collision(_)),
            ..StepInfo::default()
        };
        if let Prediction::Hold { object, .. } = prediction {
            self.pick(object, &mut info);
        }
        if info.picked {
            self.stats.successes += 1;
        }
        info.objects_left = self.scene.objects.len();
        self.stats.lost = self.scene.lost;
        self.stats.lost_in_picking = self.scene.lost - self.lost_in_drop;
        info.objects_lost = self.scene.lost;
        info.actions = self.stats.attempts;
        let verdict = episode::score(
            &self.config.reward,
            &StepOutcome {
                picked: info.picked,
                unsafe_arm: info.ik_failure || info.collision,
                objects_left: info.objects_left,
                objects_start: self.stats.objects_start,
                successes: self.stats.successes,
                attempts: self.stats.attempts,
            },
        );
        let reward = verdict.reward;
        info.completed = verdict.completed;
        self.done = verdict.done;
        self.stats.ik_failures += usize::from(info.ik_failure);
        self.stats.collisions += usize::from(info.collision);
        self.stats.episode_return += reward;
        self.stats.completed = info.completed;
        if self.done {
            self.stats.end = Some(EndCause::of(&self.stats, info.ik_failure, info.collision));
        }
        let render_start = Instant::now();
        self.render_obs();
        self.timings.render = render_start.elapsed();
        Ok(Step { obs: self.obs.clone(), reward, done: self.done, info })
    }

    /// What [`Env::step`] would report for `action` in the current scene, without moving
    /// anything: the grasp of the cell, the arm's approach (IK and collision checks) and the
    /// seven suction rays. `step` acts on this same prediction. Answers after the episode's end
    /// too (the scene stays as it was); an out-of-range pixel is an error.
    pub fn predict(&self, action: Pixel) -> Result<Prediction, SimError> {
        self.check_pixel(action)?;
        Ok(self.predict_timed(action).0)
    }

    fn check_pixel(&self, action: Pixel) -> Result<(), SimError> {
        let (width, height) = self.action_size();
        if action.x >= width || action.y >= height {
            return Err(SimError::PixelOutOfRange { x: action.x, y: action.y, width, height });
        }
        Ok(())
    }

    /// The prediction for an in-range pixel and the time its stages took.
    fn predict_timed(&self, action: Pixel) -> (Prediction, StepTimings) {
        let mut timings = StepTimings::default();
        let started = Instant::now();
        let target = self.grasp_for(action);
        timings.grasp = started.elapsed();
        let Some(g) = target else {
            return (Prediction::NoSurface, timings);
        };
        let arm_start = Instant::now();
        let approach = self.arm.approach(g.point, g.normal);
        timings.arm = arm_start.elapsed();
        let prediction = match approach {
            Approach::IkFailure => Prediction::IkFailure(g),
            Approach::Collision => Prediction::Collision(g),
            Approach::Clear(_) => {
                let suction_start = Instant::now();
                let result = suction::attempt(&self.scene, g.point, g.normal, &self.config.suction);
                timings.grasp += suction_start.elapsed();
                match result.held {
                    Some(object) => Prediction::Hold { grasp: g, object },
                    None => Prediction::Miss(g),
                }
            }
        };
        (prediction, timings)
    }

    /// Removal of a held object and the re-settle.
    fn pick(&mut self, held: usize, info: &mut StepInfo) {
        let settle_start = Instant::now();
        let lost_before = self.scene.lost;
        let object = self.scene.remove_object(held);
        info.picked = true;
        info.picked_object = Some(object.model.name.clone());
        info.settle_steps = self.scene.settle(self.config.physics.max_settle_steps);
        self.scene.remove_lost();
        // Also those that fell through the table during the settle.
        info.lost_this_step = self.scene.lost - lost_before;
        self.timings.settle = settle_start.elapsed();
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

    /// The configuration this environment runs.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Whether the episode is over.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Counters of the current (or just finished) episode.
    pub fn episode_stats(&self) -> &EpisodeStats {
        &self.stats
    }

    /// Stage timings of the last step or episode start.
    pub fn last_timings(&self) -> StepTimings {
        self.timings
    }

    /// The arm that plans every approach (IK and collision checks against the basket).
    pub fn arm(&self) -> &Arm {
        &self.arm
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

    /// Imported object files of this split that were skipped, with the reason (see
    /// [`crate::objects::import`]); empty for the procedural families.
    pub fn skipped_objects(&self) -> &[(std::path::PathBuf, String)] {
        &self.skipped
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
            + self.obs.safe.capacity()
            + self.empty_depth.capacity() * 4
            + self.world_points.heap_bytes()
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
        self.obs.safe.clear();
        let grasp = &self.config.grasp;
        let (plan_mask, plan_labels) = (grasp.plan_mask, grasp.plan_labels);
        // Sampled labels are asked for after the policy has decided (`label_cells`).
        if plan_mask || (plan_labels && !grasp.labels_sampled()) {
            let started = Instant::now();
            self.obs.safe = self.plannable_cells();
            if plan_mask && self.obs.safe.contains(&true) {
                self.obs.valid.copy_from_slice(&self.obs.safe);
            }
            self.timings.plan_mask = started.elapsed();
        }
    }

    /// The planner's labels of some cells of the current observation (`true`: safe, the answer
    /// `Obs::safe` gives for every valid cell when `grasp.label_top` and `grasp.label_sample` are
    /// 0): what an actor asks for the cells it samples after deciding. Answered from the episode's
    /// plan cache where the depth around a cell has not changed; the time goes into
    /// [`StepTimings::plan_mask`] of the step that follows. Cells outside the action map are
    /// not labelled safe.
    pub fn label_cells(&mut self, cells: &[usize]) -> Vec<bool> {
        let started = Instant::now();
        let map_cells = self.obs.valid.len();
        let inside: Vec<usize> = cells.iter().copied().filter(|&c| c < map_cells).collect();
        self.world_points.fill(&self.obs.depth, &self.intrinsics, &self.camera);
        let mut cache = std::mem::take(&mut self.plan_cache);
        let (width, stride) = (self.intrinsics.width, self.config.camera.action_stride);
        let answers =
            cache.planned_cells(&inside, map_cells, &self.obs.depth, width, stride, |c| {
                self.plans_clear(c)
            });
        self.plan_cache = cache;
        let mut answers = answers.into_iter();
        let labels = cells.iter().map(|&c| c < map_cells && answers.next().unwrap_or(false));
        let labels = labels.collect();
        self.label_time += started.elapsed();
        labels
    }

    /// The valid cells whose approach [`Arm::approach`] plans clear (see [`crate::plan_mask`]);
    /// with `grasp.label_picks`, those of them whose suction rays also hold an object (the cells
    /// [`Env::predict`] says pick).
    fn plannable_cells(&mut self) -> Vec<bool> {
        let stride = self.config.camera.action_stride;
        self.world_points.fill(&self.obs.depth, &self.intrinsics, &self.camera);
        let mut cache = std::mem::take(&mut self.plan_cache);
        let safe = cache.planned(
            &self.obs.valid,
            &self.obs.depth,
            self.intrinsics.width,
            stride,
            |cell| self.plans_clear(cell),
        );
        self.plan_cache = cache;
        safe
    }

    /// Whether cell `cell`'s approach plans clear (with `grasp.label_picks`: and its suction
    /// rays hold an object; the rays go first there, they are cheaper than the plan). Both
    /// answers depend only on the depth within the grasp's reach (the rim rays land within
    /// `suction.ray_offset_m` of the grasp point), so the plan cache's rule holds for both.
    /// Needs `world_points` filled for the current depth.
    fn plans_clear(&self, cell: usize) -> bool {
        let (width, _) = self.action_size();
        let stride = self.config.camera.action_stride;
        let (x, y) = grasp::image_pixel(cell % width, cell / width, stride);
        let depth = &self.obs.depth;
        let grasp = self.world_points.grasp_at(depth, &self.intrinsics, x, y, &self.config.grasp);
        grasp.is_some_and(|g| {
            (!self.config.grasp.label_picks
                || suction::attempt(&self.scene, g.point, g.normal, &self.config.suction)
                    .held
                    .is_some())
                && matches!(self.arm.approach(g.point, g.normal), Approach::Clear(_))
        })
    }
}
