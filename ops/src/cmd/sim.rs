//! `pickfleet sim render` (drop N objects, write RGB, depth, segmentation, normals and valid-mask
//! PNGs) and `pickfleet sim bench` (time the environment's stages).

use crate::common_args::CommonArgs;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use pickfleet_sim::{Env, Pixel, SimRng, Split, heuristics, image};
use pickfleet_stats::median;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct SimCmd {
    #[command(subcommand)]
    action: SimAction,
}

#[derive(Debug, Subcommand)]
enum SimAction {
    /// Drop N objects and write PNGs: rgb, depth, segmentation, normals, valid mask.
    Render(RenderArgs),
    /// Time the environment: render, settle and whole steps under a random valid policy.
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
struct RenderArgs {
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Objects to drop (default: sim.num_objects).
    #[arg(long)]
    objects: Option<usize>,
    /// Object split.
    #[arg(long, default_value = "train")]
    split: String,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    common: CommonArgs,
}

#[derive(Debug, Args)]
struct BenchArgs {
    /// Objects per episode.
    #[arg(long, default_value_t = 30)]
    objects: usize,
    /// Steps to time.
    #[arg(long, default_value_t = 200)]
    steps: usize,
    /// Object split.
    #[arg(long, default_value = "train")]
    split: String,
    #[command(flatten)]
    common: CommonArgs,
}

impl SimCmd {
    pub fn run(self) -> Result<()> {
        match self.action {
            SimAction::Render(args) => render(args),
            SimAction::Bench(args) => bench(args),
        }
    }
}

fn render(args: RenderArgs) -> Result<()> {
    let config = args.common.load_config()?;
    let split: Split = args.split.parse()?;
    let mut env = Env::new(&config.sim, split)?;
    let objects = args.objects.unwrap_or(config.sim.num_objects);
    let obs = env.reset_with(args.seed, objects);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let (w, h) = (obs.width, obs.height);
    let segmentation = env.segmentation();
    let (aw, ah) = env.action_size();
    let normals: Vec<[f32; 3]> = (0..aw * ah)
        .map(|i| {
            env.grasp_for(Pixel { x: i % aw, y: i / aw })
                .map_or([0.0, 0.0, -1.0], |g| g.normal.to_array())
        })
        .collect();
    let files = [
        ("rgb.png", w, h, 3, obs.rgb.clone()),
        ("depth.png", w, h, 1, image::depth_to_grey(&obs.depth)),
        ("segmentation.png", w, h, 3, image::segmentation_to_rgb(&segmentation)),
        ("normals.png", aw, ah, 3, image::normals_to_rgb(&normals)),
        ("valid.png", aw, ah, 1, image::mask_to_grey(&obs.valid)),
    ];
    let mut written = Vec::new();
    for (name, fw, fh, channels, data) in files {
        let path = args.out.join(name);
        image::write_png(&path, fw, fh, channels, &data)?;
        written.push(path.display().to_string());
    }
    let stats = env.episode_stats();
    tracing::info!(
        objects = stats.objects_start,
        lost = stats.lost,
        "wrote {}",
        written.join(", ")
    );
    args.common.emit_json(&serde_json::json!({
        "files": written,
        "objects_dropped": objects,
        "objects_in_basket": stats.objects_start,
        "objects_lost": stats.lost,
        "valid_pixels": obs.valid.iter().filter(|v| **v).count(),
    }));
    Ok(())
}

fn bench(args: BenchArgs) -> Result<()> {
    let config = args.common.load_config()?;
    let split: Split = args.split.parse()?;
    let mut env = Env::new(&config.sim, split)?;
    let mut rng = SimRng::new(config.seed);
    let mut seed = config.seed;
    let mut reset_ms = Vec::new();
    let started = Instant::now();
    env.reset_with(seed, args.objects);
    reset_ms.push(started.elapsed().as_secs_f64() * 1e3);
    let (mut step_ms, mut render_ms, mut settle_ms, mut grasp_ms, mut arm_ms) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut plan_mask_ms = Vec::new();
    let mut picks = 0usize;
    let (mut settle_steps, mut settle_capped) = (Vec::new(), 0usize);
    let mut total_step_s = 0.0;
    let mut peak_env_bytes = env.approx_heap_bytes();
    while step_ms.len() < args.steps {
        if env.is_done() {
            seed += 1;
            let t = Instant::now();
            env.reset_with(seed, args.objects);
            reset_ms.push(t.elapsed().as_secs_f64() * 1e3);
            continue;
        }
        let action = heuristics::random_valid(env.observation(), &mut rng);
        let t = Instant::now();
        let step = env.step(action)?;
        let elapsed = t.elapsed().as_secs_f64();
        total_step_s += elapsed;
        step_ms.push(elapsed * 1e3);
        let timings = env.last_timings();
        render_ms.push(timings.render.as_secs_f64() * 1e3);
        grasp_ms.push(timings.grasp.as_secs_f64() * 1e3);
        arm_ms.push(timings.arm.as_secs_f64() * 1e3);
        plan_mask_ms.push(timings.plan_mask.as_secs_f64() * 1e3);
        if step.info.picked {
            picks += 1;
            settle_ms.push(timings.settle.as_secs_f64() * 1e3);
            settle_steps.push(step.info.settle_steps as f64);
            settle_capped +=
                usize::from(step.info.settle_steps >= config.sim.physics.max_settle_steps);
        }
        peak_env_bytes = peak_env_bytes.max(env.approx_heap_bytes());
    }
    // A separate render-only timing at the current scene.
    let mut render_only: Vec<f64> = (0..50).map(|_| env.rerender().as_secs_f64() * 1e3).collect();
    let report = serde_json::json!({
        "objects": args.objects,
        "steps": step_ms.len(),
        "picks": picks,
        "resolution": config.sim.camera.resolution,
        "step_ms_median": median(&mut step_ms),
        "render_ms_median": median(&mut render_ms),
        "render_only_ms_median": median(&mut render_only),
        "settle_ms_median": median(&mut settle_ms),
        "settle_steps_median": median(&mut settle_steps),
        "settles_at_step_cap": settle_capped,
        "grasp_ms_median": median(&mut grasp_ms),
        "arm_ms_median": median(&mut arm_ms),
        "plan_mask_ms_median": median(&mut plan_mask_ms),
        "reset_ms_median": median(&mut reset_ms),
        "steps_per_s": step_ms.len() as f64 / total_step_s.max(1e-9),
        "env_heap_mb": peak_env_bytes as f64 / 1e6,
        "process_peak_rss_mb": peak_rss_mb(),
    });
    tracing::info!("{report}");
    args.common.emit_json(&report);
    if !args.common.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(())
}

/// Peak resident memory of this process (Linux `VmHWM`), MB.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
