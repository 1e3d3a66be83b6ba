//! A replay is eval's episode of its seed, step for step; its GIF has a frame per action.

use super::*;
use crate::cmd::eval::{Chosen, HeuristicKind, choose};
use pickfleet_config::{Config, EvalBins};
use pickfleet_sim::Split;
use pickfleet_sim::evaluate;
use pickfleet_sim::metrics::EpisodeStats;

fn config_file(path: &str, overrides: &[&str]) -> Config {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path);
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    pickfleet_config::load(Some(&path), &overrides).unwrap()
}

/// (cell, what the step did, reward) of every step.
fn steps(episode: &Episode) -> Vec<(pickfleet_sim::Pixel, pickfleet_sim::StepInfo, f32)> {
    episode.steps.iter().map(|s| (s.pixel, s.info.clone(), s.reward)).collect()
}

/// Plays `episodes` episodes through the loop, recording every step and keeping the loop's
/// own counters of each; then replays episode `pick` alone by its seed and checks they agree.
fn replay_matches_eval(
    chosen: &Chosen,
    bins: &EvalBins,
    spec: EvalSpec,
    greedy: bool,
    pick: usize,
) {
    let mut recorder = Recorder::new(false);
    let mut counted: Vec<EpisodeStats> = Vec::new();
    let mut policy = chosen.policy(greedy).unwrap();
    evaluate_observed(policy.as_mut(), &bins.sim, &spec, &mut recorder, |_, s| {
        counted.push(s.clone())
    })
    .unwrap();
    assert_eq!(recorder.finished.len(), spec.episodes);
    let played = &recorder.finished[pick];
    assert_eq!(played.seed, spec.seed + pick as u64);
    assert_eq!(played.stats, counted[pick], "the recorder's episode is the loop's");
    assert_eq!(played.steps.len(), counted[pick].attempts);
    let alone = EvalSpec { episodes: 1, seed: played.seed, ..spec };
    let replay = record_episode(chosen, &bins.sim, alone, greedy).unwrap();
    assert!(!replay.steps.is_empty());
    assert_eq!(steps(&replay), steps(played), "the replay's actions and outcomes");
    assert_eq!(replay.stats, played.stats);
    // And the plain loop (no observer) ends that episode the same way.
    let mut plain = Vec::new();
    let mut policy = chosen.policy(greedy).unwrap();
    evaluate(policy.as_mut(), &bins.sim, &spec, |_, s| plain.push(s.clone())).unwrap();
    assert_eq!(plain[pick], replay.stats);
}

#[test]
fn a_replay_is_evals_episode_of_its_seed_step_for_step() {
    let config = config_file("config/smoke.toml", &[]);
    let bins = config.eval_bins(3).unwrap();
    let spec = EvalSpec { split: Split::Test, objects: 4, episodes: 3, seed: bins.first_seed };
    for name in ["random", "heuristic", "oracle"] {
        let chosen = choose(name, HeuristicKind::Flattest, &config, &bins).unwrap();
        replay_matches_eval(&chosen, &bins, spec, false, 2);
    }
}

#[test]
fn a_greedy_network_replay_is_evals_episode_of_its_seed() {
    // The shipped policy on the built-in defaults (its image size), two small bins.
    let dir =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/policy-cods-depth-128/checkpoint");
    let config = pickfleet_config::load(None, &[]).unwrap();
    let bins = config.eval_bins(2).unwrap();
    let chosen = choose(dir.to_str().unwrap(), HeuristicKind::Flattest, &config, &bins).unwrap();
    let spec = EvalSpec { split: Split::Test, objects: 3, episodes: 2, seed: bins.first_seed };
    replay_matches_eval(&chosen, &bins, spec, true, 1);
    // Each step's map is the distribution the greedy cell was drawn from: its top is that cell.
    let replay = record_episode(&chosen, &bins.sim, spec, true).unwrap();
    let width = replay.map.1;
    for (i, step) in replay.steps.iter().enumerate() {
        let p = step.probs.as_ref().expect("a network step's distribution");
        let top = p.iter().copied().fold(f32::MIN, f32::max);
        assert_eq!(p[step.pixel.y * width + step.pixel.x], top, "step {i}");
    }
}

fn smoke_episode() -> (Episode, tempfile::TempDir) {
    let config = config_file("config/smoke.toml", &[]);
    let bins = config.eval_bins(1).unwrap();
    let chosen = choose("heuristic", HeuristicKind::Flattest, &config, &bins).unwrap();
    let spec = EvalSpec { split: Split::Test, objects: 4, episodes: 1, seed: bins.first_seed };
    (record_episode(&chosen, &bins.sim, spec, false).unwrap(), tempfile::tempdir().unwrap())
}

#[test]
fn the_gif_has_a_frame_per_action_and_one_of_the_end() {
    let (episode, dir) = smoke_episode();
    let path = dir.path().join("replay.gif");
    let frames = gif::write(&episode, "heuristic · test-4", &path).unwrap();
    assert_eq!(frames, episode.steps.len() + 1);
    let mut options = ::gif::DecodeOptions::new();
    options.set_color_output(::gif::ColorOutput::Indexed);
    let mut decoder = options.read_info(std::fs::File::open(&path).unwrap()).unwrap();
    assert!(decoder.width() as usize > 2 * crate::plots::frame::PANEL_PX);
    let mut read = 0;
    while decoder.read_next_frame().unwrap().is_some() {
        read += 1;
    }
    assert_eq!(read, frames);
}
