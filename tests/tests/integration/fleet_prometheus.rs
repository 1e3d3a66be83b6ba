//! Watching a fleet: a real Prometheus server (Debian's `prometheus`, installed by
//! ops/scripts/test.sh) scrapes a running fleet and answers for its metrics; every query of the
//! shipped Grafana dashboard (the evaluator's row included) names a metric the fleet really
//! exports.

use crate::fleet_support::{free_port, launch_args};
use pickfleet_tests::{ChildGuard, Fleet, http_get, repo_root, which};
use std::collections::BTreeSet;
use std::process::Command;
use std::time::{Duration, Instant};

/// Sample names (`pickfleet_…`) that the families declared in OpenMetrics text produce: a
/// labelled family is exported (declared) before its first sample exists.
fn exported_names(text: &str) -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    for line in text.lines() {
        let Some(rest) = line.strip_prefix("# TYPE ") else { continue };
        let mut parts = rest.split_whitespace();
        let (Some(name), Some(kind)) = (parts.next(), parts.next()) else { continue };
        let suffixes: &[&str] = match kind {
            "counter" => &["_total"],
            "histogram" => &["_bucket", "_sum", "_count"],
            _ => &[""],
        };
        names.extend(suffixes.iter().map(|s| format!("{name}{s}")));
    }
    names
}

/// `pickfleet_…` identifiers in a PromQL expression.
fn queried_names(expr: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut rest = expr;
    while let Some(start) = rest.find("pickfleet_") {
        let tail = &rest[start..];
        let end =
            tail.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(tail.len());
        names.push(tail[..end].to_string());
        rest = &tail[end..];
    }
    names
}

fn dashboard_queries() -> Vec<String> {
    let path = repo_root().join("ops/grafana/dashboards/pickfleet.json");
    let dashboard: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("dashboard")).expect("JSON");
    dashboard["panels"]
        .as_array()
        .expect("panels")
        .iter()
        .flat_map(|p| p["targets"].as_array().cloned().unwrap_or_default())
        .filter_map(|t| t["expr"].as_str().map(str::to_string))
        .collect()
}

#[test]
fn prometheus_scrapes_a_running_fleet_and_every_dashboard_query_is_exported() {
    let prometheus = which("prometheus").expect(
        "the `prometheus` binary (Debian package prometheus) is needed: ops/scripts/test.sh installs it",
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let ckpt = dir.path().join("ckpt");
    let extra = ["learner.total_env_steps=0".to_string(), "fleet.evaluators=1".to_string()];
    let fleet = Fleet::start(&launch_args(&ckpt, "shm", 2, &extra));
    let urls: Vec<String> = ["learner", "actor 0", "actor 1", "evaluator 0"]
        .iter()
        .map(|who| fleet.metrics_url(who, Duration::from_secs(60)))
        .collect();

    let targets: Vec<String> = urls
        .iter()
        .map(|u| format!("\"{}\"", u.trim_start_matches("http://").trim_end_matches("/metrics")))
        .collect();
    let config = dir.path().join("prometheus.yml");
    std::fs::write(
        &config,
        format!(
            "global:\n  scrape_interval: 1s\nscrape_configs:\n  - job_name: pickfleet\n    static_configs:\n      - targets: [{}]\n",
            targets.join(", ")
        ),
    )
    .expect("write prometheus.yml");
    let web = format!("127.0.0.1:{}", free_port());
    let _server = ChildGuard::spawn(
        Command::new(prometheus)
            .arg(format!("--config.file={}", config.display()))
            .arg(format!("--storage.tsdb.path={}", dir.path().join("tsdb").display()))
            .arg(format!("--web.listen-address={web}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    )
    .expect("start prometheus");

    let query = format!("http://{web}/api/v1/query?query=sum(pickfleet_actor_env_steps_total)");
    let deadline = Instant::now() + Duration::from_secs(120);
    let steps = loop {
        let value = http_get(&query).ok().and_then(|(status, body)| {
            let json: serde_json::Value = serde_json::from_str(&body).ok()?;
            (status == 200).then_some(())?;
            json["data"]["result"][0]["value"][1].as_str()?.parse::<f64>().ok()
        });
        if let Some(v) = value.filter(|v| *v > 0.0) {
            break v;
        }
        assert!(
            Instant::now() < deadline,
            "Prometheus never reported pickfleet_actor_env_steps_total > 0"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    assert!(steps > 0.0);

    // The dashboard's metrics against what the learner, actors and evaluator serve right now.
    let mut exported = BTreeSet::new();
    for url in &urls {
        let (_, body) = http_get(url).expect("scrape");
        exported.extend(exported_names(&body));
    }
    let queries = dashboard_queries();
    assert!(queries.len() >= 8, "the dashboard has {} queries", queries.len());
    for expr in &queries {
        for name in queried_names(expr) {
            assert!(
                exported.contains(&name),
                "dashboard query `{expr}` names `{name}`, which no process exports; exported: {exported:?}"
            );
        }
    }
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success());
}
