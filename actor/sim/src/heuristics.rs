//! Baseline policies: a random valid pixel; the highest point (smallest depth); the
//! flattest patch (lowest depth variance in a cup-sized window, after the ARC 2017 suction
//! baseline). Ties and near-ties are broken at random. Each falls back to a random pixel when
//! nothing is valid.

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

/// A valid pixel near the top: uniformly among the valid cells within 5 mm of the nearest
/// surface to the camera (at least the 5 nearest), so a failed pick is not repeated forever.
pub fn highest_point(obs: &Obs, rng: &mut SimRng) -> Pixel {
    let (w, _, stride) = action_dims(obs);
    let depth_of = |i: usize| {
        let (x, y) = crate::grasp::image_pixel(i % w, i / w, stride);
        obs.depth[y * obs.width + x]
    };
    pick_among_best(obs, rng, w, depth_of, 0.005)
}

/// A valid pixel on the flattest patch: lowest depth variance over a cup-sized image window
/// (`width / 32` pixels each way; every pixel must show a surface), uniformly among the cells
/// within 0.3 mm (standard deviation) of the best (at least the 5 best).
pub fn flattest_patch(obs: &Obs, rng: &mut SimRng) -> Pixel {
    let (w, _, stride) = action_dims(obs);
    let half = (obs.width / 32).max(2);
    let variance_of = |i: usize| {
        let (x, y) = crate::grasp::image_pixel(i % w, i / w, stride);
        let (mut sum, mut sum2, mut n) = (0.0f64, 0.0f64, 0.0f64);
        for ny in y.saturating_sub(half)..(y + half + 1).min(obs.height) {
            for nx in x.saturating_sub(half)..(x + half + 1).min(obs.width) {
                let d = f64::from(obs.depth[ny * obs.width + nx]);
                if d <= 0.0 {
                    return f32::MAX;
                }
                sum += d;
                sum2 += d * d;
                n += 1.0;
            }
        }
        (sum2 / n - (sum / n).powi(2)).max(0.0) as f32
    };
    let std_of = |i: usize| variance_of(i).sqrt();
    pick_among_best(obs, rng, w, std_of, 0.0003)
}

/// Uniformly among the valid cells whose `cost` is within `tolerance` of the lowest (at least
/// the 5 lowest); a random pixel when nothing is valid.
fn pick_among_best(
    obs: &Obs,
    rng: &mut SimRng,
    w: usize,
    cost: impl Fn(usize) -> f32,
    tolerance: f32,
) -> Pixel {
    let mut scored: Vec<(f32, usize)> =
        (0..obs.valid.len()).filter(|&i| obs.valid[i]).map(|i| (cost(i), i)).collect();
    if scored.is_empty() {
        return random_any(obs, rng);
    }
    scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let best = scored[0].0;
    let count = scored.iter().take_while(|(c, _)| *c <= best + tolerance).count().max(5);
    let (_, i) = scored[rng.below(count.min(scored.len()))];
    Pixel { x: i % w, y: i / w }
}
