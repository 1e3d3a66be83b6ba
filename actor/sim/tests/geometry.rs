//! Scene-level checks with real geometry: rasterized depth against physics ray casts, grasp
//! normals, the 7-ray suction rule, arm reachability and collisions, determinism, bad input.

use pickfleet_sim::arm::Approach;
use pickfleet_sim::grasp;
use pickfleet_sim::objects::ObjectModel;
use pickfleet_sim::render::camera::{Intrinsics, top_camera, unproject};
use pickfleet_sim::render::raster::Buffers;
use pickfleet_sim::render::texture::Texture;
use pickfleet_sim::render::{self, StaticMeshes};
use pickfleet_sim::scene::Scene;
use pickfleet_sim::{Env, Pixel, SimConfig, SimError, SimRng, Split, heuristics, suction};
use rapier3d::math::{Pose, Rot3, Vec3};
use std::sync::Arc;

fn cuboid_model(name: &str, half: Vec3) -> Arc<ObjectModel> {
    let mut pts = Vec::new();
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                pts.push(half * Vec3::new(sx, sy, sz));
            }
        }
    }
    Arc::new(ObjectModel::from_pieces(name.into(), "box".into(), &[pts]).unwrap())
}

/// A scene with one box resting on the basket floor at `xy`, rotated by `rotation`.
fn scene_with_box(config: &SimConfig, half: Vec3, rotation: Rot3, centre: Vec3) -> Scene {
    let mut scene = Scene::new(config);
    scene.add_object(
        cuboid_model("box", half),
        Pose::from_parts(centre, rotation),
        Texture::solid(Vec3::ONE),
    );
    scene
}

fn render_depth(
    scene: &Scene,
    config: &SimConfig,
) -> (Vec<f32>, Intrinsics, pickfleet_sim::capture::CameraPose) {
    let statics = StaticMeshes::of(scene);
    let k = Intrinsics::square(config.camera.resolution, config.camera.fov_deg);
    let camera = top_camera(&config.camera, None);
    let mut buffers = Buffers::default();
    render::rasterize_scene(scene, &statics, &camera, &k, &mut buffers, true);
    let mut depth = Vec::new();
    render::depth_image(&buffers, &mut depth);
    (depth, k, camera)
}

fn pixel_of(
    point: Vec3,
    k: &Intrinsics,
    camera: &pickfleet_sim::capture::CameraPose,
) -> (usize, usize) {
    let local = camera.matrix().transpose() * (point - camera.centre());
    ((k.fx * local.x / local.z + k.cx) as usize, (k.fy * local.y / local.z + k.cy) as usize)
}

#[test]
fn rasterized_depth_matches_physics_ray_casts() {
    let config = SimConfig::default();
    let mut env = Env::new(&config, Split::Train).unwrap();
    env.reset_with(11, 15);
    let (camera, k) = env.camera();
    let depth = &env.observation().depth;
    let (mut agree, mut total) = (0usize, 0usize);
    for y in 0..k.height {
        for x in 0..k.width {
            let d = depth[y * k.width + x];
            let ray_cam = unproject(k, x, y, 1.0);
            let dir = (camera.matrix() * ray_cam).normalize();
            let hit = env.scene().cast_ray(camera.centre(), dir, 5.0);
            if d <= 0.0 && hit.is_none() {
                continue;
            }
            total += 1;
            if let Some((_, t)) = hit {
                let along_axis = t / ray_cam.length();
                agree += usize::from((along_axis - d).abs() <= 1e-3);
            }
        }
    }
    let share = agree as f64 / total as f64;
    assert!(total > 10_000 && share >= 0.99, "{agree} of {total} pixels agree ({share})");
}

