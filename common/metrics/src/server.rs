//! The `/metrics` HTTP endpoint: a small blocking server on its own thread. It answers `GET
//! /metrics` (and `/`) with the registry rendered as OpenMetrics text, anything else with 404,
//! and stops when the [`MetricsServer`] is dropped.

use prometheus_client::registry::Registry;
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;

/// Content type of OpenMetrics text, as Prometheus expects it.
const OPENMETRICS: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Why the metrics endpoint could not start.
#[derive(Debug, thiserror::Error)]
#[error("cannot serve metrics on {addr}: {message}")]
pub struct ServeError {
    /// The address asked for.
    pub addr: String,
    /// The cause, as the HTTP layer reported it.
    pub message: String,
}

/// A running `/metrics` endpoint; dropping it stops the server thread.
pub struct MetricsServer {
    addr: SocketAddr,
    server: Arc<tiny_http::Server>,
    thread: Option<JoinHandle<()>>,
}

impl MetricsServer {
    /// The address the server is bound to (the real port when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// `http://addr/metrics`.
    pub fn url(&self) -> String {
        format!("http://{}/metrics", self.addr)
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.server.unblock();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Renders `registry` as OpenMetrics text.
pub fn render(registry: &Registry) -> String {
    let mut text = String::new();
    prometheus_client::encoding::text::encode(&mut text, registry)
        .expect("writing to a String cannot fail");
    text
}

/// Serves `registry`, with the [`crate::process`] samples added, on `config.bind:port` when
/// `config.enabled` (port 0 = any free port), logging where `who`'s metrics are; `None` when
/// metrics are disabled.
pub fn serve_configured(
    mut registry: Registry,
    config: &pickfleet_config::MetricsConfig,
    port: u16,
    who: &str,
) -> Result<Option<MetricsServer>, ServeError> {
    if !config.enabled {
        return Ok(None);
    }
    crate::process::register(&mut registry);
    let server = serve(Arc::new(registry), &config.bind, port)?;
    tracing::info!("{who} metrics at {}", server.url());
    Ok(Some(server))
}

/// Serves `registry` on `bind:port` (port 0 = any free port).
pub fn serve(registry: Arc<Registry>, bind: &str, port: u16) -> Result<MetricsServer, ServeError> {
    let asked = format!("{bind}:{port}");
    let server = tiny_http::Server::http(&asked)
        .map_err(|e| ServeError { addr: asked.clone(), message: e.to_string() })?;
    let addr = server
        .server_addr()
        .to_ip()
        .ok_or_else(|| ServeError { addr: asked.clone(), message: "not an IP socket".into() })?;
    let server = Arc::new(server);
    let worker = Arc::clone(&server);
    let thread = std::thread::Builder::new()
        .name("metrics-http".into())
        .spawn(move || {
            for request in worker.incoming_requests() {
                let path = request.url().split('?').next().unwrap_or_default();
                let response = if path == "/metrics" || path == "/" {
                    let header = tiny_http::Header::from_bytes("Content-Type", OPENMETRICS)
                        .expect("static header is valid");
                    tiny_http::Response::from_string(render(&registry)).with_header(header)
                } else {
                    tiny_http::Response::from_string("not found\n").with_status_code(404)
                };
                // A client that hung up is not our problem.
                let _ = request.respond(response);
            }
        })
        .map_err(|e| ServeError { addr: asked, message: e.to_string() })?;
    Ok(MetricsServer { addr, server, thread: Some(thread) })
}
