//! Arguments every subcommand takes (`--config`, `--set`, `--json`) and the shared set-up of
//! logging and JSON output.

use anyhow::Result;
use clap::Args;
use pickfleet_config::Config;
use std::path::PathBuf;

/// `--config FILE`, repeated `--set key.path=value`, `--json`.
#[derive(Debug, Clone, Args)]
pub struct CommonArgs {
    /// TOML config file; without it, the built-in defaults (which config/default.toml spells out).
    #[arg(long, value_name = "FILE", global = true)]
    pub config: Option<PathBuf>,
    /// Override one config key, e.g. `--set sim.num_objects=20` (repeatable, applied in order).
    #[arg(long = "set", value_name = "KEY=VALUE", global = true)]
    pub overrides: Vec<String>,
    /// Print one JSON object on stdout as the last line.
    #[arg(long, global = true)]
    pub json: bool,
}

impl CommonArgs {
    /// The configuration these arguments name, validated.
    pub fn load_config(&self) -> Result<Config> {
        Ok(pickfleet_config::load(self.config.as_deref(), &self.overrides)?)
    }

    /// [`Self::load_config`] for `process`, a fleet process of its own (`pickfleet learner`,
    /// `actor`, `evaluator`): refused when its transport cannot reach another process.
    pub fn load_process_config(&self, process: &str) -> Result<Config> {
        let config = self.load_config()?;
        config.transport.check_cross_process(process)?;
        Ok(config)
    }

    /// Prints `value` as one JSON line when `--json` was given.
    pub fn emit_json(&self, value: &serde_json::Value) {
        if self.json {
            println!("{value}");
        }
    }
}

/// Plain `tracing` log lines on stderr; `RUST_LOG` filters them (default `info`).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}
