//! [`Supervisor`]: a set of child processes kept running. State is explicit: one
//! [`Supervised`] per child with its process, restart count and backoff.

use pickfleet_actor::process::EXIT_REFUSED;
use std::ffi::OsString;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How a crashed child is restarted.
#[derive(Debug, Clone, Copy)]
pub struct Backoff {
    /// Delay before the first restart.
    pub initial: Duration,
    /// The delay doubles after each crash, up to this.
    pub max: Duration,
    /// A child that ran this long before crashing starts again from `initial`.
    pub healthy_after: Duration,
}

/// One child process: how to start it the first time and after a crash.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    /// Shown in logs: `learner`, `actor-0`, …
    pub name: String,
    /// Arguments of the first start.
    pub args: Vec<OsString>,
    /// Arguments of every restart (the learner adds `--resume`).
    pub restart_args: Vec<OsString>,
    /// When this child exits by itself with success, the whole fleet stops (the learner
    /// reaching its step budget); other children that exit with success are not restarted.
    pub ends_fleet: bool,
    /// Stopped (and waited for) before the others on Ctrl-C: the actors, whose last sends must
    /// still find the learner.
    pub stop_first: bool,
}

/// Why [`Supervisor::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Stopped by a signal (Ctrl-C / SIGTERM); children were asked to stop.
    Interrupted,
    /// A child with `ends_fleet` finished its work.
    Finished,
}

#[derive(Debug)]
struct Supervised {
    spec: ChildSpec,
    child: Option<Child>,
    started: Instant,
    launched: bool,
    restarts: u32,
    delay: Duration,
    restart_at: Option<Instant>,
    done: bool,
}

/// Keeps a set of children running until stopped.
#[derive(Debug)]
pub struct Supervisor {
    exe: PathBuf,
    backoff: Backoff,
    grace: Duration,
    children: Vec<Supervised>,
}

impl Supervisor {
    /// A supervisor starting `exe` with each spec's arguments; `grace` is how long children get
    /// to stop before they are killed.
    pub fn new(exe: PathBuf, specs: Vec<ChildSpec>, backoff: Backoff, grace: Duration) -> Self {
        let children = specs
            .into_iter()
            .map(|spec| Supervised {
                spec,
                child: None,
                started: Instant::now(),
                launched: false,
                restarts: 0,
                delay: backoff.initial,
                restart_at: Some(Instant::now()),
                done: false,
            })
            .collect();
        Self { exe, backoff, grace, children }
    }

    /// Restarts so far, by child name.
    pub fn restarts(&self) -> Vec<(String, u32)> {
        self.children.iter().map(|c| (c.spec.name.clone(), c.restarts)).collect()
    }

