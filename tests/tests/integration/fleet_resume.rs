//! Exact resume: a deterministic (`learner.lockstep`) single-actor fleet stopped with Ctrl-C and
//! resumed with `--resume`, or whose learner is killed and restarted by the supervisor, ends with
//! the same weights and optimizer state, byte for byte, as the same fleet run straight through.

use crate::fleet_support::{latest_state, launch_args, newest_checkpoint};
use pickfleet_tests::Fleet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const TOTAL_ENV_STEPS: u64 = 48;

fn lockstep_fleet(dir: &Path, resume: bool) -> Fleet {
    let extra = [
        "learner.lockstep=true".to_string(),
        format!("learner.total_env_steps={TOTAL_ENV_STEPS}"),
        "checkpoint.keep=3".to_string(),
    ];
    let mut args = launch_args(dir, "shm", 1, &extra);
    if resume {
        args.push("--resume".into());
    }
    Fleet::start(&args)
}

fn run_to_end(fleet: Fleet) {
    let (status, _) = fleet.wait(Duration::from_secs(300));
    assert!(status.success(), "launch failed: {status}");
}

fn final_checkpoint(dir: &Path) -> PathBuf {
    newest_checkpoint(dir).expect("a checkpoint")
}

fn read(path: PathBuf) -> Vec<u8> {
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn a_lockstep_run_stopped_and_resumed_ends_with_the_weights_of_an_uninterrupted_one() {
    let straight = tempfile::tempdir().expect("tempdir");
    run_to_end(lockstep_fleet(straight.path(), false));
    let end = latest_state(straight.path()).expect("final state");
    let final_version = end["version"].as_u64().expect("version");
    assert!(end["env_steps"].as_u64().expect("env_steps") >= TOTAL_ENV_STEPS, "{end}");
    assert!(final_version >= 8, "too few updates to interrupt in between: {end}");

    let interrupted = tempfile::tempdir().expect("tempdir");
    let fleet = lockstep_fleet(interrupted.path(), false);
    let deadline = Instant::now() + Duration::from_secs(180);
    while latest_state(interrupted.path()).and_then(|s| s["version"].as_u64()).unwrap_or(0) < 4 {
        assert!(Instant::now() < deadline, "no checkpoint at version 4 within 180 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    fleet.interrupt();
    run_to_end(fleet);
    let stopped_at = latest_state(interrupted.path()).expect("state at the stop");
    let stopped_version = stopped_at["version"].as_u64().expect("version");
    assert!(stopped_version < final_version, "the run ended before it was interrupted");

    run_to_end(lockstep_fleet(interrupted.path(), true));
    let (a, b) = (final_checkpoint(straight.path()), final_checkpoint(interrupted.path()));
    let resumed_end = latest_state(interrupted.path()).expect("final state");
    assert_eq!(resumed_end["version"], end["version"], "{resumed_end} vs {end}");
    assert_eq!(resumed_end["env_steps"], end["env_steps"], "{resumed_end} vs {end}");
    for file in ["weights.safetensors", "optimizer.safetensors"] {
        assert!(
            read(a.join(file)) == read(b.join(file)),
            "{file} differs between the uninterrupted run and the one stopped at version \
             {stopped_version} and resumed"
        );
    }
}

#[test]
fn a_lockstep_learner_killed_mid_run_resumes_to_the_same_weights() {
    let straight = tempfile::tempdir().expect("tempdir");
    run_to_end(lockstep_fleet(straight.path(), false));
    let end = latest_state(straight.path()).expect("final state");

    // SIGKILL the learner at any point: the supervisor restarts it from its last checkpoint (one
    // per update in lockstep); a chunk it took but had not trained on is lost, and the actor,
    // which is not restarted, sends it again.
    let crashed = tempfile::tempdir().expect("tempdir");
    let fleet = lockstep_fleet(crashed.path(), false);
    let learner = fleet.metrics_url("learner", Duration::from_secs(60));
    let deadline = Instant::now() + Duration::from_secs(180);
    while pickfleet_tests::scrape(&learner, "pickfleet_learner_weight_version") < 5.0 {
        assert!(Instant::now() < deadline, "no version 5 within 180 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = fleet.pid_of("learner").expect("learner pid");
    pickfleet_tests::send_signal(pid, libc::SIGKILL);
    fleet.wait_for_line("learner restarted", Duration::from_secs(30));
    run_to_end(fleet);
    let (a, b) = (final_checkpoint(straight.path()), final_checkpoint(crashed.path()));
    let crashed_end = latest_state(crashed.path()).expect("final state");
    assert_eq!(crashed_end["version"], end["version"], "{crashed_end} vs {end}");
    for file in ["weights.safetensors", "optimizer.safetensors"] {
        assert!(
            read(a.join(file)) == read(b.join(file)),
            "{file} differs between the uninterrupted run and the one whose learner was killed"
        );
    }
}
