//! Where the arm's approach collides: for every valid cell of the states an oracle episode passes
//! through (`episodes` bins of `objects` objects from `split`, seeds `seed..`), plans the
//! approach with the environment's own arm ([`pickfleet_sim::arm::Arm::approach_with_contact`])
//! and, where it touches something, names the first link and obstacle. Prints one JSON object: cells clear / IK failures / collisions,
//! collisions by (link, obstacle), and the collision share of cells by the grasp point's height
//! above the basket floor and by its distance to the nearest wall. What a policy has to learn to
//! avoid, and whether the image shows it.
//! Usage: `cargo run --release -p pickfleet-sim --example collision_map -- --split test
//! --objects 20 --episodes 5 [--seed 0]`.

use pickfleet_sim::arm::Approach;
use pickfleet_sim::rng::SimRng;
use pickfleet_sim::{Env, Oracle, OracleConfig, Pixel, Policy, SimConfig, Split};
use std::collections::BTreeMap;

const LINKS: [&str; 6] = ["upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3", "cup"];
const OBSTACLES: [&str; 6] =
    ["table", "floor", "far wall (+x)", "near wall (-x, robot side)", "wall +y", "wall -y"];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |key: &str| args.iter().position(|a| a == key).and_then(|i| args.get(i + 1));
    let split: Split = value("--split").map_or(Ok(Split::Test), |s| s.parse())?;
    let objects: usize = value("--objects").map_or(Ok(20), |s| s.parse())?;
    let episodes: u64 = value("--episodes").map_or(Ok(5), |s| s.parse())?;
    let seed: u64 = value("--seed").map_or(Ok(0), |s| s.parse())?;
    let config = SimConfig::default();
    let mut env = Env::new(&config, split)?;
    let (half_x, half_y) = (config.basket.inner_x_m / 2.0, config.basket.inner_y_m / 2.0);
    let floor = config.basket.wall_thickness_m;

    let (mut clear, mut ik, mut states) = (0usize, 0usize, 0usize);
    let mut contacts: BTreeMap<String, usize> = BTreeMap::new();
    // [bin] = (cells, collisions): height above the floor in 2 cm bins, wall distance in 1 cm.
    let mut by_height = [(0usize, 0usize); 8];
    let mut by_wall = [(0usize, 0usize); 8];
    for episode in 0..episodes {
        let mut obs = env.reset_with(seed + episode, objects);
        let mut oracle = Oracle::new(OracleConfig::default());
        let mut rng = SimRng::new(seed + episode);
        while !env.is_done() {
            states += 1;
            let (width, height) = env.action_size();
            for y in 0..height {
                for x in 0..width {
                    if !obs.valid[y * width + x] {
                        continue;
                    }
                    let Some(g) = env.grasp_for(Pixel { x, y }) else { continue };
                    let (outcome, contact) = env.arm().approach_with_contact(g.point, g.normal);
                    let wall = (half_x - g.point.x.abs()).min(half_y - g.point.y.abs()).max(0.0);
                    let h = ((g.point.z - floor).max(0.0) / 0.02) as usize;
                    let w = (wall / 0.01) as usize;
                    let hit = contact.is_some();
                    for (bins, i) in [(&mut by_height, h), (&mut by_wall, w)] {
                        let bin = &mut bins[i.min(7)];
                        bin.0 += 1;
                        bin.1 += usize::from(hit);
                    }
                    match (outcome, contact) {
                        (_, Some((link, obstacle))) => {
                            let key = format!("{} x {}", LINKS[link], OBSTACLES[obstacle]);
                            *contacts.entry(key).or_default() += 1;
                        }
                        (Approach::IkFailure, _) => ik += 1,
                        _ => clear += 1,
                    }
                }
            }
            let decision = oracle.act(&obs, &env, &mut rng).map_err(|e| e.to_string())?;
            obs = env.step(decision.pixel)?.obs;
        }
        oracle.end_episode(&env);
    }
    let share = |bins: &[(usize, usize)]| -> Vec<serde_json::Value> {
        bins.iter()
            .map(|&(n, c)| {
                serde_json::json!({"cells": n, "collision_share": c as f64 / n.max(1) as f64})
            })
            .collect()
    };
    let report = serde_json::json!({
        "split": split.name(), "objects": objects, "episodes": episodes, "seed": seed,
        "states": states, "clear": clear, "ik_failures": ik,
        "collisions": contacts.values().sum::<usize>(), "by_contact": contacts,
        "by_height_above_floor_2cm": share(&by_height),
        "by_distance_to_wall_1cm": share(&by_wall),
    });
    println!("{report}");
    Ok(())
}
