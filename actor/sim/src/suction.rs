//! The suction cup: seven proximity rays — one at the centre, six evenly spaced near
//! the rim — cast along the approach from the cup face; the cup holds an object when all seven
//! see that object within `ray_range_m`. The optional seal-quality model (Dex-Net 3.0 style)
//! also needs a flat contact ring and a vacuum force that carries the object's weight and the
//! gravity torque about the contact.

use crate::config::SuctionConfig;
use crate::scene::Scene;
use rapier3d::math::Vec3;

/// How far above the contact plane the rays start, metres (surfaces up to this much above the
/// plane — bumps, a neighbour — are seen too).
const RAY_LIFT_M: f32 = 0.02;
/// Gravity, m/s².
const GRAVITY: f32 = 9.81;

/// The outcome of a suction attempt.
#[derive(Debug, Clone, PartialEq)]
pub struct Suction {
    /// The held object (position in `scene.objects`), if the seal holds.
    pub held: Option<usize>,
    /// What each ray saw: object position (None = table/basket) and distance from the contact
    /// plane (negative above it); `None` when it saw nothing in range.
    pub rays: [Option<(Option<usize>, f32)>; 7],
}

/// The seven ray origins relative to the contact point, in the plane perpendicular to `normal`.
pub fn ray_offsets(normal: Vec3, offset: f32) -> [Vec3; 7] {
    let n = normal.normalize();
    let u = n.any_orthonormal_vector();
    let v = n.cross(u);
    let mut out = [Vec3::ZERO; 7];
    for (i, o) in out.iter_mut().enumerate().skip(1) {
        let a = std::f32::consts::TAU * (i - 1) as f32 / 6.0;
        *o = (u * a.cos() + v * a.sin()) * offset;
    }
    out
}

/// Tries to seal the cup at `point` approaching along `-normal`.
pub fn attempt(scene: &Scene, point: Vec3, normal: Vec3, c: &SuctionConfig) -> Suction {
    let n = normal.normalize();
    let mut rays = [None; 7];
    for (ray, offset) in rays.iter_mut().zip(ray_offsets(n, c.ray_offset_m)) {
        let origin = point + offset + n * RAY_LIFT_M;
        *ray = scene
            .cast_ray(origin, -n, RAY_LIFT_M + c.ray_range_m)
            .map(|(object, t)| (object, t - RAY_LIFT_M));
    }
    let target = match rays[0] {
        Some((Some(object), _)) => object,
        _ => return Suction { held: None, rays },
    };
    let all_see_it = rays.iter().all(|r| matches!(r, Some((Some(o), _)) if *o == target));
    let mut held = all_see_it.then_some(target);
    if held.is_some() && c.seal_model && !seal_holds(scene, target, point, n, &rays, c) {
        held = None;
    }
    Suction { held, rays }
}

/// The seal-quality model: ring flatness, weight and gravity torque against the vacuum force.
fn seal_holds(
    scene: &Scene,
    target: usize,
    point: Vec3,
    n: Vec3,
    rays: &[Option<(Option<usize>, f32)>; 7],
    c: &SuctionConfig,
) -> bool {
    let rim: Vec<f32> = rays[1..].iter().filter_map(|r| r.map(|(_, d)| d)).collect();
    let spread =
        rim.iter().copied().fold(f32::MIN, f32::max) - rim.iter().copied().fold(f32::MAX, f32::min);
    if spread > c.seal_max_spread_m {
        return false;
    }
    let weight = scene.mass(target) * GRAVITY;
    // The vacuum pulls along the cup axis; a tilted cup carries the weight partly in shear.
    if weight > c.seal_vacuum_force_n * n.z.max(0.0) {
        return false;
    }
    let lever = scene.centre_of_mass(target) - point;
    let torque = lever.cross(Vec3::new(0.0, 0.0, -weight)).length();
    torque <= c.seal_vacuum_force_n * c.cup_radius_m
}
