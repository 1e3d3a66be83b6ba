//! The importer for external object sets: Wavefront OBJ meshes, and URDF files that reference OBJ
//! meshes with a scale. The OBJ triangles are the render mesh; physics gets a convex
//! decomposition (parry's VHACD). `sim.objects.dir` names the folder: every `.obj`/`.urdf` below it,
//! sorted by path, divided by `sim.objects.split_ratio` into train / test / novel.
//!
//! A file that cannot be used (unreadable, malformed, a `nan` vertex, a flat or oversized mesh)
//! is skipped with a warning naming it and why, and listed in [`Loaded::skipped`]; the split is
//! refused only when none of its files is usable, or at the first bad file with
//! `sim.objects.strict = true`. The split ranges are taken over all listed files, so a skipped
//! file never moves another file into a different split.

use super::ObjectModel;
use crate::config::ObjectsConfig;
use crate::mesh::RenderMesh;
use crate::{SimError, Split};
use rapier3d::math::Vec3;
use rapier3d::parry::shape::SharedShape;
use rapier3d::parry::transformation::vhacd::VHACDParameters;
use std::path::{Path, PathBuf};

/// Largest accepted object size after scaling, in metres.
const MAX_SIZE_M: f32 = 0.5;

/// The usable objects of a split and the files skipped.
#[derive(Debug, Clone, Default)]
pub struct Loaded {
    /// The objects, in path order.
    pub objects: Vec<ObjectModel>,
    /// Files skipped, with the reason.
    pub skipped: Vec<(PathBuf, String)>,
}

/// The usable objects of `split` from `config.dir` (the skipped files are only logged; see
/// [`load_split_reporting`]).
pub fn load_split(config: &ObjectsConfig, split: Split) -> Result<Vec<ObjectModel>, SimError> {
    load_split_reporting(config, split).map(|loaded| loaded.objects)
}

/// The objects of `split` from `config.dir` and the files skipped; see the module docs.
pub fn load_split_reporting(config: &ObjectsConfig, split: Split) -> Result<Loaded, SimError> {
    let files = list_files(&config.dir)?;
    let range = split_range(files.len(), config.split_ratio, split);
    let mut loaded = Loaded::default();
    for path in &files[range] {
        match load_file(path, config) {
            Ok(object) => loaded.objects.push(object),
            Err(e) if config.strict => return Err(e),
            Err(e) => {
                let reason = skip_reason(&e);
                tracing::warn!(file = %path.display(), %reason, "skipping an unusable object file");
                loaded.skipped.push((path.clone(), reason));
            }
        }
    }
    if loaded.objects.is_empty() {
        let reasons: Vec<String> =
            loaded.skipped.iter().map(|(p, r)| format!("{}: {r}", p.display())).collect();
        return Err(SimError::NoObjects(format!(
            "no usable object file for the {split} split under {}{}",
            config.dir.display(),
            if reasons.is_empty() { String::new() } else { format!(" ({})", reasons.join("; ")) }
        )));
    }
    Ok(loaded)
}

/// Why a file was skipped, without repeating its path.
fn skip_reason(e: &SimError) -> String {
    match e {
        SimError::BadFile(_, reason) | SimError::Io(_, reason) => reason.clone(),
        other => other.to_string(),
    }
}

/// Indices of `split` among `n` sorted files: contiguous blocks in the order train, test, novel.
pub fn split_range(n: usize, ratio: [f32; 3], split: Split) -> std::ops::Range<usize> {
    let total: f32 = ratio.iter().sum();
    let train = ((n as f32 * ratio[0] / total).round() as usize).min(n);
    let test = ((n as f32 * (ratio[0] + ratio[1]) / total).round() as usize).clamp(train, n);
    match split {
        Split::Train => 0..train,
        Split::Test => train..test,
        Split::Novel => test..n,
    }
}

/// Every `.obj` and `.urdf` file below `dir`, sorted by path. OBJ files that a URDF references
/// are still listed on their own only if no URDF in the folder names them.
pub fn list_files(dir: &Path) -> Result<Vec<PathBuf>, SimError> {
    let mut found = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| SimError::Io(d.clone(), e.to_string()))?;
        for entry in entries {
            let path = entry.map_err(|e| SimError::Io(d.clone(), e.to_string()))?.path();
            if path.is_dir() {
                pending.push(path);
            } else if matches!(extension(&path).as_deref(), Some("obj" | "urdf")) {
                found.push(path);
            }
        }
    }
    let referenced: Vec<PathBuf> = found
        .iter()
        .filter(|p| extension(p).as_deref() == Some("urdf"))
        .filter_map(|p| std::fs::read_to_string(p).ok().and_then(|t| urdf_mesh(&t, p).ok()))
        .map(|(mesh, _)| mesh)
        .collect();
    found.retain(|p| !referenced.iter().any(|r| same_file(r, p)));
    found.sort();
    if found.is_empty() {
        return Err(SimError::NoObjects(format!("no .obj or .urdf files under {}", dir.display())));
    }
    Ok(found)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

