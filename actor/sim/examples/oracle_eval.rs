//! Evaluates a policy (the oracle by default) on one cell: `episodes` bins of `objects` objects
//! from `split`, seeds `seed..seed + episodes`, and prints the metrics (and the oracle's
//! diagnostics) as one JSON object, with the wall time. The numbers of `docs/results/oracle.md`.
//! Usage: `cargo run --release -p pickfleet-sim --example oracle_eval -- --split test
//! --objects 30 --episodes 50 [--seed 0] [--policy oracle|random|flattest|highest]
//! [--no-lookahead] [--lookahead-objects 6]`.

use pickfleet_sim::policy::{Heuristic, RandomPolicy};
use pickfleet_sim::{EvalSpec, OracleConfig, SimConfig, Split, evaluate, evaluate_oracle};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |key: &str| args.iter().position(|a| a == key).and_then(|i| args.get(i + 1));
    let split: Split = value("--split").map_or(Ok(Split::Test), |s| s.parse())?;
    let objects: usize = value("--objects").map_or(Ok(20), |s| s.parse())?;
    let episodes: usize = value("--episodes").map_or(Ok(50), |s| s.parse())?;
    let seed: u64 = value("--seed").map_or(Ok(0), |s| s.parse())?;
    let policy = value("--policy").map_or("oracle", String::as_str).to_string();
    let lookahead = !args.iter().any(|a| a == "--no-lookahead");
    let lookahead_objects: usize = value("--lookahead-objects")
        .map_or(Ok(OracleConfig::default().lookahead_objects), |s| s.parse())?;
    let sim = SimConfig::default();
    let spec = EvalSpec { split, objects, episodes, seed };
    let started = Instant::now();
    let progress = |e: usize, s: &pickfleet_sim::metrics::EpisodeStats| {
        eprintln!(
            "episode {e}: picked {}/{} lost {}+{} end {:?}",
            s.successes, s.objects_start, s.lost_in_drop, s.lost_in_picking, s.end
        );
    };
    let (metrics, diagnostics) = match policy.as_str() {
        "oracle" => {
            let config = OracleConfig { lookahead, lookahead_objects };
            let (m, d) = evaluate_oracle(&sim, &spec, config, progress)?;
            (m, Some(d))
        }
        "random" => (evaluate(&mut RandomPolicy, &sim, &spec, progress)?, None),
        "flattest" => (evaluate(&mut Heuristic::Flattest, &sim, &spec, progress)?, None),
        "highest" => (evaluate(&mut Heuristic::Highest, &sim, &spec, progress)?, None),
        other => return Err(format!("unknown --policy {other}").into()),
    };
    let report = serde_json::json!({
        "policy": policy,
        "lookahead": lookahead,
        "lookahead_objects": lookahead_objects,
        "split": split.name(),
        "objects": objects,
        "episodes": episodes,
        "seed": seed,
        "metrics": metrics,
        "oracle": diagnostics,
        "wall_s": started.elapsed().as_secs_f64(),
    });
    println!("{report}");
    Ok(())
}
