//! Shared set-up of the fleet tests: a smoke-sized `pickfleet launch` with names and ports of
//! its own, so fleet tests run in parallel without meeting each other.

use pickfleet_tests::unique_name;
use pickfleet_transport::wire::{PeerSpec, synthetic};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A free TCP port on loopback (for zenoh endpoints and metrics).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

/// A port P on loopback with P + 1 … P + `more` free too (a fleet's metrics ports: the learner
/// on P, actor i on P + 1 + i, evaluator k on P + 1 + transport.max_actors + k).
pub fn free_port_run(more: u16) -> u16 {
    loop {
        let base = free_port();
        let free = (1..=more).all(|i| {
            base.checked_add(i)
                .is_some_and(|p| std::net::TcpListener::bind(("127.0.0.1", p)).is_ok())
        });
        if free {
            return base;
        }
    }
}

/// `launch` arguments for a smoke fleet of `actors` on `transport`, checkpointing into `dir`.
pub fn launch_args(dir: &Path, transport: &str, actors: usize, extra: &[String]) -> Vec<String> {
    let name = unique_name("fleet");
    let endpoint = format!("[\"tcp/127.0.0.1:{}\"]", free_port());
    let mut args: Vec<String> = [
        "launch",
        "--config",
        "config/smoke.toml",
        "--transport",
        transport,
        "--actors",
        &actors.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let sets = [
        format!("checkpoint.dir={}", toml_str(&dir.display().to_string())),
        format!("transport.shm.service_prefix={}", toml_str(&name)),
        format!("transport.zenoh.key_prefix={}", toml_str(&name)),
        format!("transport.zenoh.listen={endpoint}"),
        format!("transport.zenoh.connect={endpoint}"),
        "fleet.restart_initial_ms=200".to_string(),
        "fleet.shutdown_grace_secs=30".to_string(),
    ];
    for set in sets.iter().chain(extra) {
        args.push("--set".into());
        args.push(set.clone());
    }
    args
}

/// `text` as a TOML string literal.
pub fn toml_str(text: &str) -> String {
    format!("'{text}'")
}

/// The newest checkpoint directory (`ckpt-<version>`) in `dir`, if any.
pub fn newest_checkpoint(dir: &Path) -> Option<PathBuf> {
    let mut ckpts: Vec<_> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("ckpt-")))
        .collect();
    ckpts.sort();
    ckpts.pop()
}

/// The newest checkpoint's `state.json` in `dir`, if any.
pub fn latest_state(dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(newest_checkpoint(dir)?.join("state.json")).ok()?;
    serde_json::from_str(&text).ok()
}

/// The spec a fleet of `config` asks of its actors, its CODs file being `cods` (a Hello with it
/// is accepted).
pub fn fleet_spec(config: &pickfleet_config::Config, cods: &Path) -> PeerSpec {
    let spec = pickfleet_nets::PolicySpec::from_config(config);
    let cods = pickfleet_nets::policy::file_sha256(cods).expect("hash the fleet's CODs file");
    let side = config.sim.camera.resolution as u32;
    let mut fits = synthetic::peer_spec(side, &spec.sha256(), &cods);
    fits.policy_variant = spec.variant.name().to_string();
    let (map_h, map_w) = config.sim.action_map();
    fits.action_map = (map_h as u32, map_w as u32);
    fits.env_sha256 = config.sim.env_sha256();
    fits
}

/// Polls `f` every 100 ms until it holds; panics naming `what` after `timeout`.
pub fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !f() {
        assert!(Instant::now() < deadline, "timed out after {timeout:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The `--set` overrides of a `launch` argument list (what its children get), plus the
/// `backend` that its `--transport` stands for.
pub fn fleet_overrides(args: &[String], backend: &str) -> Vec<String> {
    let mut sets: Vec<String> =
        args.windows(2).filter(|w| w[0] == "--set").map(|w| w[1].clone()).collect();
    sets.push(format!("transport.backend=\"{backend}\""));
    sets
}
