//! The fleet's status line. Every `fleet.status_every_secs` a thread of `launch` reads the
//! processes' own `/metrics` (the learner, every actor, every evaluator; `pickfleet_metrics::
//! scrape`) and logs one line: env steps and steps/s, updates, weights version, mean return and
//! pick success of the episodes since the last line, mean policy lag, dropped steps and chunks,
//! actors alive (with `(no peer found)` while the learner or an actor reports that its zenoh
//! session found no peer past its grace, `pickfleet_transport_no_peer`), and the evaluator's
//! latest values, and where the actors' steps went since the last line ([`super::step_shares`]).
//! On an actor host (`--role actors`, no
//! learner) the line sums that host's actors instead: their env steps, their newest weights
//! version, return, pick success, dropped chunks and how many answer. Needs fixed metrics ports
//! (`metrics.port` ≠ 0) and `metrics.enabled`.

use super::HostPlan;
use super::step_shares::{ActorSeconds, StepShares};
use pickfleet_config::Config;
use pickfleet_metrics::scrape::{http_get, label, labelled_values, metric_value};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The evaluator's latest values for one cell.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalCellStatus {
    /// `split-objects`.
    pub cell: String,
    pub completion: f64,
    pub avg_picked: f64,
    /// NaN while no episode completed.
    pub success_rate: f64,
}

/// One status line's values.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Status {
    pub elapsed_secs: f64,
    /// False on an actor host: the env steps are its actors', updates are unknown (0) and the
    /// version is its actors' newest.
    pub learner: bool,
    /// Environment steps the learner received.
    pub env_steps: u64,
    /// Of the learner's env steps, per second since the last status.
    pub steps_per_s: f64,
    pub updates: u64,
    pub version: u64,
    /// Mean return of the episodes the actors finished since the last status.
    pub mean_return: Option<f64>,
    /// Successful picks / picks since the last status.
    pub pick_success: Option<f64>,
    /// Mean policy lag of the chunks received since the last status.
    pub mean_lag: Option<f64>,
    /// Steps the learner dropped for lag; chunks actors dropped (learner not taking them).
    pub dropped_steps: u64,
    pub chunks_dropped: u64,
    /// Actors the learner sees (on an actor host: its actors that answer).
    pub actors_alive: u64,
    pub actors: usize,
    /// The learner or one of this host's actors has found no zenoh peer past its grace.
    pub no_peer: bool,
    /// Where the actors' steps went since the last status (None before two reads).
    pub step_shares: Option<StepShares>,
    /// The weights version the evaluator's values belong to, and the values.
    pub eval_version: Option<u64>,
    pub eval: Vec<EvalCellStatus>,
}

impl Status {
    /// The status as JSON (for `launch --json` and the pipeline's report).
    pub fn json(&self) -> serde_json::Value {
        let finite = |v: f64| v.is_finite().then_some(v);
        serde_json::json!({
            "elapsed_secs": self.elapsed_secs,
            "learner": self.learner,
            "env_steps": self.env_steps,
            "steps_per_s": self.steps_per_s,
            "updates": self.updates,
            "version": self.version,
            "mean_return": self.mean_return,
            "pick_success": self.pick_success,
            "mean_lag": self.mean_lag,
            "dropped_steps": self.dropped_steps,
            "chunks_dropped": self.chunks_dropped,
            "actors_alive": self.actors_alive,
            "no_peer": self.no_peer,
            "step_shares": self.step_shares.as_ref().map(StepShares::json),
            "eval_version": self.eval_version,
            "eval": self.eval.iter().map(|c| serde_json::json!({
                "cell": c.cell, "completion": c.completion, "avg_picked": c.avg_picked,
                "success_rate": finite(c.success_rate),
            })).collect::<Vec<_>>(),
        })
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let opt = |v: Option<f64>, digits: usize| {
            v.filter(|v| v.is_finite()).map_or("-".to_string(), |v| format!("{v:.digits$}"))
        };
        let no_peer = if self.no_peer { " (no peer found)" } else { "" };
        let shares = self.step_shares.map_or(String::new(), |s| format!(" | {s}"));
        if !self.learner {
            return write!(
                f,
                "actor host: {} env steps ({:.1}/s), v{}, return {}, pick success {}, dropped {} chunks, actors {}/{}{no_peer}{shares}",
                self.env_steps,
                self.steps_per_s,
                self.version,
                opt(self.mean_return, 3),
                opt(self.pick_success, 3),
                self.chunks_dropped,
                self.actors_alive,
                self.actors
            );
        }
        write!(
            f,
            "{} env steps ({:.1}/s), {} updates, v{}, return {}, pick success {}, lag {}, dropped {} steps + {} chunks, actors {}/{}{no_peer}",
            self.env_steps,
            self.steps_per_s,
            self.updates,
            self.version,
            opt(self.mean_return, 3),
            opt(self.pick_success, 3),
            opt(self.mean_lag, 1),
            self.dropped_steps,
            self.chunks_dropped,
            self.actors_alive,
            self.actors
        )?;
        if let Some(v) = self.eval_version {
            write!(f, " | eval v{v}")?;
            for c in &self.eval {
                write!(
                    f,
                    " {}: completion {:.2} picked {:.1} success {}",
                    c.cell,
                    c.completion,
                    c.avg_picked,
                    opt(Some(c.success_rate), 2)
                )?;
            }
        }
        // Last, so the fields before keep their places.
        write!(f, "{shares}")
    }
}

