//! Between the simulator's Rust values and Python's: configs from TOML text and overrides,
//! errors as Python exceptions, observations as `bytearray`s (filled in one pass each, no
//! per-pixel Python work), and the step and episode counters as dictionaries.

use pickfleet_config::Config;
use pickfleet_sim::metrics::{EndCause, EpisodeStats};
use pickfleet_sim::{Obs, SimError, StepInfo};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyDict};

/// `(rgb, depth, valid)`: H·W·3 bytes, H·W native-endian f32, H_a·W_a bytes of 0/1.
pub type ObsBuffers<'py> =
    (Bound<'py, PyByteArray>, Bound<'py, PyByteArray>, Bound<'py, PyByteArray>);

/// The config of `text` (empty: the built-in defaults) with `overrides` applied, as the CLI's
/// `--config`/`--set`; a refusal is a `ValueError` with pickfleet's one-line message.
pub fn config_from(text: &str, origin: &str, overrides: &[String]) -> PyResult<Config> {
    pickfleet_config::load_str(text, origin, overrides)
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// A simulator refusal as a Python exception: bad input is a `ValueError`, stepping a finished
/// episode a `RuntimeError`.
pub fn sim_error(e: SimError) -> PyErr {
    match e {
        SimError::EpisodeOver => PyRuntimeError::new_err(e.to_string()),
        other => PyValueError::new_err(other.to_string()),
    }
}

/// A bytearray holding `depth` as native-endian f32.
pub fn f32_bytes<'py>(py: Python<'py>, values: &[f32]) -> PyResult<Bound<'py, PyByteArray>> {
    PyByteArray::new_with(py, values.len() * 4, |bytes| {
        fill_f32(bytes, values);
        Ok(())
    })
}

/// Writes `values` into `bytes` (4 bytes each, native-endian).
pub fn fill_f32(bytes: &mut [u8], values: &[f32]) {
    for (chunk, v) in bytes.chunks_exact_mut(4).zip(values) {
        chunk.copy_from_slice(&v.to_ne_bytes());
    }
}

/// Writes `mask` into `bytes` as 0/1 (NumPy's bool layout).
pub fn fill_mask(bytes: &mut [u8], mask: &[bool]) {
    for (b, v) in bytes.iter_mut().zip(mask) {
        *b = u8::from(*v);
    }
}

/// The observation as three bytearrays.
pub fn obs_buffers<'py>(py: Python<'py>, obs: &Obs) -> PyResult<ObsBuffers<'py>> {
    let rgb = PyByteArray::new(py, &obs.rgb);
    let depth = f32_bytes(py, &obs.depth)?;
    let valid = PyByteArray::new_with(py, obs.valid.len(), |bytes| {
        fill_mask(bytes, &obs.valid);
        Ok(())
    })?;
    Ok((rgb, depth, valid))
}

/// A step's details: `picked`, `ik_failure`, `collision`, `completed`, `objects_left`,
/// `objects_lost`, `actions`, `settle_steps`, `picked_object` (name or None), `grasp_point`
/// and `grasp_normal` (3 floats or None).
pub fn info_dict<'py>(py: Python<'py>, info: &StepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("picked", info.picked)?;
    d.set_item("ik_failure", info.ik_failure)?;
    d.set_item("collision", info.collision)?;
    d.set_item("completed", info.completed)?;
    d.set_item("objects_left", info.objects_left)?;
    d.set_item("objects_lost", info.objects_lost)?;
    d.set_item("actions", info.actions)?;
    d.set_item("settle_steps", info.settle_steps)?;
    d.set_item("picked_object", info.picked_object.as_deref())?;
    d.set_item("grasp_point", info.grasp.map(|(p, _)| p.to_vec()))?;
    d.set_item("grasp_normal", info.grasp.map(|(_, n)| n.to_vec()))?;
    Ok(d)
}

/// The serialized (snake_case) name of an episode's end.
fn end_name(end: EndCause) -> &'static str {
    match end {
        EndCause::Completed => "completed",
        EndCause::Collision => "collision",
        EndCause::IkFailure => "ik_failure",
        EndCause::ObjectLost => "object_lost",
        EndCause::BudgetSpent => "budget_spent",
        EndCause::EmptyAfterDrop => "empty_after_drop",
    }
}

/// An episode's counters, named as in `EpisodeStats`.
pub fn episode_dict<'py>(py: Python<'py>, s: &EpisodeStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("objects_start", s.objects_start)?;
    d.set_item("attempts", s.attempts)?;
    d.set_item("successes", s.successes)?;
    d.set_item("ik_failures", s.ik_failures)?;
    d.set_item("collisions", s.collisions)?;
    d.set_item("lost", s.lost)?;
    d.set_item("episode_return", s.episode_return)?;
    d.set_item("completed", s.completed)?;
    d.set_item("lost_in_drop", s.lost_in_drop)?;
    d.set_item("lost_in_picking", s.lost_in_picking)?;
    // Why the episode ended, named as the Rust side serializes it; None while it runs.
    d.set_item("end", s.end.map(end_name))?;
    Ok(d)
}
