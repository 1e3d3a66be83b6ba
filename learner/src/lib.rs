//! pickfleet-learner: the learner side of the fleet — descriptor (CODs) training, the
//! actor-critic update loop over trajectories from the actors, weight broadcast and evaluation.

pub mod ac;
pub mod cods;
pub mod eval;
pub mod process;
