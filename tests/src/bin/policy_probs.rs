//! The Rust side of the PyTorch policy-equality test (ops/python/tests): restores a checkpoint's
//! policy as `pickfleet eval --policy CKPT` does (`pickfleet_nets::checkpoint::load_policy`, CPU),
//! builds the first observation of an evaluation bin from the checkpoint's own sim config
//! (`Env::reset_with(seed, objects)`), and prints one JSON line with that observation and
//! pickfleet's action probabilities and value for it (`PolicyNet::act`, one torch thread).
//!
//! `policy-probs CKPT [--split S] [--objects N] [--seed S]`

use anyhow::{Context, Result, bail};
use pickfleet_nets::PickObs;
use pickfleet_nets::checkpoint::load_policy;
use pickfleet_sim::{Env, Split};
use serde_json::json;
use std::path::PathBuf;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let checkpoint = PathBuf::from(
        args.next().context("usage: policy-probs CKPT [--split S] [--objects N] [--seed S]")?,
    );
    let (mut split, mut objects, mut seed) = (Split::Test, None, 0u64);
    while let Some(flag) = args.next() {
        let mut value = || args.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--split" => split = value()?.parse()?,
            "--objects" => objects = Some(value()?.parse::<usize>().context("--objects")?),
            "--seed" => seed = value()?.parse().context("--seed")?,
            other => bail!("unknown argument `{other}`"),
        }
    }
    tch::set_num_threads(1);
    let loaded = load_policy(&checkpoint, tch::Device::Cpu)
        .with_context(|| format!("checkpoint {}", checkpoint.display()))?;
    let mut env = Env::new(&loaded.config.sim, split)?;
    let obs = env.reset_with(seed, objects.unwrap_or(loaded.config.sim.num_objects));
    let pick = PickObs {
        width: obs.width,
        height: obs.height,
        rgb: &obs.rgb,
        depth: &obs.depth,
        valid: &obs.valid,
    };
    let (decisions, probs) = loaded.policy.act(&[pick], false, &[0.5]);
    let probs = Vec::<f32>::try_from(probs.get(0)).context("probabilities as f32")?;
    let (h, w) = loaded.policy.spec().action_size;
    println!(
        "{}",
        json!({
            "checkpoint": loaded.path,
            "version": loaded.state.version,
            "split": split.name(),
            "seed": seed,
            "width": obs.width,
            "height": obs.height,
            "action_map": [h, w],
            "rgb": obs.rgb,
            "depth": obs.depth,
            "valid": obs.valid,
            "probs": probs,
            "value": decisions[0].value,
        })
    );
    Ok(())
}
