//! The subcommands. Only those that really work are listed; each lives in its own file.

mod bench;
mod cods;
mod config;
mod dataset;
mod eval;
mod progress;
mod sim;

use anyhow::Result;
use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the effective configuration (defaults, file, then --set overrides) as TOML.
    Config(config::ConfigCmd),
    /// The simulator: `sim render` writes PNGs of a dropped scene, `sim bench` times the env.
    Sim(sim::SimCmd),
    /// Evaluate a policy (random, heuristic) on a split: completion, avg_picked, success_rate.
    Eval(eval::EvalCmd),
    /// Write the CODs multi-view dataset (exact correspondences) for `cods train`/`cods eval`.
    Dataset(dataset::DatasetCmd),
    /// CODs descriptors: `cods train`, `cods eval` (matching error, accuracy), `cods bench`.
    Cods(cods::CodsCmd),
    /// Benchmarks: `bench transport --transport shm|zenoh` (trajectories, weights broadcast).
    Bench(bench::BenchCmd),
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Config(cmd) => cmd.run(),
        Command::Sim(cmd) => cmd.run(),
        Command::Eval(cmd) => cmd.run(),
        Command::Dataset(cmd) => cmd.run(),
        Command::Cods(cmd) => cmd.run(),
        Command::Bench(cmd) => cmd.run(),
    }
}
