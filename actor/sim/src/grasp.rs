//! Action → grasp: the valid-pixel mask (at least `valid_height_m` above the empty
//! basket), the 3D point from depth, the surface normal from a PCA of neighbouring points
//! (radius 3 cm, up to 20 neighbours, flipped upwards), clipped to 60° from vertical.

use crate::config::GraspConfig;
use crate::render::camera::{CameraPose, Intrinsics, unproject};
use rapier3d::glamx::SymmetricEigen3;
use rapier3d::math::{Mat3, Vec3};

/// The PCA normal's window reaches at most this many pixels each way from its pixel: a grasp
/// reads no depth pixel farther away.
pub const MAX_NORMAL_REACH_PX: usize = 8;

/// A grasp: where the cup goes and along which normal it approaches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    /// The surface point, world frame.
    pub point: Vec3,
    /// The PCA normal, pointing up.
    pub raw_normal: Vec3,
    /// The approach normal after clipping.
    pub normal: Vec3,
}

/// The image pixel that stands for action cell (x, y): the centre of its `stride` × `stride`
/// block.
pub fn image_pixel(x: usize, y: usize, stride: usize) -> (usize, usize) {
    (x * stride + stride / 2, y * stride + stride / 2)
}

/// The action-map valid mask: a cell is valid when its image pixel is at least
/// `valid_height_m` nearer the camera than the empty basket.
pub fn valid_mask(
    depth: &[f32],
    empty: &[f32],
    width: usize,
    stride: usize,
    valid_height_m: f32,
) -> Vec<bool> {
    let height = depth.len() / width;
    let (aw, ah) = (width / stride, height / stride);
    let mut mask = Vec::with_capacity(aw * ah);
    for ay in 0..ah {
        for ax in 0..aw {
            let (x, y) = image_pixel(ax, ay, stride);
            let (d, e) = (depth[y * width + x], empty[y * width + x]);
            mask.push(d > 0.0 && (e <= 0.0 || e - d >= valid_height_m));
        }
    }
    mask
}

/// The grasp at image pixel (x, y), or `None` where the depth image has no surface.
pub fn grasp_at(
    depth: &[f32],
    k: &Intrinsics,
    camera: &CameraPose,
    x: usize,
    y: usize,
    c: &GraspConfig,
) -> Option<Grasp> {
    grasp_with(depth, k, x, y, c, |nx, ny, d| camera.to_world(unproject(k, nx, ny, d)))
}

/// Every pixel of a depth image unprojected to the world once, for the many grasps the planner
/// asks of one image: [`WorldPoints::grasp_at`] equals [`grasp_at`] bit for bit (the same
/// expression on the same pixels), without unprojecting each pixel again for every grasp whose
/// neighbourhood holds it.
#[derive(Debug, Clone, Default)]
pub struct WorldPoints {
    points: Vec<Vec3>,
}

impl WorldPoints {
    /// Unprojects `depth` (pixels without a surface get no point: grasps never read them).
    pub fn fill(&mut self, depth: &[f32], k: &Intrinsics, camera: &CameraPose) {
        self.points.clear();
        self.points.extend(depth.iter().enumerate().map(|(i, &d)| {
            if d > 0.0 {
                camera.to_world(unproject(k, i % k.width, i / k.width, d))
            } else {
                Vec3::ZERO
            }
        }));
    }

    /// Bytes held.
    pub fn heap_bytes(&self) -> usize {
        self.points.capacity() * std::mem::size_of::<Vec3>()
    }

    /// [`grasp_at`] on the `depth` these points were filled from.
    pub fn grasp_at(
        &self,
        depth: &[f32],
        k: &Intrinsics,
        x: usize,
        y: usize,
        c: &GraspConfig,
    ) -> Option<Grasp> {
        debug_assert_eq!(self.points.len(), depth.len(), "filled from another image");
        grasp_with(depth, k, x, y, c, |nx, ny, _| self.points[ny * k.width + nx])
    }
}

/// The grasp at (x, y) with `world(x, y, depth)` the world point of a pixel with a surface.
fn grasp_with(
    depth: &[f32],
    k: &Intrinsics,
    x: usize,
    y: usize,
    c: &GraspConfig,
    world: impl Fn(usize, usize, f32) -> Vec3,
) -> Option<Grasp> {
    let z = depth[y * k.width + x];
    if z <= 0.0 {
        return None;
    }
    let point = world(x, y, z);
    let raw_normal = neighbourhood_normal(depth, k, x, y, point, c, world).unwrap_or(Vec3::Z);
    Some(Grasp { point, raw_normal, normal: clip_normal(raw_normal, c.max_normal_angle_deg) })
}

