//! `pickfleet learner`, `pickfleet actor` and `pickfleet launch`: the fleet's processes and
//! their supervisor. SIGINT and SIGTERM set a stop flag that the loops check between steps.

use crate::common_args::CommonArgs;
use crate::launch::{Backoff, ChildSpec, Outcome, Supervisor};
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
        let config = self.common.load_config()?;
        let stop = stop_on_signals()?;
        let options = pickfleet_learner::process::LearnerOptions { resume: self.resume };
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
        let config = self.common.load_config()?;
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

#[derive(Debug, Clone, Copy, ValueEnum)]
enum FleetTransport {
    Shm,
    Zenoh,
}

#[derive(Debug, Args)]
pub struct LaunchCmd {
    /// Actor processes to start (default: fleet.actors).
    #[arg(long)]
    actors: Option<usize>,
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
        // Everything a child would refuse is refused here, before anything starts.
        let mut overrides = self.common.overrides.clone();
        if let Some(transport) = self.transport {
            let name = match transport {
                FleetTransport::Shm => "shm",
                FleetTransport::Zenoh => "zenoh",
            };
            overrides.push(format!("transport.backend=\"{name}\""));
        }
        if let Some(actors) = self.actors {
            overrides.push(format!("fleet.actors={actors}"));
        }
        let probe = CommonArgs { overrides: overrides.clone(), ..self.common.clone() };
        let mut config = probe.load_config()?;
        if config.transport.backend == pickfleet_config::TransportBackend::Mem {
            anyhow::bail!(
                "transport.backend = \"mem\" works inside one process only: `launch` needs shm or zenoh (or use `pickfleet train`)"
            );
        }
        pickfleet_learner::process::refuse_occupied(&config, self.resume)?;
        // One CODs file for every process (the frozen stream is checked by hash).
        let cods = pickfleet_learner::process::resolve_cods_weights(&config)?;
        overrides.push(format!("policy.cods_weights={}", toml_escape(&cods.display().to_string())));
        config.policy.cods_weights = cods;

        let mut shared: Vec<OsString> = Vec::new();
        if let Some(file) = &self.common.config {
            shared.extend(["--config".into(), file.clone().into_os_string()]);
        }
        for o in &overrides {
            shared.extend(["--set".into(), o.into()]);
        }
        let learner_args = |resume: bool| {
            let mut args: Vec<OsString> = vec!["learner".into()];
            if resume {
                args.push("--resume".into());
            }
            args.extend(shared.iter().cloned());
            args
        };
        let mut specs = vec![ChildSpec {
            name: "learner".into(),
            args: learner_args(self.resume),
            restart_args: learner_args(true),
            ends_fleet: true,
        }];
        for id in 0..config.fleet.actors {
            let mut args: Vec<OsString> =
                vec!["actor".into(), "--id".into(), id.to_string().into()];
            args.extend(shared.iter().cloned());
            specs.push(ChildSpec {
                name: format!("actor-{id}"),
                args: args.clone(),
                restart_args: args,
                ends_fleet: false,
            });
        }

        print_where_metrics_are(&config);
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
        let outcome = supervisor.run(&stop).context("supervising the fleet")?;
        let restarts = supervisor.restarts();
        tracing::info!("fleet stopped ({outcome:?}); restarts: {restarts:?}");
        self.common.emit_json(&serde_json::json!({
            "outcome": match outcome { Outcome::Interrupted => "interrupted", Outcome::Finished => "finished" },
            "restarts": restarts.iter().map(|(n, r)| (n.clone(), serde_json::Value::from(*r))).collect::<serde_json::Map<_, _>>(),
            "checkpoint_dir": config.checkpoint.dir,
        }));
        Ok(())
    }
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

fn print_where_metrics_are(config: &pickfleet_config::Config) {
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
    eprintln!("pickfleet launch: metrics — learner http://{}:{}/metrics", m.bind, m.port);
    for id in 0..config.fleet.actors as u32 {
        eprintln!(
            "pickfleet launch: metrics — actor-{id} http://{}:{}/metrics",
            m.bind,
            pickfleet_actor::process::metrics_port(config, id)
        );
    }
    eprintln!(
        "pickfleet launch: Prometheus: prometheus --config.file=ops/prometheus/prometheus.yml"
    );
}
