//! The oracle and `Env::predict`: the prediction for a cell is what `Env::step` then reports
//! (over whole episodes, for the oracle's cells and for random ones), the planned valid mask
//! leaves no unsafe cell, the picking labels mark the cells that pick, labels asked for a few
//! cells are those of the full labels, a copied scene settles as
//! the original, and an oracle evaluation is deterministic and explains its incomplete episodes.

use pickfleet_sim::oracle::losses_if_picked;
use pickfleet_sim::policy::Policy;
use pickfleet_sim::{
    Env, EvalSpec, Oracle, OracleConfig, Pixel, Prediction, SimConfig, SimRng, Split,
    evaluate_oracle, heuristics,
};

/// Mostly (0.8) the first cell `obs` labels, else a random valid one: so that an episode picks
/// and its scene changes. `w`: the action map's width.
fn mostly_a_labelled_cell(obs: &pickfleet_sim::Obs, w: usize, rng: &mut SimRng) -> Pixel {
    match obs.safe.iter().position(|&s| s) {
        Some(i) if rng.unit() < 0.8 => Pixel { x: i % w, y: i / w },
        _ => heuristics::random_valid(obs, rng),
    }
}

/// Steps `env` at `cell` and checks the step against the prediction made just before.
fn step_as_predicted(env: &mut Env, cell: Pixel) -> Prediction {
    let prediction = env.predict(cell).unwrap();
    let name = prediction.held().map(|i| env.scene().objects[i].model.name.clone());
    let losses = prediction.held().and_then(|i| losses_if_picked(env, i));
    let left = env.scene().objects.len();
    let step = env.step(cell).unwrap();
    let i = &step.info;
    // The look-ahead's copy of the scene settles as the real one does.
    assert_eq!(losses.unwrap_or(0), i.lost_this_step);
    assert_eq!(i.ik_failure, matches!(prediction, Prediction::IkFailure(_)), "{prediction:?}");
    assert_eq!(i.collision, matches!(prediction, Prediction::Collision(_)), "{prediction:?}");
    assert_eq!(i.picked, prediction.held().is_some(), "{prediction:?} {i:?}");
    assert_eq!(i.picked_object, name);
    assert_eq!(i.grasp, prediction.grasp().map(|g| (g.point.to_array(), g.normal.to_array())));
    assert_eq!(i.objects_left + usize::from(i.picked) + i.lost_this_step, left);
    prediction
}

#[test]
fn the_oracles_prediction_is_what_the_step_reports_over_whole_episodes() {
    let config = SimConfig::default();
    let mut env = Env::new(&config, Split::Test).unwrap();
    let mut oracle = Oracle::new(OracleConfig::default());
    let (mut picks, mut steps) = (0, 0);
    for seed in 0..3 {
        env.reset_with(seed, 12);
        let mut rng = SimRng::new(seed);
        while !env.is_done() {
            let cell = oracle.act(env.observation(), &env, &mut rng).unwrap().pixel;
            let prediction = step_as_predicted(&mut env, cell);
            assert!(!prediction.is_unsafe(), "the oracle took an unsafe cell: {prediction:?}");
            picks += usize::from(prediction.held().is_some());
            steps += 1;
        }
        oracle.end_episode(&env);
    }
    assert!(picks >= 30, "the oracle picks most of 36 objects: {picks} in {steps} steps");
    assert_eq!(oracle.diagnostics().episodes, 3);
}

#[test]
fn random_cells_are_predicted_too_ik_failures_and_collisions_included() {
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    let mut env = Env::new(&config, Split::Train).unwrap();
    let (w, h) = env.action_size();
    let (mut unsafe_steps, mut picks) = (0, 0);
    for seed in 0..40 {
        env.reset_with(seed, 8);
        let mut rng = SimRng::new(seed);
        while !env.is_done() {
            // Half valid cells, half anywhere (walls, table, out of reach).
            let cell = if rng.unit() < 0.5 {
                heuristics::random_valid(env.observation(), &mut rng)
            } else {
                Pixel { x: rng.below(w), y: rng.below(h) }
            };
            let prediction = step_as_predicted(&mut env, cell);
            unsafe_steps += usize::from(prediction.is_unsafe());
            picks += usize::from(prediction.held().is_some());
        }
    }
    assert!(unsafe_steps > 0 && picks > 0, "unsafe {unsafe_steps}, picks {picks}");
    assert!(env.predict(Pixel { x: w, y: 0 }).is_err());
}

