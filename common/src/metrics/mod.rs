//! Metrics: a [`prometheus_client`] registry per process and the HTTP server that exposes it as
//! OpenMetrics text on `/metrics`. Metric families themselves are registered by the subsystem that
//! owns them (actor, learner, transport) into the registry this module serves.

mod server;

pub use server::{MetricsServer, ServeError, render, serve};
