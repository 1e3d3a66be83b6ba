//! The `[sim]` config section: every number of the simulator as a field with its default. The
//! simulator (`pickfleet-sim`) re-exports this module as `pickfleet_sim::config`.

use crate::InvalidValue;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[sim]`: the simulated bin, camera, objects, physics, grasping, arm and rewards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Objects dropped into the basket at the start of an episode. Default 20 (the paper trains
    /// with 10 and tests with 20 and 30; the planner's labels from 20-object bins taught the
    /// safety the test bins need, docs/results/learning.md).
    pub num_objects: usize,
    /// `[sim.camera]`.
    pub camera: CameraConfig,
    /// `[sim.basket]`.
    pub basket: BasketConfig,
    /// `[sim.objects]`.
    pub objects: ObjectsConfig,
    /// `[sim.physics]`.
    pub physics: PhysicsConfig,
    /// `[sim.grasp]`.
    pub grasp: GraspConfig,
    /// `[sim.suction]`.
    pub suction: SuctionConfig,
    /// `[sim.arm]`.
    pub arm: ArmConfig,
    /// `[sim.reward]`.
    pub reward: RewardConfig,
    /// `[sim.texture]`.
    pub texture: TextureConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            num_objects: 20,
            camera: CameraConfig::default(),
            basket: BasketConfig::default(),
            objects: ObjectsConfig::default(),
            physics: PhysicsConfig::default(),
            grasp: GraspConfig::default(),
            suction: SuctionConfig::default(),
            arm: ArmConfig::default(),
            reward: RewardConfig::default(),
            texture: TextureConfig::default(),
        }
    }
}

/// `[sim.camera]`: the top camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Image width and height in pixels. Default 128 (the paper renders 256).
    pub resolution: usize,
    /// Vertical field of view in degrees. Default 60 (*code*: fx = 221.7 px at 256 px).
    pub fov_deg: f32,
    /// Height of the camera above the table top, in metres. Default 0.5.
    pub height_m: f32,
    /// Image pixels per action-map cell along each axis. Default 2 (*code*: 2 × 2 blocks).
    pub action_stride: usize,
    /// Largest random offset of the camera position per axis, in metres. Default 0.025 (*code*).
    pub jitter_position_m: f32,
    /// Largest random tilt of the camera about each axis, in degrees. Default 5 (*code*).
    pub jitter_angle_deg: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            resolution: 128,
            fov_deg: 60.0,
            height_m: 0.5,
            action_stride: 2,
            jitter_position_m: 0.025,
            jitter_angle_deg: 5.0,
        }
    }
}

/// `[sim.basket]`: the open basket standing on the table (centred at the world origin).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BasketConfig {
    /// Inner length along x, in metres. Default 0.40.
    pub inner_x_m: f32,
    /// Inner width along y, in metres. Default 0.30.
    pub inner_y_m: f32,
    /// Wall height above the table, in metres. Default 0.12.
    pub wall_height_m: f32,
    /// Thickness of the walls and the floor, in metres. Default 0.01.
    pub wall_thickness_m: f32,
}

impl Default for BasketConfig {
    fn default() -> Self {
        Self { inner_x_m: 0.40, inner_y_m: 0.30, wall_height_m: 0.12, wall_thickness_m: 0.01 }
    }
}

/// `[sim.objects]`: where the objects come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectsConfig {
    /// Folder of OBJ/URDF files to use as the object set instead of the procedural families
    /// (every `.obj`/`.urdf` below it, sorted by path). Default "" (procedural families).
    pub dir: PathBuf,
    /// Shares of an imported set given to train, test and novel, in that order. Default
    /// [0.32, 0.53, 0.15] (the paper's 28 / 47 / 13).
    pub split_ratio: [f32; 3],
    /// Scale applied to imported meshes on top of any URDF scale. Default 1.0.
    pub import_scale: f32,
    /// Most convex hulls per imported mesh (VHACD). Default 16.
    pub max_hulls: u32,
    /// VHACD voxel resolution. Default 48.
    pub vhacd_resolution: u32,
    /// Seed of the procedural instance shapes (the splits are fixed by it). Default 2024.
    pub family_seed: u64,
    /// Procedural instances of the train families in the train split. Default 28 (the paper's
    /// train split). More draws new shapes of the same families from the train split's own
    /// random stream (the first 28 stay the same; test instances are never among them): more
    /// object variety to train on. The procedural families only: refused with `dir`.
    pub train_instances: usize,
    /// Refuse the whole imported set at the first unusable file instead of skipping it with a
    /// warning. Default false.
    pub strict: bool,
}

impl Default for ObjectsConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::new(),
            split_ratio: [0.32, 0.53, 0.15],
            import_scale: 1.0,
            max_hulls: 16,
            vhacd_resolution: 48,
            family_seed: 2024,
            train_instances: PAPER_TRAIN_INSTANCES,
            strict: false,
        }
    }
}

/// Procedural instances in the paper's train split (GraspNet's 28): the default of
/// `objects.train_instances`, the only value an imported set takes.
pub const PAPER_TRAIN_INSTANCES: usize = 28;

/// `[sim.physics]`: rapier stepping, drop and settle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Physics time step in seconds. Default 0.01.
    pub timestep_s: f32,
    /// Solver iterations (rapier's substeps) per physics step. Default 4 (rapier's own). Fewer
    /// are not faster here: a disturbed pile jitters longer, so the re-settle after a pick takes
    /// more steps (docs/python.md measures 2 and 1).
    pub solver_iterations: usize,
    /// Settled when every object is slower than this, in m/s. Default 0.01 (*code*).
    pub settle_linear_mps: f32,
    /// Settled when every object turns slower than this, in rad/s. Default 1.0 (*code*).
    pub settle_angular_radps: f32,
    /// Most physics steps of the initial drop. Default 800.
    pub max_drop_steps: usize,
    /// Most physics steps of the re-settle after a pick. Default 150.
    pub max_settle_steps: usize,
    /// Height of a dropped object's lowest point above the pile (or the basket floor) beneath
    /// it, in metres; objects are dropped one at a time. Default 0.05.
    pub drop_height_m: f32,
    /// Friction coefficient of all surfaces. Default 0.6.
    pub friction: f32,
    /// Object density in kg/m³. Default 500.
    pub density: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            timestep_s: 0.01,
            solver_iterations: 4,
            settle_linear_mps: 0.01,
            settle_angular_radps: 1.0,
            max_drop_steps: 800,
            max_settle_steps: 150,
            drop_height_m: 0.05,
            friction: 0.6,
            density: 500.0,
        }
    }
}

/// `[sim.grasp]`: action pixel to grasp point and normal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspConfig {
    /// A pixel is valid when it lies this far above the empty basket, in metres. Default 0.002
    /// (*code*).
    pub valid_height_m: f32,
    /// Neighbourhood radius of the PCA normal, in metres. Default 0.03 (*code*).
    pub normal_radius_m: f32,
    /// Most neighbours in the PCA normal. Default 20 (*code*).
    pub normal_neighbours: usize,
    /// The approach normal is clipped to at most this angle from vertical, degrees. Default 60
    /// (*paper*).
    pub max_normal_angle_deg: f32,
    /// Also clear every cell whose approach the arm cannot plan (no IK solution within the
    /// limits, or a link or the cup touching the basket or the table on the way): the motion
    /// check a picking cell runs before it moves, against its own fixed geometry and the
    /// observed surface only. With `false` (the reference code's height-only mask) such a cell
    /// can be chosen and ends the episode. When no cell is left, the height-only mask stands.
    /// Default false (the paper's task: the policy learns which cells are safe).
    pub plan_mask: bool,
    /// Plan every height-valid cell's approach as `plan_mask` does, but only report the answers
    /// (`Obs::safe`, sent with the trajectories) and leave the valid mask as it is: training
    /// labels for the learner's safety term (`learner.safety_coef`); the policy still chooses among
    /// the height-valid cells, so the task stays the paper's. Only the actors' environments make
    /// them (`Env::for_learner`); evaluations and every other environment never do. Default true.
    pub plan_labels: bool,
    /// What those labels mark: with `true`, the cells that would pick — the approach plans clear
    /// *and* the cup's seven rays hold one object, the prediction `Env::step` acts on — instead of
    /// every cell whose approach is clear. The learner's safety term −log(1 − p_unlabelled) then
    /// reads −log p(picking cells): the simulator, as a privileged teacher, relabels the actors'
    /// own states with every cell it would accept (DAgger-style, set-valued), and a safe miss
    /// counts against a cell as a collision does. Nothing privileged is used acting. Needs
    /// `plan_labels`; not with `plan_mask` (the mask would become the teacher's answer).
    /// Default false (measured in docs/results/teacher.md).
    pub label_picks: bool,
    /// Label only some cells of each step instead of every height-valid one: after the policy
    /// has decided, the `label_top` cells it gave the most probability (among those it acted on)
    /// and `label_sample` more drawn uniformly from the rest of them. The learner weighs each
    /// sampled cell by (cells of the rest) / (cells sampled), so its estimate of the probability
    /// the policy gives unsafe cells stays unbiased. Both 0: every height-valid cell is labelled.
    /// They choose which cells `plan_labels` labels: without `plan_labels` nothing is labelled,
    /// and with `plan_mask` every cell is planned for the mask (and labelled), so there they have
    /// no effect. Default 32 (docs/results/throughput.md, "Labels of a sample of cells": a tenth
    /// of the full labels' cost, learning unchanged at equal env steps).
    pub label_top: usize,
    /// See `label_top`. Default 32.
    pub label_sample: usize,
}

impl GraspConfig {
    /// Whether the planner labels a sample of each step's cells (`label_top`, `label_sample`)
    /// instead of every height-valid cell: only with `plan_labels` on and `plan_mask` off.
    pub fn labels_sampled(&self) -> bool {
        self.plan_labels && !self.plan_mask && (self.label_top > 0 || self.label_sample > 0)
    }
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            valid_height_m: 0.002,
            normal_radius_m: 0.03,
            normal_neighbours: 20,
            max_normal_angle_deg: 60.0,
            plan_mask: false,
            plan_labels: true,
            label_picks: false,
            label_top: 32,
            label_sample: 32,
        }
    }
}

/// `[sim.suction]`: the cup and its 7 proximity rays.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SuctionConfig {
    /// Radius of the cup, in metres. Default 0.012.
    pub cup_radius_m: f32,
    /// Distance of the six rim rays from the centre ray, in metres. Default 0.011.
    pub ray_offset_m: f32,
    /// A ray detects the object when its surface is within this distance, in metres. Default
    /// 0.007 (*paper*).
    pub ray_range_m: f32,
    /// Also require the stricter seal-quality model (ring flatness and gravity torque). Default
    /// false.
    pub seal_model: bool,
    /// Seal model: largest spread of the rim rays' distances, in metres. Default 0.003.
    pub seal_max_spread_m: f32,
    /// Seal model: vacuum force of the cup, in newtons. Default 15.
    pub seal_vacuum_force_n: f32,
}

impl Default for SuctionConfig {
    fn default() -> Self {
        Self {
            cup_radius_m: 0.012,
            ray_offset_m: 0.011,
            ray_range_m: 0.007,
            seal_model: false,
            seal_max_spread_m: 0.003,
            seal_vacuum_force_n: 15.0,
        }
    }
}

/// `[sim.arm]`: the UR5 with the cup on its flange, and the approach.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Position of the robot base on the table, in metres. Default [-0.5, 0.0, 0.0].
    pub base_m: [f32; 3],
    /// Length of the cup tool from the flange to the cup face, in metres. Default 0.12.
    pub tool_length_m: f32,
    /// Pre-grasp height above the grasp point, in metres. Default 0.10 (*code*).
    pub pregrasp_height_m: f32,
    /// Approach start along the normal, in metres. Default 0.05 (*code*).
    pub approach_m: f32,
    /// How far past the surface the cup is pushed, in metres. Default 0.005 (*code*).
    pub overshoot_m: f32,
    /// Lower joint limits in radians. Default [-2π, -π, -π, -2π, -2π, -2π].
    pub joint_min: [f32; 6],
    /// Upper joint limits in radians. Default [2π, 0, π, 2π, 2π, 2π].
    pub joint_max: [f32; 6],
    /// Poses checked between two waypoints of the approach. Default 4.
    pub interpolation_steps: usize,
    /// Check the arm and cup against basket and table (a contact ends the episode). Default true.
    pub check_collisions: bool,
}

impl Default for ArmConfig {
    fn default() -> Self {
        use std::f32::consts::{PI, TAU};
        Self {
            base_m: [-0.5, 0.0, 0.0],
            tool_length_m: 0.12,
            pregrasp_height_m: 0.10,
            approach_m: 0.05,
            overshoot_m: 0.005,
            joint_min: [-TAU, -PI, -PI, -TAU, -TAU, -TAU],
            joint_max: [TAU, 0.0, PI, TAU, TAU, TAU],
            interpolation_steps: 4,
            check_collisions: true,
        }
    }
}

/// `[sim.reward]`: the paper's reward table and episode length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Reward of a successful pick. Default 0.1 (*paper*).
    pub pick_success: f32,
    /// Reward of a failed pick. Default -0.1 (*paper*).
    pub pick_failure: f32,
    /// Reward of a step that ends the episode without clearing the bin (IK failure, collision,
    /// action budget spent). Default -1.0 (*paper*).
    pub terminal_failure: f32,
    /// The episode ends after this many actions per object at the start. Default 2.0 (*paper*).
    pub max_actions_per_object: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            pick_success: 0.1,
            pick_failure: -0.1,
            terminal_failure: -1.0,
            max_actions_per_object: 2.0,
        }
    }
}

/// `[sim.texture]`: texture randomization of objects and table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TextureConfig {
    /// Draw a new random texture (colours, stripes, checkers, noise; planar, cylindrical or
    /// spherical projection) for every object and the table at each reset. Default true.
    pub randomize: bool,
}

impl Default for TextureConfig {
    fn default() -> Self {
        Self { randomize: true }
    }
}

fn positive(key: &str, value: f32) -> Result<(), InvalidValue> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(InvalidValue::new(key, format!("must be a positive number (got {value})")))
    }
}

fn non_negative(key: &str, value: f32) -> Result<(), InvalidValue> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(InvalidValue::new(key, format!("must be zero or positive (got {value})")))
    }
}

impl SimConfig {
    /// `(height, width)` of the action map: the image size divided by `camera.action_stride`
    /// (what `Env::action_size` reports, without building an environment).
    pub fn action_map(&self) -> (usize, usize) {
        let side = self.camera.resolution / self.camera.action_stride;
        (side, side)
    }

    /// SHA-256 (hex) of every setting that changes what an environment step means: the whole
    /// `[sim]` section (objects, physics, grasping, suction, arm, camera and so the action map,
    /// rewards, textures) but `objects.dir`, which names where the meshes lie on this host (the
    /// mesh files themselves are not hashed). Written as the section's `Debug` text, floats in
    /// their shortest round-trip form, so a setting added to `[sim]` is hashed too. The fleet's
    /// handshake refuses an actor whose hash is not the learner's.
    pub fn env_sha256(&self) -> String {
        use sha2::Digest;
        let mut canonical = self.clone();
        canonical.objects.dir = PathBuf::new();
        let digest = sha2::Sha256::digest(format!("pickfleet-env/1 {canonical:?}").as_bytes());
        digest.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Checks what serde cannot (ranges, consistency). The key is relative to `[sim]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if self.num_objects == 0 || self.num_objects > 200 {
            return Err(InvalidValue::new("num_objects", "must be between 1 and 200"));
        }
        let cam = &self.camera;
        if !(8..=2048).contains(&cam.resolution) {
            return Err(InvalidValue::new("camera.resolution", "must be 8 to 2048 pixels"));
        }
        if !(cam.fov_deg > 1.0 && cam.fov_deg < 179.0) {
            return Err(InvalidValue::new("camera.fov_deg", "must be between 1 and 179 degrees"));
        }
        if cam.action_stride == 0 || !cam.resolution.is_multiple_of(cam.action_stride) {
            return Err(InvalidValue::new(
                "camera.action_stride",
                "must be at least 1 and divide camera.resolution",
            ));
        }
        positive("camera.height_m", cam.height_m)?;
        if cam.height_m <= self.basket.wall_height_m {
            return Err(InvalidValue::new("camera.height_m", "must be above the basket walls"));
        }
        non_negative("camera.jitter_position_m", cam.jitter_position_m)?;
        non_negative("camera.jitter_angle_deg", cam.jitter_angle_deg)?;
        let b = &self.basket;
        positive("basket.inner_x_m", b.inner_x_m)?;
        positive("basket.inner_y_m", b.inner_y_m)?;
        positive("basket.wall_height_m", b.wall_height_m)?;
        positive("basket.wall_thickness_m", b.wall_thickness_m)?;
        if b.wall_thickness_m >= b.wall_height_m {
            return Err(InvalidValue::new(
                "basket.wall_thickness_m",
                "must be below the wall height",
            ));
        }
        let o = &self.objects;
        if o.split_ratio.iter().any(|r| !r.is_finite() || *r < 0.0)
            || o.split_ratio.iter().sum::<f32>() <= 0.0
        {
            return Err(InvalidValue::new(
                "objects.split_ratio",
                "must be three shares >= 0, not all 0",
            ));
        }
        positive("objects.import_scale", o.import_scale)?;
        if o.train_instances == 0 || o.train_instances > 10_000 {
            return Err(InvalidValue::new("objects.train_instances", "must be 1 to 10000"));
        }
        if !o.dir.as_os_str().is_empty() && o.train_instances != PAPER_TRAIN_INSTANCES {
            return Err(InvalidValue::new(
                "objects.train_instances",
                "applies to the procedural families only: an imported set (objects.dir) \
                 is divided by objects.split_ratio",
            ));
        }
        if o.max_hulls == 0 {
            return Err(InvalidValue::new("objects.max_hulls", "must be at least 1"));
        }
        if !(8..=512).contains(&o.vhacd_resolution) {
            return Err(InvalidValue::new("objects.vhacd_resolution", "must be 8 to 512"));
        }
        let p = &self.physics;
        positive("physics.timestep_s", p.timestep_s)?;
        if p.timestep_s > 0.05 {
            return Err(InvalidValue::new("physics.timestep_s", "must be at most 0.05 s"));
        }
        if !(1..=64).contains(&p.solver_iterations) {
            return Err(InvalidValue::new("physics.solver_iterations", "must be 1 to 64"));
        }
        positive("physics.settle_linear_mps", p.settle_linear_mps)?;
        positive("physics.settle_angular_radps", p.settle_angular_radps)?;
        if p.max_drop_steps == 0 {
            return Err(InvalidValue::new("physics.max_drop_steps", "must be at least 1"));
        }
        non_negative("physics.drop_height_m", p.drop_height_m)?;
        non_negative("physics.friction", p.friction)?;
        positive("physics.density", p.density)?;
        let g = &self.grasp;
        non_negative("grasp.valid_height_m", g.valid_height_m)?;
        positive("grasp.normal_radius_m", g.normal_radius_m)?;
        if g.normal_neighbours < 3 {
            return Err(InvalidValue::new("grasp.normal_neighbours", "must be at least 3"));
        }
        if !(0.0..=90.0).contains(&g.max_normal_angle_deg) {
            return Err(InvalidValue::new("grasp.max_normal_angle_deg", "must be 0 to 90 degrees"));
        }
        if g.label_picks && !g.plan_labels {
            return Err(InvalidValue::new(
                "grasp.label_picks",
                "labels the planner's cells: needs grasp.plan_labels = true",
            ));
        }
        if g.label_picks && g.plan_mask {
            return Err(InvalidValue::new(
                "grasp.label_picks",
                "cannot be used with grasp.plan_mask (the valid mask would be the cells that pick)",
            ));
        }
        let s = &self.suction;
        positive("suction.cup_radius_m", s.cup_radius_m)?;
        positive("suction.ray_offset_m", s.ray_offset_m)?;
        if s.ray_offset_m > s.cup_radius_m {
            return Err(InvalidValue::new("suction.ray_offset_m", "must not exceed cup_radius_m"));
        }
        positive("suction.ray_range_m", s.ray_range_m)?;
        positive("suction.seal_max_spread_m", s.seal_max_spread_m)?;
        positive("suction.seal_vacuum_force_n", s.seal_vacuum_force_n)?;
        let a = &self.arm;
        if a.base_m.iter().any(|v| !v.is_finite()) {
            return Err(InvalidValue::new("arm.base_m", "must be finite"));
        }
        positive("arm.tool_length_m", a.tool_length_m)?;
        non_negative("arm.pregrasp_height_m", a.pregrasp_height_m)?;
        non_negative("arm.approach_m", a.approach_m)?;
        non_negative("arm.overshoot_m", a.overshoot_m)?;
        for j in 0..6 {
            if !(a.joint_min[j].is_finite() && a.joint_max[j].is_finite())
                || a.joint_min[j] >= a.joint_max[j]
            {
                return Err(InvalidValue::new(
                    "arm.joint_min",
                    format!("joint {j}: the lower limit must be below the upper"),
                ));
            }
        }
        let r = &self.reward;
        for (key, v) in [
            ("reward.pick_success", r.pick_success),
            ("reward.pick_failure", r.pick_failure),
            ("reward.terminal_failure", r.terminal_failure),
        ] {
            if !v.is_finite() {
                return Err(InvalidValue::new(key, "must be finite"));
            }
        }
        positive("reward.max_actions_per_object", r.max_actions_per_object)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_their_key() {
        SimConfig::default().validate().unwrap();
        let mut c = SimConfig::default();
        c.camera.action_stride = 3;
        assert_eq!(c.validate().unwrap_err().key, "camera.action_stride");
        let mut c = SimConfig::default();
        c.physics.timestep_s = f32::NAN;
        assert_eq!(c.validate().unwrap_err().key, "physics.timestep_s");
        let mut c = SimConfig::default();
        c.physics.solver_iterations = 0;
        assert_eq!(c.validate().unwrap_err().key, "physics.solver_iterations");
        let mut c = SimConfig::default();
        c.suction.ray_offset_m = 0.05;
        assert_eq!(c.validate().unwrap_err().key, "suction.ray_offset_m");
        let c = SimConfig { num_objects: 0, ..SimConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "num_objects");
        let mut c = SimConfig::default();
        c.objects.train_instances = 0;
        assert_eq!(c.validate().unwrap_err().key, "objects.train_instances");
        let mut c = SimConfig::default();
        (c.objects.dir, c.objects.train_instances) = ("meshes".into(), 280);
        assert_eq!(c.validate().unwrap_err().key, "objects.train_instances");
        c.objects.train_instances = PAPER_TRAIN_INSTANCES;
        c.validate().unwrap();
    }
}
