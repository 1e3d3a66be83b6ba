//! The scene: table, basket and the objects in it, simulated by rapier. Objects are dropped from
//! random poses above the basket and the world is stepped until all are at rest (the
//! `[sim.physics]` thresholds, with a step cap); objects that end outside the basket are removed
//! and counted.
//!
//! The drop lets one object fall at a time from `drop_height_m` above the pile beneath it, so
//! it lands with little energy: dropped five at a time in a column above the whole pile (up to
//! 60 cm), the objects hit the pile at ~3 m/s and 3 % of them bounced over the walls at 30
//! objects. Thirty objects fill the basket above its rim, so a landing object still pushes one
//! over the edge now and then (~1.5 %): such an object is dropped again, as a person filling a
//! bin puts it back ([`Scene::redropped`] counts them). What leaves the basket after that, in
//! the drop or while picking, is removed and counted.

use crate::arm::collision::StaticBox;
use crate::config::SimConfig;
use crate::objects::ObjectModel;
use crate::render::texture::Texture;
use crate::rng::SimRng;
use rapier3d::math::{Pose, Rot3, Vec3};
use rapier3d::parry::query::{Ray, RayCast};
use rapier3d::prelude::*;
use std::sync::Arc;

/// Seconds a body must be slow before rapier puts it to sleep.
const SLEEP_AFTER_S: f32 = 0.3;

/// Times an object that landed outside the basket during the drop is dropped again.
pub const DROP_RETRIES: usize = 3;

/// Height of the table top (world z), metres.
pub const TABLE_Z: f32 = 0.0;

/// One object in the scene.
#[derive(Debug, Clone)]
pub struct SceneObject {
    /// Index of the object in the drop order: its segmentation id is `index + 1`.
    pub index: usize,
    /// Its model.
    pub model: Arc<ObjectModel>,
    /// Its texture.
    pub texture: Texture,
    /// The rapier body.
    pub body: RigidBodyHandle,
}

/// The bin: physics world, static geometry, objects.
pub struct Scene {
    world: PhysicsWorld,
    config: SimConfig,
    /// Objects still in the basket, in drop order.
    pub objects: Vec<SceneObject>,
    /// The basket floor and walls, and the table, as boxes.
    pub statics: Vec<StaticBox>,
    /// Texture of the table.
    pub table_texture: Texture,
    /// Texture of the basket.
    pub basket_texture: Texture,
    /// Objects removed because they left the basket, since the drop.
    pub lost: usize,
    /// Drops repeated because the object landed outside the basket.
    pub redropped: usize,
}

impl std::fmt::Debug for Scene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scene")
            .field("objects", &self.objects.len())
            .field("lost", &self.lost)
            .finish()
    }
}

impl Clone for Scene {
    /// A copy that steps on exactly as the original would (the oracle's look-ahead settles a
    /// copy): bodies, colliders, islands, broad and narrow phase (contacts and their warm-start
    /// impulses) are copied; only rapier's per-step workspaces start empty.
    fn clone(&self) -> Self {
        let w = &self.world;
        let world = PhysicsWorld {
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            physics_pipeline: PhysicsPipeline::new(),
            collision_pipeline: CollisionPipeline::new(),
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            soft_bodies: w.soft_bodies.clone(),
            ccd_solver: w.ccd_solver.clone(),
        };
        Self {
            world,
            config: self.config.clone(),
            objects: self.objects.clone(),
            statics: self.statics.clone(),
            table_texture: self.table_texture,
            basket_texture: self.basket_texture,
            lost: self.lost,
            redropped: self.redropped,
        }
    }
}

