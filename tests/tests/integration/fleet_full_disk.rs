//! A full disk under `checkpoint.dir`: a small tmpfs in a private mount namespace (`unshare -m`,
//! as root) holds the first checkpoint and half of another. The smoke fleet's learner keeps
//! training when its saves fail, logs the failure once and counts every one, is not restarted,
//! leaves no temporary folder, and its first checkpoint stays whole: `--resume` continues from it
//! once space is freed (and removes a stale `.tmp-…-PID` folder at start).

use crate::fleet_support::launch_args;
use pickfleet_tests::{ChildGuard, Fleet, http_get, metric_value, scrape};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A process (`sleep`) in a mount namespace of its own with a tmpfs of `bytes` on `dir`; the
/// test reads and writes that tmpfs through `/proc/PID/root` and runs the fleet inside with
/// `nsenter`.
struct PrivateTmpfs {
    holder: ChildGuard,
    dir: PathBuf,
}

impl PrivateTmpfs {
    fn mount(dir: &Path, bytes: u64) -> Self {
        std::fs::create_dir_all(dir).expect("mount point");
        let script = format!(
            "mount -t tmpfs -o size={bytes} pickfleet-full-disk '{}' && echo mounted && exec sleep 900",
            dir.display()
        );
        let mut holder = ChildGuard::spawn(
            Command::new("unshare")
                .args(["--mount", "--propagation", "private", "sh", "-c", &script])
                .stdout(Stdio::piped())
                .stderr(Stdio::inherit()),
        )
        .expect("unshare (util-linux) is needed");
        let mut line = String::new();
        let stdout = holder.0.stdout.take().expect("piped stdout");
        BufReader::new(stdout).read_line(&mut line).expect("read the holder's stdout");
        assert_eq!(
            line.trim(),
            "mounted",
            "cannot mount a tmpfs in a private mount namespace (the test needs root)"
        );
        Self { holder, dir: dir.to_path_buf() }
    }

    /// `path` (under the mount point) as the test sees it: through the holder's root.
    fn inside(&self, path: &Path) -> PathBuf {
        let relative = path.strip_prefix("/").expect("an absolute path");
        PathBuf::from(format!("/proc/{}/root", self.holder.0.id())).join(relative)
    }

    fn view(&self) -> PathBuf {
        self.inside(&self.dir)
    }

    /// `pickfleet ARGS…` inside the namespace, in the repository root (entering a mount
    /// namespace moves the working directory to its root unless told otherwise).
    fn pickfleet(&self, args: &[String]) -> Fleet {
        let mut command = Command::new("nsenter");
        let wd = format!("--wd={}", pickfleet_tests::repo_root().display());
        command
            .args(["--target", &self.holder.0.id().to_string(), "--mount", &wd, "--"])
            .arg(pickfleet_tests::pickfleet_bin())
            .args(args);
        Fleet::spawn(command)
    }

    fn free_bytes(&self) -> u64 {
        let path = std::ffi::CString::new(self.view().as_os_str().as_encoded_bytes())
            .expect("no NUL in the path");
        // SAFETY: statvfs fills the zeroed struct from a valid NUL-terminated path.
        unsafe {
            let mut stat: libc::statvfs = std::mem::zeroed();
            assert_eq!(libc::statvfs(path.as_ptr(), &mut stat), 0, "statvfs");
            stat.f_bavail * stat.f_frsize
        }
    }
}

/// The `ckpt-*` folders (sorted) and every other entry starting with `.`.
fn listing(dir: &Path) -> (Vec<PathBuf>, Vec<String>) {
    let mut ckpts = Vec::new();
    let mut hidden = Vec::new();
    for entry in std::fs::read_dir(dir).expect("read checkpoint.dir").filter_map(Result::ok) {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with("ckpt-") {
            ckpts.push(entry.path());
        } else if name.starts_with('.') {
            hidden.push(name);
        }
    }
    ckpts.sort();
    (ckpts, hidden)
}

fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .expect("read a checkpoint")
        .filter_map(Result::ok)
        .map(|e| e.metadata().map(|m| m.len()).unwrap_or(0))
        .sum()
}

fn failures(url: &str) -> f64 {
    http_get(url)
        .ok()
        .and_then(|(_, body)| {
            metric_value(&body, "pickfleet_learner_checkpoint_failures_total{kind=\"disk_full\"}")
        })
        .unwrap_or(0.0)
}

fn fleet_args(dir: &Path, resume: bool) -> Vec<String> {
    let extra = [
        "learner.total_env_steps=0".to_string(),
        // By time only, so the test has seconds between the first save and the second.
        "checkpoint.every_updates=0".to_string(),
        "checkpoint.every_secs=4".to_string(),
        "checkpoint.keep=2".to_string(),
    ];
    let mut args = launch_args(dir, "shm", 1, &extra);
    if resume {
        args.push("--resume".into());
    }
    args
}

