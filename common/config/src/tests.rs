//! Tests of the config loader: defaults, files, overrides and every kind of refusal.

use super::*;
use std::path::PathBuf;

fn repo_file(name: &str) -> PathBuf {
    // At run time (cargo sets it for tests), not `env!`: a build folder shared by checkouts at
    // other paths keeps the compile-time value of whichever checkout built this crate.
    PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("run by cargo test"))
        .join("../..")
        .join(name)
}

fn keys_of(value: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    if let toml::Value::Table(table) = value {
        for (key, child) in table {
            let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
            if child.is_table() {
                keys_of(child, &path, out);
            } else {
                out.push(path);
            }
        }
    }
}

#[test]
fn default_toml_spells_out_every_builtin_default() {
    let path = repo_file("config/default.toml");
    let from_file = load(Some(&path), &[]).expect("config/default.toml loads");
    assert_eq!(
        from_file,
        Config::default(),
        "config/default.toml differs from the built-in defaults"
    );

    let text = std::fs::read_to_string(&path).expect("read default.toml");
    let mut in_file = Vec::new();
    keys_of(&toml::from_str(&text).expect("toml"), "", &mut in_file);
    let mut builtin = Vec::new();
    keys_of(&toml::Value::try_from(Config::default()).expect("serialize"), "", &mut builtin);
    in_file.sort();
    builtin.sort();
    let missing: Vec<_> = builtin.iter().filter(|k| !in_file.contains(k)).collect();
    assert!(missing.is_empty(), "config/default.toml lacks keys {missing:?}");
}

#[test]
fn every_shipped_config_file_loads() {
    for name in
        ["config/default.toml", "config/smoke.toml", "config/paper.toml", "config/bench.toml"]
    {
        let path = repo_file(name);
        if name == "config/paper.toml" && !path.exists() {
            continue;
        }
        load(Some(&path), &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn overrides_apply_in_order_and_parse_toml_values() {
    let overrides = [
        "sim.num_objects=20".to_string(),
        "sim.num_objects=30".to_string(),
        "sim.camera.fov_deg=45.5".to_string(),
        "checkpoint.dir=/tmp/x y".to_string(),
        "metrics.bind=\"0.0.0.0\"".to_string(),
    ];
    let config = load(None, &overrides).expect("loads");
    assert_eq!(config.sim.num_objects, 30);
    assert_eq!(config.sim.camera.fov_deg, 45.5);
    assert_eq!(config.checkpoint.dir, PathBuf::from("/tmp/x y"));
    assert_eq!(config.metrics.bind, "0.0.0.0");
}

#[test]
fn unknown_key_in_a_file_is_named_with_the_file() {
    let err = load_str("[sim]\nnum_objetcs = 3\n", "my.toml", &[]).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, ConfigError::UnknownKey { .. }), "{err:?}");
    assert!(text.contains("`sim.num_objetcs`") && text.contains("my.toml"), "{text}");
    assert!(!text.contains('\n'), "one line: {text}");
}

#[test]
fn unknown_top_level_section_is_named() {
    let err = load_str("[simm]\nx = 1\n", "f.toml", &[]).unwrap_err();
    assert!(err.to_string().contains("`simm`"), "{err}");
}

#[test]
fn unknown_key_from_set_names_the_argument() {
    let err = load(None, &["sim.camera.zoom=2".to_string()]).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("`sim.camera.zoom`") && text.contains("--set sim.camera.zoom=2"),
        "{text}"
    );
}

#[test]
fn ill_typed_value_is_refused_naming_the_key() {
    let err = load(None, &["sim.num_objects=many".to_string()]).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, ConfigError::BadValue { .. }), "{err:?}");
    assert!(text.contains("`sim.num_objects`") && text.contains("--set"), "{text}");

    let err = load_str("[sim.camera]\nresolution = -4\n", "neg.toml", &[]).unwrap_err();
    assert!(
        err.to_string().contains("`sim.camera.resolution`") && err.to_string().contains("neg.toml"),
        "{err}"
    );
}

#[test]
fn out_of_range_value_is_refused_naming_the_key() {
    let err = load(None, &["sim.num_objects=0".to_string()]).unwrap_err();
    assert!(matches!(err, ConfigError::OutOfRange { .. }), "{err:?}");
    assert!(err.to_string().contains("`sim.num_objects`"), "{err}");
    let err = load(None, &["metrics.bind=localhost".to_string()]).unwrap_err();
    assert!(err.to_string().contains("`metrics.bind`"), "{err}");
}

#[test]
fn lockstep_needs_one_actor_and_a_broadcast_every_update() {
    let sets = |extra: &[&str]| -> Vec<String> {
        ["learner.lockstep=true", "fleet.actors=1", "actor.envs=1"]
            .iter()
            .chain(extra)
            .map(|s| s.to_string())
            .collect()
    };
    assert!(load(None, &sets(&[])).is_ok());
    let err = load(None, &sets(&["fleet.actors=2"])).unwrap_err();
    assert!(err.to_string().contains("`learner.lockstep`"), "{err}");
    let err = load(None, &sets(&["learner.broadcast_every=3"])).unwrap_err();
    assert!(err.to_string().contains("`learner.broadcast_every`"), "{err}");
    let err = load(None, &sets(&["actor.chunk_steps=1"])).unwrap_err();
    assert!(err.to_string().contains("`actor.chunk_steps`"), "{err}");
    let err = load(None, &sets(&["actor.envs=2"])).unwrap_err();
    assert!(err.to_string().contains("`actor.envs`"), "{err}");
    let err = load(None, &["learner.broadcast_every=0".to_string()]).unwrap_err();
    assert!(err.to_string().contains("`learner.broadcast_every`"), "{err}");
}

