//! The picture of one decision of a network policy (`pickfleet eval --heatmap FILE`): the
//! camera's RGB image beside the policy's probability over the valid cells on a perceptual
//! colour map with its colour bar, the valid mask's border, the most likely cell and the chosen
//! one marked ([`super::frame`] draws it).

use super::WriteError;
use super::frame::{self, Tone, View};
use pickfleet_actor::policy::pick_obs;
use pickfleet_nets::{Decision, PolicyNet};
use pickfleet_sim::{Obs, Pixel};
use std::path::Path;

/// One inference on `obs`: the decision (greedy, or drawn with `uniform`) and the probability
/// of every action-map cell.
fn act_one(policy: &PolicyNet, obs: &Obs, greedy: bool, uniform: f64) -> (Decision, Vec<f32>) {
    let (decisions, probs) = policy.act(&[pick_obs(obs)], greedy, &[uniform]);
    (decisions[0], Vec::<f32>::try_from(probs.get(0)).expect("f32 probabilities"))
}

/// Writes `picture` as a PNG at `path`.
pub fn write_png(picture: &frame::Picture, path: &Path) -> Result<(), WriteError> {
    pickfleet_sim::image::write_png(path, picture.width, picture.height, 3, &picture.rgb)
        .map_err(|e| WriteError(path.to_path_buf(), e.to_string()))
}

/// Runs `policy` on `obs` (greedy or with `uniform`) and writes the picture to `path`, titled
/// `title` (the policy) with `bin` (where `obs` comes from) under it; returns the decision shown.
pub fn write(
    policy: &PolicyNet,
    obs: &Obs,
    greedy: bool,
    uniform: f64,
    (title, bin): (&str, &str),
    path: &Path,
) -> Result<Decision, WriteError> {
    let (d, probs) = act_one(policy, obs, greedy, uniform);
    let (map_h, map_w) = policy.spec().action_size;
    let mode = if greedy { "greedy" } else { "sampled" };
    let view = View {
        obs,
        map: (map_h as usize, map_w as usize),
        probs: Some(&probs),
        chosen: Some(Pixel { x: d.x as usize, y: d.y as usize }),
        normal: None,
        depth_panel: false,
        title: title.to_string(),
        status: vec![
            (bin.to_string(), Tone::Plain),
            (
                format!(
                    "{mode} pick at cell ({}, {}), probability {:.4}",
                    d.x,
                    d.y,
                    probs[d.y as usize * map_w as usize + d.x as usize]
                ),
                Tone::Plain,
            ),
        ],
    };
    let picture = frame::render(&view).map_err(|e| WriteError(path.to_path_buf(), e))?;
    write_png(&picture, path)?;
    Ok(d)
}
