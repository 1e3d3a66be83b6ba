//! pickfleet-learner: the learner side of the fleet — the clipped actor-critic update loop
//! ([`ac`]) over the actors' trajectories, the handshake that decides whose trajectories are
//! taken ([`admission`]), weight [`broadcast`], checkpoints, and the learner [`process`]. CODs pre-training is its own crate (`pickfleet-cods`); evaluation is the
//! simulator's one `evaluate` loop.

pub mod ac;
pub mod admission;
pub mod broadcast;
pub mod process;