#[test]
fn flat_top_is_vertical_and_steep_slopes_are_clipped() {
    let config = SimConfig::default();
    let half = Vec3::new(0.04, 0.04, 0.02);
    let scene = scene_with_box(&config, half, Rot3::IDENTITY, Vec3::new(0.0, 0.0, 0.01 + half.z));
    let (depth, k, camera) = render_depth(&scene, &config);
    let (x, y) = pixel_of(Vec3::new(0.0, 0.0, 0.01 + 2.0 * half.z), &k, &camera);
    let g = grasp::grasp_at(&depth, &k, &camera, x, y, &config.grasp).unwrap();
    assert!(g.normal.angle_between(Vec3::Z).to_degrees() < 2.0, "normal {:?}", g.normal);
    assert!((g.point.z - (0.01 + 2.0 * half.z)).abs() < 1e-3);

    // A large box tilted 75° about y: its top face's normal is 75° from vertical.
    let big = Vec3::new(0.1, 0.1, 0.01);
    let tilt = Rot3::from_rotation_y(75f32.to_radians());
    let centre = Vec3::new(0.0, 0.0, 0.11);
    let scene = scene_with_box(&config, big, tilt, centre);
    let (depth, k, camera) = render_depth(&scene, &config);
    let face_centre = centre + tilt * Vec3::new(0.0, 0.0, big.z);
    let (x, y) = pixel_of(face_centre, &k, &camera);
    let g = grasp::grasp_at(&depth, &k, &camera, x, y, &config.grasp).unwrap();
    let raw = g.raw_normal.angle_between(Vec3::Z).to_degrees();
    let clipped = g.normal.angle_between(Vec3::Z).to_degrees();
    assert!((raw - 75.0).abs() < 3.0, "raw normal {raw}°");
    assert!((clipped - 60.0).abs() < 0.1, "clipped normal {clipped}°");
}

#[test]
fn suction_holds_the_top_centre_but_not_the_edge_or_a_tiny_object() {
    let config = SimConfig::default();
    let half = Vec3::new(0.03, 0.03, 0.02);
    let top = 0.01 + 2.0 * half.z;
    let scene = scene_with_box(&config, half, Rot3::IDENTITY, Vec3::new(0.0, 0.0, 0.01 + half.z));
    let centre = suction::attempt(&scene, Vec3::new(0.0, 0.0, top), Vec3::Z, &config.suction);
    assert_eq!(centre.held, Some(0));
    let edge =
        suction::attempt(&scene, Vec3::new(half.x - 0.002, 0.0, top), Vec3::Z, &config.suction);
    assert_eq!(edge.held, None);
    let tiny = Vec3::splat(0.007);
    let scene = scene_with_box(&config, tiny, Rot3::IDENTITY, Vec3::new(0.0, 0.0, 0.01 + tiny.z));
    let small = suction::attempt(
        &scene,
        Vec3::new(0.0, 0.0, 0.01 + 2.0 * tiny.z),
        Vec3::Z,
        &config.suction,
    );
    assert_eq!(small.held, None);
    // The seal model refuses a heavy box held far off its centre of mass on a tilted cup.
    let mut strict = config.suction.clone();
    strict.seal_model = true;
    strict.seal_vacuum_force_n = 0.5;
    let scene = scene_with_box(&config, half, Rot3::IDENTITY, Vec3::new(0.0, 0.0, 0.01 + half.z));
    assert_eq!(suction::attempt(&scene, Vec3::new(0.0, 0.0, top), Vec3::Z, &strict).held, None);
    strict.seal_vacuum_force_n = 50.0;
    assert_eq!(suction::attempt(&scene, Vec3::new(0.0, 0.0, top), Vec3::Z, &strict).held, Some(0));
}

#[test]
fn arm_reaches_the_basket_fails_out_of_reach_and_hits_walls() {
    let config = SimConfig::default();
    let env = Env::new(&config, Split::Train).unwrap();
    let scene = Scene::new(&config);
    let arm = pickfleet_sim::arm::Arm::new(
        &config.arm,
        config.suction.cup_radius_m,
        scene.statics.clone(),
        Vec3::new(0.0, 0.0, 0.27),
    );
    for (x, y) in [(0.0, 0.0), (0.15, 0.1), (-0.15, -0.1), (0.15, -0.12)] {
        let got = arm.approach(Vec3::new(x, y, 0.04), Vec3::Z);
        assert!(matches!(got, Approach::Clear(_)), "({x}, {y}): {got:?}");
    }
    assert_eq!(arm.approach(Vec3::new(1.5, 0.0, 0.05), Vec3::Z), Approach::IkFailure);
    // Close to the +x wall, approaching from over the wall at 60°: the cup meets the wall.
    let tilted = Vec3::new(60f32.to_radians().sin(), 0.0, 60f32.to_radians().cos());
    assert_eq!(
        arm.approach(Vec3::new(0.19, 0.0, 0.03), -tilted * Vec3::new(1.0, 1.0, -1.0)),
        Approach::Collision
    );
    drop(env);
}

