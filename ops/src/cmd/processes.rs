//! `pickfleet learner`, `pickfleet actor`, `pickfleet evaluator` and `pickfleet launch`: the
//! fleet's processes and their supervisor (the whole fleet, or one host's part of it: `--role`). SIGINT and SIGTERM set a stop flag that the loops check between steps.

use crate::common_args::CommonArgs;
use crate::launch::{
    Backoff, HostPlan, Outcome, Role, RoleFlags, Status, StatusReporter, Supervisor,
};
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use std::ffi::OsString;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// A stop flag set by SIGINT or SIGTERM.
fn stop_on_signals() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("installing a signal handler")?;
    }
    Ok(stop)
}

#[derive(Debug, Args)]
pub struct LearnerCmd {
    /// Continue from the newest whole checkpoint in checkpoint.dir, if any.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    common: CommonArgs,
}

impl LearnerCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_process_config("`pickfleet learner`")?;
        let stop = stop_on_signals()?;
        let options =
            pickfleet_learner::process::LearnerOptions { resume: self.resume, init_policy: None };
        let counters = pickfleet_learner::process::run(&config, options, &stop)?;
        self.common.emit_json(&serde_json::to_value(counters)?);
        Ok(())
    }
}

#[derive(Debug, Args)]
pub struct ActorCmd {
    /// This actor's id (0, 1, …): unique in the fleet; seeds its episodes, names its metrics.
    #[arg(long)]
    id: u32,
    #[command(flatten)]
    common: CommonArgs,
}

impl ActorCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_process_config("`pickfleet actor`")?;
        let stop = stop_on_signals()?;
        let counters = pickfleet_actor::process::run(&config, self.id, &stop)?;
        self.common.emit_json(&serde_json::json!({
            "actor": self.id,
            "env_steps": counters.env_steps,
            "episodes": counters.episodes,
            "chunks": counters.chunks,
            "version": counters.version,
        }));
        Ok(())
    }
}

#[derive(Debug, Args)]
pub struct EvaluatorCmd {
    /// This evaluator's id (0, 1, …): names its metrics endpoint.
    #[arg(long)]
    id: u32,
    #[command(flatten)]
    common: CommonArgs,
}

impl EvaluatorCmd {
    pub fn run(self) -> Result<()> {
        let config = self.common.load_process_config("`pickfleet evaluator`")?;
        lower_priority(config.fleet.evaluator_nice);
        let stop = stop_on_signals()?;
        let counters = pickfleet_actor::evaluator::run(&config, self.id, &stop)?;
        self.common.emit_json(&serde_json::json!({
            "evaluator": self.id,
            "evaluations": counters.evaluations,
            "version": counters.version,
        }));
        Ok(())
    }
}