/// PCA normal of up to `normal_neighbours` points within `normal_radius_m` of `point` (the
/// nearest ones; of equally near ones, the first in raster order).
fn neighbourhood_normal(
    depth: &[f32],
    k: &Intrinsics,
    x: usize,
    y: usize,
    point: Vec3,
    c: &GraspConfig,
    world: impl Fn(usize, usize, f32) -> Vec3,
) -> Option<Vec3> {
    let z = depth[y * k.width + x];
    // A window just wide enough for the radius at this depth, at most 8 pixels each way.
    let reach = ((c.normal_radius_m * k.fx / z).ceil() as usize).clamp(1, MAX_NORMAL_REACH_PX);
    // (squared distance, raster index in the window, point)
    let mut near: Vec<(f32, u32, Vec3)> = Vec::with_capacity((2 * reach + 1).pow(2));
    let radius2 = c.normal_radius_m * c.normal_radius_m;
    for ny in y.saturating_sub(reach)..(y + reach + 1).min(k.height) {
        for nx in x.saturating_sub(reach)..(x + reach + 1).min(k.width) {
            let d = depth[ny * k.width + nx];
            if d <= 0.0 {
                continue;
            }
            let p = world(nx, ny, d);
            let d2 = (p - point).length_squared();
            if d2 <= radius2 {
                near.push((d2, near.len() as u32, p));
            }
        }
    }
    // The nearest `normal_neighbours`, nearest first, ties in raster order: what a stable sort
    // by distance and a truncation give, without sorting the far ones.
    let nearer =
        |a: &(f32, u32, Vec3), b: &(f32, u32, Vec3)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if c.normal_neighbours == 0 {
        near.clear();
    } else if near.len() > c.normal_neighbours {
        near.select_nth_unstable_by(c.normal_neighbours - 1, nearer);
        near.truncate(c.normal_neighbours);
    }
    near.sort_unstable_by(nearer);
    let points: Vec<Vec3> = near.into_iter().map(|(_, _, p)| p).collect();
    pca_normal(&points)
}

/// The unit normal of the best-fit plane through `points` (smallest principal axis), pointing
/// up; `None` for fewer than 3 points or no plane.
pub fn pca_normal(points: &[Vec3]) -> Option<Vec3> {
    if points.len() < 3 {
        return None;
    }
    let mean = points.iter().copied().sum::<Vec3>() / points.len() as f32;
    let mut cov = Mat3::ZERO;
    for p in points {
        let d = *p - mean;
        cov += Mat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let eigen = SymmetricEigen3::new(cov);
    let values = eigen.eigenvalues.to_array();
    let smallest = (0..3).min_by(|&a, &b| values[a].total_cmp(&values[b]))?;
    let n = eigen.eigenvectors.col(smallest).normalize_or_zero();
    if n == Vec3::ZERO || !n.is_finite() {
        return None;
    }
    Some(if n.z < 0.0 { -n } else { n })
}

/// `normal` tilted back towards vertical so that it is at most `max_deg` from it.
pub fn clip_normal(normal: Vec3, max_deg: f32) -> Vec3 {
    let n = normal.normalize_or(Vec3::Z);
    let max = max_deg.to_radians();
    if n.z.clamp(-1.0, 1.0).acos() <= max {
        return n;
    }
    let horizontal = Vec3::new(n.x, n.y, 0.0).normalize_or(Vec3::X);
    horizontal * max.sin() + Vec3::Z * max.cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn angle_deg(a: Vec3, b: Vec3) -> f32 {
        a.normalize().dot(b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn pca_of_a_tilted_plane_and_the_clip() {
        let tilt = 75f32.to_radians();
        let normal = Vec3::new(tilt.sin(), 0.0, tilt.cos());
        let u = Vec3::Y;
        let v = normal.cross(u);
        let pts: Vec<Vec3> =
            (0..25).map(|i| u * ((i % 5) as f32 * 0.005) + v * ((i / 5) as f32 * 0.005)).collect();
        let n = pca_normal(&pts).unwrap();
        assert!(angle_deg(n, normal) < 0.5);
        let clipped = clip_normal(n, 60.0);
        assert!((angle_deg(clipped, Vec3::Z) - 60.0).abs() < 0.01);
        assert!(clipped.x > 0.0, "clipping keeps the azimuth");
        assert_eq!(clip_normal(Vec3::Z, 60.0), Vec3::Z);
        assert!(pca_normal(&pts[..2]).is_none());
    }
}
