//! `pickfleet bench fleet --actors 1,2,4 --json`: for each actor count, a real fleet (`pickfleet
//! launch`: the learner and N actor processes on the configured transport) is started, warmed
//! up, and measured through its own Prometheus endpoints over a window: end-to-end environment
//! steps per second, the share of the actors' step time spent in the transport (and where the
//! rest went: inference, physics, labels, other environment work), learner updates per second, and the resident memory of the learner and of every actor (from /proc).
//!
//! On a small machine the learner is the bottleneck and the actors wait for it in the
//! transport's back-pressure (a blocked send counts as transport time). `--no-updates` makes the
//! learner only receive and batch (no gradient updates), which isolates what the transport
//! itself costs the actors.
//!
//! Each fleet checkpoints into a fresh temporary directory (removed after) and gets its own
//! iceoryx2/zenoh names, so the bench never touches a running fleet.

use super::common::free_loopback_endpoint;
use crate::common_args::CommonArgs;
use crate::launch::step_shares::{ActorSeconds, StepShares};
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use pickfleet_config::ZenohConfig;
use pickfleet_metrics::scrape::{http_get, metric_value};
use pickfleet_stats::median;
use serde_json::json;
use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FleetTransport {
    Shm,
    Zenoh,
}

#[derive(Debug, Args)]
pub struct FleetBenchArgs {
    /// Actor counts to measure, one fleet each.
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 2, 4])]
    actors: Vec<usize>,
    /// Transport between the processes.
    #[arg(long, value_enum, default_value = "shm")]
    transport: FleetTransport,
    /// Seconds every actor acts before the window opens (weights arrived, caches warm).
    #[arg(long, default_value_t = 20)]
    warm_up_secs: u64,
    /// Length of the measured window in seconds.
    #[arg(long, default_value_t = 60)]
    secs: u64,
    /// The learner receives and batches chunks but never updates (no back-pressure from a slow
    /// learner): the actors' own speed and the transport's own cost.
    #[arg(long)]
    no_updates: bool,
    #[command(flatten)]
    common: CommonArgs,
}

/// The counters read from one actor's endpoint.
#[derive(Debug, Clone, Copy, Default)]
struct ActorSample {
    env_steps: f64,
    step_seconds: f64,
    transport_seconds: f64,
    /// Where its steps went (the status line's counters).
    seconds: ActorSeconds,
}

/// A fleet started for the bench, with its captured log.
struct BenchFleet {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
    dir: PathBuf,
}

