//! The clipped actor-critic learner: [`batch`] (chunks → lag check → GAE →
//! batches), [`loss`] (clipped surrogate, smooth-L1 value loss, entropy, gradient clip),
//! [`update`] (epochs of minibatches, Adam on the trainable part of the policy, checkpoint form)
//! and [`run`] (the learner loop over a `LearnerTransport`).

pub mod batch;
pub mod loss;
pub mod run;
pub mod update;

#[cfg(test)]
mod tests;

pub use batch::{Batch, Batcher, Offer, gae};
pub use run::{LearnerCounters, LearnerError, LearnerLoop, UpdateReport};
pub use update::{Trainer, UpdateStats};
