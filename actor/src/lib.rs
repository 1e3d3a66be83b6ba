//! pickfleet-actor: the actor side of the fleet — it runs [`pickfleet_sim`] environments, picks
//! actions with the local copy of the policy ([`policy`]), and streams trajectories to the
//! learner ([`rollout`], [`process`]); the fleet's [`evaluator`] runs the same policy on the
//! evaluation cells.

pub mod evaluator;
pub mod policy;
pub mod process;
pub mod rollout;
