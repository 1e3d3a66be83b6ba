//! pickfleet-nets: the networks, on libtorch through tch — the ResNet building
//! blocks, the CODs ResNet34-8s descriptor network, the picking policy and its variants, the
//! one [`input`] normalization, an Adam optimizer whose state we own (so checkpoints can restore
//! it), checked safetensors loading that names the tensor that does not fit, the
//! [`checkpoint`] store, and seeded initialization that other threads cannot disturb. It knows
//! neither the simulator nor the transport: weights leave and enter as [`NamedF32`] tensors.

mod act;
pub mod adam;
pub mod checkpoint;
pub mod cods;
pub mod densenet;
pub mod device;
pub mod exchange;
pub mod fold;
#[cfg(test)]
mod fold_tests;
pub mod input;
pub mod model_card;
pub mod policy;
pub mod policy_io;
#[cfg(test)]
mod policy_tests;
#[cfg(test)]
mod position_tests;
pub mod resnet;
#[cfg(test)]
mod safety_tests;
pub mod seed;
pub mod weights;

pub use act::Acted;
pub use adam::Adam;
pub use cods::{CodsFeatures, CodsNet, CodsNetSpec, InputMode, Projection};
pub use exchange::{NamedF32, TensorSource};
pub use policy::{PolicyError, PolicyNet, PolicyOutput, PolicySpec};
pub use policy_io::{Decision, PickObs, PolicyInput};
pub use weights::WeightsError;
