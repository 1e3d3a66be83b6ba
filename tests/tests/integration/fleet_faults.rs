//! The fleet survives what happens to real fleets: an actor or the learner killed with SIGKILL,
//! a damaged checkpoint, garbage on the transport.

use crate::fleet_support::{latest_state, launch_args, wait_until};
use pickfleet_tests::{Fleet, process_alive, scrape, send_signal};
use std::time::{Duration, Instant};

const MINUTE: Duration = Duration::from_secs(60);

fn endless_fleet(dir: &std::path::Path, actors: usize) -> Fleet {
    let extra = [
        "learner.total_env_steps=0".to_string(),
        "checkpoint.every_updates=3".to_string(),
        "checkpoint.keep=3".to_string(),
    ];
    Fleet::start(&launch_args(dir, "shm", actors, &extra))
}

fn stop(fleet: Fleet) {
    fleet.interrupt();
    let (status, _) = fleet.wait(Duration::from_secs(90));
    assert!(status.success(), "launch did not stop cleanly after Ctrl-C: {status}");
}

#[test]
fn a_killed_actor_is_restarted_within_5_s_and_learning_goes_on() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fleet = endless_fleet(dir.path(), 2);
    let learner = fleet.metrics_url("learner", MINUTE);
    let updates = || scrape(&learner, "pickfleet_learner_updates_total");
    wait_until("first updates", 2 * MINUTE, || updates() >= 2.0);

    let victim = fleet.pid_of("actor-0").expect("actor-0 pid");
    let killed_at = Instant::now();
    send_signal(victim, libc::SIGKILL);
    fleet.wait_for_line("actor-0 restarted", Duration::from_secs(5));
    assert!(
        killed_at.elapsed() <= Duration::from_secs(5),
        "restart took {:?}",
        killed_at.elapsed()
    );
    let replacement = fleet.pid_of("actor-0").expect("new pid");
    assert_ne!(replacement, victim);
    assert!(process_alive(replacement));

    let before = updates();
    wait_until("updates after the restart", 2 * MINUTE, || updates() > before);
    stop(fleet);
}

#[test]
fn a_killed_learner_resumes_from_its_checkpoint_and_actors_carry_on() {
    let dir = tempfile::tempdir().expect("tempdir");
    let fleet = endless_fleet(dir.path(), 2);
    let learner = fleet.metrics_url("learner", MINUTE);
    wait_until("a checkpoint", 2 * MINUTE, || latest_state(dir.path()).is_some());
    let actors: Vec<u32> =
        ["actor-0", "actor-1"].iter().map(|a| fleet.pid_of(a).expect("actor pid")).collect();
    let version_before = scrape(&learner, "pickfleet_learner_weight_version");

    let victim = fleet.pid_of("learner").expect("learner pid");
    let skip = fleet.log().len();
    send_signal(victim, libc::SIGKILL);
    let (at, resumed) = fleet.wait_for_line_after(skip, "resumed from", MINUTE);
    let version: u64 = resumed
        .rsplit("(version ")
        .next()
        .and_then(|v| v.trim_end_matches(')').parse().ok())
        .expect("resumed version");
    assert!(version >= 3, "resumed at version {version}: {resumed}");
    assert!(version as f64 <= version_before + 3.0);

    // The new learner's metrics endpoint, and its version rising past the checkpoint's: the
    // actors (the same processes) deliver to it.
    let (_, line) = fleet.wait_for_line_after(skip, "learner metrics at http://", MINUTE);
    let url = line[line.find("http://").expect("url")..].trim().to_string();
    wait_until("updates after the learner's restart", 2 * MINUTE, || {
        scrape(&url, "pickfleet_learner_weight_version") > version as f64 + 1.0
    });
    for (name, pid) in ["actor-0", "actor-1"].iter().zip(&actors) {
        assert_eq!(fleet.pid_of(name), Some(*pid), "{name} was restarted");
        assert!(process_alive(*pid), "{name} died");
    }
    assert!(at > skip);
    stop(fleet);
}

