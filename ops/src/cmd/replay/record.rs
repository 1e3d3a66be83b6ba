//! An episode as the one evaluation loop played it, step by step ([`Recorder`], an
//! [`EvalObserver`]): per step the observation the policy decided on, the chosen cell, the
//! arm's planned approach (pre-grasp, approach and contact points) and, on a collision, the link
//! and the obstacle that met first, then what the step did. The words for an outcome
//! ([`outcome`], [`end_cause`]) and the pictures of a step ([`step_view`], [`end_view`]) are
//! the replay's and the gallery's.

use crate::plots::frame::{Tone, View};
use pickfleet_sim::capture::{CameraPose, Intrinsics};
use pickfleet_sim::metrics::{EndCause, EpisodeStats};
use pickfleet_sim::{Decision, Env, EvalObserver, Obs, Pixel, Step, StepInfo};

/// Status lines of every picture (so the frames of one episode have one size).
const STATUS_LINES: usize = 3;

/// One step of a recorded episode.
#[derive(Debug, Clone)]
pub struct RecordedStep {
    /// The observation the policy decided on.
    pub obs: Obs,
    /// The chosen cell.
    pub pixel: Pixel,
    /// The arm's planned path to the grasp, world frame: pre-grasp, approach and contact points
    /// (empty when the cell showed no surface).
    pub approach: Vec<[f32; 3]>,
    /// On a collision: the first (capsule, obstacle) in contact, numbered as
    /// `Arm::first_contact` numbers them.
    pub contact: Option<(usize, usize)>,
    /// What the step did.
    pub info: StepInfo,
    /// Its reward.
    pub reward: f32,
    /// Successful picks so far, this one included.
    pub successes: usize,
    /// The distribution the cell was drawn from, over the action map, for network policies
    /// (the decision's own: over the mask it acted on).
    pub probs: Option<Vec<f32>>,
}

/// One recorded episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Its position in the evaluation.
    pub index: usize,
    /// The seed it was reset with.
    pub seed: u64,
    /// The top camera of the episode and its intrinsics.
    pub camera: CameraPose,
    pub intrinsics: Intrinsics,
    /// (height, width) of the action map.
    pub map: (usize, usize),
    /// The steps kept (all, or the last one only: see [`Recorder::last_step_only`]).
    pub steps: Vec<RecordedStep>,
    /// The observation after the last step (or after the drop, when no step was taken).
    pub end_obs: Obs,
    /// The episode's counters when it ended.
    pub stats: EpisodeStats,
    /// The action budget of the episode.
    pub budget: usize,
}

/// Records the episodes of an evaluation.
#[derive(Debug, Default)]
pub struct Recorder {
    /// Keep only the step that ended each episode (a gallery), not every step (a replay).
    pub last_step_only: bool,
    /// The episodes that ended, in order.
    pub finished: Vec<Episode>,
    current: Option<Episode>,
}

impl Recorder {
    /// A recorder that keeps every step (`last_step_only` false) or only the last one.
    pub fn new(last_step_only: bool) -> Self {
        Self { last_step_only, ..Self::default() }
    }

    fn finish(&mut self, env: &Env) {
        if let Some(mut episode) = self.current.take() {
            episode.end_obs = env.observation().clone();
            episode.stats = env.episode_stats().clone();
            self.finished.push(episode);
        }
    }
}

impl EvalObserver for Recorder {
    fn episode_started(&mut self, index: usize, seed: u64, env: &Env) {
        let (camera, intrinsics) = env.camera();
        let (map_w, map_h) = env.action_size();
        let objects = env.episode_stats().objects_start;
        self.current = Some(Episode {
            index,
            seed,
            camera: *camera,
            intrinsics: *intrinsics,
            map: (map_h, map_w),
            steps: Vec::new(),
            end_obs: Obs::default(),
            stats: EpisodeStats::default(),
            budget: pickfleet_sim::episode::action_budget(&env.config().reward, objects),
        });
        if env.is_done() {
            self.finish(env);
        }
    }

    fn decided(&mut self, env: &Env, decision: &Decision) {
        let Some(episode) = self.current.as_mut() else { return };
        let arm = &env.config().arm;
        let (approach, contact) = match env.grasp_for(decision.pixel) {
            Some(g) => {
                let (_, contact) = env.arm().approach_with_contact(g.point, g.normal);
                let (p, n) = (g.point.to_array(), g.normal.to_array());
                let along = |k: f32| -> [f32; 3] { std::array::from_fn(|i| p[i] + n[i] * k) };
                let pregrasp = [p[0], p[1], p[2] + arm.pregrasp_height_m];
                (vec![pregrasp, along(arm.approach_m), along(-arm.overshoot_m)], contact)
            }
            None => (Vec::new(), None),
        };
        if self.last_step_only {
            episode.steps.clear();
        }
        episode.steps.push(RecordedStep {
            obs: env.observation().clone(),
            pixel: decision.pixel,
            approach,
            contact,
            info: StepInfo::default(),
            reward: 0.0,
            successes: 0,
            probs: decision.probs.clone(),
        });
    }

    fn stepped(&mut self, env: &Env, step: &Step) {
        let Some(last) = self.current.as_mut().and_then(|e| e.steps.last_mut()) else { return };
        last.info = step.info.clone();
        last.reward = step.reward;
        last.successes = env.episode_stats().successes;
        if step.done {
            self.finish(env);
        }
    }
}

