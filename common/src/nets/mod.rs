//! Networks shared by the learner and the actors (DESIGN §5): the ResNet building blocks, the
//! CODs ResNet34-8s descriptor network, an Adam optimizer whose state we own (so checkpoints can
//! restore it), checked safetensors loading that names the tensor that does not fit, and seeded
//! initialization that other threads cannot disturb.

pub mod adam;
pub mod cods;
pub mod device;
pub mod policy;
pub mod policy_io;
#[cfg(test)]
mod policy_tests;
pub mod resnet;
pub mod seed;
pub mod weights;

pub use adam::Adam;
pub use cods::{CodsFeatures, CodsNet, CodsNetSpec, InputMode};
pub use policy::{PolicyError, PolicyNet, PolicyOutput, PolicySpec};
pub use policy_io::{Decision, PickObs, PolicyInput};
pub use weights::WeightsError;
