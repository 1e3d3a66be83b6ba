//! The paper's three metrics: completion (share of runs in which every object was
//! picked), average objects picked per run, and success rate (successful picks / picks, averaged
//! over the completed runs); plus IK failures, collisions, objects lost (in the drop and while
//! picking, apart) and why the episodes ended.

use pickfleet_stats::{bootstrap_mean_95, wilson_95};
use serde::Serialize;

/// Counters of one episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EpisodeStats {
    /// Objects in the basket after the drop.
    pub objects_start: usize,
    /// Actions taken.
    pub attempts: usize,
    /// Successful picks.
    pub successes: usize,
    /// Steps that ended in an IK failure.
    pub ik_failures: usize,
    /// Steps that ended in a collision.
    pub collisions: usize,
    /// Objects that left the basket (drop included): `lost_in_drop + lost_in_picking`.
    pub lost: usize,
    /// Sum of rewards.
    pub episode_return: f32,
    /// Every object was picked.
    pub completed: bool,
    /// Objects that left the basket during the drop (they are not in `objects_start`).
    pub lost_in_drop: usize,
    /// Objects that left the basket while picking (a re-settle pushed them out): each one makes
    /// the episode's completion impossible.
    pub lost_in_picking: usize,
    /// Why the episode ended; `None` while it runs.
    pub end: Option<EndCause>,
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EndCause {
    /// Every object was picked.
    Completed,
    /// The arm or cup touched the basket or the table.
    Collision,
    /// No IK solution on the approach.
    IkFailure,
    /// An object left the basket while picking (the bin emptied, or the budget ran out, with
    /// fewer picks than objects).
    ObjectLost,
    /// The action budget (`max_actions_per_object` × objects) was spent.
    BudgetSpent,
    /// No object stayed in the basket after the drop.
    EmptyAfterDrop,
}

impl EndCause {
    /// The cause of an episode that just ended with these counters (an unsafe arm first, then
    /// a pick loss, then the budget).
    pub fn of(stats: &EpisodeStats, ik_failure: bool, collision: bool) -> Self {
        if stats.completed {
            EndCause::Completed
        } else if collision {
            EndCause::Collision
        } else if ik_failure {
            EndCause::IkFailure
        } else if stats.objects_start == 0 {
            EndCause::EmptyAfterDrop
        } else if stats.lost_in_picking > 0 {
            EndCause::ObjectLost
        } else {
            EndCause::BudgetSpent
        }
    }
}

/// How many episodes ended for each [`EndCause`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct EndCauses {
    /// Every object picked.
    pub completed: usize,
    /// Ended by a collision.
    pub collision: usize,
    /// Ended by an IK failure.
    pub ik_failure: usize,
    /// An object left the basket while picking.
    pub object_lost: usize,
    /// The action budget was spent.
    pub budget_spent: usize,
    /// Nothing stayed in the basket after the drop.
    pub empty_after_drop: usize,
}

impl EndCauses {
    /// Counts one episode's cause.
    pub fn add(&mut self, cause: EndCause) {
        *match cause {
            EndCause::Completed => &mut self.completed,
            EndCause::Collision => &mut self.collision,
            EndCause::IkFailure => &mut self.ik_failure,
            EndCause::ObjectLost => &mut self.object_lost,
            EndCause::BudgetSpent => &mut self.budget_spent,
            EndCause::EmptyAfterDrop => &mut self.empty_after_drop,
        } += 1;
    }
}

/// Metrics over many episodes.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Metrics {
    /// Episodes aggregated.
    pub episodes: usize,
    /// Share of episodes in which every object was picked.
    pub completion: f64,
    /// Mean objects picked per episode.
    pub avg_picked: f64,
    /// Mean over completed episodes of successes / attempts; `None` without a completed episode.
    pub success_rate: Option<f64>,
    /// Successes / attempts over all episodes.
    pub success_rate_all: f64,
    /// Episodes ended by an IK failure.
    pub ik_failures: usize,
    /// Episodes ended by a collision.
    pub collisions: usize,
    /// Objects lost in all episodes: `lost_in_drop + lost_in_picking`.
    pub objects_lost: usize,
    /// Mean episode return.
    pub mean_return: f64,
    /// Objects that left the basket during the drops.
    pub lost_in_drop: usize,
    /// Objects that left the basket while picking.
    pub lost_in_picking: usize,
    /// Why the episodes ended (episodes still running are not counted).
    pub end_causes: EndCauses,
    /// 95 % intervals over the episodes.
    pub intervals: Intervals,
}

