//! A picture of one decision: the camera's RGB image on the left; on the right the same image
//! dimmed, the action probabilities as a heat overlay (black → red → yellow, scaled to the
//! largest), invalid pixels darkened, and the chosen pixel marked by a green cross.

use super::WriteError;
use pickfleet_actor::policy::pick_obs;
use pickfleet_nets::{Decision, PolicyNet};
use pickfleet_sim::Obs;
use std::path::Path;

/// Heat colour of `t` ∈ [0, 1].
fn heat(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    [(3.0 * t).min(1.0), (3.0 * t - 1.0).clamp(0.0, 1.0), (3.0 * t - 2.0).clamp(0.0, 1.0)]
}

/// The two-panel RGB image (2W × H) for `obs`, `probs` (`[h·w]` over the action map) and `pick`.
pub fn render(obs: &Obs, map: (usize, usize), probs: &[f32], pick: (usize, usize)) -> Vec<u8> {
    let (w, h) = (obs.width, obs.height);
    let (map_h, map_w) = map;
    let top = probs.iter().copied().fold(f32::MIN_POSITIVE, f32::max);
    let mut out = vec![0u8; 2 * w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let src = 3 * (y * w + x);
            let (mx, my) = ((x * map_w / w).min(map_w - 1), (y * map_h / h).min(map_h - 1));
            let cell = my * map_w + mx;
            let left = 3 * (y * 2 * w + x);
            out[left..left + 3].copy_from_slice(&obs.rgb[src..src + 3]);
            let colour = heat(probs[cell] / top);
            let dim = if obs.valid[cell] { 0.35 } else { 0.12 };
            let right = left + 3 * w;
            for c in 0..3 {
                let base = f32::from(obs.rgb[src + c]) * dim;
                out[right + c] = (base + 255.0 * colour[c] * 0.8).min(255.0) as u8;
            }
        }
    }
    // The chosen pixel: a green cross centred on its cell, on both panels.
    let (cx, cy) = ((pick.0 * w + w / 2) / map_w, (pick.1 * h + h / 2) / map_h);
    let arm = (w / 32).max(2) as isize;
    for d in -arm..=arm {
        for (x, y) in [(cx as isize + d, cy as isize), (cx as isize, cy as isize + d)] {
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                for panel in 0..2 {
                    let i = 3 * (y as usize * 2 * w + panel * w + x as usize);
                    out[i..i + 3].copy_from_slice(&[0, 255, 0]);
                }
            }
        }
    }
    out
}

/// Runs `policy` on `obs` (greedy or with `uniform`) and writes the picture to `path`; returns
/// the decision shown.
pub fn write(
    policy: &PolicyNet,
    obs: &Obs,
    greedy: bool,
    uniform: f64,
    path: &Path,
) -> Result<Decision, WriteError> {
    let (decisions, probs) = policy.act(&[pick_obs(obs)], greedy, &[uniform]);
    let d = decisions[0];
    let probs = Vec::<f32>::try_from(probs.get(0)).expect("f32 probabilities");
    let (map_h, map_w) = policy.spec().action_size;
    let image = render(obs, (map_h as usize, map_w as usize), &probs, (d.x as usize, d.y as usize));
    pickfleet_sim::image::write_png(path, 2 * obs.width, obs.height, 3, &image)
        .map_err(|e| WriteError(path.to_path_buf(), e.to_string()))?;
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_overlay_marks_the_peak_and_the_pick() {
        let obs = Obs {
            width: 8,
            height: 8,
            rgb: vec![100; 8 * 8 * 3],
            depth: vec![0.5; 64],
            valid: vec![true; 16],
            safe: Vec::new(),
        };
        let mut probs = vec![0.0; 16];
        probs[5] = 1.0; // cell (1, 1) of the 4 × 4 map = image pixels (2..4, 2..4)
        let image = render(&obs, (4, 4), &probs, (3, 3));
        let px = |x: usize, y: usize| &image[3 * (y * 16 + x)..3 * (y * 16 + x) + 3];
        assert_eq!(px(0, 0), &[100, 100, 100], "left panel is the camera image");
        assert!(px(8 + 2, 2)[0] > 200, "peak is hot on the right panel");
        assert!(px(8, 0)[0] < 60, "zero probability stays dark");
        assert_eq!(px(8 + 7, 7), &[0, 255, 0], "the pick at cell (3, 3) is marked");
    }
}
