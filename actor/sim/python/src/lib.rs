//! pickfleet-sim for Python: the native half of the `pickfleet_sim` package (`pickfleet_sim._native`).
//! It owns the Rust side of the Gymnasium environments — [`Sim`], one bin, [`VecSim`], K bins
//! stepped in one call, and [`AsyncVecSim`](pool::AsyncVecSim), K bins stepped in the background — and hands observations to Python as `bytearray`s that the Python side
//! wraps with `numpy.frombuffer` (one copy, no per-pixel Python work). The Gymnasium API itself
//! (spaces, seeding, `render`, info dictionaries) lives in `python/pickfleet_sim/`.
//!
//! Configuration is pickfleet's: TOML text (empty = the built-in defaults) plus `--set`-style
//! overrides, through `pickfleet_config::load_str`, so a refusal reads exactly as the CLI's.
//! An episode reset with seed `s` and `n` objects is `Env::reset_with(s, n)`, the call
//! `pickfleet eval` makes, so a Python episode equals the Rust one step for step.

mod batch;
mod convert;
mod pool;

use convert::{ObsBuffers, config_from, episode_dict, info_dict, obs_buffers, sim_error};
use pickfleet_sim::{Env, Pixel, Split};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// One simulated bin (`pickfleet_sim.Sim`).
#[pyclass(module = "pickfleet_sim._native")]
pub struct Sim {
    env: Env,
    objects: usize,
    split: Split,
    config_toml: String,
}

/// What `Sim.step` returns: rgb, depth, valid, reward, done, info.
type StepResult<'py> = (
    Bound<'py, pyo3::types::PyByteArray>,
    Bound<'py, pyo3::types::PyByteArray>,
    Bound<'py, pyo3::types::PyByteArray>,
    f32,
    bool,
    Bound<'py, PyDict>,
);

/// The split named `split`, or a `ValueError`.
pub(crate) fn parse_split(split: &str) -> PyResult<Split> {
    split.parse::<Split>().map_err(|e| PyValueError::new_err(e.to_string()))
}

/// An object count for an episode: 1 to 200, as `sim.num_objects`.
pub(crate) fn check_objects(objects: usize) -> PyResult<usize> {
    if (1..=200).contains(&objects) {
        Ok(objects)
    } else {
        Err(PyValueError::new_err(format!("objects must be between 1 and 200, got {objects}")))
    }
}

#[pymethods]
impl Sim {
    /// A bin over `split`'s objects. `objects` defaults to `sim.num_objects` of the config;
    /// `config_toml` is TOML text (empty: the built-in defaults) named `origin` in errors;
    /// `overrides` are `key.path=value` strings, as `pickfleet --set`.
    #[new]
    #[pyo3(signature = (split="train", objects=None, overrides=Vec::new(), config_toml="", origin="the built-in defaults"))]
    fn new(
        split: &str,
        objects: Option<usize>,
        overrides: Vec<String>,
        config_toml: &str,
        origin: &str,
    ) -> PyResult<Self> {
        let split = parse_split(split)?;
        let config = config_from(config_toml, origin, &overrides)?;
        let objects = check_objects(objects.unwrap_or(config.sim.num_objects))?;
        let env = Env::new(&config.sim, split).map_err(sim_error)?;
        Ok(Self { env, objects, split, config_toml: config.to_toml() })
    }

    /// Starts an episode: `Env::reset_with(seed, objects or the default count)`. Returns
    /// `(rgb, depth, valid)` as bytearrays.
    #[pyo3(signature = (seed, objects=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
        objects: Option<usize>,
    ) -> PyResult<ObsBuffers<'py>> {
        let objects = check_objects(objects.unwrap_or(self.objects))?;
        let env = &mut self.env;
        py.detach(|| {
            env.reset_with(seed, objects);
        });
        obs_buffers(py, self.env.observation())
    }

    /// One action, `index = y · W_a + x` of the action map. Returns
    /// `(rgb, depth, valid, reward, done, info)`.
    fn step<'py>(&mut self, py: Python<'py>, action: i64) -> PyResult<StepResult<'py>> {
        let (w, h) = self.env.action_size();
        let pixel = pixel_of(action, w, h)?;
        let env = &mut self.env;
        let step = py.detach(|| env.step(pixel)).map_err(sim_error)?;
        let (rgb, depth, valid) = obs_buffers(py, &step.obs)?;
        let info = info_dict(py, &step.info)?;
        Ok((rgb, depth, valid, step.reward, step.done, info))
    }

    /// The current observation again, as `(rgb, depth, valid)`.
    fn observation<'py>(&self, py: Python<'py>) -> PyResult<ObsBuffers<'py>> {
        obs_buffers(py, self.env.observation())
    }

    /// The counters of the current (or just finished) episode: `objects_start`, `attempts`,
    /// `successes`, `ik_failures`, `collisions`, `lost`, `episode_return`, `completed`.
    fn episode_stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        episode_dict(py, self.env.episode_stats())
    }

    /// Whether the episode is over.
    #[getter]
    fn done(&self) -> bool {
        self.env.is_done()
    }

    /// `(height, width)` of the camera image.
    #[getter]
    fn image_shape(&self) -> (usize, usize) {
        let obs = self.env.observation();
        (obs.height, obs.width)
    }

    /// `(height, width)` of the action map.
    #[getter]
    fn action_shape(&self) -> (usize, usize) {
        let (w, h) = self.env.action_size();
        (h, w)
    }

    /// Objects dropped by a reset without an explicit count.
    #[getter]
    fn objects(&self) -> usize {
        self.objects
    }

    /// `train`, `test` or `novel`.
    #[getter]
    fn split(&self) -> &'static str {
        self.split.name()
    }

    /// The effective configuration, as `pickfleet config` prints it.
    #[getter]
    fn config_toml(&self) -> &str {
        &self.config_toml
    }
}

/// The action-map cell of a flat index, or a `ValueError`.
pub(crate) fn pixel_of(action: i64, width: usize, height: usize) -> PyResult<Pixel> {
    let size = (width * height) as i64;
    if !(0..size).contains(&action) {
        return Err(PyValueError::new_err(format!(
            "action {action} is outside the {width} × {height} action map (0 ≤ action < {size})"
        )));
    }
    let a = action as usize;
    Ok(Pixel { x: a % width, y: a / width })
}

/// The extension module `pickfleet_sim._native`.
#[pymodule]
#[pyo3(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Sim>()?;
    m.add_class::<batch::VecSim>()?;
    m.add_class::<pool::AsyncVecSim>()?;
    m.add("INFO_FIELDS", batch::INFO_FIELDS.to_vec())?;
    Ok(())
}
