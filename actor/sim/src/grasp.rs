//! Action → grasp (DESIGN §4): the valid-pixel mask (at least `valid_height_m` above the empty
//! basket), the 3D point from depth, the surface normal from a PCA of neighbouring points
//! (radius 3 cm, up to 20 neighbours, flipped upwards), clipped to 60° from vertical.

use crate::config::GraspConfig;
use crate::render::camera::{CameraPose, Intrinsics};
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
    let z = depth[y * k.width + x];
    if z <= 0.0 {
        return None;
    }
    let point = camera.to_world(k.unproject(x, y, z));
    let raw_normal = neighbourhood_normal(depth, k, camera, x, y, point, c).unwrap_or(Vec3::Z);
    Some(Grasp { point, raw_normal, normal: clip_normal(raw_normal, c.max_normal_angle_deg) })
}

/// PCA normal of up to `normal_neighbours` points within `normal_radius_m` of `point`.
fn neighbourhood_normal(
    depth: &[f32],
    k: &Intrinsics,
    camera: &CameraPose,
    x: usize,
    y: usize,
    point: Vec3,
    c: &GraspConfig,
) -> Option<Vec3> {
    let z = depth[y * k.width + x];
    // A window just wide enough for the radius at this depth, at most 8 pixels each way.
    let reach = ((c.normal_radius_m * k.fx / z).ceil() as usize).clamp(1, MAX_NORMAL_REACH_PX);
    let mut near: Vec<(f32, Vec3)> = Vec::with_capacity((2 * reach + 1).pow(2));
    let radius2 = c.normal_radius_m * c.normal_radius_m;
    for ny in y.saturating_sub(reach)..(y + reach + 1).min(k.height) {
        for nx in x.saturating_sub(reach)..(x + reach + 1).min(k.width) {
            let d = depth[ny * k.width + nx];
            if d <= 0.0 {
                continue;
            }
            let p = camera.to_world(k.unproject(nx, ny, d));
            let d2 = (p - point).length_squared();
            if d2 <= radius2 {
                near.push((d2, p));
            }
        }
    }
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    near.truncate(c.normal_neighbours);
    let points: Vec<Vec3> = near.into_iter().map(|(_, p)| p).collect();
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