/// The static boxes of the basket and table for `config`.
pub fn static_boxes(config: &SimConfig) -> Vec<StaticBox> {
    let b = &config.basket;
    let (hx, hy, t, h) =
        (b.inner_x_m / 2.0, b.inner_y_m / 2.0, b.wall_thickness_m, b.wall_height_m);
    let boxed = |centre: Vec3, half: Vec3| StaticBox { pose: Pose::from_translation(centre), half };
    vec![
        boxed(Vec3::new(0.0, 0.0, TABLE_Z - 0.025), Vec3::new(1.0, 1.0, 0.025)),
        boxed(Vec3::new(0.0, 0.0, t / 2.0), Vec3::new(hx + t, hy + t, t / 2.0)),
        boxed(Vec3::new(hx + t / 2.0, 0.0, h / 2.0), Vec3::new(t / 2.0, hy + t, h / 2.0)),
        boxed(Vec3::new(-hx - t / 2.0, 0.0, h / 2.0), Vec3::new(t / 2.0, hy + t, h / 2.0)),
        boxed(Vec3::new(0.0, hy + t / 2.0, h / 2.0), Vec3::new(hx, t / 2.0, h / 2.0)),
        boxed(Vec3::new(0.0, -hy - t / 2.0, h / 2.0), Vec3::new(hx, t / 2.0, h / 2.0)),
    ]
}

/// A uniformly random rotation.
pub fn random_rotation(rng: &mut SimRng) -> Rot3 {
    let (u1, u2, u3) =
        (rng.unit(), rng.unit() * std::f32::consts::TAU, rng.unit() * std::f32::consts::TAU);
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    Rot3::from_xyzw(a * u2.sin(), a * u2.cos(), b * u3.sin(), b * u3.cos()).normalize()
}

