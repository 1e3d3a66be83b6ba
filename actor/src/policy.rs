//! The network policy: a [`PolicyNet`] behind the simulator's [`Policy`] seam, so the actor's
//! env loop, `pickfleet eval --policy CKPT` and the periodic evaluation during training run the
//! same code. Each decision draws one uniform from the caller's stream (the sample, by inverse
//! CDF over the masked categorical); a greedy policy takes the most likely valid cell.
//!
//! A greedy policy also leaves out the cells it already chose while the scene stayed the same
//! ([`Retries`]): a failed pick that moves nothing gives the same observation again, and the
//! most likely cell of the same observation is the same cell, so without this a greedy policy
//! repeats one failed pick until the action budget ends the episode.
//!
//! A network with the safety head leaves out the cells it predicts unsafe
//! ([`pickfleet_nets::policy_io::safety_mask`], after the greedy policy's tried cells). The mask a
//! decision was drawn from is kept ([`NetworkPolicy::acted_masks`]): the actor records it in the
//! trajectory, so the learner's log-probabilities are over the same cells.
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
    /// Per observation of the last decision batch: the mask the decision was drawn from, where
    /// it differs from the observation's valid mask.
    acted_masks: Vec<Option<Vec<bool>>>,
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
        Self { net, greedy, name: name.into(), retries: Vec::new(), acted_masks: Vec::new() }
    }

    /// Per observation of the last decision batch (`act` or `act_batch`), the valid mask its
    /// action was drawn from where that is not the observation's own: the cells the safety
    /// head predicted unsafe and (greedy) the cells tried before on the same scene left out.
    pub fn acted_masks(&self) -> &[Option<Vec<bool>>] {
        &self.acted_masks
    }

    /// The network.
    pub fn net(&self) -> &PolicyNet {
        self.net.borrow()
    }

    /// Decisions for `obs`, one uniform of `rngs[i]` each, in one batched inference.
    fn decide(&mut self, obs: &[PickObs<'_>], rngs: &mut [&mut SimRng]) -> Vec<Decision> {
        let uniforms: Vec<f64> = rngs.iter_mut().map(|r| f64::from(r.unit())).collect();
        let (decisions, probs) = if self.greedy {
            self.retries.resize(self.retries.len().max(obs.len()), Retries::default());
            let masks: Vec<Vec<bool>> =
                obs.iter().zip(&mut self.retries).map(|(o, r)| r.mask(o)).collect();
            let masked: Vec<PickObs<'_>> =
                obs.iter().zip(&masks).map(|(o, m)| PickObs { valid: m, ..*o }).collect();
            let acted = self.net.borrow().act_masked(&masked, true, &uniforms);
            let map_w = self.net.borrow().spec().action_size.1 as usize;
            for (d, r) in acted.decisions.iter().zip(&mut self.retries) {
                r.tried.push(d.y as usize * map_w + d.x as usize);
            }
            self.acted_masks = acted
                .masks
                .into_iter()
                .zip(masks)
                .zip(obs)
                .map(|((head, retry), o)| Some(head.unwrap_or(retry)).filter(|m| m != o.valid))
                .collect();
            (acted.decisions, acted.probs)
        } else {
            let acted = self.net().act_masked(obs, false, &uniforms);
            self.acted_masks = acted.masks;
            (acted.decisions, acted.probs)
        };
        let cells = (probs.size()[1] as usize).max(1);
        let probs = Vec::<f32>::try_from(probs.flatten(0, -1)).expect("f32 probabilities");
        decisions
            .into_iter()
            .zip(probs.chunks(cells))
            .map(|(d, p)| Decision {
                pixel: Pixel { x: d.x as usize, y: d.y as usize },
                log_prob: Some(d.log_prob),
                value: Some(d.value),
                probs: Some(p.to_vec()),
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
        Ok(self.decide(&[pick_obs(obs)], &mut [rng]).swap_remove(0))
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
        tiny_net_with(false, 0.5)
    }

    fn tiny_net_with(safety_head: bool, safety_threshold: f64) -> PolicyNet {
        let cods = CodsNetSpec { input: InputMode::Rgbd, width: 0.0625, descriptor_dim: 4 };
        // One file per network: the tests run on parallel threads of one process.
        static NETS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NETS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir()
            .join(format!("pickfleet-network-test-{}-{n}.safetensors", std::process::id()));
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
            safety_head,
            safety_threshold,
            position_branch: false,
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
        // The cells taken on the current scene.
        let mut tried: Vec<usize> = Vec::new();
        let mut choose = |depth: &[f32], tried: &mut Vec<usize>| {
            let obs = PickObs { width: 32, height: 32, rgb: &rgb, depth, valid: &valid };
            let d = policy.decide(&[obs], &mut [&mut rng]).swap_remove(0);
            let cell = d.pixel.y * 16 + d.pixel.x;
            assert!(valid[cell], "an invalid cell");
            // The decision carries the distribution it was drawn from: over the mask without
            // the cells already tried on this scene, its most likely cell the one taken.
            let p = d.probs.expect("a network decision's distribution");
            let sum: f32 = p.iter().sum();
            assert!((sum - 1.0).abs() < 1e-4, "sums to {sum}");
            let top = (0..p.len()).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap();
            assert_eq!(p[top], p[cell], "greedy took a cell below the top");
            assert!((p[cell].ln() - d.log_prob.unwrap()).abs() < 1e-4);
            for &t in tried.iter() {
                assert_eq!(p[t], 0.0, "a tried cell kept probability");
            }
            tried.push(cell);
            d.pixel
        };
        let first = choose(&depth, &mut tried);
        let second = choose(&depth, &mut tried);
        let third = choose(&depth, &mut tried);
        assert!(first != second && second != third && first != third, "a cell repeated");
        // The scene changed: every cell may be chosen again, the most likely one first.
        depth[0] += 0.01;
        tried.clear();
        let again = choose(&depth, &mut tried);
        let depth_again = depth.clone();
        assert_ne!(choose(&depth_again, &mut tried), again);
        let mut fresh = NetworkPolicy::new(tiny_net(), true, "greedy");
        let obs = PickObs { width: 32, height: 32, rgb: &rgb, depth: &depth, valid: &valid };
        assert_eq!(fresh.decide(&[obs], &mut [&mut SimRng::derive(0, 1)])[0].pixel, again);
    }

    #[test]
    fn the_acted_masks_say_what_the_head_and_the_retries_left_out() {
        let rgb: Vec<u8> = (0..32 * 32 * 3).map(|i| (i * 5 % 256) as u8).collect();
        let depth: Vec<f32> = (0..32 * 32).map(|i| 0.4 + (i % 11) as f32 * 1e-3).collect();
        let valid: Vec<bool> = (0..16 * 16).map(|i| i % 5 != 0).collect();
        let obs = PickObs { width: 32, height: 32, rgb: &rgb, depth: &depth, valid: &valid };
        // Without the head a sampling policy draws from the observation's own mask.
        let mut sampling = NetworkPolicy::new(tiny_net(), false, "sampling");
        sampling.decide(&[obs], &mut [&mut SimRng::derive(0, 1)]);
        assert_eq!(sampling.acted_masks(), [None]);
        // A head at threshold 1 leaves every cell in: the greedy policy's first choice is from
        // the whole mask, its second from the mask without the first.
        let mut greedy = NetworkPolicy::new(tiny_net_with(true, 1.0), true, "greedy");
        let first = greedy.decide(&[obs], &mut [&mut SimRng::derive(0, 1)])[0].pixel;
        assert_eq!(greedy.acted_masks(), [None]);
        greedy.decide(&[obs], &mut [&mut SimRng::derive(0, 1)]);
        let mut without_first = valid.clone();
        without_first[first.y * 16 + first.x] = false;
        assert_eq!(greedy.acted_masks(), [Some(without_first)]);
        // At threshold 0.5 the head's mask is the acting rule's, on top of the retries.
        let net = tiny_net_with(true, 0.5);
        let input = pickfleet_nets::PolicyInput::from_obs(&[obs], tch::Device::Cpu);
        let logits = net.forward(&input).unsafe_logits.expect("the head");
        let p = Vec::<f32>::try_from(logits.sigmoid().flatten(0, -1)).unwrap();
        let rule = pickfleet_nets::policy_io::safety_mask(&valid, &p, 0.5);
        let mut head = NetworkPolicy::new(net, false, "head");
        let d = head.decide(&[obs], &mut [&mut SimRng::derive(0, 2)]).swap_remove(0);
        let acted = head.acted_masks()[0].clone().unwrap_or_else(|| valid.clone());
        assert_eq!(acted, rule);
        assert!(rule[d.pixel.y * 16 + d.pixel.x]);
    }
}
