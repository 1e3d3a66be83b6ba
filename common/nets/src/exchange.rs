//! The trainable weights as plain named f32 tensors, the form in which they leave and enter a
//! [`PolicyNet`]: the learner packs [`PolicyNet::export_trainable`] into a weights message, an
//! actor feeds a received one to [`PolicyNet::import_trainable`] through [`TensorSource`]. The
//! checks (no tensor missing, none extra, every shape as the policy's) live here, once.

use crate::policy::{PolicyError, PolicyNet};
use tch::{Device, Kind, Tensor};

/// One trainable tensor, flattened.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedF32 {
    /// Var-store name, e.g. `depth.layer1.0.conv1.weight`.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<u64>,
    /// Row-major values.
    pub values: Vec<f32>,
}

/// Named f32 tensors to import from (a decoded weights message, a checkpoint).
pub trait TensorSource {
    /// Every tensor name the source holds.
    fn names(&self) -> Vec<&str>;
    /// The dimensions of `name`, if the source holds it.
    fn shape(&self, name: &str) -> Option<Vec<u64>>;
    /// Fills `out` with the values of `name`; the reason when it cannot.
    fn read_f32(&self, name: &str, out: &mut [f32]) -> Result<(), String>;
}

impl PolicyNet {
    /// The trainable tensors, in var-store order.
    pub fn export_trainable(&self) -> Result<Vec<NamedF32>, PolicyError> {
        crate::weights::named_variables(self.trainable())
            .into_iter()
            .map(|(name, tensor)| {
                let shape = tensor.size().iter().map(|&d| d as u64).collect();
                let flat =
                    tensor.detach().to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1);
                let values = Vec::<f32>::try_from(&flat)
                    .map_err(|e| PolicyError::WeightsMessage(format!("tensor `{name}`: {e}")))?;
                Ok(NamedF32 { name, shape, values })
            })
            .collect()
    }

    /// Copies `source` into the trainable part; refuses (copying nothing) a source that lacks a
    /// tensor, has an extra one or a wrong shape.
    pub fn import_trainable(&mut self, source: &dyn TensorSource) -> Result<(), PolicyError> {
        let targets = crate::weights::named_variables(self.trainable());
        if let Some(extra) =
            source.names().into_iter().find(|n| !targets.iter().any(|(t, _)| t == n))
        {
            return Err(PolicyError::WeightsMessage(format!(
                "message has tensor `{extra}`, which the policy does not"
            )));
        }
        let mut staged = Vec::with_capacity(targets.len());
        for (name, target) in &targets {
            let shape: Vec<i64> = source
                .shape(name)
                .ok_or_else(|| PolicyError::WeightsMessage(format!("tensor `{name}` is missing")))?
                .iter()
                .map(|&d| d as i64)
                .collect();
            if shape != target.size() {
                return Err(PolicyError::WeightsMessage(format!(
                    "tensor `{name}` has shape {shape:?}, the policy expects {:?}",
                    target.size()
                )));
            }
            let mut values = vec![0f32; target.numel()];
            source.read_f32(name, &mut values).map_err(PolicyError::WeightsMessage)?;
            staged.push(Tensor::from_slice(&values).reshape(&shape));
        }
        tch::no_grad(|| {
            for ((_, target), source) in targets.into_iter().zip(staged) {
                let mut target = target;
                target.copy_(&source.to_kind(target.kind()).to_device(target.device()));
            }
        });
        Ok(())
    }
}

/// Exported tensors are a source themselves (a copy from one policy into another).
impl TensorSource for Vec<NamedF32> {
    fn names(&self) -> Vec<&str> {
        self.iter().map(|t| t.name.as_str()).collect()
    }
    fn shape(&self, name: &str) -> Option<Vec<u64>> {
        self.iter().find(|t| t.name == name).map(|t| t.shape.clone())
    }
    fn read_f32(&self, name: &str, out: &mut [f32]) -> Result<(), String> {
        let t = self.iter().find(|t| t.name == name).ok_or(format!("no tensor `{name}`"))?;
        if t.values.len() != out.len() {
            return Err(format!(
                "tensor `{name}` has {} values, expected {}",
                t.values.len(),
                out.len()
            ));
        }
        out.copy_from_slice(&t.values);
        Ok(())
    }
}
