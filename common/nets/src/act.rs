//! `PolicyNet::act`: observations in, one decision per observation out — the batched inference
//! of the actors, the evaluator and `pickfleet eval` (through `pickfleet_actor`'s network policy).
//! A network with the safety head first takes the cells it predicts unsafe out of each valid
//! mask ([`safety_mask`]), then chooses among the rest.

use crate::policy::PolicyNet;
use crate::policy_io::{
    Decision, PickObs, PolicyInput, masked_log_probs, safety_mask, sample_index,
};
use tch::{Device, Tensor};

/// What [`PolicyNet::act_masked`] gives a batch.
#[derive(Debug)]
pub struct Acted {
    /// One decision per observation.
    pub decisions: Vec<Decision>,
    /// `[N, A]` the probabilities the decisions were drawn from (for heatmaps).
    pub probs: Tensor,
    /// Per observation, the valid mask the decision was drawn from when the safety head changed
    /// it (`None`: the observation's own mask). A trajectory records this mask, so the learner's
    /// log-probabilities are over the cells the actor chose among.
    pub masks: Vec<Option<Vec<bool>>>,
}

impl PolicyNet {
    /// Chooses one action per observation under no-grad: sampled by inverse CDF at `uniforms[i]`
    /// (so the caller's seeded RNG makes it reproducible), or the most likely valid pixel when
    /// `greedy`. Also returns the `[N, A]` probabilities (for heatmaps).
    pub fn act(
        &self,
        obs: &[PickObs<'_>],
        greedy: bool,
        uniforms: &[f64],
    ) -> (Vec<Decision>, Tensor) {
        let acted = self.act_masked(obs, greedy, uniforms);
        (acted.decisions, acted.probs)
    }

    /// [`Self::act`], also returning the masks the safety head narrowed ([`Acted::masks`]).
    pub fn act_masked(&self, obs: &[PickObs<'_>], greedy: bool, uniforms: &[f64]) -> Acted {
        assert_eq!(obs.len(), uniforms.len(), "one uniform per observation");
        tch::no_grad(|| {
            let device = self.trainable().device();
            let mut input = PolicyInput::from_obs(obs, device);
            let out = self.forward_inference(&input);
            let mut masks = vec![None; obs.len()];
            if let Some(unsafe_logits) = &out.unsafe_logits {
                let p_unsafe = unsafe_logits.sigmoid().to_device(Device::Cpu);
                let valid = input.valid.to_device(Device::Cpu);
                let threshold = self.spec().safety_threshold;
                let mut rows = Vec::with_capacity(obs.len());
                for (i, mask) in masks.iter_mut().enumerate() {
                    let row = Vec::<bool>::try_from(valid.get(i as i64)).expect("bool mask");
                    let p = Vec::<f32>::try_from(p_unsafe.get(i as i64)).expect("f32 probs");
                    let kept = safety_mask(&row, &p, threshold);
                    if kept != row {
                        *mask = Some(kept.clone());
                    }
                    rows.push(Tensor::from_slice(&kept));
                }
                input.valid = Tensor::stack(&rows, 0).to_device(device);
            }
            let log_probs = masked_log_probs(&out.logits, &input.valid).to_device(Device::Cpu);
            let probs = log_probs.exp();
            let values =
                Vec::<f32>::try_from(out.value.to_device(Device::Cpu)).expect("f32 values");
            let map_w = self.spec().action_size.1 as usize;
            let decisions = (0..obs.len())
                .map(|i| {
                    let row = log_probs.get(i as i64);
                    let index = if greedy {
                        row.argmax(0, false).int64_value(&[]) as usize
                    } else {
                        let p = Vec::<f32>::try_from(probs.get(i as i64)).expect("f32 probs");
                        sample_index(&p, uniforms[i])
                    };
                    Decision {
                        x: (index % map_w) as u32,
                        y: (index / map_w) as u32,
                        log_prob: row.double_value(&[index as i64]) as f32,
                        value: values[i],
                    }
                })
                .collect();
            Acted { decisions, probs, masks }
        })
    }
}
