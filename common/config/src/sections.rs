//! Small config sections that belong to no single subsystem crate.

use crate::InvalidValue;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[metrics]`: every process serves Prometheus text on `http://{bind}:{port}/metrics`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Serve `/metrics` at all. Default true.
    pub enabled: bool,
    /// Address to bind. Default `127.0.0.1` (loopback unless configured otherwise).
    pub bind: String,
    /// Port of the first process (the learner); `launch` gives actor i port + 1 + i.
    /// 0 picks a free port. Default 9450.
    pub port: u16,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self { enabled: true, bind: "127.0.0.1".into(), port: 9450 }
    }
}

impl MetricsConfig {
    pub(crate) fn validate(&self) -> Result<(), InvalidValue> {
        if self.bind.parse::<std::net::IpAddr>().is_err() {
            return Err(InvalidValue::new("bind", format!("`{}` is not an IP address", self.bind)));
        }
        Ok(())
    }
}

/// `[checkpoint]`: training state saved atomically to `dir`, the newest `keep` retained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckpointConfig {
    /// Folder of the checkpoints. Default `runs/default/checkpoints`.
    pub dir: PathBuf,
    /// How many checkpoints to keep. Default 3.
    pub keep: usize,
    /// Save every this many learner updates (0 = never by count). Default 200.
    pub every_updates: u64,
    /// Save at least every this many seconds (0 = never by time). Default 300.
    pub every_secs: u64,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("runs/default/checkpoints"),
            keep: 3,
            every_updates: 200,
            every_secs: 300,
        }
    }
}

impl CheckpointConfig {
    pub(crate) fn validate(&self) -> Result<(), InvalidValue> {
        if self.keep == 0 {
            return Err(InvalidValue::new("keep", "must be at least 1"));
        }
        Ok(())
    }
}
