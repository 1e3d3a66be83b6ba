//! Texture randomization: per object and for the table, random colours with a
//! pattern (solid, stripes, checkers, value noise) projected onto the surface (planar,
//! cylindrical or spherical) from the object-local surface point, so a texture follows its object.

use crate::rng::SimRng;
use rapier3d::math::Vec3;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// The pattern of a texture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// One colour.
    Solid,
    /// Bands along the first texture coordinate.
    Stripes,
    /// A checkerboard.
    Checkers,
    /// Smooth value noise blending the two colours.
    Noise,
}

/// How a local surface point becomes two texture coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Onto the plane spanned by two local axes.
    Planar { u: Vec3, v: Vec3 },
    /// Angle about the local z axis, and height.
    Cylindrical,
    /// Longitude and latitude about the local origin.
    Spherical,
}

/// A procedural texture evaluated at object-local points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Texture {
    /// The pattern.
    pub pattern: Pattern,
    /// The projection.
    pub projection: Projection,
    /// First colour, linear RGB in [0, 1].
    pub colour_a: Vec3,
    /// Second colour.
    pub colour_b: Vec3,
    /// Pattern cells per metre (planar, cylindrical height) or per turn (angles).
    pub frequency: f32,
    /// Noise seed.
    pub seed: u32,
}

impl Texture {
    /// A plain texture of one colour.
    pub fn solid(colour: Vec3) -> Self {
        Self {
            pattern: Pattern::Solid,
            projection: Projection::Spherical,
            colour_a: colour,
            colour_b: colour,
            frequency: 1.0,
            seed: 0,
        }
    }

    /// A random texture.
    pub fn random(rng: &mut SimRng) -> Self {
        let colour = |rng: &mut SimRng| Vec3::new(rng.unit(), rng.unit(), rng.unit());
        let pattern =
            [Pattern::Solid, Pattern::Stripes, Pattern::Checkers, Pattern::Noise][rng.below(4)];
        let projection = match rng.below(3) {
            0 => {
                let axes = [Vec3::X, Vec3::Y, Vec3::Z];
                let first = rng.below(3);
                let second = (first + 1 + rng.below(2)) % 3;
                Projection::Planar { u: axes[first], v: axes[second] }
            }
            1 => Projection::Cylindrical,
            _ => Projection::Spherical,
        };
        Self {
            pattern,
            projection,
            colour_a: colour(rng),
            colour_b: colour(rng),
            frequency: rng.range(20.0, 80.0),
            seed: rng.next_u32(),
        }
    }

    /// The colour at a local surface point.
    #[inline]
    pub fn colour(&self, p: Vec3) -> Vec3 {
        if self.pattern == Pattern::Solid {
            return self.colour_a;
        }
        let (u, v) = match self.projection {
            Projection::Planar { u, v } => (p.dot(u) * self.frequency, p.dot(v) * self.frequency),
            Projection::Cylindrical => {
                let turns = (fast_atan2(p.y, p.x) / TAU + 0.5) * 8.0;
                (turns, p.z * self.frequency)
            }
            Projection::Spherical => {
                let r = p.length().max(1e-6);
                let turns = (fast_atan2(p.y, p.x) / TAU + 0.5) * 8.0;
                let polar = FRAC_PI_2 - fast_atan2(p.z, (r * r - p.z * p.z).max(0.0).sqrt());
                (turns, polar / PI * 6.0)
            }
        };
        let t = match self.pattern {
            Pattern::Solid => 0.0,
            Pattern::Stripes => (u - fast_floor(u) as f32 >= 0.5) as u8 as f32,
            Pattern::Checkers => ((fast_floor(u) + fast_floor(v)) & 1) as f32,
            Pattern::Noise => value_noise(u, v, self.seed),
        };
        self.colour_a + (self.colour_b - self.colour_a) * t
    }
}

/// `x.floor()` as an integer for |x| < 2³¹ (inlined; the baseline x86-64 target has no
/// rounding instruction, so `f32::floor` is a library call).
#[inline]
fn fast_floor(x: f32) -> i32 {
    let t = x as i32;
    t - i32::from(x < t as f32)
}

/// atan2 to within about 0.01 rad (plenty for texture coordinates), without libm.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = (ax.min(ay), ax.max(ay));
    if hi == 0.0 {
        return 0.0;
    }
    let a = lo / hi;
    let s = a * a;
    let mut r = ((-0.046_496_474 * s + 0.159_314_22) * s - 0.327_622_77) * s * a + a;
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

fn lattice(x: i32, y: i32, seed: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed;
    h = (h ^ (h >> 13)).wrapping_mul(0x85eb_ca6b);
    h ^= h >> 16;
    (h & 0xffff) as f32 / 65535.0
}

/// Smooth 2D value noise in [0, 1].
fn value_noise(u: f32, v: f32, seed: u32) -> f32 {
    let (ix, iy) = (fast_floor(u), fast_floor(v));
    let (x0, y0) = (ix as f32, iy as f32);
    let (fx, fy) = (u - x0, v - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let a = lattice(ix, iy, seed);
    let b = lattice(ix + 1, iy, seed);
    let c = lattice(ix, iy + 1, seed);
    let d = lattice(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_is_close() {
        for i in 0..1000 {
            let a = i as f32 * 0.0125 - 6.0;
            let (y, x) = (a.sin() * 0.3, a.cos() * 0.3);
            assert!((fast_atan2(y, x) - y.atan2(x)).abs() < 0.01, "{a}");
        }
    }

    #[test]
    fn patterns_vary_over_the_surface_and_stay_in_range() {
        let mut rng = SimRng::new(3);
        let mut saw_variation = false;
        for _ in 0..40 {
            let t = Texture::random(&mut rng);
            let samples: Vec<Vec3> = (0..50)
                .map(|i| t.colour(Vec3::new(i as f32 * 0.003, (i * 7 % 11) as f32 * 0.004, 0.01)))
                .collect();
            assert!(samples.iter().all(|c| c.min_element() >= 0.0 && c.max_element() <= 1.0));
            saw_variation |=
                t.pattern != Pattern::Solid && samples.iter().any(|c| *c != samples[0]);
        }
        assert!(saw_variation);
    }
}
