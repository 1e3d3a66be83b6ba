//! Networks shared by the learner and the actors (DESIGN §5): the ResNet building blocks, the
//! CODs ResNet34-8s descriptor network, an Adam optimizer whose state we own (so checkpoints can
//! restore it), and checked safetensors loading that names the tensor that does not fit.

pub mod adam;
pub mod cods;
pub mod resnet;
pub mod weights;

pub use adam::Adam;
pub use cods::{CodsFeatures, CodsNet, CodsNetSpec, InputMode};
pub use weights::WeightsError;
