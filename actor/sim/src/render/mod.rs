//! Rendering the scene: the table and basket meshes plus every object's render mesh, through the
//! software rasterizer, into RGB (u8), depth (m), segmentation and object-local surface points.

pub mod camera;
pub mod raster;
pub mod texture;

use crate::mesh::RenderMesh;
use crate::scene::Scene;
use camera::{CameraPose, Intrinsics};
use rapier3d::math::{Pose, Vec3};
use raster::{Buffers, DrawItem, NONE};

/// The meshes of the static world: table and basket, in world coordinates.
#[derive(Debug, Clone)]
pub struct StaticMeshes {
    /// The table top.
    pub table: RenderMesh,
    /// The basket floor and walls.
    pub basket: RenderMesh,
}

impl StaticMeshes {
    /// Meshes of the scene's static boxes (the first box is the table).
    pub fn of(scene: &Scene) -> Self {
        let mut table = RenderMesh::default();
        let mut basket = RenderMesh::default();
        for (i, b) in scene.statics.iter().enumerate() {
            let mut corners = Vec::with_capacity(8);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    for sz in [-1.0, 1.0] {
                        corners.push(b.pose.transform_point(b.half * Vec3::new(sx, sy, sz)));
                    }
                }
            }
            let target = if i == 0 { &mut table } else { &mut basket };
            target.push_convex_hull(&corners).expect("static boxes are proper boxes");
        }
        Self { table, basket }
    }
}

/// Number of static items drawn before the objects.
pub const STATIC_ITEMS: usize = 2;

/// Rasterizes the scene seen from `camera` into `buffers`; returns the draw list so the caller
/// can shade. Items 0 and 1 are table and basket; item `STATIC_ITEMS + i` is `scene.objects[i]`.
pub fn rasterize_scene<'a>(
    scene: &'a Scene,
    statics: &'a StaticMeshes,
    camera: &CameraPose,
    k: &Intrinsics,
    buffers: &mut Buffers,
    with_objects: bool,
) -> Vec<DrawItem<'a>> {
    let mut items = Vec::with_capacity(STATIC_ITEMS + scene.objects.len());
    items.push(DrawItem {
        mesh: &statics.table,
        pose: Pose::IDENTITY,
        texture: &scene.table_texture,
    });
    items.push(DrawItem {
        mesh: &statics.basket,
        pose: Pose::IDENTITY,
        texture: &scene.basket_texture,
    });
    if with_objects {
        for (i, o) in scene.objects.iter().enumerate() {
            items.push(DrawItem { mesh: &o.model.mesh, pose: scene.pose(i), texture: &o.texture });
        }
    }
    buffers.clear(k.width, k.height);
    raster::rasterize(buffers, &items, camera, k);
    items
}

/// The table and basket seen by one camera, rasterized and shaded once (they never move), so
/// each frame only draws the objects over a copy.
#[derive(Debug, Clone, Default)]
pub struct Background {
    /// Per-pixel buffers of the static items alone.
    pub buffers: Buffers,
    /// Their colours.
    pub rgb: Vec<u8>,
}

/// Renders the background of `scene` for a camera.
pub fn render_background(
    scene: &Scene,
    statics: &StaticMeshes,
    camera: &CameraPose,
    k: &Intrinsics,
    background: &mut Background,
) {
    let items = rasterize_scene(scene, statics, camera, k, &mut background.buffers, false);
    raster::shade(&background.buffers, &items, &mut background.rgb);
}

/// Renders the objects over a cached background into `buffers` and `rgb` (same camera).
pub fn render_over_background(
    scene: &Scene,
    statics: &StaticMeshes,
    camera: &CameraPose,
    k: &Intrinsics,
    background: &Background,
    buffers: &mut Buffers,
    rgb: &mut Vec<u8>,
) {
    let mut items = Vec::with_capacity(STATIC_ITEMS + scene.objects.len());
    items.push(DrawItem {
        mesh: &statics.table,
        pose: Pose::IDENTITY,
        texture: &scene.table_texture,
    });
    items.push(DrawItem {
        mesh: &statics.basket,
        pose: Pose::IDENTITY,
        texture: &scene.basket_texture,
    });
    for (i, o) in scene.objects.iter().enumerate() {
        items.push(DrawItem { mesh: &o.model.mesh, pose: scene.pose(i), texture: &o.texture });
    }
    buffers.copy_depth_and_item_from(&background.buffers);
    raster::rasterize_from(buffers, &items, STATIC_ITEMS, camera, k);
    rgb.clone_from(&background.rgb);
    raster::shade_from(buffers, &items, STATIC_ITEMS, rgb);
}

/// Depth in metres with 0.0 where nothing was hit.
pub fn depth_image(buffers: &Buffers, out: &mut Vec<f32>) {
    out.clear();
    out.extend(buffers.depth.iter().map(|d| if d.is_finite() { *d } else { 0.0 }));
}

/// Segmentation: 0 for table, basket and background, `index + 1` for a scene object.
pub fn segmentation(buffers: &Buffers, scene: &Scene) -> Vec<u16> {
    buffers
        .item
        .iter()
        .map(|&item| {
            if item == NONE || (item as usize) < STATIC_ITEMS {
                0
            } else {
                (scene.objects[item as usize - STATIC_ITEMS].index + 1) as u16
            }
        })
        .collect()
}

/// Object-local surface point per pixel (zeros for the background).
pub fn surface(buffers: &Buffers) -> Vec<[f32; 3]> {
    buffers
        .item
        .iter()
        .zip(&buffers.local)
        .map(
            |(&item, p)| {
                if item == NONE || (item as usize) < STATIC_ITEMS { [0.0; 3] } else { p.to_array() }
            },
        )
        .collect()
}
