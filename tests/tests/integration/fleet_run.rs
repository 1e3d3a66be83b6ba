//! A real fleet — `pickfleet launch` with a learner and two actor processes — runs, updates and
//! checkpoints on shared memory, on zenoh peer to peer and through a zenoh router; a bad config stops it before anything starts; its
//! learning curve and evaluations land in the checkpoint folder for `pickfleet plot`.

use crate::fleet_support::{free_port, latest_state, launch_args};
use pickfleet_metrics::curve;
use pickfleet_tests::{ChildGuard, Fleet, pickfleet_bin, repo_root};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn two_actor_fleet_trains_and_checkpoints(transport: &str, sets: &[String]) {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut extra = vec!["learner.total_env_steps=96".to_string()];
    extra.extend_from_slice(sets);
    let mut args = launch_args(dir.path(), transport, 2, &extra);
    args.push("--json".into());
    let fleet = Fleet::start(&args);
    for who in ["learner", "actor 0", "actor 1"] {
        fleet.metrics_url(who, Duration::from_secs(60));
    }
    let (status, stdout) = fleet.wait(Duration::from_secs(240));
    assert!(status.success(), "launch failed: {status}");
    let summary: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("JSON line")).expect("JSON");
    assert_eq!(summary["outcome"], "finished");
    let state = latest_state(dir.path()).expect("a checkpoint was written");
    let updates = state["updates"].as_u64().expect("updates");
    // Batches are whole chunks of at least learner.batch_steps (8) steps; lagging chunks drop.
    assert!(updates >= 3, "only {updates} updates: {state}");
    assert!(state["env_steps"].as_u64().expect("env_steps") >= 96, "{state}");
    assert_eq!(state["version"], state["updates"], "one weights version per update");
}

#[test]
fn two_actor_fleet_on_shared_memory() {
    two_actor_fleet_trains_and_checkpoints("shm", &[]);
}

#[test]
fn two_actor_fleet_on_zenoh() {
    two_actor_fleet_trains_and_checkpoints("zenoh", &[]);
}

/// The same fleet with the learner and both actors as zenoh clients of a router (zenoh's own
/// routing, as `zenohd` runs it: `transport-peer router`), so every Hello, chunk and weights
/// broadcast crosses it. A chunk reaches the learner only with the stream number its put
/// carries as an attachment (one without is refused), so the fleet trains only if the router
/// forwards attachments.
#[test]
fn two_actor_fleet_through_a_zenoh_router() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut router = ChildGuard::spawn(
        Command::new(env!("CARGO_BIN_EXE_transport-peer"))
            .args(["router", &endpoint])
            .stdout(Stdio::piped()),
    )
    .expect("start transport-peer router");
    let mut line = String::new();
    let stdout = router.0.stdout.take().expect("router stdout");
    BufReader::new(stdout).read_line(&mut line).expect("router output");
    assert!(line.starts_with("router listening"), "router said {line:?}");
    let clients = [
        "transport.zenoh.mode=\"client\"".to_string(),
        format!("transport.zenoh.connect=[\"{endpoint}\"]"),
        "transport.zenoh.listen=[]".to_string(),
    ];
    two_actor_fleet_trains_and_checkpoints("zenoh", &clients);
}

#[test]
fn a_bad_config_is_refused_before_any_process_starts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let extra = ["fleet.actorz=3".to_string()];
    let out = std::process::Command::new(pickfleet_bin())
        .args(launch_args(dir.path(), "shm", 2, &extra))
        .current_dir(repo_root())
        .output()
        .expect("run launch");
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("unknown config key `fleet.actorz`"), "{stderr}");
    assert!(!stderr.contains("started, pid"), "a process started: {stderr}");
    assert!(std::fs::read_dir(dir.path()).expect("dir").next().is_none(), "files were written");
}

/// The fleet's learning curve: the learner's `curve.csv` (a row per update, from the first
/// weights' point) and the evaluator's `eval.csv` in the checkpoint folder, which `pickfleet
/// plot` joins by weights version.
#[test]
fn a_fleet_writes_its_curve_and_evaluations_and_plot_draws_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let extra = ["learner.total_env_steps=0".to_string(), "fleet.evaluators=1".to_string()];
    let fleet = Fleet::start(&launch_args(dir.path(), "shm", 1, &extra));
    let evals = dir.path().join(curve::EVAL_FILE);
    let deadline = Instant::now() + Duration::from_secs(180);
    // Two evaluations: the first weights' and one of a trained version.
    while curve::read_eval_csv(&evals).map_or(0, |rows| rows.len()) < 2 {
        assert!(Instant::now() < deadline, "the evaluator wrote no second evaluation in 180 s");
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = fleet.log().join("\n");
    assert!(
        log.contains("1 greedy episodes on test-3 of the validation set (seeds 1000000000…)"),
        "eval.greedy and the default eval.set reach the evaluator:\n{log}"
    );
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "launch failed: {status}");

    let points = curve::read_csv(&dir.path().join(curve::CURVE_FILE)).expect("curve.csv");
    let updates: Vec<u64> = points.iter().map(|p| p.updates).collect();
    let last = latest_state(dir.path()).expect("final checkpoint");
    assert_eq!(updates, (0..=last["updates"].as_u64().expect("updates")).collect::<Vec<_>>());
    assert!(points[1..].iter().all(|p| p.policy_loss.is_some_and(f64::is_finite)));
    assert!(points.windows(2).all(|w| w[0].env_steps <= w[1].env_steps), "{points:?}");
    let rows = curve::read_eval_csv(&evals).expect("eval.csv");
    assert!(rows.iter().all(|r| r.cell() == "test-3" && r.episodes == 1), "{rows:?}");
    let joined = curve::with_evaluations(points, &rows, "test-3");
    assert!(joined.iter().filter(|p| p.eval_completion.is_some()).count() >= 2, "{joined:?}");

    let plot = |cell: &str| {
        std::process::Command::new(pickfleet_bin())
            .args(["plot", "--run", &format!("fleet={}", dir.path().display()), "--cell", cell])
            .arg("--out")
            .arg(dir.path().join("curves.png"))
            .output()
            .expect("run plot")
    };
    let drawn = plot("test-3");
    assert!(drawn.status.success(), "{}", String::from_utf8_lossy(&drawn.stderr));
    assert_eq!(&std::fs::read(dir.path().join("curves.png")).expect("png")[1..4], b"PNG");
    let refused = plot("novel-30");
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && stderr.contains("no evaluation of --cell novel-30"));
}
