//! pickfleet-dataset: the on-disk format of a CODs multi-view dataset (version 1): what
//! `pickfleet dataset` writes (the simulator's writer, `pickfleet_sim::dataset`) and CODs
//! training reads, in a crate of its own so the learner's side never compiles the simulator.
//! Readable from Python with
//! `json`, `PIL`/`imageio` and `numpy`:
//!
//! ```text
//! DIR/<split>/scene_0000/            split = train | test | novel (the object split)
//!     scene.json                     SceneMeta: split, seed, object instances, view count, size
//!     view_0000_rgb.png              8-bit RGB
//!     view_0000_depth.png            16-bit grey, depth along the optical axis in mm (0 = no hit)
//!     view_0000_seg.png              16-bit grey, 0 = background, k+1 = object k of scene.json
//!     view_0000_surface.npy          float32 (H, W, 3): object-local surface point in metres
//!                                    (zeros on background)
//!     view_0000.json                 ViewMeta: intrinsics and camera→world pose (OpenCV axes:
//!                                    x right, y down, z forward; rotation row-major). Written
//!                                    last: a view is complete exactly when its JSON exists.
//! ```
//! Every file is written under a temporary name and renamed, so an interrupted writer never
//! leaves a half-written file under a final name.

use serde::{Deserialize, Serialize};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// The `format` value of `scene.json`.
pub const FORMAT: &str = "pickfleet-cods/1";

/// Why a dataset file could not be read or written. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The file could not be opened, read or written.
    #[error("dataset file {path}")]
    Io { path: PathBuf, source: std::io::Error },
    /// The file exists but its content is not what the format says.
    #[error("dataset file {path} is damaged: {reason}")]
    Damaged { path: PathBuf, reason: String },
}

impl FormatError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }
    fn damaged(path: &Path, reason: impl Into<String>) -> Self {
        Self::Damaged { path: path.to_path_buf(), reason: reason.into() }
    }
}

/// Pinhole intrinsics in pixels; pixel (i, j) has its centre at (i + 0.5, j + 0.5). The
/// simulator's cameras use this type; stored as JSON with the same fields.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
}

impl Intrinsics {
    /// Square image of `resolution` pixels with field of view `fov_deg` and the principal point
    /// at the centre (*code*: fx = fy = 221.7 px at 256 px and 60°).
    pub fn square(resolution: usize, fov_deg: f32) -> Self {
        let f = resolution as f32 / 2.0 / (fov_deg.to_radians() / 2.0).tan();
        let c = resolution as f32 / 2.0;
        Self { fx: f, fy: f, cx: c, cy: c, width: resolution, height: resolution }
    }

    /// The camera-frame point `[x, y, z]` seen at pixel (x, y) at depth `z`.
    pub fn unproject(&self, x: usize, y: usize, z: f32) -> [f32; 3] {
        [(x as f32 + 0.5 - self.cx) / self.fx * z, (y as f32 + 0.5 - self.cy) / self.fy * z, z]
    }
}

/// Camera→world pose: `world = rotation · camera + position`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: [f32; 3],
    pub rotation: [[f32; 3]; 3],
}

/// `view_NNNN.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewMeta {
    pub intrinsics: Intrinsics,
    pub pose: Pose,
}

/// `scene.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneMeta {
    /// Always [`FORMAT`].
    pub format: String,
    /// `train`, `test` or `novel`.
    pub split: String,
    /// Seed the scene was generated from.
    pub seed: u64,
    /// Object instance names; segmentation value k+1 is object k.
    pub objects: Vec<String>,
    /// Views the scene has when complete.
    pub views: usize,
    /// Whether textures were re-randomized before every view.
    pub randomize_textures: bool,
    pub width: usize,
    pub height: usize,
}

/// One view in memory, all images row-major, `width × height` pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub meta: ViewMeta,
    /// RGB, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// Depth in metres (0 = nothing hit), as stored: millimetre resolution.
    pub depth: Vec<f32>,
    /// 0 = background, k+1 = object k.
    pub segmentation: Vec<u16>,
    /// Object-local surface point per pixel, metres.
    pub surface: Vec<[f32; 3]>,
}