/// Sums read from the endpoints at one moment.
#[derive(Debug, Clone, Copy, Default)]
struct Totals {
    at: Option<Instant>,
    env_steps: f64,
    return_sum: f64,
    return_count: f64,
    picks: f64,
    successes: f64,
    lag_sum: f64,
    lag_count: f64,
    actor_seconds: ActorSeconds,
}

/// Where this host's endpoints are.
#[derive(Debug, Clone)]
struct Endpoints {
    /// None on an actor host.
    learner: Option<String>,
    actors: Vec<String>,
    evaluators: Vec<String>,
}

impl Endpoints {
    fn of(config: &Config, host: &HostPlan) -> Option<Self> {
        let m = &config.metrics;
        if !m.enabled || m.port == 0 {
            return None;
        }
        let addr = if m.bind == "0.0.0.0" || m.bind == "::" { "127.0.0.1" } else { &m.bind };
        let url = |port: u16| format!("http://{addr}:{port}/metrics");
        Some(Self {
            learner: host.runs_learner().then(|| url(m.port)),
            actors: host
                .actor_ids(config)
                .map(|id| url(pickfleet_actor::process::metrics_port(config, id)))
                .collect(),
            evaluators: host
                .evaluator_ids(config)
                .map(|id| url(pickfleet_actor::evaluator::metrics_port(config, id)))
                .collect(),
        })
    }
}

fn body(url: &str) -> Option<String> {
    http_get(url).ok().filter(|(code, _)| *code == 200).map(|(_, body)| body)
}

