//! Baseline policies (DESIGN §4): a random valid pixel; the highest point (smallest depth); the
//! flattest patch (lowest depth variance in a small window, as the ARC 2017 suction baseline).
//! Each falls back to a random pixel when nothing is valid.

use crate::env::{Obs, Pixel};
use crate::rng::SimRng;

/// Action-map size implied by an observation's mask (square stride).
fn action_dims(obs: &Obs) -> (usize, usize, usize) {
    let cells = obs.valid.len().max(1);
    let stride = ((obs.width * obs.height) as f64 / cells as f64).sqrt().round().max(1.0) as usize;
    (obs.width / stride, obs.height / stride, stride)
}

fn random_any(obs: &Obs, rng: &mut SimRng) -> Pixel {
    let (w, h, _) = action_dims(obs);
    Pixel { x: rng.below(w.max(1)), y: rng.below(h.max(1)) }
}

/// A uniformly random valid pixel.
pub fn random_valid(obs: &Obs, rng: &mut SimRng) -> Pixel {
    let (w, _, _) = action_dims(obs);
    let valid: Vec<usize> = (0..obs.valid.len()).filter(|&i| obs.valid[i]).collect();
    if valid.is_empty() {
        return random_any(obs, rng);
    }
    let i = valid[rng.below(valid.len())];
    Pixel { x: i % w, y: i / w }
}

/// The valid pixel nearest the camera (ties broken at random).
pub fn highest_point(obs: &Obs, rng: &mut SimRng) -> Pixel {
    let (w, _, stride) = action_dims(obs);
    let depth_of = |i: usize| {
        let (x, y) = crate::grasp::image_pixel(i % w, i / w, stride);
        obs.depth[y * obs.width + x]
    };
    best_by(obs, rng, w, |i| -depth_of(i))
}

/// The valid pixel whose 5 × 5 image neighbourhood has the lowest depth variance.
pub fn flattest_patch(obs: &Obs, rng: &mut SimRng) -> Pixel {
    let (w, _, stride) = action_dims(obs);
    let score = |i: usize| {
        let (x, y) = crate::grasp::image_pixel(i % w, i / w, stride);
        let (mut sum, mut sum2, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for ny in y.saturating_sub(2)..(y + 3).min(obs.height) {
            for nx in x.saturating_sub(2)..(x + 3).min(obs.width) {
                let d = f64::from(obs.depth[ny * obs.width + nx]);
                sum += d;
                sum2 += d * d;
                n += 1.0;
            }
        }
        let variance = sum2 / n - (sum / n).powi(2);
        -(variance as f32)
    };
    best_by(obs, rng, w, score)
}

fn best_by(obs: &Obs, rng: &mut SimRng, w: usize, score: impl Fn(usize) -> f32) -> Pixel {
    let mut best: Vec<usize> = Vec::new();
    let mut best_score = f32::MIN;
    for i in (0..obs.valid.len()).filter(|&i| obs.valid[i]) {
        let s = score(i);
        if s > best_score + 1e-9 {
            best_score = s;
            best.clear();
            best.push(i);
        } else if (s - best_score).abs() <= 1e-9 {
            best.push(i);
        }
    }
    if best.is_empty() {
        return random_any(obs, rng);
    }
    let i = best[rng.below(best.len())];
    Pixel { x: i % w, y: i / w }
}