impl View {
    pub fn width(&self) -> usize {
        self.meta.intrinsics.width
    }
    pub fn height(&self) -> usize {
        self.meta.intrinsics.height
    }
}

/// The folder of scene `index` of a split.
pub fn scene_dir(root: &Path, split: &str, index: usize) -> PathBuf {
    root.join(split).join(format!("scene_{index:04}"))
}

fn view_file(scene: &Path, view: usize, suffix: &str) -> PathBuf {
    scene.join(format!("view_{view:04}{suffix}"))
}

/// The JSON that marks view `view` of `scene` complete.
pub fn view_meta_path(scene: &Path, view: usize) -> PathBuf {
    view_file(scene, view, ".json")
}

/// Writes `bytes` to `path` through a temporary sibling and a rename.
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), FormatError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut out = BufWriter::new(file);
        write(&mut out)?;
        let file = out.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| FormatError::io(path, e))
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), FormatError> {
    let text = serde_json::to_string_pretty(value).expect("metadata serializes");
    write_atomic(path, |out| out.write_all(text.as_bytes()))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| FormatError::damaged(path, e.to_string()))
}

/// Writes `scene.json`.
pub fn write_scene_meta(scene: &Path, meta: &SceneMeta) -> Result<(), FormatError> {
    std::fs::create_dir_all(scene).map_err(|e| FormatError::io(scene, e))?;
    write_json(&scene.join("scene.json"), meta)
}

/// Reads `scene.json`, checking the format tag.
pub fn read_scene_meta(scene: &Path) -> Result<SceneMeta, FormatError> {
    let path = scene.join("scene.json");
    let meta: SceneMeta = read_json(&path)?;
    if meta.format != FORMAT {
        return Err(FormatError::damaged(
            &path,
            format!("format `{}`, expected `{FORMAT}`", meta.format),
        ));
    }
    Ok(meta)
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), FormatError> {
    write_atomic(path, |out| {
        let mut encoder = png::Encoder::new(out, width as u32, height as u32);
        encoder.set_color(color);
        encoder.set_depth(depth);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(data).map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    })
}

/// Writes an 8-bit RGB PNG (also used for the evaluation figures).
pub fn write_rgb_png(
    path: &Path,
    width: usize,
    height: usize,
    rgb: &[u8],
) -> Result<(), FormatError> {
    write_png(path, width, height, png::ColorType::Rgb, png::BitDepth::Eight, rgb)
}

fn write_gray16_png(
    path: &Path,
    width: usize,
    height: usize,
    values: &[u16],
) -> Result<(), FormatError> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
    write_png(path, width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen, &bytes)
}

/// Reads a PNG, checking its size, colour type and bit depth.
fn read_png(
    path: &Path,
    width: usize,
    height: usize,
    color: png::ColorType,
    depth: png::BitDepth,
) -> Result<Vec<u8>, FormatError> {
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let damaged = |reason: String| FormatError::damaged(path, reason);
    let mut reader =
        png::Decoder::new(BufReader::new(file)).read_info().map_err(|e| damaged(e.to_string()))?;
    let info = reader.info();
    if (info.width as usize, info.height as usize) != (width, height) {
        return Err(damaged(format!(
            "{}×{} pixels, expected {width}×{height}",
            info.width, info.height
        )));
    }
    if info.color_type != color || info.bit_depth != depth {
        return Err(damaged(format!(
            "{:?} {:?}, expected {color:?} {depth:?}",
            info.color_type, info.bit_depth
        )));
    }
    let mut buf =
        vec![0; reader.output_buffer_size().ok_or_else(|| damaged("image too large".into()))?];
    let frame = reader.next_frame(&mut buf).map_err(|e| damaged(e.to_string()))?;
    buf.truncate(frame.buffer_size());
    Ok(buf)
}