#[test]
fn a_damaged_checkpoint_is_detected_and_the_previous_one_used() {
    let dir = tempfile::tempdir().expect("tempdir");
    let first = Fleet::start(&launch_args(
        dir.path(),
        "shm",
        1,
        &["learner.total_env_steps=64".to_string(), "checkpoint.every_updates=2".to_string()],
    ));
    let (status, _) = first.wait(Duration::from_secs(180));
    assert!(status.success());
    let mut ckpts: Vec<_> = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("ckpt-")))
        .collect();
    ckpts.sort();
    assert!(ckpts.len() >= 2, "{ckpts:?}");
    let newest = ckpts.last().expect("newest");
    std::fs::write(newest.join("weights.safetensors"), b"not a safetensors file").expect("damage");
    let previous = ckpts[ckpts.len() - 2].file_name().expect("name").to_string_lossy().into_owned();

    let mut args = launch_args(dir.path(), "shm", 1, &["learner.total_env_steps=96".to_string()]);
    args.push("--resume".into());
    let second = Fleet::start(&args);
    second.wait_for_line("skipped damaged checkpoint", MINUTE);
    let resumed = second.wait_for_line("resumed from", MINUTE);
    assert!(resumed.contains(&previous), "did not resume from {previous}: {resumed}");
    let (status, _) = second.wait(Duration::from_secs(180));
    assert!(status.success());
}

#[test]
fn garbage_on_the_transport_is_dropped_and_counted_and_nothing_crashes() {
    use pickfleet_transport::TransportMetrics;
    use pickfleet_transport_all::TransportFactory;
    let dir = tempfile::tempdir().expect("tempdir");
    let args = launch_args(dir.path(), "shm", 1, &["learner.total_env_steps=0".to_string()]);
    let fleet = Fleet::start(&args);
    let learner = fleet.metrics_url("learner", MINUTE);
    wait_until("first updates", 2 * MINUTE, || {
        scrape(&learner, "pickfleet_learner_updates_total") >= 1.0
    });

    // An intruder on the fleet's own services: the same config as the fleet's processes.
    let overrides: Vec<String> =
        args.windows(2).filter(|w| w[0] == "--set").map(|w| w[1].clone()).collect();
    let smoke = pickfleet_tests::repo_root().join("config/smoke.toml");
    let mut config = pickfleet_config::load(Some(&smoke), &overrides).expect("config");
    config.transport.backend = pickfleet_config::TransportBackend::Shm;
    let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
    let mut intruder = factory.actor(3).expect("intruder endpoint");
    // Joined like an actor: it has seen the learner's weights, so it is connected both ways.
    intruder.recv_weights(None, MINUTE).expect("receive weights").expect("the learner's weights");
    let mut garbage = vec![0u8; 4096];
    for (i, byte) in garbage.iter_mut().enumerate() {
        *byte = (i * 31 % 251) as u8;
    }
    let decode_errors = || {
        pickfleet_tests::http_get(&learner)
            .map(|(_, body)| {
                body.lines()
                    .filter(|l| l.starts_with("pickfleet_transport_decode_errors_total{"))
                    .filter_map(|l| l.rsplit(' ').next().and_then(|v| v.parse::<f64>().ok()))
                    .sum::<f64>()
            })
            .unwrap_or(0.0)
    };
    // Garbage until the learner has counted some: a busy learner takes frames at its own pace
    // (back-pressure is real), so a send may time out and is then simply tried again.
    let deadline = Instant::now() + 3 * MINUTE;
    let mut n = 0u8;
    while decode_errors() < 1.0 {
        assert!(Instant::now() < deadline, "no decode errors counted within 3 minutes");
        garbage[0] = n;
        n = n.wrapping_add(1);
        match intruder.send_frame(&garbage) {
            Ok(()) | Err(pickfleet_transport::TransportError::SendTimeout { .. }) => {}
            Err(e) => panic!("send garbage: {e:?}"),
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let before = scrape(&learner, "pickfleet_learner_updates_total");
    wait_until("updates after the garbage", 2 * MINUTE, || {
        scrape(&learner, "pickfleet_learner_updates_total") > before
    });
    drop(intruder);
    stop(fleet);
}