/// 95 % intervals of the paper's metrics: Wilson for the proportions (completion, successes of
/// all picks), a percentile bootstrap (2 000 resamples over episodes, fixed seed) for the means
/// (avg picked, and the success rate: a mean of per-episode rates over completed episodes, so
/// not one binomial proportion).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Intervals {
    /// Completed episodes of all.
    pub completion: [f64; 2],
    /// Mean objects picked per episode.
    pub avg_picked: [f64; 2],
    /// The success rate (mean over completed episodes; `None` without one).
    pub success_rate: Option<[f64; 2]>,
    /// Successes of all attempts.
    pub success_rate_all: [f64; 2],
}

impl Metrics {
    /// Aggregates finished episodes.
    pub fn from_episodes(episodes: &[EpisodeStats]) -> Self {
        let n = episodes.len();
        if n == 0 {
            return Self::default();
        }
        let completed: Vec<&EpisodeStats> = episodes.iter().filter(|e| e.completed).collect();
        let rate = |e: &EpisodeStats| {
            if e.attempts == 0 { 0.0 } else { e.successes as f64 / e.attempts as f64 }
        };
        let attempts: usize = episodes.iter().map(|e| e.attempts).sum();
        let successes: usize = episodes.iter().map(|e| e.successes).sum();
        Self {
            episodes: n,
            completion: completed.len() as f64 / n as f64,
            avg_picked: successes as f64 / n as f64,
            success_rate: (!completed.is_empty())
                .then(|| completed.iter().map(|e| rate(e)).sum::<f64>() / completed.len() as f64),
            success_rate_all: if attempts == 0 { 0.0 } else { successes as f64 / attempts as f64 },
            ik_failures: episodes.iter().map(|e| e.ik_failures).sum(),
            collisions: episodes.iter().map(|e| e.collisions).sum(),
            objects_lost: episodes.iter().map(|e| e.lost).sum(),
            mean_return: episodes.iter().map(|e| f64::from(e.episode_return)).sum::<f64>()
                / n as f64,
            lost_in_drop: episodes.iter().map(|e| e.lost_in_drop).sum(),
            lost_in_picking: episodes.iter().map(|e| e.lost_in_picking).sum(),
            intervals: Intervals {
                completion: wilson_95(completed.len(), n),
                avg_picked: bootstrap_mean_95(
                    &episodes.iter().map(|e| e.successes as f64).collect::<Vec<_>>(),
                    2000,
                    0x9e7a_11ed,
                ),
                success_rate: (!completed.is_empty()).then(|| {
                    let rates: Vec<f64> = completed.iter().map(|e| rate(e)).collect();
                    bootstrap_mean_95(&rates, 2000, 0x05ac_ce55)
                }),
                success_rate_all: wilson_95(successes, attempts),
            },
            end_causes: episodes.iter().filter_map(|e| e.end).fold(
                EndCauses::default(),
                |mut counts, cause| {
                    counts.add(cause);
                    counts
                },
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_follow_the_paper_definitions() {
        let done = EpisodeStats {
            objects_start: 2,
            attempts: 4,
            successes: 2,
            completed: true,
            lost: 1,
            lost_in_drop: 1,
            end: Some(EndCause::Completed),
            ..Default::default()
        };
        let failed = EpisodeStats {
            objects_start: 2,
            attempts: 1,
            successes: 0,
            ik_failures: 1,
            lost: 2,
            lost_in_picking: 2,
            end: Some(EndCause::IkFailure),
            ..Default::default()
        };
        let m = Metrics::from_episodes(&[done, failed]);
        assert_eq!((m.objects_lost, m.lost_in_drop, m.lost_in_picking), (3, 1, 2));
        assert_eq!(m.end_causes.completed, 1);
        assert_eq!(m.end_causes.ik_failure, 1);
        assert_eq!(m.end_causes.budget_spent, 0);
        assert_eq!(m.completion, 0.5);
        assert_eq!(m.avg_picked, 1.0);
        assert_eq!(m.success_rate, Some(0.5));
        assert_eq!(m.success_rate_all, 0.4);
        assert_eq!(m.ik_failures, 1);
        assert_eq!(Metrics::from_episodes(&[]).episodes, 0);
    }

    #[test]
    fn end_causes_put_an_unsafe_arm_before_a_loss_and_a_loss_before_the_budget() {
        let lost = EpisodeStats { objects_start: 3, lost_in_picking: 1, ..Default::default() };
        assert_eq!(EndCause::of(&lost, false, true), EndCause::Collision);
        assert_eq!(EndCause::of(&lost, true, false), EndCause::IkFailure);
        assert_eq!(EndCause::of(&lost, false, false), EndCause::ObjectLost);
        let spent = EpisodeStats { objects_start: 3, ..Default::default() };
        assert_eq!(EndCause::of(&spent, false, false), EndCause::BudgetSpent);
        assert_eq!(EndCause::of(&EpisodeStats::default(), false, false), EndCause::EmptyAfterDrop);
        let done = EpisodeStats { objects_start: 3, completed: true, ..Default::default() };
        assert_eq!(EndCause::of(&done, false, false), EndCause::Completed);
    }
}