impl BenchFleet {
    /// `zenoh`: the zenoh section of the bench's config (its endpoints, if it names any).
    fn start(args: &FleetBenchArgs, zenoh: &ZenohConfig, actors: usize) -> Result<Self> {
        let dir = std::env::temp_dir()
            .join(format!("pickfleet-bench-fleet-{}-{actors}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let name = format!("bench{}x{actors}", std::process::id());
        let transport = match args.transport {
            FleetTransport::Shm => "shm",
            FleetTransport::Zenoh => "zenoh",
        };
        let mut command = Command::new(std::env::current_exe().context("own executable")?);
        command.arg("launch").args(["--actors", &actors.to_string(), "--transport", transport]);
        if let Some(config) = &args.common.config {
            command.arg("--config").arg(config);
        }
        let sets = [
            format!("checkpoint.dir='{}'", dir.display()),
            "learner.total_env_steps=0".into(),
            "learner.max_secs=0".into(),
            "metrics.port=0".into(),
            format!("transport.shm.service_prefix='{name}'"),
            format!("transport.zenoh.key_prefix='{name}'"),
        ];
        let no_updates = args.no_updates.then(|| format!("learner.batch_steps={}", u32::MAX));
        // A free loopback endpoint of the bench's own unless the config or a --set names one.
        let mut endpoint = Vec::new();
        if args.transport == FleetTransport::Zenoh
            && zenoh.listen.is_empty()
            && zenoh.connect.is_empty()
        {
            let at = format!("['{}']", free_loopback_endpoint()?);
            endpoint.push(format!("transport.zenoh.listen={at}"));
            endpoint.push(format!("transport.zenoh.connect={at}"));
        }
        for set in endpoint.iter().chain(&args.common.overrides).chain(&sets).chain(&no_updates) {
            command.args(["--set", set]);
        }
        command.env("RUST_LOG", "info").stdout(Stdio::null()).stderr(Stdio::piped());
        let mut child = command.spawn().context("starting pickfleet launch")?;
        let stderr = child.stderr.take().context("launch stderr")?;
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&log);
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                tracing::debug!("[fleet] {line}");
                sink.lock().expect("log lock").push(line);
            }
        });
        Ok(Self { child, log, dir })
    }

    fn lines(&self) -> Vec<String> {
        self.log.lock().expect("log lock").clone()
    }

    /// The text after `needle` in the newest log line holding it (up to whitespace).
    fn after(&self, needle: &str) -> Option<String> {
        let lines = self.lines();
        let line = lines.iter().rev().find(|l| l.contains(needle))?;
        let rest = &line[line.find(needle)? + needle.len()..];
        rest.split_whitespace().next().map(str::to_string)
    }

    fn metrics_url(&self, who: &str) -> Option<String> {
        self.after(&format!("{who} metrics at ")).filter(|u| u.starts_with("http://"))
    }

    fn pid(&self, name: &str) -> Option<u32> {
        self.after(&format!("{name} started, pid ")).and_then(|p| p.parse().ok())
    }

    /// Waits for `f` to give a value while the fleet runs.
    fn wait_for<T>(
        &mut self,
        what: &str,
        timeout: Duration,
        f: impl Fn(&Self) -> Option<T>,
    ) -> Result<T> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(value) = f(self) {
                return Ok(value);
            }
            if let Some(status) = self.child.try_wait()? {
                bail!(
                    "the fleet exited ({status}) before {what}; its log:\n{}",
                    self.lines().join("\n")
                );
            }
            if Instant::now() >= deadline {
                bail!(
                    "no {what} within {timeout:?}; the fleet's log:\n{}",
                    self.lines().join("\n")
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Ctrl-C, then a kill if it has not stopped after `grace`.
    fn stop(mut self, grace: Duration) {
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGINT);
        }
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The metrics text served at `url`.
fn scrape(url: &str) -> Result<String> {
    let (status, body) = http_get(url).with_context(|| format!("GET {url}"))?;
    if status != 200 {
        bail!("GET {url}: HTTP {status}");
    }
    Ok(body)
}

fn sample_actor(url: &str) -> Result<ActorSample> {
    let text = scrape(url)?;
    let read = |name: &str| metric_value(&text, name).with_context(|| format!("{name} in {url}"));
    let mut seconds = ActorSeconds::default();
    seconds.add_actor(&text);
    Ok(ActorSample {
        env_steps: read("pickfleet_actor_env_steps_total")?,
        step_seconds: read("pickfleet_actor_step_seconds_sum")?,
        transport_seconds: read("pickfleet_actor_transport_seconds_total")?,
        seconds,
    })
}

/// Resident memory of one process in MB, from /proc/PID/status.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Memory {
    /// All resident pages (VmRSS).
    rss_mb: f64,
    /// Peak of VmRSS (VmHWM).
    peak_rss_mb: f64,
    /// Private anonymous pages: heap, tensors, stacks (RssAnon).
    anon_mb: f64,
    /// Pages of mapped files: the binary and libtorch's libraries, shared by every process
    /// that maps them (RssFile).
    file_mb: f64,
    /// Shared-memory pages: the iceoryx2 segments, shared with the other end (RssShmem).
    shmem_mb: f64,
}

fn memory(pid: u32) -> Result<Memory> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .with_context(|| format!("/proc/{pid}/status"))?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse::<f64>().ok())
            .map(|kb| kb / 1024.0)
            .with_context(|| format!("{name} of pid {pid}"))
    };
    Ok(Memory {
        rss_mb: field("VmRSS:")?,
        peak_rss_mb: field("VmHWM:")?,
        anon_mb: field("RssAnon:")?,
        file_mb: field("RssFile:")?,
        shmem_mb: field("RssShmem:")?,
    })
}