fn run_episode(seed: u64) -> (Vec<f32>, Vec<Vec<u8>>, Vec<Vec<f32>>) {
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    let mut env = Env::new(&config, Split::Test).unwrap();
    let obs = env.reset_with(seed, 8);
    let mut rng = SimRng::new(seed);
    let (mut rewards, mut rgbs, mut depths) = (vec![], vec![obs.rgb], vec![obs.depth]);
    loop {
        let action = heuristics::random_valid(env.observation(), &mut rng);
        let step = env.step(action).unwrap();
        rewards.push(step.reward);
        rgbs.push(step.obs.rgb);
        depths.push(step.obs.depth);
        if step.done {
            break;
        }
    }
    (rewards, rgbs, depths)
}

#[test]
fn one_seed_gives_the_same_episode() {
    let a = run_episode(5);
    let b = run_episode(5);
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert!(
        a.2.iter().zip(&b.2).all(|(x, y)| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()))
    );
    let c = run_episode(6);
    assert_ne!(a.1[0], c.1[0]);
}

#[test]
fn episodes_follow_the_reward_table_and_end() {
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    let mut env = Env::new(&config, Split::Train).unwrap();
    env.reset_with(3, 5);
    let start = env.episode_stats().objects_start;
    assert!(start >= 4, "objects lost in the drop: {start} of 5 left");
    let mut rng = SimRng::new(1);
    let mut steps = 0;
    loop {
        let step = env.step(heuristics::flattest_patch(env.observation(), &mut rng)).unwrap();
        steps += 1;
        let expected = if step.done && !step.info.completed {
            -1.0
        } else if step.info.picked {
            0.1
        } else {
            -0.1
        };
        assert_eq!(step.reward, expected, "{:?}", step.info);
        if step.done {
            break;
        }
    }
    assert!(steps <= 2 * start);
    assert_eq!(env.step(Pixel { x: 0, y: 0 }), Err(SimError::EpisodeOver));
    let stats = env.episode_stats();
    assert!(stats.successes > 0, "the flattest-patch heuristic picks something: {stats:?}");
}

#[test]
fn bad_input_is_refused_with_clear_errors() {
    let mut config = SimConfig::default();
    config.camera.resolution = 32;
    let mut env = Env::new(&config, Split::Novel).unwrap();
    env.reset_with(1, 3);
    let (w, h) = env.action_size();
    let err = env.step(Pixel { x: w, y: 0 }).unwrap_err();
    assert!(err.to_string().contains("outside"), "{err}");
    assert!(env.step(Pixel { x: 0, y: h + 7 }).is_err());
    let mut bad = SimConfig::default();
    bad.grasp.max_normal_angle_deg = 120.0;
    assert!(matches!(Env::new(&bad, Split::Train), Err(SimError::Config(_))));
    let nan = vec![Vec3::new(f32::NAN, 0.0, 0.0), Vec3::X, Vec3::Y, Vec3::Z];
    assert!(ObjectModel::from_pieces("n".into(), "x".into(), &[nan]).is_err());
    let flat = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)];
    assert!(ObjectModel::from_pieces("f".into(), "x".into(), &[flat]).is_err());
    assert!("validation".parse::<Split>().is_err());
    let mut missing = SimConfig::default();
    missing.objects.dir = "/nonexistent/pickfleet".into();
    assert!(matches!(Env::new(&missing, Split::Train), Err(SimError::Io(..))));
}

#[test]
fn multi_view_surface_points_correspond() {
    use pickfleet_sim::capture::StaticScene;
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    let scene = StaticScene::new(&config, Split::Train, 9, 6).unwrap();
    let k = Intrinsics::square(96, 60.0);
    let names = scene.object_instances();
    assert_eq!(names.len(), 6);
    for view in 0..3 {
        let pose = scene.random_view(view);
        let frame = scene.render(&pose, &k);
        let mut checked = 0;
        for (i, &id) in frame.segmentation.iter().enumerate() {
            if id == 0 {
                assert_eq!(frame.surface[i], [0.0; 3]);
                continue;
            }
            // The object-local surface point, moved to the world, is where the pixel's depth
            // puts it: the correspondence CODs needs.
            let object = scene.object_pose(id as usize - 1).unwrap();
            let world = object.transform_point(Vec3::from(frame.surface[i]));
            let (x, y) = (i % k.width, i / k.width);
            let from_depth = pose.to_world(unproject(&k, x, y, frame.depth[i]));
            assert!((world - from_depth).length() < 1e-3, "view {view} pixel {i}");
            checked += 1;
        }
        assert!(checked > 100, "view {view} shows objects");
    }
    let mut retextured = StaticScene::new(&config, Split::Train, 9, 6).unwrap();
    let before = retextured.render(&retextured.random_view(0), &k);
    retextured.randomize_textures(77);
    let after = retextured.render(&retextured.random_view(0), &k);
    assert_eq!(before.depth, after.depth);
    assert_ne!(before.rgb, after.rgb);
}

