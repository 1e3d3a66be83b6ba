//! The software rasterizer: perspective-correct, z-buffered triangles with back-face culling and
//! near-plane clipping. Per pixel it keeps the depth, which item and triangle won, and the
//! item-local surface point; [`shade`] turns that into colour.

use super::camera::{CameraPose, Intrinsics};
use super::texture::Texture;
use crate::mesh::RenderMesh;
use rapier3d::math::{Mat3, Pose, Vec3};

/// Nearest rendered distance along the optical axis, metres.
pub const NEAR_M: f32 = 0.01;
/// No item at this pixel.
pub const NONE: u16 = u16::MAX;

/// One mesh to draw.
#[derive(Debug, Clone, Copy)]
pub struct DrawItem<'a> {
    /// The mesh in its local frame.
    pub mesh: &'a RenderMesh,
    /// Local to world.
    pub pose: Pose,
    /// Its texture.
    pub texture: &'a Texture,
}

/// The per-pixel results of a rasterization.
#[derive(Debug, Clone, Default)]
pub struct Buffers {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Camera-frame z of the nearest surface (infinity where nothing was hit).
    pub depth: Vec<f32>,
    /// Index of the winning item, or [`NONE`].
    pub item: Vec<u16>,
    /// Index of the winning triangle in its item's mesh.
    pub triangle: Vec<u32>,
    /// Item-local surface point.
    pub local: Vec<Vec3>,
    scratch: Vec<Vec3>,
    projected: Vec<(f32, f32, f32)>,
}

impl Buffers {
    /// Makes these buffers a copy of `other`, reusing the allocations.
    pub fn copy_from(&mut self, other: &Buffers) {
        self.copy_depth_and_item_from(other);
        self.triangle.clone_from(&other.triangle);
        self.local.clone_from(&other.local);
    }

    /// Copies only depth and item from `other` (sizing the other buffers): enough to draw over a
    /// background, as long as triangle and surface point are read from `other` for the pixels
    /// whose item is one of `other`'s.
    pub fn copy_depth_and_item_from(&mut self, other: &Buffers) {
        self.width = other.width;
        self.height = other.height;
        self.depth.clone_from(&other.depth);
        self.item.clone_from(&other.item);
        let n = other.depth.len();
        self.triangle.resize(n, 0);
        self.local.resize(n, Vec3::ZERO);
    }

    /// Clears (and sizes) the buffers for an image.
    pub fn clear(&mut self, width: usize, height: usize) {
        let n = width * height;
        self.width = width;
        self.height = height;
        self.depth.clear();
        self.depth.resize(n, f32::INFINITY);
        self.item.clear();
        self.item.resize(n, NONE);
        self.triangle.clear();
        self.triangle.resize(n, 0);
        self.local.clear();
        self.local.resize(n, Vec3::ZERO);
    }

    /// Bytes held.
    pub fn heap_bytes(&self) -> usize {
        self.depth.capacity() * 4
            + self.item.capacity() * 2
            + self.triangle.capacity() * 4
            + self.local.capacity() * 12
            + self.scratch.capacity() * 12
    }
}

