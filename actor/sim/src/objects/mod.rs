//! The object sets: procedural families split into train / test / novel (28 / 47 /
//! 13 instances), or meshes imported from a folder of OBJ/URDF files. Each object is a compound
//! of convex hulls for physics and a triangle mesh for rendering, in its own local frame.

pub mod families;
pub mod import;

use crate::config::{ObjectsConfig, PAPER_TRAIN_INSTANCES};
use crate::mesh::RenderMesh;
use crate::rng::{SimRng, splitmix};
use crate::{SimError, Split};
use families::{NOVEL_FAMILIES, Piece, TRAIN_FAMILIES};
use rapier3d::math::{Mat3, Pose, Vec3};
use rapier3d::parry::mass_properties::MassProperties;
use rapier3d::parry::shape::SharedShape;
use std::path::PathBuf;
use std::sync::OnceLock;

/// Instances per split for the procedural families (*paper*: GraspNet 28 / 47 / 13).
pub const SPLIT_SIZES: [usize; 3] = [PAPER_TRAIN_INSTANCES, 47, 13];

/// One object of a set: its name, physics shape and render mesh (local frame, metres).
#[derive(Clone)]
pub struct ObjectModel {
    /// Instance name, unique in the split, e.g. `mug_03` or an imported file's stem.
    pub name: String,
    /// Family (procedural) or `imported`.
    pub family: String,
    /// Compound of convex hulls.
    pub shape: SharedShape,
    /// The surface that is rendered.
    pub mesh: RenderMesh,
    /// The convex pieces as half-space sets (exact ray casts for sensors and checks).
    pub pieces: Vec<ConvexPiece>,
    /// Radius of the bounding sphere about the local origin.
    pub radius: f32,
    /// The shape's mass properties at the first density asked for ([`Self::mass_properties`]).
    mass: OnceLock<(f32, MassProperties)>,
}

impl std::fmt::Debug for ObjectModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObjectModel")
            .field("name", &self.name)
            .field("family", &self.family)
            .field("triangles", &self.mesh.triangles.len())
            .field("radius", &self.radius)
            .finish()
    }
}

impl ObjectModel {
    /// An object made of convex pieces: physics hulls and render mesh from the same points.
    pub fn from_pieces(name: String, family: String, pieces: &[Piece]) -> Result<Self, SimError> {
        let mut mesh = RenderMesh::default();
        for piece in pieces {
            mesh.push_convex_hull(piece)?;
        }
        let shape = centred_compound(pieces)
            .ok_or_else(|| SimError::BadMesh(format!("{name}: a piece has no convex hull")))?;
        let radius = mesh.radius();
        let pieces = pieces.iter().map(|p| ConvexPiece::of(p)).collect::<Result<_, _>>()?;
        Ok(Self::new(name, family, shape, mesh, pieces, radius))
    }

    /// An object from its parts (mass properties computed when first asked for).
    pub fn new(
        name: String,
        family: String,
        shape: SharedShape,
        mesh: RenderMesh,
        pieces: Vec<ConvexPiece>,
        radius: f32,
    ) -> Self {
        Self { name, family, shape, mesh, pieces, radius, mass: OnceLock::new() }
    }

    /// The shape's mass properties at `density` (kg/m³), as rapier computes them for a collider
    /// of that density, bit for bit; computed once per object instead of at every reset (they
    /// were about 6 % of a 30-object episode's simulation time).
    pub fn mass_properties(&self, density: f32) -> MassProperties {
        let compute = || {
            if density != 0.0 {
                self.shape.mass_properties(density)
            } else {
                MassProperties::default()
            }
        };
        let &(cached_density, cached) = self.mass.get_or_init(|| (density, compute()));
        if cached_density == density { cached } else { compute() }
    }

    /// The nearest hit of a local-frame ray (origin inside a piece = 0) within `max_t`.
    pub fn cast_local_ray(&self, origin: Vec3, dir: Vec3, max_t: f32) -> Option<f32> {
        let mut best: Option<f32> = None;
        for piece in &self.pieces {
            let limit = best.unwrap_or(max_t);
            if let Some(t) = piece.cast_ray(origin, dir, limit) {
                best = Some(t);
            }
        }
        best
    }
}

