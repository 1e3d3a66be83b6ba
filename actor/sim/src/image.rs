//! Writing images as PNG (for `pickfleet sim render` and for looking at frames): RGB, depth as
//! 16-bit grey, segmentation and normals as colour maps, masks as black/white.

use crate::SimError;
use std::path::Path;

/// Writes 8-bit RGB or grey pixels.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    data: &[u8],
) -> Result<(), SimError> {
    let io = |e: String| SimError::Io(path.to_path_buf(), e);
    let file = std::fs::File::create(path).map_err(|e| io(e.to_string()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(if channels == 3 { png::ColorType::Rgb } else { png::ColorType::Grayscale });
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| io(e.to_string()))?;
    writer.write_image_data(data).map_err(|e| io(e.to_string()))?;
    writer.finish().map_err(|e| io(e.to_string()))
}

/// Depth as grey, near = bright, normalised to the valid range; 0 (no hit) is black.
pub fn depth_to_grey(depth: &[f32]) -> Vec<u8> {
    let valid = depth.iter().copied().filter(|d| *d > 0.0);
    let lo = valid.clone().fold(f32::MAX, f32::min);
    let hi = valid.fold(f32::MIN, f32::max);
    let span = (hi - lo).max(1e-6);
    depth
        .iter()
        .map(|&d| if d > 0.0 { (255.0 - (d - lo) / span * 235.0) as u8 } else { 0 })
        .collect()
}

/// A distinct colour per segmentation id (0 is black).
pub fn segmentation_to_rgb(segmentation: &[u16]) -> Vec<u8> {
    let mut out = Vec::with_capacity(segmentation.len() * 3);
    for &id in segmentation {
        if id == 0 {
            out.extend_from_slice(&[0, 0, 0]);
        } else {
            let h = crate::rng::splitmix(u64::from(id));
            out.extend_from_slice(&[
                (h & 0xff) as u8 | 0x40,
                ((h >> 8) & 0xff) as u8 | 0x40,
                ((h >> 16) & 0xff) as u8 | 0x40,
            ]);
        }
    }
    out
}

/// Unit normals mapped to colour ((n + 1) / 2).
pub fn normals_to_rgb(normals: &[[f32; 3]]) -> Vec<u8> {
    normals.iter().flat_map(|n| n.map(|c| ((c + 1.0) * 127.5).clamp(0.0, 255.0) as u8)).collect()
}

/// A mask as black / white.
pub fn mask_to_grey(mask: &[bool]) -> Vec<u8> {
    mask.iter().map(|&m| if m { 255 } else { 0 }).collect()
}
