//! Saving and loading named tensors as safetensors (loadable in PyTorch). Loading checks every
//! tensor's name and shape first and names the one that does not fit, instead of copying
//! (and silently broadcasting) mismatched data. Saves are atomic: a temporary file, then rename.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{Tensor, nn};

/// Why a weights (or optimizer-state) file could not be saved or loaded.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file could not be read, or is not a valid safetensors file.
    #[error("cannot read weights file {path}: {reason}")]
    Read { path: PathBuf, reason: String },
    /// The file could not be written.
    #[error("cannot write weights file {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    /// The network has a tensor that the file lacks.
    #[error(
        "weights file {path} has no tensor `{tensor}` (the network expects shape {expected:?})"
    )]
    Missing { path: PathBuf, tensor: String, expected: Vec<i64> },
    /// A tensor of the file has another shape than the network's.
    #[error(
        "tensor `{tensor}` in weights file {path} has shape {found:?}, the network expects \
         {expected:?} (another input mode, width or descriptor size?)"
    )]
    Shape { path: PathBuf, tensor: String, expected: Vec<i64>, found: Vec<i64> },
    /// The file has a tensor that the network does not.
    #[error("weights file {path} has tensor `{tensor}`, which the network does not have")]
    Unexpected { path: PathBuf, tensor: String },
}

/// Reads every tensor of a safetensors file.
pub fn read(path: &Path) -> Result<HashMap<String, Tensor>, WeightsError> {
    if let Err(e) = std::fs::metadata(path) {
        return Err(WeightsError::Read { path: path.to_path_buf(), reason: e.to_string() });
    }
    let tensors = Tensor::read_safetensors(path)
        .map_err(|e| WeightsError::Read { path: path.to_path_buf(), reason: e.to_string() })?;
    Ok(tensors.into_iter().collect())
}

/// Writes `tensors` to `path` atomically (a `.tmp.safetensors` sibling, then rename).
pub fn write(path: &Path, tensors: &[(String, Tensor)]) -> Result<(), WeightsError> {
    let fail = |reason: String| WeightsError::Write { path: path.to_path_buf(), reason };
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{file_name}.tmp.safetensors"));
    let contiguous: Vec<(String, Tensor)> =
        tensors.iter().map(|(n, t)| (n.clone(), t.detach().contiguous())).collect();
    Tensor::write_safetensors(&contiguous, &tmp).map_err(|e| fail(e.to_string()))?;
    std::fs::File::open(&tmp).and_then(|f| f.sync_all()).map_err(|e| fail(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| fail(e.to_string()))
}

/// Copies `source` into `targets` (name → destination tensor) after checking that the two sets
/// of names are equal and every shape matches; nothing is copied if anything does not fit.
pub fn assign_checked(
    path: &Path,
    targets: &mut [(String, Tensor)],
    source: &HashMap<String, Tensor>,
) -> Result<(), WeightsError> {
    for (name, target) in targets.iter() {
        let Some(found) = source.get(name) else {
            return Err(WeightsError::Missing {
                path: path.to_path_buf(),
                tensor: name.clone(),
                expected: target.size(),
            });
        };
        if found.size() != target.size() {
            return Err(WeightsError::Shape {
                path: path.to_path_buf(),
                tensor: name.clone(),
                expected: target.size(),
                found: found.size(),
            });
        }
    }
    let mut extra: Vec<&String> =
        source.keys().filter(|k| !targets.iter().any(|(n, _)| n == *k)).collect();
    extra.sort();
    if let Some(tensor) = extra.first() {
        return Err(WeightsError::Unexpected {
            path: path.to_path_buf(),
            tensor: (*tensor).clone(),
        });
    }
    tch::no_grad(|| {
        for (name, target) in targets.iter_mut() {
            let src = &source[name];
            target.copy_(&src.to_kind(target.kind()).to_device(target.device()));
        }
    });
    Ok(())
}

/// Every variable of `vs` (trainable or not, e.g. batch-norm running statistics), sorted by name.
pub fn named_variables(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Saves every variable of `vs` to a safetensors file, atomically.
pub fn save_var_store(vs: &nn::VarStore, path: &Path) -> Result<(), WeightsError> {
    write(path, &named_variables(vs))
}

/// Loads a safetensors file into `vs`, refusing a file whose names or shapes do not fit.
pub fn load_var_store(vs: &mut nn::VarStore, path: &Path) -> Result<(), WeightsError> {
    let source = read(path)?;
    let mut targets = named_variables(vs);
    assign_checked(path, &mut targets, &source)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::seeded;
    use tch::{Device, Kind};

    fn store(out_channels: i64) -> nn::VarStore {
        seeded(1, || {
            let vs = nn::VarStore::new(Device::Cpu);
            let _ = nn::conv2d(vs.root() / "conv1", 3, out_channels, 3, Default::default());
            vs
        })
    }

    #[test]
    fn round_trip_restores_values() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let a = store(4);
        save_var_store(&a, &path).unwrap();
        let mut b = store(4);
        load_var_store(&mut b, &path).unwrap();
        let wa = &a.variables()["conv1.weight"];
        let wb = &b.variables()["conv1.weight"];
        assert!(wa.allclose(wb, 0.0, 0.0, false));
        assert!(!dir.path().join(".w.safetensors.tmp.safetensors").exists());
    }

    #[test]
    fn wrong_shape_names_the_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        save_var_store(&store(4), &path).unwrap();
        let mut other = store(5);
        let before = other.variables()["conv1.weight"].copy();
        let error = load_var_store(&mut other, &path).unwrap_err();
        let text = error.to_string();
        assert!(text.contains("`conv1.bias`") || text.contains("`conv1.weight`"), "{text}");
        assert!(matches!(error, WeightsError::Shape { .. }));
        // Nothing was copied.
        assert!(before.allclose(&other.variables()["conv1.weight"], 0.0, 0.0, false));
    }

    #[test]
    fn missing_and_damaged_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let partial =
            [("conv1.weight".to_string(), Tensor::zeros([4, 3, 3, 3], (Kind::Float, Device::Cpu)))];
        write(&path, &partial).unwrap();
        let error = load_var_store(&mut store(4), &path).unwrap_err();
        assert!(error.to_string().contains("no tensor `conv1.bias`"), "{error}");
        std::fs::write(&path, b"not a safetensors file").unwrap();
        let error = load_var_store(&mut store(4), &path).unwrap_err();
        assert!(matches!(error, WeightsError::Read { .. }), "{error}");
        assert!(error.to_string().contains("w.safetensors"));
    }
}
