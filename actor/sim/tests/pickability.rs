//! Pickability of the procedural object sets: every instance of every split, dropped
//! alone into the basket, has a cell that the oracle's test picks in at least 99 % of the drops.
//! The definition is seeds 0–99 (`cargo test --release -p pickfleet-sim --test pickability --
//! --ignored`, ~20 s); the default run checks seeds 0–19. Both instance sets are checked: the
//! shipped one (`sim.objects.family_seed` 2024) and the validation set's
//! (`pickfleet_config::VALIDATION_FAMILY_SEED`). Also: the novel ring is no output of a train
//! family (it has a hole through it; no train or test instance has one).

use pickfleet_sim::objects::ObjectModel;
use pickfleet_sim::pickability::split_pickability;
use pickfleet_sim::{Env, SimConfig, Split};
use rapier3d::math::Vec3;

/// The default config, and the same with the validation set's object instances.
fn instance_sets() -> [SimConfig; 2] {
    let mut validation = SimConfig::default();
    validation.objects.family_seed = pickfleet_config::VALIDATION_FAMILY_SEED;
    [SimConfig::default(), validation]
}

fn every_instance_is_pickable(seeds: u64) {
    let mut failing = Vec::new();
    for config in instance_sets() {
        let family_seed = config.objects.family_seed;
        for split in Split::ALL {
            for i in split_pickability(&config, split, 0..seeds, false).unwrap() {
                // At least 99 % of the drops: no more than one failure per hundred.
                if i.drops - i.pickable_drops > i.drops / 100 {
                    let (name, got, of) = (&i.name, i.pickable_drops, i.drops);
                    failing.push(format!("family seed {family_seed}, {split} {name}: {got}/{of}"));
                }
            }
        }
    }
    assert!(failing.is_empty(), "instances not pickable alone: {failing:?}");
}

#[test]
fn every_instance_of_every_split_is_pickable_alone_seeds_0_to_19() {
    every_instance_is_pickable(20);
}

#[test]
#[ignore = "the full definition, seeds 0-99 (~15 s of CPU in release)"]
fn every_instance_of_every_split_is_pickable_alone_seeds_0_to_99() {
    every_instance_is_pickable(100);
}

/// Whether the object has a hole through it along a local axis: the ray along the axis through
/// the origin misses, while 16 parallel rays on a circle around it all hit.
fn has_hole(model: &ObjectModel) -> bool {
    let axes = [Vec3::X, Vec3::Y, Vec3::Z];
    axes.iter().any(|&axis| {
        let (u, v) = (axis.any_orthonormal_vector(), axis.cross(axis.any_orthonormal_vector()));
        let start = -axis * 0.2;
        let misses_centre = model.cast_local_ray(start, axis, 0.4).is_none();
        misses_centre
            && (4..=12).any(|k| {
                let r = k as f32 * 0.005;
                (0..16).all(|j| {
                    let a = std::f32::consts::TAU * j as f32 / 16.0;
                    let offset = (u * a.cos() + v * a.sin()) * r;
                    model.cast_local_ray(start + offset, axis, 0.4).is_some()
                })
            })
    })
}

#[test]
fn the_novel_ring_has_a_hole_no_train_or_test_instance_has() {
    for config in instance_sets() {
        let models = |split| Env::new(&config, split).unwrap().object_models().to_vec();
        let novel = models(Split::Novel);
        let rings: Vec<_> = novel.iter().filter(|m| m.family == "ring").collect();
        assert!(!rings.is_empty());
        for ring in rings {
            assert!(has_hole(ring), "{} has no hole", ring.name);
        }
        for model in models(Split::Train).iter().chain(&models(Split::Test)) {
            assert!(!has_hole(model), "{} ({}) has a hole", model.name, model.family);
        }
    }
}
