//! Renders the top camera of one 30-object scene N times (default 200) and prints the mean
//! time per frame: a fixed workload for profilers (`valgrind --tool=cachegrind`, `perf`).
//! Usage: `cargo run --release -p pickfleet-sim --example render_frames -- [N] [SEED]`.

use pickfleet_sim::{Env, SimConfig, Split};

fn main() -> Result<(), pickfleet_sim::SimError> {
    let mut args = std::env::args().skip(1);
    let frames: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(200);
    let seed: u64 = args.next().and_then(|a| a.parse().ok()).unwrap_or(1);
    let mut env = Env::new(&SimConfig::default(), Split::Train)?;
    env.reset_with(seed, 30);
    let total: std::time::Duration = (0..frames).map(|_| env.rerender()).sum();
    println!(
        "{frames} frames, {:.3} ms per frame",
        total.as_secs_f64() * 1e3 / frames.max(1) as f64
    );
    Ok(())
}