/// The name of capsule `i` of the arm (`Arm::first_contact`'s numbering).
pub fn link_name(i: usize) -> &'static str {
    ["upper arm", "forearm", "wrist 1", "wrist 2", "wrist 3", "suction cup"]
        .get(i)
        .copied()
        .unwrap_or("arm")
}

/// The name of obstacle `i` (`Arm::first_contact`'s numbering).
pub fn obstacle_name(i: usize) -> &'static str {
    match i {
        0 => "table",
        1 => "basket floor",
        _ => "basket wall",
    }
}

/// What a step did, in words, and how it reads.
pub fn outcome(step: &RecordedStep) -> (String, Tone) {
    let info = &step.info;
    if info.collision {
        let what = match step.contact {
            Some((link, obstacle)) => {
                format!("the {} hit the {}", link_name(link), obstacle_name(obstacle))
            }
            None => "the arm touched the basket".to_string(),
        };
        (format!("collision: {what}"), Tone::Bad)
    } else if info.ik_failure {
        ("IK failure: no joint solution on the approach".to_string(), Tone::Bad)
    } else if info.picked {
        let name = info.picked_object.as_deref().unwrap_or("an object");
        if info.lost_this_step > 0 {
            let n = info.lost_this_step;
            (format!("success: picked {name}; {n} lost (pushed out of the basket)"), Tone::Warn)
        } else {
            (format!("success: picked {name}"), Tone::Good)
        }
    } else if info.grasp.is_none() {
        ("failure: no surface under this cell".to_string(), Tone::Warn)
    } else {
        ("failure: the cup did not seal on one object".to_string(), Tone::Warn)
    }
}

/// Why an episode ended, in words.
pub fn end_cause(cause: Option<EndCause>) -> &'static str {
    match cause {
        Some(EndCause::Completed) => "completed: every object picked",
        Some(EndCause::Collision) => "collision",
        Some(EndCause::IkFailure) => "IK failure",
        Some(EndCause::ObjectLost) => "an object was lost",
        Some(EndCause::BudgetSpent) => "the action budget was spent",
        Some(EndCause::EmptyAfterDrop) => "nothing stayed in the basket after the drop",
        None => "still running",
    }
}

/// Where world point `p` falls in the image of `camera` (image pixels, x right, y down).
pub fn project(camera: &CameraPose, k: &Intrinsics, p: [f32; 3]) -> Option<[f32; 2]> {
    let d = [p[0] - camera.position[0], p[1] - camera.position[1], p[2] - camera.position[2]];
    let r = &camera.rotation;
    let c: [f32; 3] = std::array::from_fn(|j| (0..3).map(|i| r[i][j] * d[i]).sum());
    (c[2] > 1e-6).then(|| [k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy])
}

/// The counts line of a step: picks so far, objects left, attempts of the budget.
fn counts(episode: &Episode, step: &RecordedStep, attempt: usize) -> String {
    format!(
        "picked {} of {} · {} left in the basket · attempt {attempt} of at most {} · reward {:+.1}",
        step.successes,
        episode.stats.objects_start,
        step.info.objects_left,
        episode.budget,
        step.reward
    )
}

/// The picture of step `i` of `episode`: its observation, the chosen cell and its approach
/// normal, what the step did and the running count; `title` names the policy and the bin.
pub fn step_view<'a>(episode: &'a Episode, i: usize, title: &str) -> View<'a> {
    let step = &episode.steps[i];
    // The approach normal: from the grasp point out to the approach waypoint along it.
    let normal = match (step.info.grasp, step.approach.get(1)) {
        (Some((p, _)), Some(&out)) => {
            let at = |q| project(&episode.camera, &episode.intrinsics, q);
            at(p).zip(at(out))
        }
        _ => None,
    };
    let attempt = step.info.actions;
    let mut status = vec![outcome(step), (counts(episode, step, attempt), Tone::Plain)];
    if attempt == episode.stats.attempts && episode.stats.end.is_some() {
        let tone = if episode.stats.completed { Tone::Good } else { Tone::Bad };
        status.push((format!("episode ended: {}", end_cause(episode.stats.end)), tone));
    }
    status.resize(STATUS_LINES, (String::new(), Tone::Plain));
    View {
        obs: &step.obs,
        map: episode.map,
        probs: step.probs.as_deref(),
        chosen: Some(step.pixel),
        normal,
        depth_panel: true,
        title: format!("{title} · step {attempt}"),
        status,
    }
}

/// The picture of the scene after the episode ended.
pub fn end_view<'a>(episode: &'a Episode, title: &str) -> View<'a> {
    let s = &episode.stats;
    let tone = if s.completed { Tone::Good } else { Tone::Bad };
    View {
        obs: &episode.end_obs,
        map: episode.map,
        probs: None,
        chosen: None,
        normal: None,
        depth_panel: true,
        title: format!("{title} · end"),
        status: vec![
            (format!("episode ended: {}", end_cause(s.end)), tone),
            (
                format!(
                    "picked {} of {} in {} attempts · {} lost · return {:+.1}",
                    s.successes, s.objects_start, s.attempts, s.lost_in_picking, s.episode_return
                ),
                Tone::Plain,
            ),
            (String::new(), Tone::Plain),
        ],
    }
}
