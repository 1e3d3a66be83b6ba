//! The oracle: a privileged [`Policy`] that asks the simulator what each cell would
//! do and takes one that picks without ending the episode: the upper bound every learned
//! policy's numbers are read against. It never reads the observation alone: it queries
//! [`Env::predict`] (grasp, UR5 approach with IK and collision checks, the 7-ray suction rule on
//! the current scene), the same prediction `Env::step` acts on.
//!
//! Per step it ranks the cells that show a surface by a cheap score (highest first), casts the
//! suction rays of each (cheap) and plans the arm's approach only for cells whose rays hold an
//! object, and stops at the first cell that picks. With look-ahead on, it first simulates that
//! pick on a copy of the scene (remove, re-settle) and passes over picks that would push another
//! object out of the basket, while a pick of another object loses none. When no cell picks it
//! takes a cell whose approach is clear and that misses (nothing moves), so the episode goes on
//! until its budget is spent; a miss leaves the scene as it was, so that answer is remembered.
//!
//! [`OracleDiagnostics`] says why the episodes that did not complete ended and how often no
//! safe picking cell existed; [`evaluate_oracle`] runs [`evaluate`] and returns both.

use crate::config::SimConfig;
use crate::env::{Env, Obs, Pixel, Prediction};
use crate::metrics::{EndCause, EpisodeStats, Metrics};
use crate::policy::{Decision, EvalError, EvalSpec, Policy, PolicyFailure, evaluate};
use crate::rng::SimRng;
use crate::{grasp, suction};
use serde::Serialize;
use std::collections::BTreeMap;

/// How the oracle searches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct OracleConfig {
    /// Simulate each candidate pick on a copy of the scene and avoid picks after which an
    /// object leaves the basket. Default true.
    pub lookahead: bool,
    /// Most distinct objects whose pick is simulated ahead per step; when all of them lose
    /// objects, the pick that loses fewest is taken. Default 32 (every object of a 30-object
    /// bin: at test-30, seed 13, the first six picking objects all pushed one out).
    pub lookahead_objects: usize,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self { lookahead: true, lookahead_objects: 32 }
    }
}

/// Why the episodes that did not complete ended, as the oracle saw them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct IncompleteCauses {
    /// An object left the basket while picking.
    pub object_lost: usize,
    /// The budget ran out with objects left that no cell could pick safely.
    pub no_safe_picking_cell: usize,
    /// The budget ran out although picking cells were left (cannot happen unless the budget is
    /// below the objects' count).
    pub budget_spent: usize,
    /// A collision (the oracle takes none; counted in case a prediction were wrong).
    pub collision: usize,
    /// An IK failure (as for collisions).
    pub ik_failure: usize,
    /// Nothing stayed in the basket after the drop.
    pub empty_after_drop: usize,
}

/// What the oracle found over the episodes it played (serializable for the eval JSON).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct OracleDiagnostics {
    /// Episodes closed by [`Policy::end_episode`].
    pub episodes: usize,
    /// Decisions made.
    pub steps: usize,
    /// Cells whose grasp and suction rays were computed.
    pub cells_checked: usize,
    /// Cells whose arm approach was planned too (a full [`Env::predict`]).
    pub approaches_planned: usize,
    /// Picks simulated ahead on a copy of the scene.
    pub lookaheads: usize,
    /// Picks taken although the look-ahead saw an object leave the basket (no pick of another
    /// object among those tried lost none).
    pub picks_with_predicted_loss: usize,
    /// Steps at which no cell would pick without ending the episode.
    pub steps_without_safe_cell: usize,
    /// Of those, steps where no cell even had a clear approach that misses (the oracle then
    /// had to take a cell that ends the episode).
    pub steps_without_safe_miss: usize,
    /// Why the episodes that did not complete ended.
    pub incomplete: IncompleteCauses,
    /// Instances left in the basket that no cell could pick when an episode ended stuck, with
    /// how often.
    pub unpickable_objects: BTreeMap<String, usize>,
}

/// The privileged upper-bound picker.
#[derive(Debug, Clone, Default)]
pub struct Oracle {
    config: OracleConfig,
    diagnostics: OracleDiagnostics,
    /// The last decision was taken with no safe picking cell.
    stuck: bool,
    /// The depth image of the last stuck step and the cell taken then (a miss moves nothing).
    stuck_at: Option<(Vec<f32>, Pixel)>,
}

/// The cells that show a surface, best first: highest (smallest depth) first, ties by index.
pub fn ranked_cells(obs: &Obs, env: &Env) -> Vec<Pixel> {
    let (w, _) = env.action_size();
    let stride = env.config().camera.action_stride;
    let mut cells: Vec<(f32, usize)> = (0..obs.valid.len())
        .filter(|&i| obs.valid[i])
        .map(|i| {
            let (x, y) = grasp::image_pixel(i % w, i / w, stride);
            (obs.depth[y * obs.width + x], i)
        })
        .collect();
    cells.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    cells.into_iter().map(|(_, i)| Pixel { x: i % w, y: i / w }).collect()
}

/// Whether the cup's seven rays at `cell` all see one object (the cheap half of a
/// prediction: no arm planning). `false` where the cell shows no surface.
pub fn rays_hold(env: &Env, cell: Pixel) -> bool {
    env.grasp_for(cell).is_some_and(|g| {
        suction::attempt(env.scene(), g.point, g.normal, &env.config().suction).held.is_some()
    })
}