    /// Runs until `stop` is set or an `ends_fleet` child finishes; then stops every child.
    pub fn run(&mut self, stop: &Arc<AtomicBool>) -> std::io::Result<Outcome> {
        let outcome = loop {
            if stop.load(Ordering::Relaxed) {
                break Outcome::Interrupted;
            }
            if self.tick()? {
                break Outcome::Finished;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        self.shutdown();
        Ok(outcome)
    }

    /// One round: reap exited children, schedule and perform restarts. True when the fleet is
    /// finished.
    fn tick(&mut self) -> std::io::Result<bool> {
        let now = Instant::now();
        for supervised in &mut self.children {
            if let Some(child) = supervised.child.as_mut()
                && let Some(status) = child.try_wait()?
            {
                supervised.child = None;
                let name = &supervised.spec.name;
                if status.success() {
                    tracing::info!("{name} finished");
                    supervised.done = true;
                    if supervised.spec.ends_fleet {
                        return Ok(true);
                    }
                    continue;
                }
                // Refused by the learner: the same arguments would be refused again.
                if status.code() == Some(i32::from(EXIT_REFUSED)) {
                    tracing::error!(
                        "{name} was refused by the learner (exit code {EXIT_REFUSED}; its last \
                         line says why): not restarted"
                    );
                    supervised.done = true;
                    continue;
                }
                if now.duration_since(supervised.started) >= self.backoff.healthy_after {
                    supervised.delay = self.backoff.initial;
                }
                tracing::warn!(
                    "{name} exited ({}); restarting in {:.1} s",
                    describe(status),
                    supervised.delay.as_secs_f64()
                );
                supervised.restart_at = Some(now + supervised.delay);
                supervised.delay = (supervised.delay * 2).min(self.backoff.max);
            }
            if supervised.child.is_none()
                && !supervised.done
                && supervised.restart_at.is_some_and(|at| now >= at)
            {
                let first = !supervised.launched;
                let args =
                    if first { &supervised.spec.args } else { &supervised.spec.restart_args };
                let child = spawn_child(&self.exe, args)?;
                let name = &supervised.spec.name;
                if first {
                    tracing::info!("{name} started, pid {}", child.id());
                } else {
                    supervised.restarts += 1;
                    tracing::info!(
                        "{name} restarted (restart {}), pid {}",
                        supervised.restarts,
                        child.id()
                    );
                }
                supervised.launched = true;
                supervised.child = Some(child);
                supervised.started = now;
                supervised.restart_at = None;
            }
        }
        Ok(false)
    }

    /// Stops the fleet in two phases: every child but the `ends_fleet` ones is asked to stop
    /// (SIGINT), and the `stop_first` ones (the actors) are waited for while the learner still
    /// takes their last chunks, so no send waits for a learner that is gone; then the
    /// `ends_fleet` ones (the learner: it abandons an update in progress and checkpoints) are
    /// asked too, and everything is waited for. Whatever still runs at the end of the grace
    /// period is killed.
    fn shutdown(&mut self) {
        let deadline = Instant::now() + self.grace;
        // The first phase gets a few seconds at most: an actor that is slow to go must not
        // keep the learner from its checkpoint.
        let first_phase = (Instant::now() + FIRST_PHASE).min(deadline);
        self.signal_where(|spec| !spec.ends_fleet);
        self.wait_where(|spec| spec.stop_first, first_phase);
        self.signal_where(|spec| spec.ends_fleet);
        self.wait_where(|_| true, deadline);
        for supervised in &mut self.children {
            if let Some(mut child) = supervised.child.take() {
                tracing::warn!(
                    "{} did not stop within {:?}; killing it",
                    supervised.spec.name,
                    self.grace
                );
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }

    /// Sends SIGINT to the running children whose spec passes `which`.
    fn signal_where(&self, which: impl Fn(&ChildSpec) -> bool) {
        for supervised in self.children.iter().filter(|s| which(&s.spec)) {
            if let Some(child) = &supervised.child {
                signal(child.id(), libc::SIGINT);
            }
        }
    }

    /// Reaps children until those whose spec passes `which` have exited, or `until`.
    fn wait_where(&mut self, which: impl Fn(&ChildSpec) -> bool, until: Instant) {
        loop {
            let mut running = 0;
            for supervised in &mut self.children {
                if let Some(child) = supervised.child.as_mut() {
                    match child.try_wait() {
                        Ok(Some(status)) => {
                            tracing::info!(
                                "{} stopped ({})",
                                supervised.spec.name,
                                describe(status)
                            );
                            supervised.child = None;
                        }
                        Ok(None) => running += usize::from(which(&supervised.spec)),
                        Err(e) => {
                            tracing::warn!("cannot wait for {}: {e}", supervised.spec.name);
                            supervised.child = None;
                        }
                    }
                }
            }
            if running == 0 || Instant::now() >= until {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// The longest the first phase of a shutdown (actors, evaluators) waits before the learner is
/// asked to stop too.
const FIRST_PHASE: Duration = Duration::from_secs(3);

impl Drop for Supervisor {
    fn drop(&mut self) {
        for supervised in &mut self.children {
            if let Some(mut child) = supervised.child.take() {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

/// Starts `exe args…` in its own process group (a terminal's Ctrl-C reaches only the
/// supervisor, which stops the children in order) and with a parent-death signal (a killed
/// supervisor leaves no orphans). Unless the user chose otherwise, torch's OpenMP threads sleep
/// instead of spinning while they wait (`OMP_WAIT_POLICY=PASSIVE`): a fleet has more busy
/// threads than cores, and spinning threads slowed the learner's updates fivefold.
fn spawn_child(exe: &PathBuf, args: &[OsString]) -> std::io::Result<Child> {
    use std::os::unix::process::CommandExt;
    let mut command = Command::new(exe);
    command.args(args).process_group(0);
    if std::env::var_os("OMP_WAIT_POLICY").is_none() {
        command.env("OMP_WAIT_POLICY", "PASSIVE");
    }
    // SAFETY: prctl is async-signal-safe and touches only this (forked) process.
    unsafe {
        command.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    command.spawn()
}

fn signal(pid: u32, signal: libc::c_int) {
    // SAFETY: kill(2) with a pid we spawned and have not reaped yet.
    unsafe {
        libc::kill(pid as libc::pid_t, signal);
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => status.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exits_with(name: &str, code: u8) -> ChildSpec {
        let args: Vec<OsString> = vec!["-c".into(), format!("exit {code}").into()];
        ChildSpec {
            name: name.into(),
            args: args.clone(),
            restart_args: args,
            ends_fleet: false,
            stop_first: false,
        }
    }

    #[test]
    fn a_refused_child_is_not_restarted_and_a_crashed_one_is() {
        let backoff = Backoff {
            initial: Duration::from_millis(10),
            max: Duration::from_millis(10),
            healthy_after: Duration::from_secs(60),
        };
        let specs = vec![exits_with("refused", EXIT_REFUSED), exits_with("crashed", 1)];
        let mut supervisor =
            Supervisor::new(PathBuf::from("/bin/sh"), specs, backoff, Duration::from_secs(1));
        let deadline = Instant::now() + Duration::from_secs(20);
        while supervisor.restarts()[1].1 < 3 {
            assert!(Instant::now() < deadline, "restarts: {:?}", supervisor.restarts());
            assert!(!supervisor.tick().expect("tick"), "no child ends the fleet");
            std::thread::sleep(Duration::from_millis(10));
        }
        let refused = &supervisor.children[0];
        assert_eq!(refused.restarts, 0, "a refused child was restarted");
        assert!(refused.done && refused.child.is_none() && refused.launched);
    }
}