/// Adds `increment` to this process's nice value (the evaluator yields the CPU to the actors and
/// the learner). A refusal is logged, not fatal.
fn lower_priority(increment: i32) {
    if increment == 0 {
        return;
    }
    // SAFETY: nice(2) changes only this process's priority. It may return -1 on success, so
    // errno tells the failure apart.
    unsafe {
        *libc::__errno_location() = 0;
        let now = libc::nice(increment);
        if now == -1 && *libc::__errno_location() != 0 {
            tracing::warn!(
                "cannot lower the evaluator's priority: {}",
                std::io::Error::last_os_error()
            );
        } else {
            tracing::info!("evaluator at nice {now}");
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum FleetTransport {
    Shm,
    Zenoh,
}

#[derive(Debug, Args)]
pub struct LaunchCmd {
    /// What this host runs: `all` (the whole fleet), `learner` (the learner host of a fleet over
    /// machines) or `actors` (an actor host: actors and no learner; zenoh).
    #[arg(long, value_enum, default_value_t = Role::All)]
    role: Role,
    /// Actor processes to start (default: fleet.actors).
    #[arg(long)]
    actors: Option<usize>,
    /// The id of this host's first actor (`--role actors`; default 0): hosts of one fleet take
    /// ids that do not overlap, e.g. 0..1 and 2..3.
    #[arg(long, value_name = "K")]
    first_id: Option<u32>,
    /// Where the actors reach the learner (`--role actors`; repeatable), e.g.
    /// `tcp/10.0.0.1:7447`: sets transport.zenoh.connect.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Transport between the processes (default: transport.backend).
    #[arg(long, value_enum)]
    transport: Option<FleetTransport>,
    /// Continue from the newest checkpoint in checkpoint.dir, if any.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    common: CommonArgs,
}

impl LaunchCmd {
    pub fn run(self) -> Result<()> {
        let flags = RoleFlags {
            role: self.role,
            actors: self.actors,
            first_id: self.first_id,
            connect: self.connect.clone(),
            resume: self.resume,
        };
        let host = HostPlan::from_flags(&flags)?;
        let mut overrides = self.common.overrides.clone();
        if let Some(transport) = self.transport {
            let name = match transport {
                FleetTransport::Shm => "shm",
                FleetTransport::Zenoh => "zenoh",
            };
            overrides.push(format!("transport.backend=\"{name}\""));
        }
        overrides.extend(HostPlan::overrides(&flags));
        let common = CommonArgs { overrides, ..self.common.clone() };
        let report = launch_host(&common, host, self.resume, Box::new(|_| {}))?;
        self.common.emit_json(&report.json());
        Ok(())
    }
}

/// How a fleet run ended.
#[derive(Debug)]
pub struct LaunchReport {
    pub outcome: Outcome,
    pub restarts: Vec<(String, u32)>,
    pub checkpoint_dir: std::path::PathBuf,
    /// The last status line's values (None when no status was read).
    pub last_status: Option<Status>,
}

impl LaunchReport {
    /// What `launch --json` prints.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "outcome": match self.outcome { Outcome::Interrupted => "interrupted", Outcome::Finished => "finished" },
            "restarts": self.restarts.iter().map(|(n, r)| (n.clone(), serde_json::Value::from(*r))).collect::<serde_json::Map<_, _>>(),
            "checkpoint_dir": self.checkpoint_dir,
            "last_status": self.last_status.as_ref().map(Status::json),
        })
    }
}

/// Starts and supervises the whole fleet `common` describes on this machine (learner,
/// `fleet.actors` actors, `fleet.evaluators` evaluators): [`launch_host`] with `--role all`.
pub fn launch_fleet(
    common: &CommonArgs,
    resume: bool,
    on_status: Box<dyn FnMut(&Status) + Send>,
) -> Result<LaunchReport> {
    launch_host(common, HostPlan::default(), resume, on_status)
}

