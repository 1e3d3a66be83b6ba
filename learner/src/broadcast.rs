//! Weight broadcast: the learner's trainable tensors as one weights message (only the
//! trainable tensors travel, f32, under the var store's names, with a version).

use pickfleet_nets::{PolicyError, PolicyNet};
use pickfleet_transport::wire::{WeightsBuffer, WeightsBuilder};

/// The weights message of `policy` at `version`.
pub fn weights_message(policy: &PolicyNet, version: u64) -> Result<WeightsBuffer, PolicyError> {
    let mut builder = WeightsBuilder::new();
    for t in policy.export_trainable()? {
        builder
            .push_f32(&t.name, &t.shape, &t.values)
            .map_err(|e| PolicyError::WeightsMessage(e.to_string()))?;
    }
    Ok(builder.finish(version))
}