#[test]
fn a_full_checkpoint_disk_keeps_the_learner_training_and_resume_works_once_space_is_freed() {
    let root = tempfile::tempdir().expect("tempdir");
    let dir = root.path().join("ckpt");
    let disk = PrivateTmpfs::mount(&dir, 64 << 20);
    let view = disk.view();
    let minute = Duration::from_secs(60);

    let fleet = disk.pickfleet(&fleet_args(&dir, false));
    let learner = fleet.metrics_url("learner", minute);
    let deadline = Instant::now() + 2 * minute;
    let first = loop {
        if let Some(ckpt) = listing(&view).0.first().filter(|c| c.join("MANIFEST.json").is_file()) {
            break ckpt.clone();
        }
        assert!(Instant::now() < deadline, "no first checkpoint within 2 minutes");
        std::thread::sleep(Duration::from_millis(20));
    };
    // Room for half a checkpoint more: the next save runs out of space.
    let size = folder_bytes(&first);
    let filler = view.join("filler");
    let fill = disk.free_bytes().saturating_sub(size / 2);
    std::fs::write(&filler, vec![0u8; fill as usize]).expect("write the filler");
    eprintln!("checkpoint of {size} bytes; {} bytes left on the tmpfs", disk.free_bytes());

    let deadline = Instant::now() + 2 * minute;
    while failures(&learner) < 1.0 {
        assert!(Instant::now() < deadline, "no failed save counted within 2 minutes");
        std::thread::sleep(Duration::from_millis(100));
    }
    let steps_at_first_failure = scrape(&learner, "pickfleet_learner_env_steps_total");
    let updates_at_first_failure = scrape(&learner, "pickfleet_learner_updates_total");
    while failures(&learner) < 2.0 {
        assert!(Instant::now() < deadline, "no second failed save within 2 minutes");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        scrape(&learner, "pickfleet_learner_env_steps_total") > steps_at_first_failure
            && scrape(&learner, "pickfleet_learner_updates_total") > updates_at_first_failure,
        "training did not go on after the failed save"
    );
    // Between saves nothing but the first checkpoint and the filler is there.
    let clean = (0..20).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        let (ckpts, hidden) = listing(&view);
        ckpts == [first.clone()] && hidden.is_empty()
    });
    assert!(clean, "checkpoint.dir holds {:?}", listing(&view));
    fleet.interrupt();
    let (status, _, log) = fleet.wait_with_log(2 * minute);
    assert!(status.success(), "launch did not stop cleanly: {status}");
    let logged: Vec<&String> =
        log.iter().filter(|l| l.contains("not written (disk_full)")).collect();
    assert_eq!(logged.len(), 1, "the failure is logged once: {logged:?}");
    assert!(logged[0].contains("No space left on device"), "{}", logged[0]);
    assert!(
        !log.iter().any(|l| l.contains("learner restarted") || l.contains("learner exited (")),
        "the learner was restarted or exited early"
    );
    let (ckpts, hidden) = listing(&view);
    assert_eq!((ckpts, hidden), (vec![first.clone()], vec![]), "after the stop");

    // Space freed; a stale temporary of a process long gone, as a crash mid-save leaves it.
    std::fs::remove_file(&filler).expect("remove the filler");
    let stale = view.join(".tmp-ckpt-00000000000000000999-4999999");
    std::fs::create_dir(&stale).expect("plant a stale temporary");
    std::fs::write(stale.join("weights.safetensors"), b"half a file").expect("write into it");
    let resumed = disk.pickfleet(&fleet_args(&dir, true));
    let from = resumed.wait_for_line("resumed from", minute);
    let first_name = first.file_name().expect("a name").to_string_lossy().into_owned();
    assert!(from.contains(&first_name), "did not resume from {first_name}: {from}");
    resumed.wait_for_line("cleaned up", minute);
    let deadline = Instant::now() + 2 * minute;
    while listing(&view).0.last() == Some(&first) {
        assert!(Instant::now() < deadline, "no new checkpoint after the resume");
        std::thread::sleep(Duration::from_millis(100));
    }
    resumed.interrupt();
    let (status, _) = resumed.wait(2 * minute);
    assert!(status.success(), "the resumed launch did not stop cleanly: {status}");
    let (ckpts, hidden) = listing(&view);
    assert!(ckpts.len() >= 2 && ckpts.last() != Some(&first), "{ckpts:?}");
    assert!(hidden.is_empty(), "left behind: {hidden:?}");
}
