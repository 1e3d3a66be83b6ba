//! Criterion benches of the simulator's stages at 30 objects and 128² (the `sim bench` numbers'
//! building blocks): render, pick + re-settle, IK, suction rays, and a whole env step.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use pickfleet_sim::arm::Arm;
use pickfleet_sim::scene::Scene;
use pickfleet_sim::{Env, SimConfig, SimRng, Split, heuristics, suction};
use rapier3d::math::Vec3;
use std::hint::black_box;

fn env_with(objects: usize, seed: u64) -> Env {
    let mut env = Env::new(&SimConfig::default(), Split::Train).expect("default config");
    env.reset_with(seed, objects);
    env
}

fn render(c: &mut Criterion) {
    let mut env = env_with(30, 1);
    c.bench_function("render_128_30_objects", |b| b.iter(|| black_box(env.rerender())));
}

fn settle(c: &mut Criterion) {
    let mut group = c.benchmark_group("settle");
    group.sample_size(10);
    group.bench_function("pick_and_resettle_30_objects", |b| {
        b.iter_batched(
            || {
                let env = env_with(30, 2);
                let i = env.scene().objects.len() / 2;
                (env, i)
            },
            |(mut env, i)| {
                let config = SimConfig::default();
                let scene: &mut Scene = env_scene_mut(&mut env);
                scene.remove_object(i);
                black_box(scene.settle(config.physics.max_settle_steps))
            },
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

fn env_scene_mut(env: &mut Env) -> &mut Scene {
    env.scene_mut()
}

fn ik(c: &mut Criterion) {
    let config = SimConfig::default();
    let scene = Scene::new(&config);
    let arm = Arm::new(
        &config.arm,
        config.suction.cup_radius_m,
        scene.statics.clone(),
        Vec3::new(0.0, 0.0, 0.27),
    );
    let mut rng = SimRng::new(3);
    c.bench_function("ik_nearest_solution", |b| {
        b.iter(|| {
            let p = Vec3::new(rng.range(-0.15, 0.15), rng.range(-0.1, 0.1), rng.range(0.02, 0.1));
            black_box(arm.solve(p, Vec3::Z, &arm.home))
        })
    });
    c.bench_function("approach_with_collision_checks", |b| {
        b.iter(|| {
            let p = Vec3::new(rng.range(-0.15, 0.15), rng.range(-0.1, 0.1), rng.range(0.02, 0.1));
            black_box(arm.approach(p, Vec3::Z))
        })
    });
}

fn suction_rays(c: &mut Criterion) {
    let env = env_with(30, 4);
    let config = SimConfig::default();
    let mut rng = SimRng::new(5);
    let grasps: Vec<_> = (0..64)
        .filter_map(|_| env.grasp_for(heuristics::random_valid(env.observation(), &mut rng)))
        .collect();
    let mut k = 0;
    c.bench_function("suction_7_rays_30_objects", |b| {
        b.iter(|| {
            k = (k + 1) % grasps.len();
            let g = &grasps[k];
            black_box(suction::attempt(env.scene(), g.point, g.normal, &config.suction))
        })
    });
}

fn step(c: &mut Criterion) {
    let mut group = c.benchmark_group("env");
    group.sample_size(20);
    let mut env = env_with(30, 6);
    let mut rng = SimRng::new(7);
    let mut seed = 6;
    // Only the step is timed; resets between episodes are not.
    group.bench_function("step_30_objects_random_valid", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iters {
                if env.is_done() {
                    seed += 1;
                    env.reset_with(seed, 30);
                }
                let action = heuristics::random_valid(env.observation(), &mut rng);
                let start = std::time::Instant::now();
                black_box(env.step(action).expect("valid action"));
                total += start.elapsed();
            }
            total
        })
    });
    group.finish();
}

criterion_group!(benches, render, settle, ik, suction_rays, step);
criterion_main!(benches);
