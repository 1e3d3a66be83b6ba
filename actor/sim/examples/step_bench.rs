//! The step timing of `pickfleet sim bench` without the CLI: a random valid policy on `objects`
//! objects (train split, seeds from 0), `steps` timed steps, the median step and its stages, and
//! the medians of the steps with and without a pick (the overall median moves with the share of
//! steps that pick, i.e. with how pickable the objects are).
//! Usage: `cargo run --release -p pickfleet-sim --example step_bench -- [--objects 30]
//! [--steps 200]`.

use pickfleet_sim::{Env, SimConfig, SimRng, Split, heuristics};
use std::time::Instant;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |key: &str| args.iter().position(|a| a == key).and_then(|i| args.get(i + 1));
    let objects: usize = value("--objects").map_or(Ok(30), |s| s.parse())?;
    let steps: usize = value("--steps").map_or(Ok(200), |s| s.parse())?;
    let mut env = Env::new(&SimConfig::default(), Split::Train)?;
    let mut rng = SimRng::new(0);
    let mut seed = 0;
    env.reset_with(seed, objects);
    let (mut step_ms, mut settle_ms, mut render_ms) = (Vec::new(), Vec::new(), Vec::new());
    let (mut miss_ms, mut pick_ms, mut settle_steps) = (Vec::new(), Vec::new(), Vec::new());
    let mut picks = 0;
    while step_ms.len() < steps {
        if env.is_done() {
            seed += 1;
            env.reset_with(seed, objects);
            continue;
        }
        let action = heuristics::random_valid(env.observation(), &mut rng);
        let t = Instant::now();
        let step = env.step(action)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        step_ms.push(ms);
        render_ms.push(env.last_timings().render.as_secs_f64() * 1e3);
        if step.info.picked {
            picks += 1;
            settle_ms.push(env.last_timings().settle.as_secs_f64() * 1e3);
            settle_steps.push(step.info.settle_steps as f64);
            pick_ms.push(ms);
        } else {
            miss_ms.push(ms);
        }
    }
    println!(
        "{{\"objects\":{objects},\"steps\":{},\"picks\":{picks},\"step_ms_median\":{:.3},\
         \"render_ms_median\":{:.3},\"settle_ms_median\":{:.3},\"settle_steps_median\":{},\
         \"no_pick_step_ms_median\":{:.3},\"pick_step_ms_median\":{:.3}}}",
        step_ms.len(),
        median(&mut step_ms),
        median(&mut render_ms),
        median(&mut settle_ms),
        median(&mut settle_steps),
        median(&mut miss_ms),
        median(&mut pick_ms)
    );
    Ok(())
}