/// Reads every endpoint; `None` while the learner's (on an actor host: every actor's) is not up.
fn read(endpoints: &Endpoints, previous: &Totals, started: Instant) -> Option<(Status, Totals)> {
    let learner = match &endpoints.learner {
        Some(url) => Some(body(url)?),
        None => None,
    };
    let value = |text: &str, name: &str| metric_value(text, name).unwrap_or(0.0);
    let from_learner = |name: &str| learner.as_deref().map_or(0.0, |text| value(text, name));
    let mut now = Totals {
        at: Some(Instant::now()),
        env_steps: from_learner("pickfleet_learner_env_steps_total"),
        lag_sum: from_learner("pickfleet_learner_policy_lag_sum"),
        lag_count: from_learner("pickfleet_learner_policy_lag_count"),
        ..Default::default()
    };
    let (mut chunks_dropped, mut answering, mut actor_steps, mut actor_version) =
        (0.0, 0, 0.0, 0.0);
    let mut no_peer = from_learner("pickfleet_transport_no_peer") > 0.0;
    for text in endpoints.actors.iter().filter_map(|u| body(u)) {
        answering += 1;
        no_peer |= value(&text, "pickfleet_transport_no_peer") > 0.0;
        actor_steps += value(&text, "pickfleet_actor_env_steps_total");
        actor_version = f64::max(actor_version, value(&text, "pickfleet_actor_weight_version"));
        now.return_sum += value(&text, "pickfleet_actor_episode_return_sum");
        now.return_count += value(&text, "pickfleet_actor_episode_return_count");
        now.picks += value(&text, "pickfleet_actor_picks_total");
        now.successes += value(&text, "pickfleet_actor_pick_successes_total");
        chunks_dropped += value(&text, "pickfleet_actor_chunks_dropped_total");
        now.actor_seconds.add_actor(&text);
    }
    if learner.is_none() {
        if answering == 0 {
            return None;
        }
        now.env_steps = actor_steps;
    }
    let ratio = |num: f64, den: f64| (den > 0.0).then(|| num / den);
    let secs = previous.at.map_or(started.elapsed(), |t| t.elapsed()).as_secs_f64().max(1e-3);
    let mut status = Status {
        elapsed_secs: started.elapsed().as_secs_f64(),
        learner: learner.is_some(),
        env_steps: now.env_steps as u64,
        steps_per_s: (now.env_steps - previous.env_steps).max(0.0) / secs,
        updates: from_learner("pickfleet_learner_updates_total") as u64,
        version: match learner {
            Some(_) => from_learner("pickfleet_learner_weight_version"),
            None => actor_version,
        } as u64,
        // A restarted actor's counters start again from 0: a negative difference is no data.
        mean_return: ratio(
            now.return_sum - previous.return_sum,
            now.return_count - previous.return_count,
        ),
        pick_success: ratio(now.successes - previous.successes, now.picks - previous.picks)
            .filter(|r| (0.0..=1.0).contains(r)),
        mean_lag: ratio(now.lag_sum - previous.lag_sum, now.lag_count - previous.lag_count),
        dropped_steps: from_learner("pickfleet_learner_samples_dropped_total") as u64,
        chunks_dropped: chunks_dropped as u64,
        actors_alive: match learner {
            Some(_) => from_learner("pickfleet_learner_actors_alive") as u64,
            None => answering,
        },
        actors: endpoints.actors.len(),
        no_peer,
        step_shares: previous
            .at
            .and_then(|_| now.actor_seconds.shares_since(&previous.actor_seconds)),
        ..Default::default()
    };
    // The evaluator that evaluated the newest version speaks for the fleet.
    for text in endpoints.evaluators.iter().filter_map(|u| body(u)) {
        if value(&text, "pickfleet_eval_runs_total") < 1.0 {
            continue;
        }
        let version = value(&text, "pickfleet_eval_weight_version") as u64;
        if status.eval_version.is_some_and(|v| v >= version) {
            continue;
        }
        let cells = |name: &str| labelled_values(&text, name);
        let (avg, success) =
            (cells("pickfleet_eval_avg_picked"), cells("pickfleet_eval_success_rate"));
        let find = |list: &[(String, f64)], labels: &str| {
            list.iter().find(|(l, _)| l == labels).map_or(f64::NAN, |(_, v)| *v)
        };
        status.eval_version = Some(version);
        status.eval = cells("pickfleet_eval_completion")
            .into_iter()
            .map(|(labels, completion)| EvalCellStatus {
                cell: format!(
                    "{}-{}",
                    label(&labels, "split").unwrap_or("?"),
                    label(&labels, "objects").unwrap_or("?")
                ),
                completion,
                avg_picked: find(&avg, &labels),
                success_rate: find(&success, &labels),
            })
            .collect();
    }
    Some((status, now))
}

/// The thread that prints the status lines.
pub struct StatusReporter {
    done: Arc<AtomicBool>,
    thread: JoinHandle<Option<Status>>,
}

