//! prometheus-client works: a registry rendered as OpenMetrics text and served over HTTP on
//! 127.0.0.1 by pickfleet's metrics server.

use pickfleet_tests::http_get;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::registry::Registry;
use std::sync::Arc;

#[test]
fn registry_is_served_as_openmetrics_text_on_loopback() {
    let mut registry = Registry::default();
    let steps: Counter = Counter::default();
    registry.register("pickfleet_proof_steps", "Steps counted by the proof test", steps.clone());
    steps.inc_by(42);

    let server = pickfleet_metrics::serve(Arc::new(registry), "127.0.0.1", 0).expect("serve");
    assert!(server.addr().ip().is_loopback());
    let (status, body) = http_get(&server.url()).expect("GET /metrics");
    assert_eq!(status, 200);
    assert!(body.contains("# TYPE pickfleet_proof_steps counter"), "{body}");
    assert!(body.contains("pickfleet_proof_steps_total 42"), "{body}");
    assert!(body.trim_end().ends_with("# EOF"), "OpenMetrics text ends with # EOF: {body}");

    steps.inc();
    let (_, body) = http_get(&server.url()).expect("second GET");
    assert!(body.contains("pickfleet_proof_steps_total 43"), "{body}");
    let (status, _) = http_get(&format!("http://{}/nope", server.addr())).expect("GET /nope");
    assert_eq!(status, 404);
}
