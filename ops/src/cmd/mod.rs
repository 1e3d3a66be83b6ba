//! The subcommands. Only those that really work are listed; each lives in its own file.

mod config;
mod eval;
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
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Config(cmd) => cmd.run(),
        Command::Sim(cmd) => cmd.run(),
        Command::Eval(cmd) => cmd.run(),
    }
}
