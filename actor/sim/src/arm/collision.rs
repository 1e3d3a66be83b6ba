//! Arm safety geometry: the UR5's links as capsules and the cup, checked against the static
//! world (basket floor and walls, table) as oriented boxes.

use rapier3d::math::{Pose, Vec3};

/// An oriented box: `pose` maps box-local to world, `half` are its half extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaticBox {
    /// Box-local to world.
    pub pose: Pose,
    /// Half extents.
    pub half: Vec3,
}

/// A capsule: the segment `a`–`b` swept by `radius`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// First end.
    pub a: Vec3,
    /// Second end.
    pub b: Vec3,
    /// Radius.
    pub radius: f32,
}

impl StaticBox {
    /// Distance from a world point to the box (0 inside).
    pub fn distance_to_point(&self, p: Vec3) -> f32 {
        let local = self.pose.inverse_transform_point(p);
        let outside = (local.abs() - self.half).max(Vec3::ZERO);
        outside.length()
    }

    /// Whether the capsule touches the box. The distance along a segment to a convex set is a
    /// convex function, so a ternary search finds its minimum.
    pub fn touches(&self, capsule: &Capsule) -> bool {
        // Quick reject: the segment's bounds in the box frame miss the box grown by the radius.
        let (a, b) = (
            self.pose.inverse_transform_point(capsule.a),
            self.pose.inverse_transform_point(capsule.b),
        );
        let reach = self.half + Vec3::splat(capsule.radius);
        if (a.min(b).cmpgt(reach)).any() || (a.max(b).cmplt(-reach)).any() {
            return false;
        }
        let f = |t: f32| self.distance_to_point(capsule.a + (capsule.b - capsule.a) * t);
        let (mut lo, mut hi) = (0.0f32, 1.0f32);
        for _ in 0..28 {
            let m1 = lo + (hi - lo) / 3.0;
            let m2 = hi - (hi - lo) / 3.0;
            if f(m1) <= f(m2) {
                hi = m2;
            } else {
                lo = m1;
            }
        }
        let best = f(0.5 * (lo + hi)).min(f(0.0)).min(f(1.0));
        best < capsule.radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_box_contact() {
        let wall = StaticBox {
            pose: Pose::from_translation(Vec3::new(0.0, 0.0, 0.05)),
            half: Vec3::new(0.2, 0.005, 0.05),
        };
        let hit =
            Capsule { a: Vec3::new(-0.1, -0.1, 0.05), b: Vec3::new(0.1, 0.1, 0.05), radius: 0.01 };
        let near =
            Capsule { a: Vec3::new(-0.1, 0.02, 0.05), b: Vec3::new(0.1, 0.02, 0.05), radius: 0.01 };
        let above =
            Capsule { a: Vec3::new(0.0, 0.0, 0.2), b: Vec3::new(0.0, 0.0, 0.12), radius: 0.01 };
        assert!(wall.touches(&hit));
        assert!(!wall.touches(&near));
        assert!(!wall.touches(&above));
        assert!(wall.touches(&Capsule { radius: 0.03, ..above }));
    }
}
