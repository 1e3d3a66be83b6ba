//! The subcommands. Only those that really work are listed; each lives in its own file.

mod config;

use anyhow::Result;
use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the effective configuration (defaults, file, then --set overrides) as TOML.
    Config(config::ConfigCmd),
}

pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Config(cmd) => cmd.run(),
    }
}
