//! Triangle meshes for rendering, and convex hulls for physics. Procedural objects are unions of
//! convex pieces: the render mesh is the pieces' hull surfaces, so the rasterized depth and the
//! physics ray casts see the same geometry.

use crate::SimError;
use rapier3d::math::Vec3;
use rapier3d::parry::transformation::convex_hull;

/// An indexed triangle mesh in object-local coordinates with outward face normals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderMesh {
    /// Vertex positions (object frame, metres).
    pub positions: Vec<Vec3>,
    /// Counter-clockwise (seen from outside) vertex index triples.
    pub triangles: Vec<[u32; 3]>,
    /// Unit outward normal per triangle.
    pub normals: Vec<Vec3>,
}

impl RenderMesh {
    /// A mesh from positions and triangles; normals follow the winding. Degenerate triangles
    /// (zero area) are dropped; non-finite positions or bad indices are refused.
    pub fn from_triangles(
        positions: Vec<Vec3>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Self, SimError> {
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(SimError::BadMesh(format!("vertex {i} is not finite")));
        }
        let mut mesh = RenderMesh { positions, ..Default::default() };
        for (t, tri) in triangles.iter().enumerate() {
            if tri.iter().any(|&i| i as usize >= mesh.positions.len()) {
                return Err(SimError::BadMesh(format!("triangle {t} indexes a missing vertex")));
            }
            let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
            let n = (b - a).cross(c - a);
            if n.length_squared() > 1e-20 {
                mesh.triangles.push(*tri);
                mesh.normals.push(n.normalize());
            }
        }
        if mesh.triangles.is_empty() {
            return Err(SimError::BadMesh("the mesh has no triangle of non-zero area".into()));
        }
        Ok(mesh)
    }

    /// Appends the hull surface of a convex point set, wound outwards.
    pub fn push_convex_hull(&mut self, points: &[Vec3]) -> Result<(), SimError> {
        let (vertices, triangles) = hull_of(points)?;
        let centroid = vertices.iter().copied().sum::<Vec3>() / vertices.len() as f32;
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&vertices);
        for tri in triangles {
            let [a, b, c] = tri.map(|i| vertices[i as usize]);
            let mut n = (b - a).cross(c - a);
            if n.length_squared() <= 1e-20 {
                continue;
            }
            let mut tri = tri;
            if n.dot(a - centroid) < 0.0 {
                tri.swap(1, 2);
                n = -n;
            }
            self.triangles.push(tri.map(|i| i + base));
            self.normals.push(n.normalize());
        }
        Ok(())
    }

    /// Radius of the smallest origin-centred sphere holding every vertex.
    pub fn radius(&self) -> f32 {
        self.positions.iter().map(|p| p.length()).fold(0.0, f32::max)
    }

    /// Bytes of memory held by the mesh buffers.
    pub fn heap_bytes(&self) -> usize {
        self.positions.capacity() * 12
            + self.triangles.capacity() * 12
            + self.normals.capacity() * 12
    }
}

/// The convex hull (vertices, triangles) of `points`, refusing degenerate or non-finite input
/// (parry's hull expects a proper 3D point set).
pub fn hull_of(points: &[Vec3]) -> Result<(Vec<Vec3>, Vec<[u32; 3]>), SimError> {
    if points.len() < 4 {
        return Err(SimError::BadMesh(format!(
            "a convex piece needs 4 points, got {}",
            points.len()
        )));
    }
    if points.iter().any(|p| !p.is_finite()) {
        return Err(SimError::BadMesh("a convex piece has a non-finite point".into()));
    }
    let lo = points.iter().copied().fold(Vec3::splat(f32::MAX), Vec3::min);
    let hi = points.iter().copied().fold(Vec3::splat(f32::MIN), Vec3::max);
    let extent = hi - lo;
    if extent.min_element() < 1e-5 {
        return Err(SimError::BadMesh(format!(
            "a convex piece is flat or degenerate (extent {:.2e} m)",
            extent.min_element()
        )));
    }
    let (vertices, triangles) = convex_hull(points);
    if vertices.len() < 4 || triangles.len() < 4 {
        return Err(SimError::BadMesh("the convex hull of a piece is degenerate".into()));
    }
    Ok((vertices, triangles))
}
