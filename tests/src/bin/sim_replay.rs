//! The Rust side of the Python-equals-Rust episode test (actor/sim/python/tests): plays one
//! episode the way `pickfleet eval` does (`Env::new(sim, split)`, `Env::reset_with(seed,
//! objects)`, then `Env::step` per action) with actions given on the command line, and prints
//! one JSON line: the reset observation's SHA-256s, then per step the reward, done, the step's
//! counters and the new observation's SHA-256s, then the episode's counters.
//!
//! `sim-replay --split S --objects N --seed S [--config FILE] [--set key=value]... --actions
//! a,b,c` (actions are flat action-map indices, y·W_a + x). Hashes: rgb bytes, depth as
//! little-endian f32, valid as one 0/1 byte per cell — what the Python side hashes.

use anyhow::{Context, Result, bail};
use pickfleet_sim::{Env, Obs, Pixel, Split};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};

fn hex(bytes: impl AsRef<[u8]>) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

fn hashes(obs: &Obs) -> Value {
    let depth: Vec<u8> = obs.depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let valid: Vec<u8> = obs.valid.iter().map(|v| u8::from(*v)).collect();
    json!({
        "rgb_sha256": hex(&obs.rgb),
        "depth_sha256": hex(&depth),
        "valid_sha256": hex(&valid),
        "valid_count": obs.valid.iter().filter(|v| **v).count(),
    })
}

fn main() -> Result<()> {
    let mut split = Split::Train;
    let (mut objects, mut seed) = (None, 0u64);
    let (mut config_file, mut sets, mut actions) = (None, Vec::new(), Vec::new());
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--split" => split = value()?.parse()?,
            "--objects" => objects = Some(value()?.parse::<usize>().context("--objects")?),
            "--seed" => seed = value()?.parse().context("--seed")?,
            "--config" => config_file = Some(std::path::PathBuf::from(value()?)),
            "--set" => sets.push(value()?),
            "--actions" => {
                let list = value()?;
                actions = list
                    .split(',')
                    .filter(|s| !s.is_empty())
                    .map(|a| a.parse::<usize>().with_context(|| format!("action `{a}`")))
                    .collect::<Result<_>>()?;
            }
            other => bail!(
                "unknown argument `{other}` (usage: sim-replay --split S --objects N --seed S \
                 [--config FILE] [--set key=value]... --actions a,b,c)"
            ),
        }
    }
    let config = pickfleet_config::load(config_file.as_deref(), &sets)?;
    let mut env = Env::new(&config.sim, split)?;
    let objects = objects.unwrap_or(config.sim.num_objects);
    let reset = hashes(&env.reset_with(seed, objects));
    let (width, _) = env.action_size();
    let mut steps = Vec::with_capacity(actions.len());
    for &a in &actions {
        let step = env.step(Pixel { x: a % width, y: a / width })?;
        let i = &step.info;
        let mut row = json!({
            "action": a,
            "reward": step.reward,
            "done": step.done,
            "picked": i.picked,
            "ik_failure": i.ik_failure,
            "collision": i.collision,
            "completed": i.completed,
            "objects_left": i.objects_left,
            "objects_lost": i.objects_lost,
            "actions": i.actions,
            "settle_steps": i.settle_steps,
        });
        let obs = hashes(&step.obs);
        row.as_object_mut().expect("object").extend(obs.as_object().expect("object").clone());
        steps.push(row);
    }
    let episode = serde_json::to_value(env.episode_stats())?;
    println!("{}", json!({ "reset": reset, "steps": steps, "episode": episode }));
    Ok(())
}
