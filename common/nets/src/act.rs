//! `PolicyNet::act`: observations in, one decision per observation out — the batched inference
//! of the actors, the evaluator and `pickfleet eval` (through `pickfleet_actor`'s network policy).

use crate::policy::PolicyNet;
use crate::policy_io::{Decision, PickObs, PolicyInput, masked_log_probs, sample_index};
use tch::{Device, Tensor};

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
        assert_eq!(obs.len(), uniforms.len(), "one uniform per observation");
        tch::no_grad(|| {
            let device = self.trainable().device();
            let input = PolicyInput::from_obs(obs, device);
            let out = self.forward_inference(&input);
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
            (decisions, probs)
        })
    }
}