impl StatusReporter {
    /// Starts the status thread (None when status lines are off: `fleet.status_every_secs` = 0,
    /// or no fixed metrics ports). It stops with `stop` or [`Self::finish`].
    pub fn start(
        config: &Config,
        host: &HostPlan,
        stop: Arc<AtomicBool>,
        mut on_status: Box<dyn FnMut(&Status) + Send>,
    ) -> Option<Self> {
        let every = config.fleet.status_every_secs;
        if every == 0 {
            return None;
        }
        let Some(endpoints) = Endpoints::of(config, host) else {
            tracing::info!(
                "no status lines: they read the fleet's metrics, which need metrics.enabled and a fixed metrics.port"
            );
            return None;
        };
        let done = Arc::new(AtomicBool::new(false));
        let finished = Arc::clone(&done);
        let thread = std::thread::Builder::new()
            .name("fleet-status".into())
            .spawn(move || {
                let started = Instant::now();
                let mut totals = Totals::default();
                let mut last = None;
                let mut next = started + Duration::from_secs(every);
                loop {
                    while Instant::now() < next {
                        if stop.load(Ordering::Relaxed) || finished.load(Ordering::Relaxed) {
                            return last;
                        }
                        std::thread::sleep(Duration::from_millis(100));
                    }
                    next += Duration::from_secs(every);
                    if let Some((status, now)) = read(&endpoints, &totals, started) {
                        tracing::info!("status: {status}");
                        on_status(&status);
                        totals = now;
                        last = Some(status);
                    }
                }
            })
            .ok()?;
        Some(Self { done, thread })
    }

    /// Stops the thread; returns the last status it read.
    pub fn finish(self) -> Option<Status> {
        self.done.store(true, Ordering::Relaxed);
        self.thread.join().ok().flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_line_names_every_value_and_the_evaluation() {
        let mut status = Status {
            env_steps: 1200,
            steps_per_s: 12.34,
            updates: 18,
            version: 18,
            mean_return: Some(-0.4567),
            pick_success: None,
            mean_lag: Some(1.25),
            dropped_steps: 8,
            chunks_dropped: 1,
            actors_alive: 2,
            actors: 2,
            learner: true,
            ..Default::default()
        };
        let line = status.to_string();
        assert_eq!(
            line,
            "1200 env steps (12.3/s), 18 updates, v18, return -0.457, pick success -, lag 1.2, dropped 8 steps + 1 chunks, actors 2/2"
        );
        status.eval_version = Some(15);
        status.eval = vec![EvalCellStatus {
            cell: "test-20".into(),
            completion: 0.1,
            avg_picked: 8.25,
            success_rate: f64::NAN,
        }];
        assert!(
            status
                .to_string()
                .ends_with(" | eval v15 test-20: completion 0.10 picked 8.2 success -"),
            "{status}"
        );
        let shares = StepShares { inference: 0.5, physics: 0.5, ..Default::default() };
        let with_shares = Status { step_shares: Some(shares), ..status.clone() };
        assert!(
            with_shares.to_string().ends_with(
                " success - | actor step: inference 50%, physics 50%, labels 0%, other env 0%, transport 0%"
            ),
            "{with_shares}"
        );
        assert_eq!(status.json()["eval"][0]["success_rate"], serde_json::Value::Null);
        let host = Status { learner: false, eval_version: None, ..status };
        assert_eq!(
            host.to_string(),
            "actor host: 1200 env steps (12.3/s), v18, return -0.457, pick success -, dropped 1 chunks, actors 2/2"
        );
        let alone = Status { actors_alive: 0, no_peer: true, ..host.clone() };
        assert!(alone.to_string().ends_with(", actors 0/2 (no peer found)"), "{alone}");
        assert_eq!(alone.json()["no_peer"], true);
        let alone = Status { learner: true, ..alone };
        assert!(alone.to_string().ends_with(", actors 0/2 (no peer found)"), "{alone}");
        let shares = StepShares { inference: 0.25, labels: 0.75, ..Default::default() };
        let busy = Status { step_shares: Some(shares), no_peer: false, ..alone };
        assert!(
            busy.to_string().ends_with(
                ", actors 0/2 | actor step: inference 25%, physics 0%, labels 75%, other env 0%, transport 0%"
            ),
            "{busy}"
        );
        assert_eq!(busy.json()["step_shares"]["labels"], 0.75);
    }
}
