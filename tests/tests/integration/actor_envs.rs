//! A multi-env actor in one process on the `mem` transport: its environments' episodes do not
//! depend on how many threads step them (`actor.env_threads`), and with sampled labels its
//! chunks carry the cells labelled.

use pickfleet_config::{Config, TransportBackend};
use pickfleet_learner::admission::{Admission, Admitted, learner_spec};
use pickfleet_tests::repo_root;
use pickfleet_transport::TransportMetrics;
use pickfleet_transport::wire::TrajectoryChunk;
use pickfleet_transport_all::TransportFactory;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The chunks one actor with `envs` environments on `env_threads` threads sends in its first
/// `steps` env steps, in the order they arrive (`extra`: more `--set` assignments).
fn chunks_of_one_actor(
    envs: usize,
    env_threads: usize,
    steps: u64,
    extra: &[&str],
) -> Vec<TrajectoryChunk> {
    let dir = tempfile::tempdir().unwrap();
    let mut sets = vec![
        format!("actor.envs={envs}"),
        format!("actor.env_threads={env_threads}"),
        "actor.chunk_steps=3".to_string(),
        format!("checkpoint.dir={:?}", dir.path().join("checkpoints").display().to_string()),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    let mut config: Config =
        pickfleet_config::load(Some(&repo_root().join("config/smoke.toml")), &sets).unwrap();
    config.transport.backend = TransportBackend::Mem;
    config.transport.max_actors = 1;
    config.policy.cods_weights = pickfleet_learner::process::resolve_cods_weights(&config).unwrap();
    let spec = pickfleet_nets::PolicySpec::from_config(&config);
    let net =
        pickfleet_nets::PolicyNet::new(spec, &config.policy.cods_weights, tch::Device::Cpu, 7)
            .unwrap();
    let peer_spec = learner_spec(&net, &config.sim);
    let weights = pickfleet_learner::broadcast::weights_message(&net, 1).unwrap();
    let factory = TransportFactory::new(&config.transport, TransportMetrics::unregistered());
    let mut learner = factory.learner().unwrap();
    let mut transport = factory.actor(0).unwrap();
    learner.publish_weights(&weights).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let taker = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut admission = Admission::new(peer_spec, TransportMetrics::unregistered());
            let mut chunks = Vec::new();
            // After `stop`, until a wait finds the queue empty: the actor's last chunks are
            // queued by the time `run` returns.
            loop {
                let stopping = stop.load(Ordering::Relaxed);
                let mut answers = Vec::new();
                let got =
                    learner.recv_with(Duration::from_millis(20), &mut |incoming| match admission
                        .admit(incoming)
                    {
                        Admitted::Answer(answer) => answers.push(answer),
                        Admitted::Chunk(view) => chunks.push(view.to_owned()),
                        Admitted::Dropped => panic!("a chunk of this actor was dropped"),
                    });
                let got = got.unwrap();
                for answer in &answers {
                    learner.send_control(answer).unwrap();
                }
                if stopping && !got {
                    break;
                }
            }
            chunks
        })
    };
    let mut actor = pickfleet_actor::process::build(&config, 0).unwrap();
    let never = AtomicBool::new(false);
    actor.run(transport.as_mut(), &never, Some(steps)).unwrap();
    drop(actor);
    drop(transport);
    stop.store(true, Ordering::Relaxed);
    taker.join().unwrap()
}

#[test]
fn a_multi_env_actors_chunks_are_the_same_on_one_thread_and_on_three() {
    let (envs, steps) = (4, 24);
    let one = chunks_of_one_actor(envs, 1, steps, &[]);
    let three = chunks_of_one_actor(envs, 3, steps, &[]);
    let recorded: usize = one.iter().map(TrajectoryChunk::len).sum();
    assert!(recorded >= steps as usize, "{recorded} steps in {} chunks", one.len());
    assert!(one.len() >= 2 * envs, "{} chunks", one.len());
    assert_eq!(one.len(), three.len());
    for (i, (a, b)) in one.iter().zip(&three).enumerate() {
        assert!(a == b, "chunk {i} differs");
    }
}

#[test]
fn with_sampled_labels_each_step_labels_its_top_cells_and_a_sample_the_same_on_any_threads() {
    let (envs, steps) = (2, 12);
    let sets = ["sim.num_objects=6", "sim.grasp.label_top=3", "sim.grasp.label_sample=2"];
    let one = chunks_of_one_actor(envs, 1, steps, &sets);
    let (mut steps_seen, mut with_unsafe) = (0, 0);
    for chunk in &one {
        let cells = (chunk.dims.map_width * chunk.dims.map_height) as usize;
        assert_eq!(chunk.labelled.len(), chunk.valid.len(), "a label sample in every chunk");
        for s in 0..chunk.len() {
            let range = s * cells..(s + 1) * cells;
            let count = |flags: &[bool]| flags[range.clone()].iter().filter(|f| **f).count();
            let (valid, labelled, sampled) =
                (count(&chunk.valid), count(&chunk.labelled), count(&chunk.sampled));
            // Three top cells and two sampled ones, or every valid cell when there are fewer.
            assert_eq!(labelled, valid.min(5), "step {s}: {valid} valid cells");
            assert_eq!(sampled, valid.saturating_sub(3).min(2), "step {s}");
            let unsafe_labelled = range.clone().filter(|&i| chunk.labelled[i] && !chunk.safe[i]);
            with_unsafe += usize::from(unsafe_labelled.count() > 0);
            steps_seen += 1;
        }
    }
    assert!(steps_seen >= steps as usize && with_unsafe > 0, "{steps_seen} steps, {with_unsafe}");
    // The sample comes from each episode's seed: the same chunks on two threads.
    assert!(one == chunks_of_one_actor(envs, 2, steps, &sets), "the chunks differ on 2 threads");
}

#[test]
fn bench_actor_reports_every_k_with_where_its_steps_went() {
    let out = pickfleet_tests::pickfleet(&[
        "bench",
        "actor",
        "--config",
        "config/smoke.toml",
        "--envs",
        "1,2",
        "--steps",
        "6",
        "--warm-up-steps",
        "2",
        "--rounds",
        "1",
        "--set",
        "actor.env_threads=2",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = pickfleet_tests::last_json(&out);
    assert_eq!(report["env_threads"], 2);
    let results = report["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    for (row, k) in results.iter().zip([1, 2]) {
        assert_eq!(row["envs"], k);
        assert!(row["env_steps_per_s_median"].as_f64().unwrap() > 0.0, "{row}");
        let parts = &row["ms_per_env_step_median"];
        for part in ["inference", "env_steps", "resets", "transport", "physics", "labels"] {
            assert!(parts[part].as_f64().unwrap() >= 0.0, "{part}: {row}");
        }
        // Physics and labels are parts of the environments' steps and episode starts (medians
        // of one round: the round's own values).
        let of = |part: &str| parts[part].as_f64().unwrap();
        assert!(of("physics") + of("labels") <= of("env_steps") + of("resets") + 1e-6, "{row}");
        assert!(
            parts["inference"].as_f64().unwrap() > 0.0
                && parts["env_steps"].as_f64().unwrap() > 0.0
        );
    }
}
