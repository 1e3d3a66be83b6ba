//! The pruned IK of [`Arm::solve_with_frames`] against the straightforward one it replaced (every
//! candidate solved, sorted by distance, the first that reproduces the pose taken): the same
//! joints and frames bit for bit, on random poses and on every cell the planner labels in
//! seeded bins, so the labels are the same.

use super::*;
use crate::Split;
use crate::config::SimConfig;
use crate::env::{Env, Pixel};
use crate::rng::SimRng;

/// Every candidate solved and sorted: the reference.
fn solve_exhaustively(
    arm: &Arm,
    point: Vec3,
    normal: Vec3,
    reference: &Joints,
) -> Option<(Joints, [Transform; 7])> {
    let pose = arm.flange_pose(point, normal);
    let min = arm.config.joint_min.map(f64::from);
    let max = arm.config.joint_max.map(f64::from);
    let candidates = kinematics::candidates(&pose, reference[5]);
    let mut placed = Vec::new();
    for (i, q) in candidates.as_slice().iter().enumerate() {
        if let Some(limited) = kinematics::within_limits(q, reference, &min, &max) {
            placed.push((distance(&limited, reference), i, limited));
        }
    }
    placed.sort_by(|a, b| a.0.total_cmp(&b.0));
    placed.iter().find_map(|&(_, i, limited)| {
        let frames = kinematics::frames_of(candidates.sin_cos(i));
        kinematics::matches(&frames[6], &pose).then_some((limited, frames))
    })
}

/// An actor's environment that labels every valid cell (`label_top` and `label_sample` 0).
fn labelling_env() -> Env {
    let mut config = SimConfig::default();
    (config.grasp.label_top, config.grasp.label_sample) = (0, 0);
    Env::for_learner(&config, Split::Train).unwrap()
}

#[test]
fn pruned_ik_is_the_exhaustive_one_on_random_poses() {
    let env = labelling_env();
    let arm = env.arm();
    let mut rng = SimRng::new(7);
    let (mut solved, mut none) = (0, 0);
    for _ in 0..20_000 {
        let point = Vec3::new(rng.range(-0.3, 0.3), rng.range(-0.25, 0.25), rng.range(0.0, 0.3));
        let normal =
            Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-0.2, 1.0)).normalize();
        let reference = if rng.below(2) == 0 {
            arm.home
        } else {
            std::array::from_fn(|_| f64::from(rng.range(-3.5, 3.5)))
        };
        let (pruned, exhaustive) = (
            arm.solve_with_frames(point, normal, &reference),
            solve_exhaustively(arm, point, normal, &reference),
        );
        assert_eq!(pruned, exhaustive, "{point:?} {normal:?} {reference:?}");
        solved += usize::from(pruned.is_some());
        none += usize::from(pruned.is_none());
    }
    assert!(solved > 1000 && none > 100, "solved {solved}, none {none}");
}

#[test]
fn every_labelled_cell_plans_as_with_the_exhaustive_ik() {
    let mut env = labelling_env();
    let (width, _) = env.action_size();
    let (mut cells, mut clear) = (0, 0);
    for seed in 0..3 {
        env.reset_with(seed, 20);
        let mut rng = SimRng::new(seed);
        for _ in 0..4 {
            if env.is_done() {
                break;
            }
            let obs = env.observation().clone();
            for (cell, &valid) in obs.valid.iter().enumerate() {
                if !valid {
                    continue;
                }
                let pixel = Pixel { x: cell % width, y: cell / width };
                let Some(g) = env.grasp_for(pixel) else {
                    assert!(!obs.safe[cell], "cell {cell} labelled safe without a grasp");
                    continue;
                };
                let arm = env.arm();
                let pruned = arm.approach_with_contact(g.point, g.normal);
                let exhaustive = arm.approach_solved_by(g.point, g.normal, solve_exhaustively);
                assert_eq!(pruned, exhaustive, "seed {seed}, cell {cell}");
                let safe = matches!(exhaustive.0, Approach::Clear(_));
                assert_eq!(obs.safe[cell], safe, "seed {seed}, cell {cell}");
                cells += 1;
                clear += usize::from(safe);
            }
            let pick = crate::heuristics::random_valid(&obs, &mut rng);
            env.step(pick).unwrap();
        }
    }
    assert!(cells > 1000 && clear > 100 && clear < cells, "cells {cells}, clear {clear}");
}
