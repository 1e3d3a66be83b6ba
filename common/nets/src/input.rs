//! The one input normalization of every network (CODs training and evaluation, the actor's
//! inference and the learner's update all call [`normalized_rgbd`], so they cannot skew):
//! RGB as (x/255 − 0.5)/0.25, about [−2, 2]; depth relative to the mean depth of the pixels that
//! hit something, in units of 10 cm (0 where nothing was hit), so it does not depend on the
//! camera's distance. The mean is accumulated in f64.

/// Scale of the depth channel: 10 cm.
const DEPTH_UNIT_M: f32 = 0.1;

/// A colour byte, normalized.
pub fn normalized_rgb(byte: u8) -> f32 {
    (byte as f32 / 255.0 - 0.5) / 0.25
}

/// The mean depth of the pixels that hit something (0 when none did).
pub fn depth_reference(depth: &[f32]) -> f32 {
    let (sum, hits) = depth
        .iter()
        .filter(|d| **d > 0.0)
        .fold((0.0f64, 0usize), |(s, n), d| (s + f64::from(*d), n + 1));
    if hits > 0 { (sum / hits as f64) as f32 } else { 0.0 }
}

/// Appends the four normalized planes R, G, B, depth (channel-major, `[4, H, W]`) of one image:
/// `rgb` is H·W·3 interleaved bytes, `depth` H·W metres.
pub fn normalized_rgbd(rgb: &[u8], depth: &[f32], out: &mut Vec<f32>) {
    let pixels = depth.len();
    debug_assert_eq!(rgb.len(), 3 * pixels);
    out.reserve(4 * pixels);
    for c in 0..3 {
        out.extend((0..pixels).map(|p| normalized_rgb(rgb[3 * p + c])));
    }
    let mean = depth_reference(depth);
    out.extend(depth.iter().map(|&d| if d > 0.0 { (d - mean) / DEPTH_UNIT_M } else { 0.0 }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_are_channel_major_and_depth_is_relative() {
        let rgb = [0u8, 255, 128, 255, 0, 64];
        let depth = [1.0f32, 0.0];
        let mut out = Vec::new();
        normalized_rgbd(&rgb, &depth, &mut out);
        assert_eq!(out.len(), 8);
        assert_eq!(out[0], -2.0); // R of pixel 0
        assert_eq!(out[1], 2.0); // R of pixel 1
        assert_eq!(out[6], 0.0); // depth at the mean
        assert_eq!(out[7], 0.0); // no hit
        assert_eq!(depth_reference(&[0.0, 0.0]), 0.0);
    }
}