fn read_gray16_png(path: &Path, width: usize, height: usize) -> Result<Vec<u16>, FormatError> {
    let bytes = read_png(path, width, height, png::ColorType::Grayscale, png::BitDepth::Sixteen)?;
    Ok(bytes.chunks_exact(2).map(|b| u16::from_be_bytes([b[0], b[1]])).collect())
}

/// Writes a float32 array of shape `(height, width, 3)` as `.npy` (format 1.0).
fn write_npy_points(
    path: &Path,
    width: usize,
    height: usize,
    points: &[[f32; 3]],
) -> Result<(), FormatError> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}, 3), }}");
    // Magic (6) + version (2) + length (2) + header + '\n' padded to a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    write_atomic(path, |out| {
        out.write_all(b"\x93NUMPY\x01\x00")?;
        out.write_all(&(header.len() as u16).to_le_bytes())?;
        out.write_all(header.as_bytes())?;
        for p in points {
            for v in p {
                out.write_all(&v.to_le_bytes())?;
            }
        }
        Ok(())
    })
}

fn read_npy_points(path: &Path, width: usize, height: usize) -> Result<Vec<[f32; 3]>, FormatError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| FormatError::io(path, e))?;
    let damaged = |reason: &str| FormatError::damaged(path, reason);
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" || bytes[6] != 1 {
        return Err(damaged("not a version-1 .npy file"));
    }
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = bytes.get(10..10 + header_len).ok_or_else(|| damaged("truncated header"))?;
    let header = String::from_utf8_lossy(header);
    let shape = format!("'shape': ({height}, {width}, 3)");
    if !header.contains("'descr': '<f4'")
        || !header.contains("'fortran_order': False")
        || !header.contains(&shape)
    {
        return Err(FormatError::damaged(
            path,
            format!("header `{}`, expected <f4 C-order {shape}", header.trim()),
        ));
    }
    let data = &bytes[10 + header_len..];
    if data.len() != width * height * 12 {
        return Err(FormatError::damaged(
            path,
            format!("{} data bytes, expected {}", data.len(), width * height * 12),
        ));
    }
    Ok(data
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|i| {
                f32::from_le_bytes([c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]])
            })
        })
        .collect())
}

/// Writes every file of view `index` into `scene`, the JSON marker last.
pub fn write_view(scene: &Path, index: usize, view: &View) -> Result<(), FormatError> {
    let (w, h) = (view.width(), view.height());
    let n = w * h;
    let lengths =
        [view.rgb.len() / 3, view.depth.len(), view.segmentation.len(), view.surface.len()];
    if view.rgb.len() != 3 * n || lengths.iter().any(|&l| l != n) {
        return Err(FormatError::damaged(
            &view_meta_path(scene, index),
            format!("image buffers have {lengths:?} pixels, expected {n}"),
        ));
    }
    write_rgb_png(&view_file(scene, index, "_rgb.png"), w, h, &view.rgb)?;
    let depth_mm: Vec<u16> =
        view.depth.iter().map(|&d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16).collect();
    write_gray16_png(&view_file(scene, index, "_depth.png"), w, h, &depth_mm)?;
    write_gray16_png(&view_file(scene, index, "_seg.png"), w, h, &view.segmentation)?;
    write_npy_points(&view_file(scene, index, "_surface.npy"), w, h, &view.surface)?;
    write_json(&view_meta_path(scene, index), &view.meta)
}

/// Whether view `index` of `scene` was written completely.
pub fn view_complete(scene: &Path, index: usize) -> bool {
    view_meta_path(scene, index).is_file()
}

