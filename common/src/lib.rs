//! pickfleet-common: what the actor and the learner share — the config schema and loader, the
//! metrics registry and its `/metrics` server, and (in later modules) the wire format, the
//! `Transport` trait and its backends, checkpoints and the networks.

pub mod checkpoint;
pub mod config;
pub mod metrics;
pub mod nets;
pub mod stats;
pub mod transport;
pub mod wire;

pub use config::{Config, ConfigError};
