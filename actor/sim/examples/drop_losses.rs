//! Drops `objects` objects from `split` for `episodes` seeds and counts the objects that left the
//! basket during the drop (after the drop's re-drops, which are counted too), how many object
//! centres rest above the rim, in how many episodes the pile was still moving when the episode
//! started, and the drop's wall time. Usage: `cargo run --release -p
//! pickfleet-sim --example drop_losses -- [--split test] [--objects 30] [--episodes 50]`.

use pickfleet_sim::{Env, SimConfig, Split};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |key: &str| args.iter().position(|a| a == key).and_then(|i| args.get(i + 1));
    let split: Split = value("--split").map_or(Ok(Split::Test), |s| s.parse())?;
    let objects: usize = value("--objects").map_or(Ok(30), |s| s.parse())?;
    let episodes: u64 = value("--episodes").map_or(Ok(50), |s| s.parse())?;
    let mut env = Env::new(&SimConfig::default(), split)?;
    let (mut lost, mut worst, mut above_rim, mut redropped) = (0usize, 0usize, 0usize, 0usize);
    let mut not_at_rest = 0usize;
    let rim = SimConfig::default().basket.wall_height_m;
    let mut reset_ms = Vec::new();
    for seed in 0..episodes {
        let started = Instant::now();
        env.reset_with(seed, objects);
        reset_ms.push(started.elapsed().as_secs_f64() * 1e3);
        let l = env.episode_stats().lost_in_drop;
        lost += l;
        worst = worst.max(l);
        let scene = env.scene();
        redropped += scene.redropped;
        // Whether the pile was still moving when the episode started: a copy needs more than
        // 10 steps to come to rest.
        let mut copy = scene.clone();
        not_at_rest += usize::from(copy.settle(2000) > 10);
        above_rim +=
            (0..scene.objects.len()).filter(|&i| scene.pose(i).translation.z > rim).count();
    }
    reset_ms.sort_by(f64::total_cmp);
    let dropped = objects * episodes as usize;
    println!(
        "{{\"split\":\"{split}\",\"objects\":{objects},\"episodes\":{episodes},\"dropped\":{dropped},\
         \"lost_in_drop\":{lost},\"lost_share\":{:.4},\"worst_episode\":{worst},\"centres_above_rim\":{above_rim},\"redropped\":{redropped},\"not_at_rest\":{not_at_rest},\"reset_ms_median\":{:.1}}}",
        lost as f64 / dropped.max(1) as f64,
        reset_ms.get(reset_ms.len() / 2).copied().unwrap_or(0.0)
    );
    Ok(())
}
