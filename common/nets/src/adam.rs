//! Adam (Kingma & Ba) with L2 weight decay added to the gradient, as `torch.optim.Adam`'s
//! `weight_decay`. Unlike tch's optimizer, its state (first and second moments, step count) is
//! ours, so a checkpoint can save and restore it exactly.

use super::weights::{self, WeightsError};
use std::collections::HashMap;
use std::path::Path;
use tch::{Kind, Tensor, nn};

/// Hyper-parameters of [`Adam`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the root of the second moment.
    pub eps: f64,
    /// L2 penalty added to the gradient.
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

/// Adam over the trainable variables of a var store, keyed by their names.
#[derive(Debug)]
pub struct Adam {
    config: AdamConfig,
    params: Vec<(String, Tensor)>,
    first: Vec<Tensor>,
    second: Vec<Tensor>,
    step: i64,
}

impl Adam {
    /// Adam over every trainable variable of `vs` (sorted by name), moments at zero.
    pub fn new(vs: &nn::VarStore, config: AdamConfig) -> Self {
        let params: Vec<(String, Tensor)> =
            weights::named_variables(vs).into_iter().filter(|(_, t)| t.requires_grad()).collect();
        let first = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let second = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self { config, params, first, second, step: 0 }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> i64 {
        self.step
    }

    /// The current learning rate.
    pub fn lr(&self) -> f64 {
        self.config.lr
    }

    /// Changes the learning rate (schedules call this before [`Adam::step`]).
    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// Clears the gradients of every parameter.
    pub fn zero_grad(&mut self) {
        for (_, p) in &mut self.params {
            p.zero_grad();
        }
    }

    /// One update from the gradients `backward()` left on the parameters. Parameters without a
    /// gradient are left alone.
    pub fn step(&mut self) {
        self.step += 1;
        let AdamConfig { lr, beta1, beta2, eps, weight_decay } = self.config;
        let t = self.step as f64;
        let bias1 = 1.0 - beta1.powf(t);
        let bias2 = 1.0 - beta2.powf(t);
        tch::no_grad(|| {
            for ((_, p), (m, v)) in
                self.params.iter_mut().zip(self.first.iter_mut().zip(self.second.iter_mut()))
            {
                let grad = p.grad();
                if !grad.defined() {
                    continue;
                }
                let grad = if weight_decay != 0.0 { &grad + &*p * weight_decay } else { grad };
                let _ = m.g_mul_scalar_(beta1).g_add_(&(&grad * (1.0 - beta1)));
                let _ = v.g_mul_scalar_(beta2).g_add_(&(&grad * &grad * (1.0 - beta2)));
                let denom = (&*v / bias2).sqrt() + eps;
                let _ = p.g_sub_(&(&*m / &denom * (lr / bias1)));
            }
        });
    }

    /// The state as named tensors: `first.NAME`, `second.NAME`, and `step`.
    fn state(&self) -> Vec<(String, Tensor)> {
        let mut state = Vec::with_capacity(2 * self.params.len() + 1);
        for ((name, _), (m, v)) in self.params.iter().zip(self.first.iter().zip(&self.second)) {
            state.push((format!("first.{name}"), m.shallow_clone()));
            state.push((format!("second.{name}"), v.shallow_clone()));
        }
        state.push(("step".to_string(), Tensor::from_slice(&[self.step])));
        state
    }

    /// The state as named tensors (`first.NAME`, `second.NAME`, and a 1-element int64 `step`),
    /// sharing storage with the optimizer: for checkpoint stores that write their own files.
    pub fn state_tensors(&self) -> Vec<(String, Tensor)> {
        self.state()
    }

    /// Restores the state from tensors named as [`Adam::state_tensors`] names them, checking
    /// names and shapes first (`origin` names the source in errors); nothing changes on error.
    pub fn restore_state(
        &mut self,
        origin: &Path,
        source: &HashMap<String, Tensor>,
    ) -> Result<(), WeightsError> {
        let mut targets = self.state();
        weights::assign_checked(origin, &mut targets, source)?;
        let step = &targets.last().expect("state ends with the step").1;
        self.step = step.to_kind(Kind::Int64).int64_value(&[0]);
        Ok(())
    }

    /// Saves moments and step count to a safetensors file, atomically.
    pub fn save(&self, path: &Path) -> Result<(), WeightsError> {
        weights::write(path, &self.state())
    }

    /// Restores moments and step count saved by [`Adam::save`] for the same parameters.
    pub fn load(&mut self, path: &Path) -> Result<(), WeightsError> {
        let source: HashMap<String, Tensor> = weights::read(path)?;
        let mut targets = self.state();
        weights::assign_checked(path, &mut targets, &source)?;
        let step = &targets.last().expect("state ends with the step").1;
        self.step = step.to_kind(Kind::Int64).int64_value(&[0]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn quadratic_loss(vs: &nn::VarStore) -> Tensor {
        let x = &vs.variables()["x"];
        (x - 3.0).square().sum(Kind::Float)
    }

    fn store() -> nn::VarStore {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = vs.root().zeros("x", &[2]);
        vs
    }

    #[test]
    fn matches_the_closed_form_first_step() {
        // After one step Adam moves every coordinate by lr (m̂/√v̂ = ±1), whatever the gradient.
        let vs = store();
        let mut adam = Adam::new(&vs, AdamConfig { lr: 0.1, ..Default::default() });
        adam.zero_grad();
        quadratic_loss(&vs).backward();
        adam.step();
        let x = Vec::<f32>::try_from(&vs.variables()["x"]).unwrap();
        assert!((x[0] - 0.1).abs() < 1e-5 && (x[1] - 0.1).abs() < 1e-5, "{x:?}");
    }

    #[test]
    fn converges_and_resumes_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("adam.safetensors");
        let config = AdamConfig { lr: 0.05, weight_decay: 1e-4, ..Default::default() };
        let run = |vs: &nn::VarStore, adam: &mut Adam, steps: usize| {
            for _ in 0..steps {
                adam.zero_grad();
                quadratic_loss(vs).backward();
                adam.step();
            }
        };
        let straight = store();
        let mut adam = Adam::new(&straight, config);
        run(&straight, &mut adam, 400);
        let x = Vec::<f32>::try_from(&straight.variables()["x"]).unwrap();
        assert!((x[0] - 3.0).abs() < 0.05, "{x:?}");

        // 10 steps, save, restore into fresh objects, 10 more == 20 straight.
        let a = store();
        let mut adam_a = Adam::new(&a, config);
        run(&a, &mut adam_a, 10);
        adam_a.save(&path).unwrap();
        let w = dir.path().join("w.safetensors");
        weights::save_var_store(&a, &w).unwrap();
        let mut b = store();
        weights::load_var_store(&mut b, &w).unwrap();
        let mut adam_b = Adam::new(&b, config);
        adam_b.load(&path).unwrap();
        assert_eq!(adam_b.steps(), 10);
        run(&b, &mut adam_b, 10);
        let c = store();
        let mut adam_c = Adam::new(&c, config);
        run(&c, &mut adam_c, 20);
        let xb = Vec::<f32>::try_from(&b.variables()["x"]).unwrap();
        let xc = Vec::<f32>::try_from(&c.variables()["x"]).unwrap();
        assert_eq!(xb, xc);
    }
}
