//! The paper's three metrics (DESIGN §4): completion (share of runs in which every object was
//! picked), average objects picked per run, and success rate (successful picks / picks, averaged
//! over the completed runs); plus IK failures, collisions and objects lost.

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
    /// Objects that left the basket (drop included).
    pub lost: usize,
    /// Sum of rewards.
    pub episode_return: f32,
    /// Every object was picked.
    pub completed: bool,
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
    /// Objects lost in all episodes.
    pub objects_lost: usize,
    /// Mean episode return.
    pub mean_return: f64,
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
            ..Default::default()
        };
        let failed = EpisodeStats {
            objects_start: 2,
            attempts: 1,
            successes: 0,
            ik_failures: 1,
            ..Default::default()
        };
        let m = Metrics::from_episodes(&[done, failed]);
        assert_eq!(m.completion, 0.5);
        assert_eq!(m.avg_picked, 1.0);
        assert_eq!(m.success_rate, Some(0.5));
        assert_eq!(m.success_rate_all, 0.4);
        assert_eq!(m.ik_failures, 1);
        assert_eq!(Metrics::from_episodes(&[]).episodes, 0);
    }
}
