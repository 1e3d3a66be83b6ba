//! pickfleet-actor: the actor side of the fleet — it runs [`pickfleet_sim`] environments, picks
//! actions with the local copy of the policy, and streams trajectories to the learner.

pub mod dataset;
pub mod process;
pub mod rollout;
