//! The network policy: a [`PolicyNet`] behind the simulator's [`Policy`] seam, so the actor's
//! env loop, `pickfleet eval --policy CKPT` and the periodic evaluation during training run the
//! same code. Each decision draws one uniform from the caller's stream (the sample, by inverse
//! CDF over the masked categorical); a greedy policy takes the most likely valid cell.
//!
//! A greedy policy also leaves out the cells it already chose while the scene stayed the same
//! ([`Retries`]): a failed pick that moves nothing gives the same observation again, and the
//! most likely cell of the same observation is the same cell, so without this a greedy policy
//! repeats one failed pick until the action budget ends the episode.
//! [`WeightsSource`] feeds a received weights message to the network.

use pickfleet_nets::{PickObs, PolicyNet, TensorSource};
use pickfleet_sim::policy::{Decision, Policy, PolicyFailure};
use pickfleet_sim::{Env, Obs, Pixel, SimRng};
use pickfleet_transport::wire::WeightsView;
use std::borrow::Borrow;
use std::hash::{Hash, Hasher};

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
    /// Per environment (position in the batch): the greedy policy's cells tried on the
    /// current scene.
    retries: Vec<Retries>,
}

/// The cells a greedy policy chose while an environment's scene did not change (same depth
/// image, bit for bit); cleared when it changes.
#[derive(Debug, Default, Clone)]
struct Retries {
    scene: u64,
    tried: Vec<usize>,
}

impl Retries {
    /// The valid mask of `obs` without the cells tried on this scene (the whole mask again
    /// when every valid cell was tried); forgets them first if the scene changed.
    fn mask(&mut self, obs: &PickObs<'_>) -> Vec<bool> {
        let scene = scene_hash(obs.depth);
        if scene != self.scene {
            self.scene = scene;
            self.tried.clear();
        }
        let mut valid = obs.valid.to_vec();
        for &cell in &self.tried {
            valid[cell] = false;
        }
        if valid.iter().any(|&v| v) { valid } else { obs.valid.to_vec() }
    }
}

/// A hash of a depth image's bits: equal for an unchanged scene.
fn scene_hash(depth: &[f32]) -> u64 {
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    for d in depth {
        d.to_bits().hash(&mut hasher);
    }
    hasher.finish()
}

impl<N: Borrow<PolicyNet>> NetworkPolicy<N> {
    /// `net` sampling its actions, or taking the most likely one when `greedy`.
    pub fn new(net: N, greedy: bool, name: impl Into<String>) -> Self {
        Self { net, greedy, name: name.into(), retries: Vec::new() }
    }

    /// The network.
    pub fn net(&self) -> &PolicyNet {
        self.net.borrow()
    }

    /// Decisions for `obs`, one uniform of `rngs[i]` each, in one batched inference.
    fn decide(&mut self, obs: &[PickObs<'_>], rngs: &mut [&mut SimRng]) -> Vec<Decision> {
        let uniforms: Vec<f64> = rngs.iter_mut().map(|r| f64::from(r.unit())).collect();
        let decisions = if self.greedy {
            self.retries.resize(self.retries.len().max(obs.len()), Retries::default());
            let masks: Vec<Vec<bool>> =
                obs.iter().zip(&mut self.retries).map(|(o, r)| r.mask(o)).collect();
            let masked: Vec<PickObs<'_>> =
                obs.iter().zip(&masks).map(|(o, m)| PickObs { valid: m, ..*o }).collect();
            let (decisions, _) = self.net.borrow().act(&masked, true, &uniforms);
            let map_w = self.net.borrow().spec().action_size.1 as usize;
            for (d, r) in decisions.iter().zip(&mut self.retries) {
                r.tried.push(d.y as usize * map_w + d.x as usize);
            }
            decisions
        } else {
            self.net().act(obs, false, &uniforms).0
        };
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

#[cfg(test)]
mod tests {
    use super::*;
    use pickfleet_config::{PolicyNorm, PolicyVariant};
    use pickfleet_nets::{CodsNet, CodsNetSpec, InputMode, PolicySpec, weights};

    fn tiny_net() -> PolicyNet {
        let cods = CodsNetSpec { input: InputMode::Rgbd, width: 0.0625, descriptor_dim: 4 };
        let path = std::env::temp_dir()
            .join(format!("pickfleet-network-test-{}.safetensors", std::process::id()));
        let (vs, _net) = CodsNet::seeded(cods, 2);
        weights::save_var_store(&vs, &path).unwrap();
        let spec = PolicySpec {
            variant: PolicyVariant::CodsDepth,
            cods,
            depth_width: 0.0625,
            decoder_width: 0.0625,
            value_hidden: 8,
            action_size: (16, 16),
            norm: PolicyNorm::Batch,
        };
        let net = PolicyNet::new(spec, &path, tch::Device::Cpu, 1).unwrap();
        let _ = std::fs::remove_file(&path);
        net
    }

    #[test]
    fn greedy_does_not_repeat_a_cell_on_an_unchanged_scene() {
        let mut policy = NetworkPolicy::new(tiny_net(), true, "greedy");
        let rgb: Vec<u8> = (0..32 * 32 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let mut depth: Vec<f32> = (0..32 * 32).map(|i| 0.4 + (i % 13) as f32 * 1e-3).collect();
        let valid: Vec<bool> = (0..16 * 16).map(|i| i % 3 != 0).collect();
        let mut rng = SimRng::derive(0, 1);
        let mut choose = |depth: &[f32]| {
            let obs = PickObs { width: 32, height: 32, rgb: &rgb, depth, valid: &valid };
            let d = policy.decide(&[obs], &mut [&mut rng])[0];
            assert!(valid[d.pixel.y * 16 + d.pixel.x], "an invalid cell");
            d.pixel
        };
        let first = choose(&depth);
        let second = choose(&depth);
        let third = choose(&depth);
        assert!(first != second && second != third && first != third, "a cell repeated");
        // The scene changed: every cell may be chosen again, the most likely one first.
        depth[0] += 0.01;
        let again = choose(&depth);
        let depth_again = depth.clone();
        assert_ne!(choose(&depth_again), again);
        let mut fresh = NetworkPolicy::new(tiny_net(), true, "greedy");
        let obs = PickObs { width: 32, height: 32, rgb: &rgb, depth: &depth, valid: &valid };
        assert_eq!(fresh.decide(&[obs], &mut [&mut SimRng::derive(0, 1)])[0].pixel, again);
    }
}
