//! Helpers shared by pickfleet's integration tests: locating the binaries that the tests start
//! as real processes, unique names so tests can run in parallel, and small HTTP/process utilities.

pub mod netns;

use std::path::PathBuf;
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// The folder of the binaries built with the tests (`target/<profile>/`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary knows its path");
    // target/<profile>/deps/<test-binary>
    exe.parent()
        .and_then(|deps| deps.parent())
        .expect("test binary lives in target/<profile>/deps")
        .to_path_buf()
}

/// The `pickfleet` binary of this build. `ops/scripts/test.sh` builds it before the tests run.
pub fn pickfleet_bin() -> PathBuf {
    let path = bin_dir().join("pickfleet");
    assert!(
        path.exists(),
        "{} not found: build it first (`cargo build --release -p pickfleet`, as ops/scripts/test.sh does)",
        path.display()
    );
    path
}

/// `pickfleet ARGS`, ready to run from the repository root without `LD_LIBRARY_PATH` (the binary
/// finds libtorch through its rpath). Callers add environment or arguments before running it.
pub fn pickfleet_command(args: &[&str]) -> Command {
    let mut command = Command::new(pickfleet_bin());
    command.args(args).env_remove("LD_LIBRARY_PATH").current_dir(repo_root());
    command
}

/// Runs `pickfleet ARGS` (see [`pickfleet_command`]) to its end.
pub fn pickfleet(args: &[&str]) -> Output {
    pickfleet_command(args).output().expect("run pickfleet")
}

/// The JSON object on the last line of stdout of a run that succeeded; panics with both
/// streams otherwise.
pub fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "status {:?}\nstdout: {stdout}\nstderr: {stderr}", out.status);
    let line = stdout.lines().last().unwrap_or_default();
    serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("no JSON ({e}) in stdout {stdout:?}; stderr: {stderr}"))
}

/// The repository root (for config/*.toml).
pub fn repo_root() -> PathBuf {
    // At run time (cargo sets it for tests), not `env!`: a build folder shared by checkouts at
    // other paths keeps the compile-time value of whichever checkout built this crate.
    let tests = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("run by cargo test"));
    tests.parent().expect("tests/ has a parent").to_path_buf()
}

/// A name no other test (or test run) uses at the same time: prefix, process id and a counter.
pub fn unique_name(prefix: &str) -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    format!("{prefix}_{}_{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed))
}

/// A child process that is killed and reaped when dropped, so a failing test leaves no orphan.
pub struct ChildGuard(pub Child);

impl ChildGuard {
    /// Spawns `command`.
    pub fn spawn(command: &mut Command) -> std::io::Result<Self> {
        command.spawn().map(ChildGuard)
    }

