//! A fleet with an evaluator prints status lines with the evaluator's numbers, and Ctrl-C stops
//! it cleanly: every process exits 0, nothing is reported as an error, the learner leaves a
//! checkpoint (an update in progress may be abandoned). The time bound is loose on purpose (a
//! busy CI machine); docs/pipeline.md has the measured stop times.

use crate::fleet_support::{free_port_run, latest_state, launch_args};
use pickfleet_tests::Fleet;
use std::time::{Duration, Instant};

#[test]
fn ctrl_c_stops_a_fleet_with_an_evaluator_cleanly_after_status_lines() {
    let dir = tempfile::tempdir().expect("tempdir");
    let extra = [
        "learner.total_env_steps=0".to_string(),
        "fleet.evaluators=1".to_string(),
        "fleet.status_every_secs=1".to_string(),
        format!("metrics.port={}", free_port_run(6)),
    ];
    let fleet = Fleet::start(&launch_args(dir.path(), "shm", 2, &extra));
    // The first evaluation can come before both actors are up; wait for one after.
    let line = fleet.wait_for_line("actors 2/2 | eval v", Duration::from_secs(180));
    assert!(line.contains("status: ") && line.contains("test-3: completion"), "{line}");
    assert!(line.contains("actors 2/2"), "{line}");
    assert!(fleet.log().iter().any(|l| l.contains("evaluator 0: version")));
    assert!(fleet.log().iter().any(|l| l.contains("evaluator at nice ")), "not reniced");

    let started = Instant::now();
    fleet.interrupt();
    let (status, _, log) = fleet.wait_with_log(Duration::from_secs(60));
    let took = started.elapsed();
    let text = log.join("\n");
    assert!(status.success(), "launch exited with {status}:\n{text}");
    assert!(took < Duration::from_secs(30), "the fleet took {took:?} to stop:\n{text}");
    for name in ["learner", "actor-0", "actor-1", "evaluator-0"] {
        assert!(
            log.iter().any(|l| l.contains(&format!("{name} stopped (exit code 0)"))),
            "{name} did not exit 0:\n{text}"
        );
    }
    // smoke.toml asks for an untrained CODs stream: every process warns about that, as it must.
    let expected = |l: &str| l.contains("frozen CODs stream is UNTRAINED");
    let problem = |l: &str| l.to_lowercase().contains("error") || l.contains(" WARN ");
    let bad: Vec<&String> = log.iter().filter(|l| problem(l) && !expected(l)).collect();
    assert!(bad.is_empty(), "an orderly stop reported problems: {bad:#?}");
    let state = latest_state(dir.path()).expect("a final checkpoint");
    assert_eq!(state["version"], state["updates"], "{state}");
}