impl Scene {
    /// An empty bin: table and basket only.
    pub fn new(config: &SimConfig) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vec3::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = config.physics.timestep_s;
        world.integration_parameters.num_solver_iterations = config.physics.solver_iterations;
        let statics = static_boxes(config);
        let fixed = world.insert_body(RigidBodyBuilder::fixed());
        for b in &statics {
            let collider = ColliderBuilder::cuboid(b.half.x, b.half.y, b.half.z)
                .position(b.pose)
                .friction(config.physics.friction);
            world.insert_collider(collider, Some(fixed));
        }
        Self {
            world,
            config: config.clone(),
            objects: Vec::new(),
            statics,
            table_texture: Texture::solid(Vec3::new(0.55, 0.45, 0.35)),
            basket_texture: Texture::solid(Vec3::new(0.3, 0.35, 0.4)),
            lost: 0,
            redropped: 0,
        }
    }

    /// Adds an object at a pose (resting or not); returns its index.
    pub fn add_object(&mut self, model: Arc<ObjectModel>, pose: Pose, texture: Texture) -> usize {
        let index = self.objects.last().map_or(0, |o| o.index + 1);
        let body = self.world.insert_body(
            RigidBodyBuilder::dynamic().pose(pose).linear_damping(0.1).angular_damping(0.2),
        );
        // Resting bodies fall asleep after 0.3 s (rapier's default is 2 s), so a re-settle only
        // simulates the objects that a pick disturbed.
        self.world.bodies[body].activation_mut().time_until_sleep = SLEEP_AFTER_S;
        let collider = ColliderBuilder::new(model.shape.clone())
            .mass_properties(model.mass_properties(self.config.physics.density))
            .friction(self.config.physics.friction);
        self.world.insert_collider(collider, Some(body));
        self.objects.push(SceneObject { index, model, texture, body });
        index
    }

    /// Drops `models` one at a time, each from a random pose whose lowest point is
    /// `drop_height_m` above the pile (or the basket floor) beneath it, settling after each (at
    /// most `max_drop_steps` in all: half of it shared evenly by the objects, the rest to let
    /// the pile come to rest at the end). An object that lands outside the basket is dropped again
    /// from a new pose, at most [`DROP_RETRIES`] times (counted in [`Scene::redropped`]): the
    /// bin is filled as a person fills one. Returns the physics steps taken.
    pub fn drop_objects(&mut self, models: &[Arc<ObjectModel>], rng: &mut SimRng) -> usize {
        let budget = self.config.physics.max_drop_steps;
        // Half the budget is shared by the objects as they fall, the rest (with what they left
        // unused) lets the pile come to rest before the episode starts.
        let per_object = (budget / (2 * models.len()).max(1)).max(1);
        let mut steps = 0;
        let mut retries: Vec<usize> = Vec::with_capacity(models.len());
        for model in models {
            let texture = if self.config.texture.randomize {
                Texture::random(rng)
            } else {
                Texture::solid(Vec3::new(0.8, 0.3, 0.2))
            };
            let pose = self.drop_pose(model.radius, rng);
            self.add_object(model.clone(), pose, texture);
            retries.push(0);
            steps += self.settle(per_object.min(budget - steps));
            for _ in 0..DROP_RETRIES {
                if steps >= budget || !self.redrop_outside(&mut retries, rng) {
                    break;
                }
                steps += self.settle(per_object.min(budget - steps));
            }
        }
        // The rest of the budget lets the pile come to rest; what fell out is dropped again and
        // settled in another round.
        for round in 0..=DROP_RETRIES {
            steps += self.settle(budget - steps);
            if round == DROP_RETRIES || steps >= budget || !self.redrop_outside(&mut retries, rng) {
                break;
            }
        }
        self.remove_lost();
        steps
    }

    /// Drops again every object outside the basket that has retries left (`retries[index]`
    /// counts them by drop index); whether any was dropped.
    fn redrop_outside(&mut self, retries: &mut [usize], rng: &mut SimRng) -> bool {
        let mut any = false;
        for i in self.outside_basket() {
            let object = &self.objects[i];
            let Some(count) = retries.get_mut(object.index).filter(|c| **c < DROP_RETRIES) else {
                continue;
            };
            *count += 1;
            let (body, radius) = (object.body, object.model.radius);
            let pose = self.drop_pose(radius, rng);
            let body = &mut self.world.bodies[body];
            body.set_position(pose, true);
            body.set_linvel(Vec3::ZERO, true);
            body.set_angvel(Vec3::ZERO, true);
            self.redropped += 1;
            any = true;
        }
        any
    }

    /// A random drop pose for an object of bounding radius `r`: its centre inside the basket
    /// (80 % of the room its radius leaves), its lowest point `drop_height_m` above the pile.
    fn drop_pose(&self, r: f32, rng: &mut SimRng) -> Pose {
        let b = &self.config.basket;
        let margin_x = (b.inner_x_m / 2.0 - r).max(0.0) * 0.8;
        let margin_y = (b.inner_y_m / 2.0 - r).max(0.0) * 0.8;
        let (x, y) = (rng.range(-margin_x, margin_x), rng.range(-margin_y, margin_y));
        let z = self.pile_top_under(x, y, r) + self.config.physics.drop_height_m + r;
        Pose::from_parts(Vec3::new(x, y, z), random_rotation(rng))
    }

    /// The highest point of the pile within `radius` (horizontally) of (x, y), from the objects'
    /// bounding spheres; the basket floor where nothing is near.
    fn pile_top_under(&self, x: f32, y: f32, radius: f32) -> f32 {
        let floor = self.config.basket.wall_thickness_m;
        (0..self.objects.len())
            .filter_map(|i| {
                let p = self.pose(i).translation;
                let reach = radius + self.objects[i].model.radius;
                ((p.x - x).powi(2) + (p.y - y).powi(2) < reach * reach)
                    .then(|| p.z + self.objects[i].model.radius)
            })
            .fold(floor, f32::max)
    }

    /// Steps until every object is slower than the settle thresholds (or `max_steps`); returns
    /// the steps taken.
    pub fn settle(&mut self, max_steps: usize) -> usize {
        let (lin, ang) =
            (self.config.physics.settle_linear_mps, self.config.physics.settle_angular_radps);
        for step in 0..max_steps {
            let resting = self.objects.iter().all(|o| {
                let body = &self.world.bodies[o.body];
                body.is_sleeping() || (body.linvel().length() < lin && body.angvel().length() < ang)
            });
            if resting && step > 0 {
                return step;
            }
            self.world.step();
            self.remove_fallen();
        }
        max_steps
    }

    /// Removes objects that fell far below the table (never happens with the table in place;
    /// guards against tunnelling).
    fn remove_fallen(&mut self) {
        let fallen: Vec<usize> = (0..self.objects.len())
            .filter(|&i| self.pose(i).translation.z < TABLE_Z - 0.5)
            .collect();
        for i in fallen.into_iter().rev() {
            self.take(i);
            self.lost += 1;
        }
    }

    /// Positions (in `objects`) of the objects whose centre is outside the basket interior.
    fn outside_basket(&self) -> Vec<usize> {
        let b = &self.config.basket;
        (0..self.objects.len())
            .filter(|&i| {
                let p = self.pose(i).translation;
                p.x.abs() > b.inner_x_m / 2.0 || p.y.abs() > b.inner_y_m / 2.0 || p.z < TABLE_Z
            })
            .collect()
    }

    /// Removes and counts the objects whose centre is outside the basket interior.
    pub fn remove_lost(&mut self) -> usize {
        let outside = self.outside_basket();
        for &i in outside.iter().rev() {
            self.take(i);
        }
        self.lost += outside.len();
        outside.len()
    }

    fn take(&mut self, i: usize) -> SceneObject {
        let object = self.objects.remove(i);
        self.world.remove_body(object.body);
        object
    }

    /// Removes object `i` (a pick) and wakes the objects near it; returns it.
    pub fn remove_object(&mut self, i: usize) -> SceneObject {
        let centre = self.pose(i).translation;
        let radius = self.objects[i].model.radius;
        let nearby: Vec<RigidBodyHandle> = self
            .objects
            .iter()
            .enumerate()
            .filter(|(j, o)| {
                *j != i
                    && (self.world.bodies[o.body].translation() - centre).length()
                        < radius + o.model.radius + 0.02
            })
            .map(|(_, o)| o.body)
            .collect();
        let object = self.take(i);
        for handle in nearby {
            self.world.wake_up(handle, true);
        }
        object
    }

    /// The world pose of object `i` (position in the list).
    pub fn pose(&self, i: usize) -> Pose {
        *self.world.bodies[self.objects[i].body].position()
    }

    /// The mass of object `i`, kg.
    pub fn mass(&self, i: usize) -> f32 {
        self.world.bodies[self.objects[i].body].mass()
    }

    /// The world centre of mass of object `i`.
    pub fn centre_of_mass(&self, i: usize) -> Vec3 {
        self.world.bodies[self.objects[i].body].center_of_mass()
    }

    /// The nearest hit of a ray (unit `dir`) within `max_distance`: `Some((object position in the
    /// list or None for table/basket, distance))`.
    pub fn cast_ray(
        &self,
        origin: Vec3,
        dir: Vec3,
        max_distance: f32,
    ) -> Option<(Option<usize>, f32)> {
        let ray = Ray::new(origin, dir);
        let mut best: Option<(Option<usize>, f32)> = None;
        for (i, o) in self.objects.iter().enumerate() {
            let pose = self.pose(i);
            if (pose.translation - origin).length() > max_distance + o.model.radius {
                continue;
            }
            let limit = best.map_or(max_distance, |b| b.1);
            let local_origin = pose.inverse_transform_point(origin);
            let local_dir = pose.inverse_transform_vector(dir);
            if let Some(t) = o.model.cast_local_ray(local_origin, local_dir, limit) {
                best = Some((Some(i), t));
            }
        }
        for b in &self.statics {
            let limit = best.map_or(max_distance, |b| b.1);
            let cuboid = rapier3d::parry::shape::Cuboid::new(b.half);
            if let Some(t) = cuboid.cast_ray(&b.pose, &ray, limit, true) {
                best = Some((None, t));
            }
        }
        best
    }

    /// Bytes held by the physics world's bodies and colliders (approximate).
    pub fn approx_heap_bytes(&self) -> usize {
        self.world.bodies.len() * std::mem::size_of::<RigidBody>()
            + self.world.colliders.len() * std::mem::size_of::<Collider>()
    }

    /// The config the scene was built with.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }
}