fn extension(path: &Path) -> Option<String> {
    path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase())
}

/// One object from an OBJ or URDF file.
pub fn load_file(path: &Path, config: &ObjectsConfig) -> Result<ObjectModel, SimError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| SimError::Io(path.to_path_buf(), e.to_string()))?;
    let (mesh_path, scale, mesh_text) = if extension(path).as_deref() == Some("urdf") {
        let (mesh_path, scale) = urdf_mesh(&text, path)?;
        let mesh_text = std::fs::read_to_string(&mesh_path)
            .map_err(|e| SimError::Io(mesh_path.clone(), e.to_string()))?;
        (mesh_path, scale, mesh_text)
    } else {
        (path.to_path_buf(), Vec3::ONE, text)
    };
    let (positions, triangles) =
        parse_obj(&mesh_text).map_err(|reason| SimError::BadFile(mesh_path.clone(), reason))?;
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    object_from_mesh(name, positions, triangles, scale * config.import_scale, config)
        .map_err(|e| SimError::BadFile(path.to_path_buf(), e.to_string()))
}

/// An object from a triangle mesh: centred on its vertex centroid, scaled, convex-decomposed.
pub fn object_from_mesh(
    name: String,
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    scale: Vec3,
    config: &ObjectsConfig,
) -> Result<ObjectModel, SimError> {
    if !scale.is_finite() || scale.min_element() <= 0.0 {
        return Err(SimError::BadMesh(format!("scale {scale} must be positive")));
    }
    let mut mesh = RenderMesh::from_triangles(positions, triangles)?;
    let centroid = mesh.positions.iter().copied().sum::<Vec3>() / mesh.positions.len() as f32;
    for p in &mut mesh.positions {
        *p = (*p - centroid) * scale;
    }
    let mut rebuilt = RenderMesh::from_triangles(mesh.positions, mesh.triangles)?;
    let (lo, hi) = super::bounds(rebuilt.positions.iter().copied());
    let extent = hi - lo;
    if extent.min_element() < 1e-3 {
        return Err(SimError::BadMesh(format!("the mesh is flat (extent {extent} m)")));
    }
    if extent.max_element() > MAX_SIZE_M {
        return Err(SimError::BadMesh(format!(
            "the mesh is {:.3} m across after scaling (at most {MAX_SIZE_M} m); set sim.objects.import_scale",
            extent.max_element()
        )));
    }
    let params = VHACDParameters {
        resolution: config.vhacd_resolution,
        max_convex_hulls: config.max_hulls,
        ..VHACDParameters::default()
    };
    let decomposed = SharedShape::convex_decomposition_with_params(
        &rebuilt.positions,
        &rebuilt.triangles,
        &params,
    );
    let mut pieces: Vec<Vec<Vec3>> = decomposed
        .as_compound()
        .map(|c| {
            c.shapes()
                .iter()
                .filter_map(|(delta, part)| {
                    let poly = part.as_convex_polyhedron()?;
                    Some(poly.points().iter().map(|p| delta.transform_point(*p)).collect())
                })
                .collect()
        })
        .unwrap_or_default();
    if pieces.is_empty() {
        // VHACD found nothing (e.g. an open surface): fall back to the mesh's convex hull.
        pieces.push(rebuilt.positions.clone());
    }
    let shape = super::centred_compound(&pieces)
        .ok_or_else(|| SimError::BadMesh("no convex decomposition or hull".into()))?;
    rebuilt.positions.shrink_to_fit();
    let radius = rebuilt.radius();
    let pieces = pieces.iter().map(|p| super::ConvexPiece::of(p)).collect::<Result<_, _>>()?;
    Ok(ObjectModel::new(name, "imported".into(), shape, rebuilt, pieces, radius))
}