#[test]
fn with_the_planned_mask_no_valid_cell_ends_an_episode_unsafely_and_labels_mark_the_same_cells() {
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    config.grasp.plan_mask = false;
    (config.grasp.label_top, config.grasp.label_sample) = (0, 0);
    let mut height_only = Env::new(&config, Split::Test).unwrap();
    config.grasp.plan_labels = true;
    let mut labelled = Env::for_learner(&config, Split::Test).unwrap();
    config.grasp.plan_labels = false;
    config.grasp.plan_mask = true;
    let mut planned = Env::new(&config, Split::Test).unwrap();
    let (w, _) = planned.action_size();
    let (mut cleared, mut steps) = (0, 0);
    for seed in 0..6 {
        height_only.reset_with(seed, 12);
        planned.reset_with(seed, 12);
        labelled.reset_with(seed, 12);
        let (h, p, l) = (height_only.observation(), planned.observation(), labelled.observation());
        assert_eq!(h.depth, p.depth, "the same scene");
        // Labels leave the valid mask height-only and mark what the planned mask keeps.
        assert!(h.safe.is_empty());
        assert_eq!((&l.valid, &l.safe), (&h.valid, &p.valid), "seed {seed}");
        // The planned mask is the height mask less exactly the cells whose approach is unsafe.
        for (cell, (&hv, &pv)) in h.valid.iter().zip(&p.valid).enumerate() {
            assert!(hv || !pv, "cell {cell} valid only in the planned mask");
            if hv {
                let unsafe_cell =
                    planned.predict(Pixel { x: cell % w, y: cell / w }).unwrap().is_unsafe();
                assert_eq!(pv, !unsafe_cell, "cell {cell}");
                cleared += usize::from(unsafe_cell);
            }
        }
        let mut rng = SimRng::new(seed);
        while !planned.is_done() {
            let cell = heuristics::random_valid(planned.observation(), &mut rng);
            assert!(!step_as_predicted(&mut planned, cell).is_unsafe(), "seed {seed}");
            steps += 1;
        }
    }
    assert!(cleared > 0 && steps > 0, "cleared {cleared}, steps {steps}");
}

#[test]
fn picking_labels_mark_exactly_the_cells_the_step_would_pick_through_an_episode() {
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    config.grasp.label_picks = true;
    (config.grasp.label_top, config.grasp.label_sample) = (0, 0);
    let mut env = Env::for_learner(&config, Split::Train).unwrap();
    let (w, _) = env.action_size();
    let (mut picking, mut clear_misses, mut observations) = (0, 0, 0);
    for seed in 0..3 {
        env.reset_with(seed, 10);
        let mut rng = SimRng::new(seed);
        while !env.is_done() {
            // Checked on every observation, after picks too: the plan cache keeps its answers
            // where the depth did not change, and the labels must still be exact there.
            let obs = env.observation().clone();
            observations += 1;
            for (cell, (&valid, &label)) in obs.valid.iter().zip(&obs.safe).enumerate() {
                let prediction = env.predict(Pixel { x: cell % w, y: cell / w }).unwrap();
                let picks = valid && prediction.held().is_some();
                assert_eq!(label, picks, "seed {seed}, cell {cell}: {prediction:?}");
                picking += usize::from(picks);
                clear_misses += usize::from(matches!(prediction, Prediction::Miss(_)) && valid);
            }
            step_as_predicted(&mut env, mostly_a_labelled_cell(&obs, w, &mut rng));
        }
    }
    assert!(picking > 0 && clear_misses > 0, "picking {picking}, clear misses {clear_misses}");
    assert!(observations > 6, "{observations} observations");
    // Only the actors' environments label; the option needs the labels and refuses the mask.
    assert!(Env::new(&config, Split::Train).unwrap().observation().safe.is_empty());
    config.grasp.plan_labels = false;
    let refused = config.validate().unwrap_err().to_string();
    assert!(refused.contains("grasp.label_picks"), "{refused}");
    config.grasp.plan_labels = true;
    config.grasp.plan_mask = true;
    assert!(config.validate().unwrap_err().to_string().contains("grasp.label_picks"));
}

