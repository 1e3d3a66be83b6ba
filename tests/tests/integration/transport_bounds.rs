//! Bounded input at a zenoh learner: a raw zenoh session (`transport-peer flood`, not a
//! pickfleet actor) puts frames of twice `transport.max_trajectory_bytes` — zenoh drops them
//! while reassembling, its receive limit being set from the configured frame sizes — frames just
//! over it, which the learner refuses before decoding, and chunks under made-up actor ids, each
//! on its own key, which are refused before they reach the queue or the admission's maps. The
//! learner's resident memory stays within 100 MB of where it was, and each refusal is counted.
//! Last come junk frames on actor 0's key with made-up stream numbers: the gaps are counted as
//! lost, a repeated number and a frame without one are refused (`sequence`), and an unnumbered
//! Hello of the previous wire format reaches the handshake, which refuses it (`version`).
//! `FLOOD_BYTES` and `FLOOD_IDS` in the environment scale the flood up for a run by hand.

use crate::fleet_support::{free_port, toml_str, wait_until};
use pickfleet_tests::{Fleet, scrape, status_field};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

const MINUTE: Duration = Duration::from_secs(60);
const OVERSIZED: u64 = 8;

/// `name` from the environment, else `default`.
fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// Resident memory of `pid` in bytes (None once it is gone).
fn rss(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    Some(status_field(&status, "VmRSS:")? * 1024)
}

#[test]
fn a_zenoh_learner_bounds_what_a_raw_peer_sends() {
    let dir = tempfile::tempdir().expect("tempdir");
    let smoke = pickfleet_tests::repo_root().join("config/smoke.toml");
    let config = pickfleet_config::load(Some(&smoke), &[]).expect("smoke config");
    let t = &config.transport;
    let endpoint = format!("[\"tcp/127.0.0.1:{}\"]", free_port());
    let sets = [
        "transport.backend=\"zenoh\"".to_string(),
        format!("transport.zenoh.key_prefix={}", toml_str(&pickfleet_tests::unique_name("bd"))),
        format!("transport.zenoh.listen={endpoint}"),
        format!("transport.zenoh.connect={endpoint}"),
        format!("checkpoint.dir={}", toml_str(&dir.path().display().to_string())),
        "learner.total_env_steps=0".to_string(),
    ];
    let set_args: Vec<String> =
        sets.iter().flat_map(|s| ["--set".to_string(), s.clone()]).collect();
    let mut args = vec!["learner".to_string(), "--config".into(), "config/smoke.toml".into()];
    args.extend(set_args.iter().cloned());
    let learner = Fleet::start(&args);
    let url = learner.metrics_url("learner", MINUTE);
    learner.wait_for_line("Zenoh can be reached", MINUTE);
    let pid = learner.pid();
    let before = rss(pid).expect("the learner's VmRSS");

    // The learner's peak while the flood runs.
    let (peak, flooding) = (Arc::new(AtomicU64::new(before)), Arc::new(AtomicBool::new(true)));
    let sampler = {
        let (peak, flooding) = (Arc::clone(&peak), Arc::clone(&flooding));
        std::thread::spawn(move || {
            while flooding.load(Ordering::SeqCst) {
                peak.fetch_max(rss(pid).unwrap_or(0), Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(20));
            }
        })
    };
    let bytes = env_or("FLOOD_BYTES", 2 * t.max_trajectory_bytes as u64);
    let ids = env_or("FLOOD_IDS", 100_000);
    let flood = Command::new(env!("CARGO_BIN_EXE_transport-peer"))
        .args(["flood", &bytes.to_string(), &OVERSIZED.to_string(), &ids.to_string()])
        .arg("--config")
        .arg(&smoke)
        .args(&set_args)
        .stderr(Stdio::inherit())
        .output()
        .expect("run transport-peer flood");
    assert!(flood.status.success(), "flood: {}", flood.status);
    eprintln!("{}", String::from_utf8_lossy(&flood.stdout).trim());

    let refused = |reason: &str| {
        scrape(&url, &format!("pickfleet_transport_refused_total{{reason=\"{reason}\"}}"))
    };
    wait_until("every refusal to be counted", MINUTE, || {
        refused("too_large") >= OVERSIZED as f64 && refused("id_range") >= ids as f64
    });
    flooding.store(false, Ordering::SeqCst);
    sampler.join().expect("sampler");
    let peak = peak.load(Ordering::SeqCst);
    eprintln!(
        "learner RSS {:.1} MB before, {:.1} MB at most during the flood ({bytes}-byte frames, \
         {ids} ids)",
        before as f64 / 1e6,
        peak as f64 / 1e6
    );
    assert_eq!(refused("too_large"), OVERSIZED as f64, "frames just over the limit");
    assert_eq!(refused("id_range"), ids as f64, "chunks under made-up ids");
    wait_until("the numbered junk to be counted", MINUTE, || refused("sequence") >= 2.0);
    assert_eq!(refused("sequence"), 2.0, "a repeated number and a frame without one");
    assert_eq!(scrape(&url, "pickfleet_transport_lost_total"), 5.0, "the gaps in the numbers");
    // An older build's Hello carries no number and is still refused by name, for its version.
    wait_until("the older Hello to be refused", MINUTE, || refused("version") >= 1.0);
    let decoded = "pickfleet_transport_messages_total{direction=\"received\",kind=\"trajectory\"}";
    assert_eq!(scrape(&url, decoded), 0.0, "a refused frame was decoded");
    assert!(peak < before + 100_000_000, "RSS grew from {before} to {peak} bytes");
    learner.interrupt();
    let (status, _) = learner.wait(Duration::from_secs(60));
    assert!(status.success(), "the learner did not stop cleanly: {status}");
}
