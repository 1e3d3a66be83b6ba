//! The network policy: a [`PolicyNet`] behind the simulator's [`Policy`] seam, so the actor's
//! env loop, `pickfleet eval --policy CKPT` and the periodic evaluation during training run the
//! same code. Each decision draws one uniform from the caller's stream (the sample, by inverse
//! CDF over the masked categorical); a greedy policy takes the most likely valid cell.
//! [`WeightsSource`] feeds a received weights message to the network.

use pickfleet_nets::{PickObs, PolicyNet, TensorSource};
use pickfleet_sim::policy::{Decision, Policy, PolicyFailure};
use pickfleet_sim::{Env, Obs, Pixel, SimRng};
use pickfleet_transport::wire::WeightsView;
use std::borrow::Borrow;

/// `PickObs` borrowing a simulator observation.
pub fn pick_obs(obs: &Obs) -> PickObs<'_> {
    PickObs {
        width: obs.width,
        height: obs.height,
        rgb: &obs.rgb,
        depth: &obs.depth,
        valid: &obs.valid,
    }
}

/// A picking network as a [`Policy`]: owned (`NetworkPolicy<PolicyNet>`, an actor's copy) or
/// borrowed (`NetworkPolicy<&PolicyNet>`, the learner's live network during training).
#[derive(Debug)]
pub struct NetworkPolicy<N = PolicyNet> {
    net: N,
    greedy: bool,
    name: String,
}

impl<N: Borrow<PolicyNet>> NetworkPolicy<N> {
    /// `net` sampling its actions, or taking the most likely one when `greedy`.
    pub fn new(net: N, greedy: bool, name: impl Into<String>) -> Self {
        Self { net, greedy, name: name.into() }
    }

    /// The network.
    pub fn net(&self) -> &PolicyNet {
        self.net.borrow()
    }

    /// Decisions for `obs`, one uniform of `rngs[i]` each, in one batched inference.
    fn decide(&self, obs: &[PickObs<'_>], rngs: &mut [&mut SimRng]) -> Vec<Decision> {
        let uniforms: Vec<f64> = rngs.iter_mut().map(|r| f64::from(r.unit())).collect();
        let (decisions, _) = self.net().act(obs, self.greedy, &uniforms);
        decisions
            .into_iter()
            .map(|d| Decision {
                pixel: Pixel { x: d.x as usize, y: d.y as usize },
                log_prob: Some(d.log_prob),
                value: Some(d.value),
            })
            .collect()
    }
}

impl NetworkPolicy<PolicyNet> {
    /// The network, to swap weights in.
    pub fn net_mut(&mut self) -> &mut PolicyNet {
        &mut self.net
    }
}

impl<N: Borrow<PolicyNet>> Policy for NetworkPolicy<N> {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn act(&mut self, obs: &Obs, _env: &Env, rng: &mut SimRng) -> Result<Decision, PolicyFailure> {
        Ok(self.decide(&[pick_obs(obs)], &mut [rng])[0])
    }

    fn act_batch(
        &mut self,
        envs: &[&Env],
        rngs: &mut [SimRng],
    ) -> Result<Vec<Decision>, PolicyFailure> {
        let obs: Vec<PickObs<'_>> = envs.iter().map(|e| pick_obs(e.observation())).collect();
        let mut rngs: Vec<&mut SimRng> = rngs.iter_mut().collect();
        Ok(self.decide(&obs, &mut rngs))
    }
}

/// A decoded weights message as a [`TensorSource`] for [`PolicyNet::import_trainable`].
#[derive(Debug)]
pub struct WeightsSource<'a, 'b>(pub &'a WeightsView<'b>);

impl TensorSource for WeightsSource<'_, '_> {
    fn names(&self) -> Vec<&str> {
        self.0.manifest.iter().map(|e| e.name.as_str()).collect()
    }
    fn shape(&self, name: &str) -> Option<Vec<u64>> {
        self.0.entry(name).map(|e| e.shape.clone())
    }
    fn read_f32(&self, name: &str, out: &mut [f32]) -> Result<(), String> {
        self.0.f32_into(name, out).map_err(|e| e.to_string())
    }
}
