//! `pickfleet config`: loads and validates a configuration and prints it in full, so a user sees
//! exactly what a run would use.

use crate::common_args::CommonArgs;
use anyhow::Result;
use clap::Args;

#[derive(Debug, Args)]
pub struct ConfigCmd {
    #[command(flatten)]
    common: CommonArgs,
}

impl ConfigCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_config()?;
        if self.common.json {
            self.common.emit_json(&serde_json::to_value(&config)?);
        } else {
            print!("{}", config.to_toml());
        }
        Ok(())
    }
}
