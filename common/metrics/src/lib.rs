//! pickfleet-metrics: a [`prometheus_client`] registry per process and the HTTP server that exposes it as
//! OpenMetrics text on `/metrics` ([`scrape`] reads it back). Metric families themselves are
//! registered by the subsystem that owns them (actor, learner, transport) into the registry this
//! module serves; [`process`] adds the process's own memory, file descriptors and threads to
//! every endpoint that [`serve_configured`] starts. [`curve`] owns the learning curve's files.

pub mod curve;
mod families;
pub mod process;
pub mod scrape;
mod server;

pub use families::{ActorMetrics, CellLabels, EvalMetrics, FloatGauge, LearnerMetrics};
pub use server::{MetricsServer, ServeError, render, serve, serve_configured};