/// Rasterizes `items` seen by a camera into `buffers` (which must be cleared first).
pub fn rasterize(
    buffers: &mut Buffers,
    items: &[DrawItem<'_>],
    camera: &CameraPose,
    k: &Intrinsics,
) {
    rasterize_from(buffers, items, 0, camera, k);
}

/// Rasterizes `items[first..]` (keeping their indices in `items`) over what `buffers` holds.
pub fn rasterize_from(
    buffers: &mut Buffers,
    items: &[DrawItem<'_>],
    first: usize,
    camera: &CameraPose,
    k: &Intrinsics,
) {
    let world_to_camera = camera.matrix().transpose();
    let centre = camera.centre();
    let mut scratch = std::mem::take(&mut buffers.scratch);
    let mut projected = std::mem::take(&mut buffers.projected);
    // Front to back (by the distance of each item's origin), so the depth test rejects most
    // hidden fragments before they are written.
    let mut order: Vec<(f32, usize)> = (first..items.len())
        .map(|i| ((world_to_camera * (items[i].pose.translation - centre)).z, i))
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    for index in order.into_iter().map(|(_, i)| i) {
        let item = &items[index];
        let rotation = world_to_camera * Mat3::from_quat(item.pose.rotation);
        let translation = world_to_camera * (item.pose.translation - centre);
        scratch.clear();
        scratch.extend(item.mesh.positions.iter().map(|p| rotation * *p + translation));
        if scratch.iter().all(|p| p.z < NEAR_M) {
            continue;
        }
        // Each vertex is shared by several triangles: project it once.
        projected.clear();
        projected.extend(
            scratch.iter().map(|p| if p.z >= NEAR_M { project(k, *p) } else { (0.0, 0.0, 0.0) }),
        );
        for (t, tri) in item.mesh.triangles.iter().enumerate() {
            let corners = tri.map(|i| scratch[i as usize]);
            let normal = rotation * item.mesh.normals[t];
            if normal.dot(corners[0]) >= 0.0 {
                continue; // facing away
            }
            let locals = tri.map(|i| item.mesh.positions[i as usize]);
            let triangle = (t as u32, index as u16);
            if corners.iter().all(|c| c.z >= NEAR_M) {
                fill_projected(buffers, tri.map(|i| projected[i as usize]), locals, triangle);
            } else {
                clip_and_fill(buffers, k, corners, locals, triangle);
            }
        }
    }
    buffers.scratch = scratch;
    buffers.projected = projected;
}

/// Clips a triangle against the near plane and fills the pieces.
fn clip_and_fill(
    buffers: &mut Buffers,
    k: &Intrinsics,
    c: [Vec3; 3],
    l: [Vec3; 3],
    id: (u32, u16),
) {
    let mut poly: Vec<(Vec3, Vec3)> = Vec::with_capacity(4);
    for i in 0..3 {
        let (a, b) = ((c[i], l[i]), (c[(i + 1) % 3], l[(i + 1) % 3]));
        if a.0.z >= NEAR_M {
            poly.push(a);
        }
        if (a.0.z >= NEAR_M) != (b.0.z >= NEAR_M) {
            let s = (NEAR_M - a.0.z) / (b.0.z - a.0.z);
            poly.push((a.0 + (b.0 - a.0) * s, a.1 + (b.1 - a.1) * s));
        }
    }
    for i in 1..poly.len().saturating_sub(1) {
        let (p0, p1, p2) = (poly[0], poly[i], poly[i + 1]);
        fill(buffers, k, [p0.0, p1.0, p2.0], [p0.1, p1.1, p2.1], id);
    }
}

/// `x.floor()` for |x| < 2³¹ (no library call on the baseline x86-64 target).
#[inline]
fn floor_index(x: f32) -> isize {
    let t = x as isize;
    t - isize::from(x < t as f32)
}

/// `x.ceil()` for |x| < 2³¹.
#[inline]
fn ceil_index(x: f32) -> isize {
    let t = x as isize;
    t + isize::from(x > t as f32)
}

#[inline]
fn edge(a: (f32, f32), b: (f32, f32), p: (f32, f32)) -> f32 {
    (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0)
}

/// Fills one triangle (all corners in front of the near plane).
fn fill(buffers: &mut Buffers, k: &Intrinsics, c: [Vec3; 3], l: [Vec3; 3], id: (u32, u16)) {
    let projected = c.map(|p| project(k, p));
    fill_projected(buffers, projected, l, id);
}

/// Screen position and inverse depth of a camera-frame point in front of the near plane.
#[inline]
fn project(k: &Intrinsics, p: Vec3) -> (f32, f32, f32) {
    let inv_z = 1.0 / p.z;
    (k.fx * p.x * inv_z + k.cx, k.fy * p.y * inv_z + k.cy, inv_z)
}

/// Fills one triangle from its projected corners (screen x, screen y, 1 / z).
fn fill_projected(
    buffers: &mut Buffers,
    projected: [(f32, f32, f32); 3],
    l: [Vec3; 3],
    (tri, item): (u32, u16),
) {
    let s = projected.map(|p| (p.0, p.1));
    let area = edge(s[0], s[1], s[2]);
    if area.abs() < 1e-12 {
        return;
    }
    let (w, h) = (buffers.width as f32, buffers.height as f32);
    let min_x = s[0].0.min(s[1].0).min(s[2].0);
    let max_x = s[0].0.max(s[1].0).max(s[2].0);
    let min_y = s[0].1.min(s[1].1).min(s[2].1);
    let max_y = s[0].1.max(s[1].1).max(s[2].1);
    if max_x < 0.0 || max_y < 0.0 || min_x > w || min_y > h {
        return;
    }
    // Pixel centres inside the box (bounds already clipped to the image, so the integer casts
    // below stay in range; `as` truncates toward zero, hence the +1 shift before it).
    let x0 = ceil_index(min_x - 0.5).max(0) as usize;
    let y0 = ceil_index(min_y - 0.5).max(0) as usize;
    let x1 = floor_index((max_x - 0.5).min(w - 1.0));
    let y1 = floor_index((max_y - 0.5).min(h - 1.0));
    if x1 < x0 as isize || y1 < y0 as isize {
        return;
    }
    let inv_area = 1.0 / area;
    let inv_z = projected.map(|p| p.2);
    let l_over_z = [l[0] * inv_z[0], l[1] * inv_z[1], l[2] * inv_z[2]];
    // Edge functions are affine in the pixel position: step them incrementally.
    let p0 = (x0 as f32 + 0.5, y0 as f32 + 0.5);
    let e = [edge(s[1], s[2], p0), edge(s[2], s[0], p0), edge(s[0], s[1], p0)];
    let dx = [s[1].1 - s[2].1, s[2].1 - s[0].1, s[0].1 - s[1].1];
    let dy = [s[2].0 - s[1].0, s[0].0 - s[2].0, s[1].0 - s[0].0];
    let width = buffers.width;
    let db = dx.map(|d| d * inv_area);
    // On wide boxes, walk only the covered span of each row: each barycentric is linear along
    // the row, so b_i >= 0 is a half-line whose end is -b_i / db_i.
    let span_rows = x1 as usize - x0 >= 8;
    let inv_db = db.map(|d| if d != 0.0 { 1.0 / d } else { 0.0 });
    let last = (x1 as usize - x0) as f32;
    for (row, y) in (y0..=y1 as usize).enumerate() {
        let mut b = [0.0f32; 3];
        for i in 0..3 {
            b[i] = (e[i] + dy[i] * row as f32) * inv_area;
        }
        let (mut start, mut end) = (0usize, x1 as usize - x0);
        if span_rows {
            let (mut lo, mut hi) = (0.0f32, last);
            for i in 0..3 {
                if db[i] > 0.0 {
                    lo = lo.max(-b[i] * inv_db[i]);
                } else if db[i] < 0.0 {
                    hi = hi.min(-b[i] * inv_db[i]);
                } else if b[i] < 0.0 {
                    hi = -1.0;
                }
            }
            if hi < lo {
                continue;
            }
            // One pixel of slack each side; the exact test below decides.
            start = (lo as usize).saturating_sub(1);
            end = ((hi as usize) + 1).min(end);
            for i in 0..3 {
                b[i] += db[i] * start as f32;
            }
        }
        let base = y * width + x0;
        for idx in base + start..=base + end {
            // Inside when no barycentric has its sign bit set (one branch instead of three).
            if (b[0].to_bits() | b[1].to_bits() | b[2].to_bits()) >> 31 == 0 {
                let iz = b[0] * inv_z[0] + b[1] * inv_z[1] + b[2] * inv_z[2];
                // 1 / iz < depth, without the division (depth starts at infinity).
                if iz * buffers.depth[idx] > 1.0 {
                    let z = 1.0 / iz;
                    buffers.depth[idx] = z;
                    buffers.item[idx] = item;
                    buffers.triangle[idx] = tri;
                    buffers.local[idx] =
                        (l_over_z[0] * b[0] + l_over_z[1] * b[1] + l_over_z[2] * b[2]) * z;
                }
            }
            for i in 0..3 {
                b[i] += db[i];
            }
        }
    }
}

/// Light direction (towards the light) for shading.
const LIGHT: Vec3 = Vec3::new(0.32, 0.24, 0.92);

/// Colours every pixel: texture at the local point, times ambient plus Lambert light. Pixels
/// without an item are black.
pub fn shade(buffers: &Buffers, items: &[DrawItem<'_>], rgb: &mut Vec<u8>) {
    rgb.clear();
    rgb.resize(buffers.depth.len() * 3, 0);
    shade_from(buffers, items, 0, rgb);
}

/// Colours only the pixels won by `items[first..]`, leaving the others of `rgb` as they are.
pub fn shade_from(buffers: &Buffers, items: &[DrawItem<'_>], first: usize, rgb: &mut [u8]) {
    let light = LIGHT.normalize();
    let mut last = (NONE, u32::MAX, 0.0f32);
    for (idx, &item) in buffers.item.iter().enumerate() {
        if item == NONE || (item as usize) < first {
            continue;
        }
        let it = &items[item as usize];
        let tri = buffers.triangle[idx];
        // Neighbouring pixels mostly share a triangle: reuse its lighting.
        if (last.0, last.1) != (item, tri) {
            let normal = it.pose.rotation * it.mesh.normals[tri as usize];
            last = (item, tri, 0.35 + 0.65 * normal.dot(light).max(0.0));
        }
        let lit = last.2;
        let colour = it.texture.colour(buffers.local[idx]) * lit;
        let out = &mut rgb[idx * 3..idx * 3 + 3];
        // `as u8` saturates to 0..=255.
        out[0] = (colour.x * 255.0) as u8;
        out[1] = (colour.y * 255.0) as u8;
        out[2] = (colour.z * 255.0) as u8;
    }
}
