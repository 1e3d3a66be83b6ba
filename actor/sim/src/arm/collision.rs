//! Arm safety geometry: the UR5's links as capsules and the cup, checked against the static
//! world (basket floor and walls, table) as oriented boxes.

use rapier3d::math::{Mat3, Pose, Vec3};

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
    /// The box's world-frame axis-aligned bounds (min, max corners).
    pub fn world_bounds(&self) -> (Vec3, Vec3) {
        let r = Mat3::from_quat(self.pose.rotation);
        let extent = r.x_axis.abs() * self.half.x
            + r.y_axis.abs() * self.half.y
            + r.z_axis.abs() * self.half.z;
        (self.pose.translation - extent, self.pose.translation + extent)
    }

    /// Whether the capsule touches the box: the segment's least distance to it, exactly.
    pub fn touches(&self, capsule: &Capsule) -> bool {
        // In the box frame, where the box is the axis-aligned [-half, half].
        let (a, b) = (
            self.pose.inverse_transform_point(capsule.a),
            self.pose.inverse_transform_point(capsule.b),
        );
        // Quick reject: the segment's bounds miss the box grown by the radius.
        let reach = self.half + Vec3::splat(capsule.radius);
        if (a.min(b).cmpgt(reach)).any() || (a.max(b).cmplt(-reach)).any() {
            return false;
        }
        segment_box_distance_squared(a, b, self.half) < capsule.radius * capsule.radius
    }
}

/// The least squared distance from the segment `a`–`b` to the box [-half, half]. Along the
/// segment, each axis adds max(|a + t (b − a)| − half, 0)², a quadratic in t between the points
/// where the segment crosses that axis's two faces; so between consecutive crossings the sum is
/// one quadratic, whose least value on that piece is at its vertex or an end.
pub fn segment_box_distance_squared(a: Vec3, b: Vec3, half: Vec3) -> f32 {
    let d = b - a;
    let (a, d, half) = (a.to_array(), d.to_array(), half.to_array());
    let at = |t: f32| -> f32 {
        (0..3)
            .map(|i| {
                let outside = ((a[i] + t * d[i]).abs() - half[i]).max(0.0);
                outside * outside
            })
            .sum()
    };
    // 0, the face crossings inside (0, 1), 1.
    let mut cuts = [0.0f32; 8];
    let mut n = 1;
    for i in 0..3 {
        if d[i] != 0.0 {
            for face in [-half[i], half[i]] {
                let t = (face - a[i]) / d[i];
                if t > 0.0 && t < 1.0 {
                    cuts[n] = t;
                    n += 1;
                }
            }
        }
    }
    cuts[n] = 1.0;
    n += 1;
    let cuts = &mut cuts[..n];
    cuts.sort_unstable_by(f32::total_cmp);
    // Each piece adds its vertex and its end; the first piece's start is 0.
    let mut best = at(0.0);
    for piece in cuts.windows(2) {
        let (t0, t1) = (piece[0], piece[1]);
        let middle = 0.5 * (t0 + t1);
        // The piece's quadratic Σ (c_i + t d_i)² over the axes outside the box on it.
        let (mut quadratic, mut linear) = (0.0f32, 0.0f32);
        for i in 0..3 {
            let v = a[i] + middle * d[i];
            let c = if v > half[i] {
                a[i] - half[i]
            } else if v < -half[i] {
                a[i] + half[i]
            } else {
                continue;
            };
            quadratic += d[i] * d[i];
            linear += c * d[i];
        }
        // No axis outside with a slope: constant on the piece, read at its middle (its ends can
        // round to just outside a face).
        let vertex = if quadratic > 0.0 { (-linear / quadratic).clamp(t0, t1) } else { middle };
        best = best.min(at(vertex)).min(at(t1));
    }
    best
}

impl Capsule {
    /// Whether the capsule's world-frame bounds meet `bounds` (min, max corners): false means it
    /// cannot touch what they hold.
    pub fn may_meet(&self, bounds: &(Vec3, Vec3)) -> bool {
        let grow = Vec3::splat(self.radius);
        let (low, high) = (self.a.min(self.b) - grow, self.a.max(self.b) + grow);
        !(low.cmpgt(bounds.1).any() || high.cmplt(bounds.0).any())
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

    /// The least distance over 20 001 points along the segment, each to the box.
    fn sampled_distance_squared(a: Vec3, b: Vec3, half: Vec3) -> f32 {
        (0..=20_000)
            .map(|i| {
                let p = a + (b - a) * (i as f32 / 20_000.0);
                (p.abs() - half).max(Vec3::ZERO).length_squared()
            })
            .fold(f32::INFINITY, f32::min)
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(500))]
        #[test]
        fn the_segment_box_distance_is_the_least_over_the_segment(
            a in proptest::array::uniform3(-0.5f32..0.5),
            b in proptest::array::uniform3(-0.5f32..0.5),
            half in proptest::array::uniform3(0.001f32..0.2),
        ) {
            let (a, b, half) = (Vec3::from(a), Vec3::from(b), Vec3::from(half));
            let exact = segment_box_distance_squared(a, b, half).sqrt();
            let sampled = sampled_distance_squared(a, b, half).sqrt();
            // Never more than the sampled least (it is the least), and sampling 1/20 000 of a
            // segment under 1.8 m long misses the least by at most ~1e-4 m.
            proptest::prop_assert!(exact <= sampled + 1e-6, "{exact} > {sampled}");
            proptest::prop_assert!(sampled - exact <= 1.2e-4, "{exact} vs {sampled}");
        }
    }

    #[test]
    fn a_rotated_box_lies_within_its_world_bounds() {
        let rotation =
            rapier3d::math::Rot3::from_euler(rapier3d::glamx::EulerRot::XYZ, 0.3, -0.7, 1.1);
        let b = StaticBox {
            pose: Pose::from_parts(Vec3::new(0.1, -0.2, 0.3), rotation),
            half: Vec3::new(0.05, 0.1, 0.2),
        };
        let (low, high) = b.world_bounds();
        for corner in 0..8 {
            let sign = |bit: usize| if corner & bit == 0 { -1.0 } else { 1.0 };
            let local = b.half * Vec3::new(sign(1), sign(2), sign(4));
            let world = b.pose * local;
            assert!(world.cmpge(low - 1e-6).all() && world.cmple(high + 1e-6).all());
        }
        // A capsule whose bounds miss them does not touch the box.
        let away = Capsule { a: high + 0.05, b: high + 0.1, radius: 0.01 };
        assert!(!away.may_meet(&(low, high)) && !b.touches(&away));
    }

    #[test]
    fn a_segment_inside_or_through_the_box_is_at_distance_zero() {
        let half = Vec3::new(0.1, 0.2, 0.3);
        let through = segment_box_distance_squared(Vec3::new(-1.0, 0.0, 0.0), Vec3::X, half);
        assert_eq!(through, 0.0);
        let inside = segment_box_distance_squared(Vec3::splat(0.01), Vec3::splat(-0.02), half);
        assert_eq!(inside, 0.0);
        // Parallel to a face, 0.05 above it.
        let above = segment_box_distance_squared(
            Vec3::new(-1.0, 0.0, 0.35),
            Vec3::new(1.0, 0.0, 0.35),
            half,
        );
        assert!((above.sqrt() - 0.05).abs() < 1e-6);
    }
}