    /// Waits for the child to exit, at most `timeout`; `None` if it is still running.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.0.try_wait() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub use pickfleet_metrics::scrape::{http_get, metric_value};

/// A `pickfleet launch` (or any pickfleet process) under test: its stderr lines are collected
/// as they come, so a test can wait for log lines (metrics URLs, child pids, restarts).
pub struct Fleet {
    child: ChildGuard,
    lines: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    /// Set when stderr reached its end (every line is in `lines`).
    eof: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Fleet {
    /// Starts `pickfleet ARGS…` in the repository root with stderr captured.
    pub fn start(args: &[String]) -> Fleet {
        let mut command = Command::new(pickfleet_bin());
        command.args(args);
        Fleet::spawn(command)
    }

    /// Starts `command` (a pickfleet command line, possibly behind `ip netns exec`) in the
    /// repository root with stderr captured.
    pub fn spawn(mut command: Command) -> Fleet {
        use std::io::BufRead;
        command
            .current_dir(repo_root())
            .env("RUST_LOG", "info")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        let mut child = ChildGuard::spawn(&mut command).expect("start pickfleet");
        let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let stderr = child.0.stderr.take().expect("piped stderr");
        let sink = std::sync::Arc::clone(&lines);
        let eof = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let at_end = std::sync::Arc::clone(&eof);
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                eprintln!("[fleet] {line}");
                sink.lock().expect("log lock").push(line);
            }
            at_end.store(true, std::sync::atomic::Ordering::SeqCst);
        });
        Fleet { child, lines, eof }
    }

    /// Every stderr line so far.
    pub fn log(&self) -> Vec<String> {
        self.lines.lock().expect("log lock").clone()
    }

    /// Waits for a stderr line containing `needle` after the first `skip` lines; returns it
    /// and its index. Panics with the log after `timeout`.
    pub fn wait_for_line_after(
        &self,
        skip: usize,
        needle: &str,
        timeout: Duration,
    ) -> (usize, String) {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(found) = self
                .log()
                .into_iter()
                .enumerate()
                .skip(skip)
                .find(|(_, line)| line.contains(needle))
            {
                return found;
            }
            assert!(
                Instant::now() < deadline,
                "no line containing {needle:?} within {timeout:?}; log:\n{}",
                self.log().join("\n")
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for a stderr line containing `needle`.
    pub fn wait_for_line(&self, needle: &str, timeout: Duration) -> String {
        self.wait_for_line_after(0, needle, timeout).1
    }

    /// The URL in a `… metrics at http://…/metrics` line of `who` (`learner`, `actor 0`).
    pub fn metrics_url(&self, who: &str, timeout: Duration) -> String {
        let line = self.wait_for_line(&format!("{who} metrics at http://"), timeout);
        let start = line.find("http://").expect("a URL");
        line[start..].split_whitespace().next().expect("URL").to_string()
    }

    /// The pid in the newest `NAME started, pid N` / `NAME restarted (…), pid N` line.
    pub fn pid_of(&self, name: &str) -> Option<u32> {
        self.log()
            .iter()
            .rev()
            .filter(|l| {
                l.contains(&format!("{name} started, pid "))
                    || l.contains(&format!("{name} restarted ("))
            })
            .find_map(|l| l.rsplit("pid ").next().and_then(|p| p.trim().parse().ok()))
    }

    /// The process id (of `pickfleet launch`, the supervisor).
    pub fn pid(&self) -> u32 {
        self.child.0.id()
    }

    /// Sends SIGINT (Ctrl-C) to the process.
    pub fn interrupt(&self) {
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe {
            libc::kill(self.child.0.id() as libc::pid_t, libc::SIGINT);
        }
    }

    /// Waits for the process to exit; returns (exit status, stdout, every stderr line).
    pub fn wait_with_log(
        self,
        timeout: Duration,
    ) -> (std::process::ExitStatus, String, Vec<String>) {
        let lines = std::sync::Arc::clone(&self.lines);
        let eof = std::sync::Arc::clone(&self.eof);
        let (status, stdout) = self.wait(timeout);
        // Children that inherited stderr may hold it a moment longer.
        let deadline = Instant::now() + Duration::from_secs(10);
        while !eof.load(std::sync::atomic::Ordering::SeqCst) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let log = lines.lock().expect("log lock").clone();
        (status, stdout, log)
    }

    /// Waits for the process to exit; returns (exit status, stdout).
    pub fn wait(mut self, timeout: Duration) -> (std::process::ExitStatus, String) {
        use std::io::Read;
        let status = self.child.wait_timeout(timeout).unwrap_or_else(|| {
            panic!("pickfleet did not exit within {timeout:?}; log:\n{}", self.log().join("\n"))
        });
        let mut stdout = String::new();
        if let Some(mut out) = self.child.0.stdout.take() {
            let _ = out.read_to_string(&mut stdout);
        }
        (status, stdout)
    }
}

/// Sends `signal` to `pid`.
pub fn send_signal(pid: u32, signal: i32) {
    // SAFETY: kill(2) with a plain pid and signal number.
    unsafe {
        libc::kill(pid as libc::pid_t, signal);
    }
}

/// The number after `key` (e.g. `"VmRSS:"`, in kB) in the text of a `/proc/PID/status`.
pub fn status_field(status: &str, key: &str) -> Option<u64> {
    status.lines().find_map(|l| l.strip_prefix(key)?.split_whitespace().next()?.parse().ok())
}

/// True when `pid` is a live process (not a zombie).
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat.rsplit(") ").next().is_some_and(|rest| !rest.starts_with('Z')),
        Err(_) => false,
    }
}

/// Scrapes `url` and reads `name` (0 when the endpoint is not up yet or lacks it).
pub fn scrape(url: &str, name: &str) -> f64 {
    http_get(url).ok().and_then(|(_, body)| metric_value(&body, name)).unwrap_or(0.0)
}

/// The first `program` on `PATH`, if any.
pub fn which(program: &str) -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths).map(|p| p.join(program)).find(|p| p.is_file())
    })
}