#[test]
fn malformed_override_and_bad_toml_and_missing_file_are_refused() {
    assert!(matches!(load(None, &["sim".to_string()]), Err(ConfigError::BadOverride { .. })));
    assert!(matches!(load(None, &["sim..x=1".to_string()]), Err(ConfigError::BadOverride { .. })));
    let err = load(None, &["seed.x=1".to_string()]).unwrap_err();
    assert!(err.to_string().contains("`seed`"), "{err}");
    let err = load(None, &["seed=1".to_string(), "seed.x=1".to_string()]).unwrap_err();
    assert!(matches!(err, ConfigError::BadOverride { .. }), "{err:?}");
    let err = load_str("[sim\n", "broken.toml", &[]).unwrap_err();
    assert!(matches!(err, ConfigError::Syntax { .. }) && err.to_string().contains("broken.toml"));
    let err = load(Some(std::path::Path::new("/nonexistent/pf.toml")), &[]).unwrap_err();
    assert!(
        matches!(err, ConfigError::Read { .. }) && err.to_string().contains("/nonexistent/pf.toml")
    );
}

#[test]
fn eval_cells_and_the_fleet_size_are_checked() {
    let config = load(None, &["eval.cells=[\"novel-30\", \"test-20\"]".to_string()]).unwrap();
    let cells = config.eval.parsed_cells().unwrap();
    assert_eq!(cells[0], EvalCell { split: "novel".into(), objects: 30 });
    assert_eq!(cells[1].to_string(), "test-20");
    for bad in ["[\"test20\"]", "[\"tset-20\"]", "[\"test-0\"]", "[]"] {
        let err = load(None, &[format!("eval.cells={bad}")]).unwrap_err();
        assert!(err.to_string().contains("`eval.cells`"), "{bad}: {err}");
    }
    let err = load(None, &["fleet.evaluators=5".to_string()]).unwrap_err();
    assert!(err.to_string().contains("`fleet.evaluators`"), "{err}");
    let err = load(None, &["pipeline.dataset_views=1".to_string()]).unwrap_err();
    assert!(err.to_string().contains("`pipeline.dataset_views`"), "{err}");
}

#[test]
fn envs_per_actor_and_precisions_are_checked() {
    let set = |s: &str| load(None, &[s.to_string()]);
    let config = set("actor.envs=8").unwrap();
    assert_eq!(config.actor.envs, 8);
    let err = set("actor.envs=0").unwrap_err();
    assert!(err.to_string().contains("`actor.envs`"), "{err}");
    let err = set("actor.envs=257").unwrap_err();
    assert!(err.to_string().contains("`actor.envs`"), "{err}");
    assert_eq!(set("learner.precision=\"f32\"").unwrap().learner.precision, crate::Precision::F32);
    assert_eq!(Config::default().actor.precision, crate::Precision::Bf16);
    let err = set("actor.precision=\"f16\"").unwrap_err();
    assert!(err.to_string().contains("precision"), "{err}");
}

#[test]
fn paper_toml_holds_the_papers_sizes() {
    let paper = load(Some(&repo_file("config/paper.toml")), &[]).unwrap();
    assert_eq!(paper.sim.camera.resolution, 256, "paper: 256 px input");
    assert_eq!(paper.sim.action_map(), (128, 128), "paper: 128 x 128 action map");
    assert_eq!(paper.cods.net.width, 1.0);
    assert_eq!(paper.cods.dataset.resolution, 256);
    assert_eq!((paper.policy.depth_width, paper.policy.decoder_width), (1.0, 1.0));
}

#[test]
fn bench_toml_pins_the_sizes_the_pytorch_mirror_mirrors() {
    // The sizes ops/bench/torch_mirror.py times and docs/results/throughput.md reports (575,203
    // trainable parameters; ops/python/tests/test_update.py checks the mirror against them).
    let bench = load(Some(&repo_file("config/bench.toml")), &[]).unwrap();
    assert_eq!((bench.sim.camera.resolution, bench.sim.camera.action_stride), (128, 2));
    assert_eq!((bench.cods.net.width, bench.cods.net.descriptor_dim), (0.25, 8));
    assert_eq!(bench.cods.net.input, InputMode::Rgbd);
    assert_eq!(bench.policy.variant, PolicyVariant::CodsDepth);
    assert_eq!((bench.policy.depth_width, bench.policy.decoder_width), (0.125, 0.125));
    assert_eq!(bench.policy.value_hidden, 64);
    let l = &bench.learner;
    assert_eq!((l.lr, l.clip_epsilon, l.entropy_coef, l.value_coef), (5e-4, 0.2, 0.001, 0.5));
    assert_eq!((l.epochs, l.batch_steps, l.minibatch_steps), (3, 64, 16));
    assert_eq!((l.max_grad_norm, l.threads, bench.actor.threads), (0.5, 1, 1));
}

#[test]
fn the_env_hash_follows_every_sim_setting_but_the_objects_folder() {
    let base = crate::SimConfig::default();
    let hash = base.env_sha256();
    assert_eq!(hash.len(), 64);
    assert_eq!(hash, base.clone().env_sha256(), "not deterministic");
    let mut moved = base.clone();
    moved.objects.dir = PathBuf::from("/elsewhere/objects");
    assert_eq!(moved.env_sha256(), hash, "the objects' folder changed the hash");
    let mut reward = base.clone();
    reward.reward.pick_success += 1.0;
    let mut physics = base.clone();
    physics.physics.friction *= 0.5;
    let mut camera = base;
    camera.camera.action_stride *= 2;
    for (what, other) in [("reward", reward), ("physics", physics), ("action map", camera)] {
        assert_ne!(other.env_sha256(), hash, "{what} did not change the hash");
    }
}
