//! The clipped actor-critic learner: [`batch`] (chunks → lag check → GAE →
//! batches), [`labels`] (the planner's labels as the safety terms' tensors), [`loss`] (clipped surrogate, smooth-L1 value loss, entropy, gradient clip),
//! [`update`] (epochs of minibatches, Adam on the trainable part of the policy, checkpoint form)
//! [`run`] (the learner loop over a `LearnerTransport`) and [`saves`] (its checkpoint writes, which
//! may fail without stopping it).

pub mod batch;
mod labels;
pub mod loss;
pub mod run;
pub mod saves;
pub mod update;

#[cfg(test)]
mod tests;

pub use batch::{Batch, Batcher, Offer, gae};
pub use run::{LearnerCounters, LearnerError, LearnerLoop, UpdateReport};
pub use saves::SaveMetrics;
pub use update::{Trainer, UpdateStats};