/// Reads view `index` of `scene`; `width`/`height` come from `scene.json` and are checked.
pub fn read_view(
    scene: &Path,
    index: usize,
    width: usize,
    height: usize,
) -> Result<View, FormatError> {
    let meta_path = view_meta_path(scene, index);
    let meta: ViewMeta = read_json(&meta_path)?;
    if (meta.intrinsics.width, meta.intrinsics.height) != (width, height) {
        return Err(FormatError::damaged(&meta_path, "image size differs from scene.json"));
    }
    let rgb = read_png(
        &view_file(scene, index, "_rgb.png"),
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
    )?;
    let depth = read_gray16_png(&view_file(scene, index, "_depth.png"), width, height)?
        .into_iter()
        .map(|mm| mm as f32 / 1000.0)
        .collect();
    let segmentation = read_gray16_png(&view_file(scene, index, "_seg.png"), width, height)?;
    let surface = read_npy_points(&view_file(scene, index, "_surface.npy"), width, height)?;
    Ok(View { meta, rgb, depth, segmentation, surface })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_view(width: usize, height: usize) -> View {
        let n = width * height;
        View {
            meta: ViewMeta {
                intrinsics: Intrinsics {
                    fx: 50.0,
                    fy: 50.0,
                    cx: width as f32 / 2.0,
                    cy: height as f32 / 2.0,
                    width,
                    height,
                },
                pose: Pose {
                    position: [0.0, 0.0, 1.0],
                    rotation: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
                },
            },
            rgb: (0..3 * n).map(|i| (i % 251) as u8).collect(),
            depth: (0..n).map(|i| if i % 7 == 0 { 0.0 } else { 0.5 + i as f32 * 0.001 }).collect(),
            segmentation: (0..n).map(|i| (i % 5) as u16).collect(),
            surface: (0..n).map(|i| [i as f32 * 0.01, -(i as f32), 0.25]).collect(),
        }
    }

    #[test]
    fn a_view_round_trips_and_is_complete_only_after_writing() {
        let dir = tempfile::tempdir().unwrap();
        let scene = scene_dir(dir.path(), "train", 3);
        std::fs::create_dir_all(&scene).unwrap();
        let view = sample_view(6, 4);
        assert!(!view_complete(&scene, 1));
        write_view(&scene, 1, &view).unwrap();
        assert!(view_complete(&scene, 1));
        let back = read_view(&scene, 1, 6, 4).unwrap();
        assert_eq!(back, view);
        // No temporary files are left behind.
        let leftovers: Vec<_> = std::fs::read_dir(&scene)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(leftovers.is_empty());
    }

    #[test]
    fn damaged_and_missing_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let scene = scene_dir(dir.path(), "test", 0);
        std::fs::create_dir_all(&scene).unwrap();
        write_view(&scene, 0, &sample_view(4, 4)).unwrap();
        let seg = scene.join("view_0000_seg.png");
        std::fs::write(&seg, b"\x89PNG garbage").unwrap();
        let error = read_view(&scene, 0, 4, 4).unwrap_err().to_string();
        assert!(error.contains("view_0000_seg.png") && error.contains("damaged"), "{error}");
        std::fs::remove_file(scene.join("view_0000_surface.npy")).unwrap();
        write_view(&scene, 0, &sample_view(4, 4)).unwrap();
        std::fs::write(scene.join("view_0000_surface.npy"), b"\x93NUMPY\x01\x00").unwrap();
        let error = read_view(&scene, 0, 4, 4).unwrap_err().to_string();
        assert!(error.contains("view_0000_surface.npy"), "{error}");
        let error = read_view(&scene, 5, 4, 4).unwrap_err().to_string();
        assert!(error.contains("view_0005.json"), "{error}");
        let error = read_view(&scene, 0, 8, 8).unwrap_err().to_string();
        assert!(error.contains("view_0000.json"), "{error}");
    }

    #[test]
    fn scene_meta_checks_the_format_tag() {
        let dir = tempfile::tempdir().unwrap();
        let mut meta = SceneMeta {
            format: FORMAT.into(),
            split: "train".into(),
            seed: 1,
            objects: vec!["a".into()],
            views: 2,
            randomize_textures: true,
            width: 4,
            height: 4,
        };
        write_scene_meta(dir.path(), &meta).unwrap();
        assert_eq!(read_scene_meta(dir.path()).unwrap(), meta);
        meta.format = "other".into();
        write_scene_meta(dir.path(), &meta).unwrap();
        assert!(read_scene_meta(dir.path()).unwrap_err().to_string().contains("scene.json"));
    }
}