#[test]
fn imported_obj_and_urdf_objects_drive_an_episode() {
    let dir = std::env::temp_dir().join(format!("pickfleet-sim-env-import-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("meshes")).unwrap();
    // A 6 x 4 x 3 cm box as OBJ (in millimetres, scaled by the URDF) and a plain OBJ wedge.
    let cube = "v -30 -20 -15\nv 30 -20 -15\nv 30 20 -15\nv -30 20 -15\nv -30 -20 15\nv 30 -20 15\n\
        v 30 20 15\nv -30 20 15\nf 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\n\
        f 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n";
    std::fs::write(dir.join("meshes/box_mm.obj"), cube).unwrap();
    std::fs::write(
        dir.join("a_box.urdf"),
        r#"<robot name="b"><link name="l"><visual><geometry>
           <mesh filename="package://meshes/box_mm.obj" scale="0.001 0.001 0.001"/>
           </geometry></visual></link></robot>"#,
    )
    .unwrap();
    let wedge = "v 0 0 0\nv 0.06 0 0\nv 0 0.05 0\nv 0 0 0.04\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";
    std::fs::write(dir.join("b_wedge.obj"), wedge).unwrap();
    std::fs::write(
        dir.join("c_box_copy.obj"),
        cube.replace("30", "0.03").replace("20", "0.02").replace("15", "0.015"),
    )
    .unwrap();
    let mut config = SimConfig::default();
    config.camera.resolution = 64;
    config.objects.dir = dir.clone();
    config.objects.split_ratio = [1.0, 1.0, 1.0];
    let mut env = Env::new(&config, Split::Train).unwrap();
    assert_eq!(env.object_models().len(), 1);
    assert_eq!(env.object_models()[0].name, "a_box");
    assert_eq!(env.object_models()[0].family, "imported");
    env.reset_with(2, 4);
    assert!(env.observation().valid.iter().any(|v| *v), "the imported boxes are visible");
    let mut rng = SimRng::new(3);
    let step = env.step(heuristics::flattest_patch(env.observation(), &mut rng)).unwrap();
    assert_eq!(step.info.actions, 1);
    assert_eq!(Env::new(&config, Split::Novel).unwrap().object_models()[0].name, "c_box_copy");
    std::fs::write(dir.join("d_broken.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let err = Env::new(&config, Split::Novel).unwrap_err();
    assert!(err.to_string().contains("d_broken.obj"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn thirty_dropped_objects_stay_in_the_basket() {
    // Dropped in columns of five from above the whole pile, about one object per 30-object
    // episode bounced over the walls (47 in seeds 0-49 of the test split).
    let mut env = Env::new(&SimConfig::default(), Split::Test).unwrap();
    let (mut lost, mut redropped) = (0, 0);
    for seed in 0..6 {
        env.reset_with(seed, 30);
        let stats = env.episode_stats();
        assert_eq!(stats.objects_start + stats.lost_in_drop, 30);
        assert_eq!((stats.lost, stats.lost_in_picking), (stats.lost_in_drop, 0));
        lost += stats.lost_in_drop;
        redropped += env.scene().redropped;
    }
    assert!(lost <= 1, "{lost} of 180 objects left the basket during the drops");
    assert!(redropped < 30, "{redropped} re-drops");
}

#[test]
fn the_planners_unprojected_points_give_the_same_grasps_bit_for_bit() {
    let config = SimConfig::default();
    let mut env = Env::new(&config, Split::Test).unwrap();
    env.reset_with(3, 30);
    let (camera, k) = env.camera();
    let depth = &env.observation().depth;
    let mut points = grasp::WorldPoints::default();
    points.fill(depth, k, camera);
    let mut grasps = 0;
    for y in 0..k.height {
        for x in 0..k.width {
            let plain = grasp::grasp_at(depth, k, camera, x, y, &config.grasp);
            assert_eq!(points.grasp_at(depth, k, x, y, &config.grasp), plain, "pixel ({x}, {y})");
            grasps += usize::from(plain.is_some());
        }
    }
    assert!(grasps > k.width * k.height / 2, "{grasps} pixels with a surface");
}