#[test]
fn a_copied_scene_settles_exactly_as_the_original() {
    let mut env = Env::new(&SimConfig::default(), Split::Train).unwrap();
    env.reset_with(4, 20);
    assert_eq!(losses_if_picked(&env, env.scene().objects.len()), None);
    let mut copy = env.scene().clone();
    let scene = env.scene_mut();
    scene.remove_object(3);
    copy.remove_object(3);
    assert_eq!(scene.settle(150), copy.settle(150));
    assert_eq!(scene.objects.len(), copy.objects.len());
    for i in 0..scene.objects.len() {
        let (a, b) = (scene.pose(i), copy.pose(i));
        assert_eq!(
            a.translation.to_array().map(f32::to_bits),
            b.translation.to_array().map(f32::to_bits)
        );
        assert_eq!(
            a.rotation.to_array().map(f32::to_bits),
            b.rotation.to_array().map(f32::to_bits)
        );
    }
}

#[test]
fn an_oracle_evaluation_is_deterministic_and_accounts_for_every_episode() {
    let config = SimConfig::default();
    let spec = EvalSpec { split: Split::Novel, objects: 10, episodes: 4, seed: 11 };
    let (m, d) = evaluate_oracle(&config, &spec, OracleConfig::default(), |_, _| {}).unwrap();
    let (m2, d2) = evaluate_oracle(&config, &spec, OracleConfig::default(), |_, _| {}).unwrap();
    assert_eq!((&m, &d), (&m2, &d2));
    assert_eq!(d.episodes, 4);
    let c = &d.incomplete;
    let incomplete = c.object_lost
        + c.no_safe_picking_cell
        + c.budget_spent
        + c.collision
        + c.ik_failure
        + c.empty_after_drop;
    assert_eq!(incomplete + m.end_causes.completed, 4, "{m:?} {d:?}");
    assert_eq!(m.collisions + m.ik_failures, 0, "the oracle never takes an unsafe cell");
    assert!(d.steps_without_safe_cell >= c.no_safe_picking_cell);
}

#[test]
fn labels_asked_for_some_cells_are_the_full_labels_of_those_cells_through_an_episode() {
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    (config.grasp.label_top, config.grasp.label_sample) = (0, 0);
    let mut full = Env::for_learner(&config, Split::Train).unwrap();
    config.grasp.label_top = 4;
    config.grasp.label_sample = 4;
    let mut sampled = Env::for_learner(&config, Split::Train).unwrap();
    let (w, _) = full.action_size();
    let (mut asked, mut observations) = (0, 0);
    for seed in 0..2 {
        full.reset_with(seed, 10);
        sampled.reset_with(seed, 10);
        let mut rng = SimRng::new(seed + 100);
        while !full.is_done() {
            let obs = full.observation().clone();
            assert_eq!(sampled.observation().depth, obs.depth, "the same scene");
            assert!(sampled.observation().safe.is_empty(), "no labels until asked");
            observations += 1;
            // A few random valid cells, one twice, and one outside the map: answered in order,
            // from the plan cache after picks as well, and the outside one not safe.
            let valid: Vec<usize> = (0..obs.valid.len()).filter(|&c| obs.valid[c]).collect();
            let mut cells: Vec<usize> = (0..6).map(|_| valid[rng.below(valid.len())]).collect();
            cells.push(cells[0]);
            cells.push(obs.valid.len() + 3);
            let labels = sampled.label_cells(&cells);
            for (&cell, &label) in cells.iter().zip(&labels) {
                assert_eq!(label, obs.safe.get(cell).copied().unwrap_or(false), "cell {cell}");
            }
            asked += cells.len();
            let cell = mostly_a_labelled_cell(&obs, w, &mut rng);
            full.step(cell).unwrap();
            let step = sampled.step(cell).unwrap();
            assert!(step.obs.safe.is_empty());
        }
        assert!(sampled.is_done());
    }
    assert!(observations > 4 && asked > 30, "{observations} observations, {asked} cells");
    // Sampled labels are a choice among the planner's labels: none without them, and every
    // cell with the planned mask (which plans them all).
    assert!(config.grasp.labels_sampled());
    config.grasp.plan_labels = false;
    assert!(config.validate().is_ok() && !config.grasp.labels_sampled());
    config.grasp.plan_labels = true;
    config.grasp.plan_mask = true;
    assert!(config.validate().is_ok() && !config.grasp.labels_sampled());
    // And an evaluation's environment labels nothing, whatever they say.
    assert!(Env::new(&config, Split::Train).is_ok());
}