/// Starts and supervises this host's part of the fleet (`host`) until Ctrl-C or the learner's
/// budget, printing a status line every `fleet.status_every_secs` and handing each status to
/// `on_status`. Everything a child would refuse is refused here, before anything starts.
pub fn launch_host(
    common: &CommonArgs,
    host: HostPlan,
    resume: bool,
    on_status: Box<dyn FnMut(&Status) + Send>,
) -> Result<LaunchReport> {
    let mut overrides = common.overrides.clone();
    let probe = CommonArgs { overrides: overrides.clone(), ..common.clone() };
    let mut config = probe.load_config()?;
    host.check_config(&config)?;
    if let Some(endpoint) = host.loopback_endpoint(&config).context("choosing a loopback port")? {
        eprintln!(
            "pickfleet launch: no zenoh endpoint configured (transport.zenoh.listen and .connect empty, multicast scouting off): the fleet meets on {endpoint}, a free loopback port"
        );
        overrides.extend(HostPlan::meet_on(&endpoint));
        config.transport.zenoh.listen = vec![endpoint.clone()];
        config.transport.zenoh.connect = vec![endpoint];
    }
    if host.runs_learner() {
        pickfleet_learner::process::refuse_occupied(&config, resume)?;
    }
    // One CODs file for every process (the frozen stream is checked by hash). An actor host
    // with "untrained" writes the same seeded file the learner's host does.
    let cods = pickfleet_learner::process::resolve_cods_weights(&config)?;
    overrides.push(format!("policy.cods_weights={}", toml_escape(&cods.display().to_string())));
    config.policy.cods_weights = cods;

    let mut shared: Vec<OsString> = Vec::new();
    if let Some(file) = &common.config {
        shared.extend(["--config".into(), file.clone().into_os_string()]);
    }
    for o in &overrides {
        shared.extend(["--set".into(), o.into()]);
    }
    let specs = host.children(&config, &shared, resume);

    print_where_metrics_are(&config, &host);
    log_fleet_shape(&config, &host);
    let fleet = &config.fleet;
    let backoff = Backoff {
        initial: Duration::from_millis(fleet.restart_initial_ms),
        max: Duration::from_millis(fleet.restart_max_ms),
        healthy_after: Duration::from_secs(fleet.healthy_after_secs),
    };
    let exe = std::env::current_exe().context("locating the pickfleet binary")?;
    let stop = stop_on_signals()?;
    let mut supervisor =
        Supervisor::new(exe, specs, backoff, Duration::from_secs(fleet.shutdown_grace_secs));
    let status = StatusReporter::start(&config, &host, Arc::clone(&stop), on_status);
    let outcome = supervisor.run(&stop).context("supervising the fleet");
    let last_status = status.map(StatusReporter::finish);
    let outcome = outcome?;
    let restarts = supervisor.restarts();
    tracing::info!("fleet stopped ({outcome:?}); restarts: {restarts:?}");
    Ok(LaunchReport {
        outcome,
        restarts,
        checkpoint_dir: config.checkpoint.dir.clone(),
        last_status: last_status.flatten(),
    })
}

/// `text` as a TOML basic string.
fn toml_escape(text: &str) -> String {
    let mut out = String::from("\"");
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Logs the shape this host's part of the fleet runs in beside the cores it has: what a fleet's
/// speed depends on most (docs/results/throughput.md, "The fleet, on defaults", chose the
/// defaults by measurement on two cores).
fn log_fleet_shape(config: &pickfleet_config::Config, host: &HostPlan) {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let a = &config.actor;
    let learner = if host.runs_learner() {
        format!(", a learner of {} torch thread(s)", config.learner.threads)
    } else {
        String::new()
    };
    tracing::info!(
        "fleet shape on {cores} core(s): {} actor(s) of {} env(s) on {} env thread(s) and {} torch thread(s){learner}, {} evaluator(s)",
        host.actor_ids(config).len(),
        a.envs,
        a.env_threads,
        a.threads,
        host.evaluator_ids(config).len()
    );
}

fn print_where_metrics_are(config: &pickfleet_config::Config, host: &HostPlan) {
    let m = &config.metrics;
    if !m.enabled {
        eprintln!("pickfleet launch: metrics disabled (metrics.enabled = false)");
        return;
    }
    if m.port == 0 {
        eprintln!(
            "pickfleet launch: metrics on free ports of {} (metrics.port = 0): see each process's log line",
            m.bind
        );
        return;
    }
    if host.runs_learner() {
        eprintln!("pickfleet launch: metrics — learner http://{}:{}/metrics", m.bind, m.port);
    }
    for id in host.actor_ids(config) {
        eprintln!(
            "pickfleet launch: metrics — actor-{id} http://{}:{}/metrics",
            m.bind,
            pickfleet_actor::process::metrics_port(config, id)
        );
    }
    for id in host.evaluator_ids(config) {
        eprintln!(
            "pickfleet launch: metrics — evaluator-{id} http://{}:{}/metrics",
            m.bind,
            pickfleet_actor::evaluator::metrics_port(config, id)
        );
    }
    eprintln!(
        "pickfleet launch: Prometheus: prometheus --config.file=ops/prometheus/prometheus.yml"
    );
}