/// Parses the `v` and `f` records of a Wavefront OBJ (polygons fanned into triangles; 1-based
/// and negative indices; `v/vt/vn` forms). Other records are ignored.
pub fn parse_obj(text: &str) -> Result<(Vec<Vec3>, Vec<[u32; 3]>), String> {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let line_no = number + 1;
        let mut fields = line.split_whitespace();
        match fields.next() {
            Some("v") => {
                let coords: Vec<f32> = fields
                    .take(3)
                    .map(|f| {
                        f.parse::<f32>().map_err(|_| format!("line {line_no}: bad number `{f}`"))
                    })
                    .collect::<Result<_, _>>()?;
                if coords.len() != 3 {
                    return Err(format!("line {line_no}: a vertex needs 3 coordinates"));
                }
                if coords.iter().any(|c| !c.is_finite()) {
                    return Err(format!("line {line_no}: vertex is not finite"));
                }
                positions.push(Vec3::new(coords[0], coords[1], coords[2]));
            }
            Some("f") => {
                let mut corners = Vec::new();
                for f in fields {
                    let index = f.split('/').next().unwrap_or_default();
                    let i: i64 = index
                        .parse()
                        .map_err(|_| format!("line {line_no}: bad face index `{f}`"))?;
                    let resolved = if i > 0 { i - 1 } else { positions.len() as i64 + i };
                    if i == 0 || resolved < 0 || resolved >= positions.len() as i64 {
                        return Err(format!("line {line_no}: face index {i} has no vertex"));
                    }
                    corners.push(resolved as u32);
                }
                if corners.len() < 3 {
                    return Err(format!("line {line_no}: a face needs 3 vertices"));
                }
                for k in 1..corners.len() - 1 {
                    triangles.push([corners[0], corners[k], corners[k + 1]]);
                }
            }
            _ => {}
        }
    }
    if positions.is_empty() || triangles.is_empty() {
        return Err("no vertices or no faces".into());
    }
    Ok((positions, triangles))
}

/// The first `<mesh filename=… scale=…/>` of a URDF: the OBJ path (relative to the URDF's folder;
/// `package://` and `file://` prefixes stripped) and the scale (default 1 1 1).
pub fn urdf_mesh(text: &str, urdf_path: &Path) -> Result<(PathBuf, Vec3), SimError> {
    let bad = |reason: String| SimError::BadFile(urdf_path.to_path_buf(), reason);
    if !text.contains("<robot") {
        return Err(bad("not a URDF: no <robot> element".into()));
    }
    let start = text.find("<mesh").ok_or_else(|| bad("no <mesh> element".into()))?;
    let end = text[start..].find('>').ok_or_else(|| bad("unterminated <mesh> element".into()))?;
    let tag = &text[start..start + end];
    let filename =
        attribute(tag, "filename").ok_or_else(|| bad("<mesh> has no filename".into()))?;
    let relative = filename.trim_start_matches("package://").trim_start_matches("file://");
    if extension(Path::new(relative)).as_deref() != Some("obj") {
        return Err(bad(format!("mesh `{filename}` is not an OBJ file")));
    }
    let base = urdf_path.parent().unwrap_or(Path::new("."));
    let scale = match attribute(tag, "scale") {
        None => Vec3::ONE,
        Some(s) => {
            let v: Vec<f32> = s
                .split_whitespace()
                .map(|f| f.parse::<f32>().map_err(|_| bad(format!("bad scale `{s}`"))))
                .collect::<Result<_, _>>()?;
            match v.as_slice() {
                [x, y, z] => Vec3::new(*x, *y, *z),
                [k] => Vec3::splat(*k),
                _ => return Err(bad(format!("scale `{s}` needs 1 or 3 numbers"))),
            }
        }
    };
    if !scale.is_finite() || scale.min_element() <= 0.0 {
        return Err(bad(format!("scale {scale} must be positive")));
    }
    Ok((base.join(relative), scale))
}

fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let key = format!("{name}=");
    let at = tag.find(&key)? + key.len();
    let rest = &tag[at..];
    let quote = rest.chars().next().filter(|c| *c == '"' || *c == '\'')?;
    let close = rest[1..].find(quote)?;
    Some(&rest[1..1 + close])
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE: &str = "v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1\n\
        f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n";

    #[test]
    fn obj_cube_imports_with_urdf_scale() {
        let dir = std::env::temp_dir().join(format!("pickfleet-sim-import-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("cube.obj"), CUBE).unwrap();
        std::fs::write(
            dir.join("cube.urdf"),
            r#"<robot name="c"><link name="l"><visual><geometry><mesh filename="package://cube.obj" scale="0.03 0.03 0.03"/></geometry></visual></link></robot>"#,
        )
        .unwrap();
        let files = list_files(&dir).unwrap();
        assert_eq!(files.len(), 1, "the OBJ a URDF references is not listed twice: {files:?}");
        let object = load_file(&files[0], &ObjectsConfig::default()).unwrap();
        assert!((object.radius - 0.03 * 3f32.sqrt()).abs() < 1e-4);
        assert!(object.shape.as_compound().is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn malformed_input_is_refused_with_a_reason() {
        assert!(parse_obj("v 1 2\nf 1 2 3").unwrap_err().contains("3 coordinates"));
        assert!(parse_obj("v 1 2 3\nv 1 2 4\nv 0 0 0\nf 1 2 9").unwrap_err().contains("no vertex"));
        assert!(parse_obj("v nan 0 0\n").unwrap_err().contains("line 1"));
        assert!(parse_obj("# nothing").is_err());
        let flat = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n";
        let (p, t) = parse_obj(flat).unwrap();
        let err = object_from_mesh("f".into(), p, t, Vec3::splat(0.05), &ObjectsConfig::default());
        assert!(err.unwrap_err().to_string().contains("flat"));
        let degenerate = "v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n";
        let (p, t) = parse_obj(degenerate).unwrap();
        let err = object_from_mesh("d".into(), p, t, Vec3::ONE, &ObjectsConfig::default());
        assert!(err.unwrap_err().to_string().contains("non-zero area"));
        let p = Path::new("x.urdf");
        assert!(urdf_mesh("<robot><link/></robot>", p).is_err());
        assert!(urdf_mesh("<robot><mesh filename=\"a.stl\"/></robot>", p).is_err());
        assert!(urdf_mesh("<robot><mesh filename=\"a.obj\" scale=\"x y z\"/></robot>", p).is_err());
        assert!(
            urdf_mesh("<robot><mesh filename=\"a.obj\" scale=\"-1 1 1\"/></robot>", p).is_err()
        );
        assert!(urdf_mesh("<html/>", p).is_err());
    }

    #[test]
    fn a_broken_file_is_skipped_and_named_unless_strict() {
        let dir = std::env::temp_dir().join(format!("pickfleet-sim-skip-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("a_cube.obj"), CUBE).unwrap();
        std::fs::write(dir.join("b_broken.obj"), CUBE.replacen("v -1", "v nan", 1)).unwrap();
        std::fs::write(dir.join("c_cube.obj"), CUBE).unwrap();
        let mut config =
            ObjectsConfig { dir: dir.clone(), import_scale: 0.02, ..ObjectsConfig::default() };
        config.split_ratio = [1.0, 0.0, 0.0];
        let loaded = load_split_reporting(&config, Split::Train).unwrap();
        let names: Vec<&str> = loaded.objects.iter().map(|o| o.name.as_str()).collect();
        assert_eq!(names, ["a_cube", "c_cube"]);
        assert_eq!(loaded.skipped.len(), 1);
        assert_eq!(loaded.skipped[0].0, dir.join("b_broken.obj"));
        assert!(loaded.skipped[0].1.contains("not finite"), "{:?}", loaded.skipped);
        assert_eq!(load_split(&config, Split::Train).unwrap().len(), 2);
        let set = crate::objects::ObjectSet::load(&config, Split::Train).unwrap();
        assert_eq!(set.skipped, loaded.skipped);
        let mut sim = crate::SimConfig::default();
        sim.camera.resolution = 32;
        sim.objects = config.clone();
        let env = crate::Env::new(&sim, Split::Train).unwrap();
        assert_eq!(env.skipped_objects(), loaded.skipped.as_slice());

        let strict = ObjectsConfig { strict: true, ..config.clone() };
        let err = load_split_reporting(&strict, Split::Train).unwrap_err();
        assert!(matches!(&err, SimError::BadFile(p, _) if p.ends_with("b_broken.obj")), "{err}");

        // Only broken files left: refused, naming them.
        std::fs::remove_file(dir.join("a_cube.obj")).unwrap();
        std::fs::remove_file(dir.join("c_cube.obj")).unwrap();
        let err = load_split_reporting(&config, Split::Train).unwrap_err();
        assert!(matches!(err, SimError::NoObjects(ref m) if m.contains("b_broken.obj")), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn split_ranges_cover_the_files_in_order() {
        let r = [0.32, 0.53, 0.15];
        let (a, b, c) = (
            split_range(88, r, Split::Train),
            split_range(88, r, Split::Test),
            split_range(88, r, Split::Novel),
        );
        assert_eq!((a.len(), b.len(), c.len()), (28, 47, 13));
        assert_eq!((a.end, b.end, c.end), (b.start, c.start, 88));
    }
}