/// Objects that leave the basket when scene object `object` (a position in
/// `env.scene().objects`) is picked: the pick and re-settle of [`Env::step`] on a copy of the
/// scene. `None` when there is no such object.
pub fn losses_if_picked(env: &Env, object: usize) -> Option<usize> {
    if object >= env.scene().objects.len() {
        return None;
    }
    let mut copy = env.scene().clone();
    let before = copy.lost;
    copy.remove_object(object);
    copy.settle(env.config().physics.max_settle_steps);
    copy.remove_lost();
    Some(copy.lost - before)
}

impl Oracle {
    /// An oracle that searches as `config` says.
    pub fn new(config: OracleConfig) -> Self {
        Self { config, ..Self::default() }
    }

    /// What it found so far.
    pub fn diagnostics(&self) -> &OracleDiagnostics {
        &self.diagnostics
    }

    /// The decision for `env`'s current scene.
    fn decide(&mut self, obs: &Obs, env: &Env) -> Pixel {
        let d = &mut self.diagnostics;
        d.steps += 1;
        if let Some((depth, cell)) = &self.stuck_at
            && same_bits(depth, &obs.depth)
        {
            d.steps_without_safe_cell += 1;
            self.stuck = true;
            return *cell;
        }
        self.stuck = false;
        self.stuck_at = None;
        let cells = ranked_cells(obs, env);
        // (losses, cell) of the best pick seen ahead so far, and the objects already tried.
        let mut best: Option<(usize, Pixel)> = None;
        let mut tried: Vec<usize> = Vec::new();
        let mut misses: Vec<Pixel> = Vec::new();
        for &cell in &cells {
            d.cells_checked += 1;
            if !rays_hold(env, cell) {
                misses.push(cell);
                continue;
            }
            d.approaches_planned += 1;
            let Ok(prediction) = env.predict(cell) else { continue };
            // Rays that hold with an unsafe approach: not a candidate, not a miss either.
            let Some(object) = prediction.held() else { continue };
            if !self.config.lookahead {
                return cell;
            }
            if tried.contains(&object) {
                continue;
            }
            tried.push(object);
            d.lookaheads += 1;
            let Some(losses) = losses_if_picked(env, object) else { continue };
            if losses == 0 {
                return cell;
            }
            if best.is_none_or(|(fewest, _)| losses < fewest) {
                best = Some((losses, cell));
            }
            if tried.len() >= self.config.lookahead_objects {
                break;
            }
        }
        if let Some((_, cell)) = best {
            d.picks_with_predicted_loss += 1;
            return cell;
        }
        // No cell picks: take a clear miss (nothing moves; the budget runs on).
        d.steps_without_safe_cell += 1;
        self.stuck = true;
        let safe_miss = misses.iter().copied().find(|&cell| {
            d.approaches_planned += 1;
            matches!(env.predict(cell), Ok(Prediction::Miss(_) | Prediction::NoSurface))
        });
        let cell = safe_miss.unwrap_or_else(|| {
            d.steps_without_safe_miss += 1;
            cells.first().copied().unwrap_or(Pixel { x: 0, y: 0 })
        });
        self.stuck_at = Some((obs.depth.clone(), cell));
        cell
    }
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

impl Policy for Oracle {
    fn name(&self) -> String {
        "oracle".into()
    }

    fn act(&mut self, obs: &Obs, env: &Env, _rng: &mut SimRng) -> Result<Decision, PolicyFailure> {
        if env.episode_stats().attempts == 0 {
            self.stuck = false;
            self.stuck_at = None;
        }
        Ok(Decision::at(self.decide(obs, env)))
    }

    fn end_episode(&mut self, env: &Env) {
        let d = &mut self.diagnostics;
        d.episodes += 1;
        let stats: &EpisodeStats = env.episode_stats();
        let causes = &mut d.incomplete;
        match stats.end {
            Some(EndCause::Completed) | None => {}
            Some(EndCause::Collision) => causes.collision += 1,
            Some(EndCause::IkFailure) => causes.ik_failure += 1,
            Some(EndCause::ObjectLost) => causes.object_lost += 1,
            Some(EndCause::EmptyAfterDrop) => causes.empty_after_drop += 1,
            Some(EndCause::BudgetSpent) if self.stuck => {
                causes.no_safe_picking_cell += 1;
                for object in &env.scene().objects {
                    *d.unpickable_objects.entry(object.model.name.clone()).or_default() += 1;
                }
            }
            Some(EndCause::BudgetSpent) => causes.budget_spent += 1,
        }
        self.stuck = false;
        self.stuck_at = None;
    }
}

/// [`evaluate`] with a fresh [`Oracle`]: the paper's metrics and the oracle's diagnostics.
pub fn evaluate_oracle(
    sim: &SimConfig,
    spec: &EvalSpec,
    config: OracleConfig,
    on_episode: impl FnMut(usize, &EpisodeStats),
) -> Result<(Metrics, OracleDiagnostics), EvalError> {
    let mut oracle = Oracle::new(config);
    let metrics = evaluate(&mut oracle, sim, spec, on_episode)?;
    Ok((metrics, oracle.diagnostics))
}
