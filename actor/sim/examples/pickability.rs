//! Drops every instance of every split alone into the basket with seeds `0..seeds` and prints
//! per family the share of drops with a picking cell and (with `--all`) the mean share of
//! surface cells that pick; `--instances` also lists every instance. The pickability tables of
//! `docs/results/oracle.md`.
//! Usage: `cargo run --release -p pickfleet-sim --example pickability -- [--seeds 100]
//! [--all] [--instances] [--split train|test|novel]`.

use pickfleet_sim::pickability::{by_family, split_pickability};
use pickfleet_sim::{SimConfig, Split};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |key: &str| args.iter().position(|a| a == key).and_then(|i| args.get(i + 1));
    let seeds: u64 = value("--seeds").map_or(Ok(100), |s| s.parse())?;
    let all = args.iter().any(|a| a == "--all");
    let list = args.iter().any(|a| a == "--instances");
    let splits: Vec<Split> = match value("--split") {
        Some(s) => vec![s.parse()?],
        None => Split::ALL.to_vec(),
    };
    let config = SimConfig::default();
    println!("| split | family | instances | alone: pickable | cells that pick | worst instance |");
    println!("|---|---|---|---|---|---|");
    for split in splits {
        let started = Instant::now();
        let instances = split_pickability(&config, split, 0..seeds, all)?;
        for f in by_family(&instances) {
            let share = f.mean_picking_share.map_or("–".into(), |s| format!("{s:.2}"));
            println!(
                "| {split} | {} | {} | {:.3} | {share} | {} ({:.2}) |",
                f.family, f.instances, f.pickable, f.worst.0, f.worst.1
            );
        }
        if list {
            for i in &instances {
                eprintln!(
                    "{split} {} {}/{} lost {} share {:?}",
                    i.name, i.pickable_drops, i.drops, i.lost_drops, i.mean_picking_share
                );
            }
        }
        eprintln!("{split}: {:.1} s", started.elapsed().as_secs_f64());
    }
    Ok(())
}