/// A convex piece as the intersection of half-spaces `normal · p <= offset`.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvexPiece {
    /// Outward face planes (unit normal, offset).
    pub planes: Vec<(Vec3, f32)>,
    /// Centre of the bounding sphere.
    pub centre: Vec3,
    /// Radius of the bounding sphere.
    pub radius: f32,
}

impl ConvexPiece {
    /// The piece bounded by the convex hull of `points`.
    pub fn of(points: &[Vec3]) -> Result<Self, SimError> {
        let (vertices, triangles) = crate::mesh::hull_of(points)?;
        let centre = vertices.iter().copied().sum::<Vec3>() / vertices.len() as f32;
        let radius = vertices.iter().map(|v| (*v - centre).length()).fold(0.0, f32::max);
        let mut planes = Vec::with_capacity(triangles.len());
        for tri in triangles {
            let [a, b, c] = tri.map(|i| vertices[i as usize]);
            let mut n = (b - a).cross(c - a);
            if n.length_squared() <= 1e-20 {
                continue;
            }
            if n.dot(a - centre) < 0.0 {
                n = -n;
            }
            let n = n.normalize();
            planes.push((n, n.dot(a)));
        }
        Ok(Self { planes, centre, radius })
    }

    /// Entry distance of the ray (unit `dir`) into the piece within `max_t` (0 when the origin
    /// is inside).
    pub fn cast_ray(&self, origin: Vec3, dir: Vec3, max_t: f32) -> Option<f32> {
        let to_centre = self.centre - origin;
        let along = to_centre.dot(dir);
        if to_centre.length_squared() - along * along > self.radius * self.radius {
            return None;
        }
        let (mut t0, mut t1) = (0.0f32, max_t);
        for (n, d) in &self.planes {
            let denom = n.dot(dir);
            let dist = d - n.dot(origin);
            if denom.abs() < 1e-12 {
                if dist < 0.0 {
                    return None;
                }
                continue;
            }
            let t = dist / denom;
            if denom < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

/// A compound of the convex hulls of `pieces`, each stored about its own centroid (parry's
/// convex ray casts and contacts expect the local origin inside the hull). `None` when a piece
/// has no hull or there are no pieces.
pub fn centred_compound(pieces: &[Piece]) -> Option<SharedShape> {
    let mut parts = Vec::with_capacity(pieces.len());
    for piece in pieces {
        if piece.is_empty() {
            return None;
        }
        let centroid = piece.iter().copied().sum::<Vec3>() / piece.len() as f32;
        let local: Vec<Vec3> = piece.iter().map(|p| *p - centroid).collect();
        parts.push((Pose::from_translation(centroid), SharedShape::convex_hull(&local)?));
    }
    (!parts.is_empty()).then(|| SharedShape::compound(parts))
}

/// The objects of one split.
#[derive(Debug, Clone)]
pub struct ObjectSet {
    /// Which split this is.
    pub split: Split,
    /// The objects, in a fixed order.
    pub objects: Vec<ObjectModel>,
    /// Imported files of this split that were skipped, with the reason (empty for the
    /// procedural families).
    pub skipped: Vec<(PathBuf, String)>,
}

impl ObjectSet {
    /// The split's objects: imported from `config.dir` when it is set, else procedural.
    pub fn load(config: &ObjectsConfig, split: Split) -> Result<Self, SimError> {
        let (objects, skipped) = if config.dir.as_os_str().is_empty() {
            (procedural(config.family_seed, split, config.train_instances)?, Vec::new())
        } else {
            let loaded = import::load_split_reporting(config, split)?;
            (loaded.objects, loaded.skipped)
        };
        if objects.is_empty() {
            return Err(SimError::NoObjects(format!("the {split} split has no objects")));
        }
        Ok(Self { split, objects, skipped })
    }
}

/// The procedural instances of a split. Train and test draw different instances of the train
/// families (from different random streams); novel uses the held-out families. The train split
/// holds `train_instances` of them (the paper's [`SPLIT_SIZES`]`[0]` by default); instance `i` is
/// the same whatever the count.
pub fn procedural(
    family_seed: u64,
    split: Split,
    train_instances: usize,
) -> Result<Vec<ObjectModel>, SimError> {
    let (families, count, stream) = match split {
        Split::Train => (TRAIN_FAMILIES, train_instances, 1),
        Split::Test => (TRAIN_FAMILIES, SPLIT_SIZES[1], 2),
        Split::Novel => (NOVEL_FAMILIES, SPLIT_SIZES[2], 3),
    };
    (0..count)
        .map(|i| {
            let (family, generate) = families[i % families.len()];
            let mut rng = SimRng::derive(splitmix(family_seed ^ stream), i as u64);
            let mut pieces = generate(&mut rng);
            families::centre_pieces(&mut pieces, Mat3::IDENTITY);
            let name = format!("{family}_{:02}", i / families.len());
            ObjectModel::from_pieces(name, family.to_string(), &pieces)
        })
        .collect()
}

/// Axis-aligned bounds of points.
pub fn bounds(points: impl Iterator<Item = Vec3>) -> (Vec3, Vec3) {
    points
        .fold((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)), |(lo, hi), p| (lo.min(p), hi.max(p)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_have_the_paper_sizes_and_distinct_families() {
        let train = procedural(2024, Split::Train, SPLIT_SIZES[0]).unwrap();
        let test = procedural(2024, Split::Test, SPLIT_SIZES[0]).unwrap();
        let novel = procedural(2024, Split::Novel, SPLIT_SIZES[0]).unwrap();
        assert_eq!((train.len(), test.len(), novel.len()), (28, 47, 13));
        for o in train.iter().chain(&test).chain(&novel) {
            let (lo, hi) = bounds(o.mesh.positions.iter().copied());
            let size = (hi - lo).max_element();
            assert!((0.025..=0.16).contains(&size), "{} is {size} m", o.name);
        }
        assert!(novel.iter().all(|n| train.iter().all(|t| t.family != n.family)));
        // Test instances are new shapes of the train families.
        assert_ne!(train[0].mesh.positions, test[0].mesh.positions);
        assert_eq!(train[0].family, test[0].family);
    }

    #[test]
    fn the_validation_family_seed_draws_other_instances_of_the_same_families() {
        let validation = pickfleet_config::VALIDATION_FAMILY_SEED;
        for split in Split::ALL {
            let shipped = procedural(2024, split, SPLIT_SIZES[0]).unwrap();
            let other = procedural(validation, split, SPLIT_SIZES[0]).unwrap();
            assert_eq!(shipped.len(), other.len());
            for (a, b) in shipped.iter().zip(&other) {
                assert_eq!(a.family, b.family, "{split}: the same families");
                assert!(
                    shipped.iter().all(|s| s.mesh.positions != b.mesh.positions),
                    "{split}: validation's {} is a shipped instance",
                    b.name
                );
                let (lo, hi) = bounds(b.mesh.positions.iter().copied());
                let size = (hi - lo).max_element();
                assert!((0.025..=0.16).contains(&size), "{} is {size} m", b.name);
            }
        }
    }

    #[test]
    fn more_train_instances_keep_the_papers_and_never_meet_a_test_instance() {
        let paper = procedural(2024, Split::Train, SPLIT_SIZES[0]).unwrap();
        let more = procedural(2024, Split::Train, 100).unwrap();
        let test = procedural(2024, Split::Test, 100).unwrap();
        assert_eq!(more.len(), 100);
        assert_eq!(test.len(), SPLIT_SIZES[1], "train_instances moves the train split only");
        for (a, b) in paper.iter().zip(&more) {
            assert_eq!((&a.name, &a.mesh.positions), (&b.name, &b.mesh.positions));
        }
        let names: std::collections::HashSet<_> = more.iter().map(|o| &o.name).collect();
        assert_eq!(names.len(), 100, "instance names are unique");
        for o in &more {
            let (lo, hi) = bounds(o.mesh.positions.iter().copied());
            let size = (hi - lo).max_element();
            assert!((0.025..=0.16).contains(&size), "{} is {size} m", o.name);
            assert!(test.iter().all(|t| t.mesh.positions != o.mesh.positions), "{}", o.name);
        }
    }
}