impl FleetBenchArgs {
    pub fn run(self) -> Result<()> {
        // Refuse a bad config here, with its message, rather than in the first fleet's log.
        let config = self.common.load_config()?;
        if self.actors.is_empty() || self.actors.contains(&0) {
            bail!("--actors needs counts of at least 1");
        }
        let grace = Duration::from_secs(config.fleet.shutdown_grace_secs + 5);
        let mut results = Vec::new();
        for &actors in &self.actors {
            eprintln!(
                "bench fleet: {actors} actor(s), {}s warm-up, {}s window",
                self.warm_up_secs, self.secs
            );
            let mut fleet = BenchFleet::start(&self, &config.transport.zenoh, actors)?;
            let result = self.measure(&mut fleet, actors);
            fleet.stop(grace);
            let result = result?;
            eprintln!("bench fleet: {result}");
            results.push(result);
        }
        let summary = json!({ "transport": format!("{:?}", self.transport).to_lowercase(),
            "learner_updates": !self.no_updates, "warm_up_secs": self.warm_up_secs,
            "secs": self.secs, "fleets": results });
        self.common.emit_json(&summary);
        Ok(())
    }

    fn measure(&self, fleet: &mut BenchFleet, actors: usize) -> Result<serde_json::Value> {
        let start = Duration::from_secs(300);
        let learner = fleet.wait_for("learner metrics", start, |f| f.metrics_url("learner"))?;
        let mut urls = Vec::new();
        for id in 0..actors {
            let who = format!("actor {id}");
            urls.push(fleet.wait_for(&format!("{who} metrics"), start, |f| f.metrics_url(&who))?);
        }
        for url in &urls {
            fleet.wait_for("first env steps", start, |_| {
                sample_actor(url).ok().filter(|s| s.env_steps > 0.0)
            })?;
        }
        std::thread::sleep(Duration::from_secs(self.warm_up_secs));
        // (updates, trained env steps, seconds spent in updates) so far.
        let read_learner = |url: &str| -> Result<(f64, f64, f64)> {
            let text = scrape(url)?;
            let updates = metric_value(&text, "pickfleet_learner_updates_total").unwrap_or(0.0);
            let steps = metric_value(&text, "pickfleet_learner_env_steps_total").unwrap_or(0.0);
            let busy = metric_value(&text, "pickfleet_learner_update_seconds_sum").unwrap_or(0.0);
            Ok((updates, steps, busy))
        };
        let before: Vec<ActorSample> =
            urls.iter().map(|u| sample_actor(u)).collect::<Result<_>>()?;
        let learner_before = read_learner(&learner)?;
        let opened = Instant::now();
        std::thread::sleep(Duration::from_secs(self.secs));
        let after: Vec<ActorSample> =
            urls.iter().map(|u| sample_actor(u)).collect::<Result<_>>()?;
        let learner_after = read_learner(&learner)?;
        let window = opened.elapsed().as_secs_f64();

        let mut per_actor = Vec::new();
        let (mut steps, mut step_secs, mut transport_secs) = (0.0, 0.0, 0.0);
        let mut actor_rss = Vec::new();
        for (id, (b, a)) in before.iter().zip(&after).enumerate() {
            let d_steps = a.env_steps - b.env_steps;
            let d_step = a.step_seconds - b.step_seconds;
            let d_transport = a.transport_seconds - b.transport_seconds;
            steps += d_steps;
            step_secs += d_step;
            transport_secs += d_transport;
            let pid = fleet.pid(&format!("actor-{id}")).context("actor pid in the log")?;
            let mem = memory(pid)?;
            actor_rss.push(mem.rss_mb);
            per_actor.push(json!({
                "id": id, "env_steps_per_s": d_steps / window,
                "step_ms_mean": 1e3 * d_step / d_steps.max(1.0),
                "transport_share": d_transport / d_step.max(f64::EPSILON),
                "step_shares": a.seconds.shares_since(&b.seconds).as_ref().map(StepShares::json),
                "memory": mem,
            }));
        }
        let learner_pid = fleet.pid("learner").context("learner pid in the log")?;
        let learner_memory = memory(learner_pid)?;
        Ok(json!({
            "actors": actors,
            "window_secs": window,
            "env_steps_per_s": steps / window,
            // The learner counts received steps when it updates: none without updates.
            "learner_env_steps_per_s": (!self.no_updates)
                .then(|| (learner_after.1 - learner_before.1) / window),
            "updates_per_s": (learner_after.0 - learner_before.0) / window,
            // Share of the window the learner spent updating (the rest it waited for chunks):
            // near 1, the learner bounds the fleet.
            "learner_busy_share": (learner_after.2 - learner_before.2) / window,
            "transport_share": transport_secs / step_secs.max(f64::EPSILON),
            "actor_rss_mb_median": median(&mut actor_rss),
            "learner_memory": learner_memory,
            "per_actor": per_actor,
        }))
    }
}
