//! The reward and termination rules of an episode, as one pure function of what a step did
//! ([`score`]): [`Env::step`](crate::Env::step) calls it after acting, and the rules read here
//! without a scene. The numbers are `[sim.reward]`'s (the paper's by default).
//!
//! - A pick that holds its object earns `pick_success`, any other attempt `pick_failure`.
//! - The episode ends when the arm could not approach safely (an IK failure or a collision),
//!   when the bin is empty, or when the attempts reach the budget: `max_actions_per_object` per
//!   object at the start, rounded up.
//! - It is completed when the bin is empty and every object was picked (none lost).
//! - A step that ends the episode without completing it earns `terminal_failure` instead.

use crate::config::RewardConfig;

/// What one step did, as the rules read it (counts after the step).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepOutcome {
    /// The cup holds an object after this attempt.
    pub picked: bool,
    /// The arm could not approach the cell safely (IK failure or collision).
    pub unsafe_arm: bool,
    /// Objects still in the bin.
    pub objects_left: usize,
    /// Objects in the bin when the episode started.
    pub objects_start: usize,
    /// Successful picks so far, this one included.
    pub successes: usize,
    /// Attempts so far, this one included.
    pub attempts: usize,
}

/// The rules' verdict on a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub reward: f32,
    pub done: bool,
    /// Every object picked and the bin empty.
    pub completed: bool,
}

/// The most attempts an episode of `objects_start` objects gets.
pub fn action_budget(rules: &RewardConfig, objects_start: usize) -> usize {
    (objects_start as f32 * rules.max_actions_per_object).ceil() as usize
}

/// The reward of a step and whether it ends (and completes) the episode.
pub fn score(rules: &RewardConfig, step: &StepOutcome) -> Verdict {
    let mut reward = if step.picked { rules.pick_success } else { rules.pick_failure };
    let completed = step.objects_left == 0 && step.successes == step.objects_start;
    let done = step.unsafe_arm
        || step.objects_left == 0
        || step.attempts >= action_budget(rules, step.objects_start);
    if done && !completed {
        reward = rules.terminal_failure;
    }
    Verdict { reward, done, completed }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(picked: bool, objects_left: usize, successes: usize, attempts: usize) -> StepOutcome {
        StepOutcome {
            picked,
            unsafe_arm: false,
            objects_left,
            objects_start: 3,
            successes,
            attempts,
        }
    }

    #[test]
    fn picks_and_misses_earn_the_paper_rewards_until_the_end() {
        let rules = RewardConfig::default();
        let hit = score(&rules, &step(true, 2, 1, 1));
        assert_eq!(hit, Verdict { reward: 0.1, done: false, completed: false });
        let miss = score(&rules, &step(false, 2, 1, 2));
        assert_eq!(miss, Verdict { reward: -0.1, done: false, completed: false });
        let last = score(&rules, &step(true, 0, 3, 4));
        assert_eq!(last, Verdict { reward: 0.1, done: true, completed: true });
    }

    #[test]
    fn an_unsafe_arm_a_spent_budget_or_a_lost_object_end_it_as_a_failure() {
        let rules = RewardConfig::default();
        assert_eq!(action_budget(&rules, 3), 6);
        let collision = StepOutcome { unsafe_arm: true, ..step(false, 3, 0, 1) };
        assert_eq!(
            score(&rules, &collision),
            Verdict { reward: -1.0, done: true, completed: false }
        );
        let spent = score(&rules, &step(true, 1, 2, 6));
        assert_eq!(spent, Verdict { reward: -1.0, done: true, completed: false });
        // The bin is empty but one object fell out: the episode ends, not completed.
        let lost = score(&rules, &step(true, 0, 2, 3));
        assert_eq!(lost, Verdict { reward: -1.0, done: true, completed: false });
        let half = RewardConfig { max_actions_per_object: 1.5, ..rules };
        assert_eq!(action_budget(&half, 3), 5, "rounded up");
    }
}
