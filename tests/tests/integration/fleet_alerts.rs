//! The shipped alert rules (ops/prometheus/alerts.yml): their promtool unit tests pass, the
//! shipped prometheus.yml loads them, and in a real Prometheus (Debian's `prometheus`, 1 s
//! scrapes and evaluations) scraping a real fleet, stopping an actor (SIGSTOP: its endpoint no
//! longer answers, and `launch` does not restart a live process) fires `PickfleetActorDown` for
//! that actor alone, after the rule's 30 s.

use crate::fleet_support::{free_port, launch_args};
use pickfleet_tests::{ChildGuard, Fleet, http_get, repo_root, send_signal, which};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn promtool(args: &[&str]) {
    let promtool = which("promtool").expect(
        "`promtool` (Debian package prometheus) is needed: ops/scripts/test.sh installs it",
    );
    let out = Command::new(promtool)
        .args(args)
        .current_dir(repo_root().join("ops/prometheus"))
        .output()
        .expect("run promtool");
    assert!(
        out.status.success(),
        "promtool {args:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn alert_rules_pass_their_promtool_unit_tests_and_the_shipped_config_loads_them() {
    promtool(&["check", "config", "prometheus.yml"]);
    promtool(&["test", "rules", "alerts_test.yml"]);
}

/// The alerts Prometheus has now: (alert name, instance, state).
fn alerts(web: &str) -> Vec<(String, String, String)> {
    let Ok((200, body)) = http_get(&format!("http://{web}/api/v1/alerts")) else {
        return Vec::new();
    };
    let json: serde_json::Value = serde_json::from_str(&body).unwrap_or_default();
    json["data"]["alerts"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .iter()
        .map(|a| {
            let text = |v: &serde_json::Value| v.as_str().unwrap_or_default().to_string();
            (text(&a["labels"]["alertname"]), text(&a["labels"]["instance"]), text(&a["state"]))
        })
        .collect()
}

/// `up` of every target Prometheus scrapes: (instance, value).
fn up(web: &str) -> Vec<(String, f64)> {
    let Ok((200, body)) = http_get(&format!("http://{web}/api/v1/query?query=up")) else {
        return Vec::new();
    };
    let json: serde_json::Value = serde_json::from_str(&body).unwrap_or_default();
    json["data"]["result"]
        .as_array()
        .cloned()
        .unwrap_or_default()
        .iter()
        .filter_map(|r| {
            let instance = r["metric"]["instance"].as_str()?.to_string();
            Some((instance, r["value"][1].as_str()?.parse().ok()?))
        })
        .collect()
}

#[test]
fn a_stopped_actor_fires_the_actor_down_alert_in_a_real_prometheus() {
    let prometheus = which("prometheus").expect(
        "the `prometheus` binary (Debian package prometheus) is needed: ops/scripts/test.sh installs it",
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let fleet = Fleet::start(&launch_args(
        &dir.path().join("ckpt"),
        "shm",
        2,
        &["learner.total_env_steps=0".to_string()],
    ));
    let minute = Duration::from_secs(60);
    let target = |who: &str| {
        let url = fleet.metrics_url(who, minute);
        url.trim_start_matches("http://").trim_end_matches("/metrics").to_string()
    };
    let (learner, actor0, actor1) = (target("learner"), target("actor 0"), target("actor 1"));

    // The shipped rules, the shipped job names, fast intervals.
    let rules = repo_root().join("ops/prometheus/alerts.yml");
    let config = dir.path().join("prometheus.yml");
    std::fs::write(
        &config,
        format!(
            "global:\n  scrape_interval: 1s\n  scrape_timeout: 1s\n  evaluation_interval: 1s\n\
             rule_files:\n  - {}\n\
             scrape_configs:\n  - job_name: pickfleet-learner\n    static_configs:\n      - targets: [\"{learner}\"]\n\
             \x20 - job_name: pickfleet-actors\n    static_configs:\n      - targets: [\"{actor0}\", \"{actor1}\"]\n",
            rules.display()
        ),
    )
    .expect("write prometheus.yml");
    let web = format!("127.0.0.1:{}", free_port());
    let _server = ChildGuard::spawn(
        Command::new(prometheus)
            .arg(format!("--config.file={}", config.display()))
            .arg(format!("--storage.tsdb.path={}", dir.path().join("tsdb").display()))
            .arg(format!("--web.listen-address={web}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .expect("start prometheus");

    let deadline = Instant::now() + 2 * minute;
    while up(&web).iter().filter(|(_, v)| *v == 1.0).count() < 3 {
        assert!(Instant::now() < deadline, "not every target up in Prometheus: {:?}", up(&web));
        std::thread::sleep(Duration::from_millis(500));
    }
    // A few seconds of history with the actors up, then actor 0 stops.
    std::thread::sleep(Duration::from_secs(3));
    // (Other alerts may be pending: a smoke fleet's policy lag is high, for one.)
    let actor_down = |web: &str| {
        alerts(web)
            .into_iter()
            .filter(|(name, _, _)| name == "PickfleetActorDown")
            .collect::<Vec<_>>()
    };
    assert!(actor_down(&web).is_empty(), "an actor down before any stopped: {:?}", alerts(&web));
    let pid = fleet.pid_of("actor-0").expect("actor-0 pid");
    send_signal(pid, libc::SIGSTOP);
    let stopped = Instant::now();
    let firing = |web: &str| {
        actor_down(web).into_iter().filter(|(_, _, state)| state == "firing").collect::<Vec<_>>()
    };
    let deadline = Instant::now() + 2 * minute;
    while firing(&web).is_empty() {
        assert!(Instant::now() < deadline, "no PickfleetActorDown firing: {:?}", alerts(&web));
        std::thread::sleep(Duration::from_millis(500));
    }
    let after = stopped.elapsed();
    let fired = firing(&web);
    send_signal(pid, libc::SIGCONT);
    assert!(after >= Duration::from_secs(30), "fired after {after:?}, before its 30 s `for`");
    assert_eq!(
        fired,
        [("PickfleetActorDown".to_string(), actor0.clone(), "firing".to_string())],
        "only actor 0 ({actor0}) is down"
    );
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "launch did not stop cleanly: {status}");
}
