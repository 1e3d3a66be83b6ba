//! [`VecSim`]: K bins stepped by one call, with the GIL released, on `threads` threads (1: one
//! thread steps the bins in turn). A bin whose episode ended is reset by the next `step` call
//! (Gymnasium's next-step autoreset: that bin's action is ignored, its reward is 0) with the
//! next seed of its own sequence: after `reset(seed)`, bin `i`'s `j`-th episode has seed
//! `seed + i + j·K`, so bin `i` starts with `seed + i` as Gymnasium's vector seeding does.
//!
//! Results come back as whole-batch bytearrays: observations `[K, …]`, rewards f32, dones u8
//! and an i32 `[K, INFO_FIELDS]` table of the step's and (at an episode end) the episode's
//! counters.

use crate::convert::{ObsBuffers, config_from, fill_f32, fill_mask, sim_error};
use crate::{check_objects, parse_split, pixel_of};
use pickfleet_sim::parallel::for_each_on_threads;
use pickfleet_sim::{Env, Pixel, SimError};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyByteArray;
use std::convert::Infallible;

/// Columns of the i32 info table, in order. The `episode_*` columns are the finished episode's
/// counters on the step that ended it (0 otherwise).
pub const INFO_FIELDS: [&str; 15] = [
    "picked",
    "ik_failure",
    "collision",
    "completed",
    "objects_left",
    "objects_lost",
    "actions",
    "settle_steps",
    "autoreset",
    "episode_objects_start",
    "episode_attempts",
    "episode_successes",
    "episode_ik_failures",
    "episode_collisions",
    "episode_lost",
];
const FIELDS: usize = INFO_FIELDS.len();

/// One bin of the batch and what its last step produced.
pub(crate) struct Slot {
    env: Env,
    /// First seed of this bin's sequence (`seed + i` of the last `reset`).
    seed: u64,
    /// Episodes started since the last `reset`, the current one included.
    episodes: u64,
    needs_reset: bool,
    reward: f32,
    done: bool,
    episode_return: f32,
    info: [i32; FIELDS],
}

fn count(n: usize) -> i32 {
    i32::try_from(n).unwrap_or(i32::MAX)
}

impl Slot {
    /// A bin that is reset before its first step.
    pub(crate) fn new(env: Env, seed: u64) -> Self {
        Self {
            env,
            seed,
            episodes: 0,
            needs_reset: true,
            reward: 0.0,
            done: false,
            episode_return: 0.0,
            info: [0; FIELDS],
        }
    }

    /// Starts the bin's seed sequence again at `seed` (its episode `j` gets `seed + j·stride`)
    /// with its first episode.
    pub(crate) fn start_sequence(&mut self, seed: u64, objects: usize, stride: u64) {
        self.seed = seed;
        self.episodes = 0;
        self.reset(objects, stride);
    }

    fn seed_of(&self, stride: u64) -> u64 {
        self.seed.wrapping_add(self.episodes.wrapping_mul(stride))
    }

    fn reset(&mut self, objects: usize, stride: u64) {
        self.env.reset_with(self.seed_of(stride), objects);
        self.episodes += 1;
        self.needs_reset = self.env.is_done();
        self.reward = 0.0;
        self.done = false;
        self.episode_return = 0.0;
        self.info = [0; FIELDS];
        self.info[4] = count(self.env.episode_stats().objects_start);
        self.info[5] = count(self.env.episode_stats().lost);
    }

    pub(crate) fn step(
        &mut self,
        action: Pixel,
        objects: usize,
        stride: u64,
    ) -> Result<(), SimError> {
        if self.needs_reset {
            self.reset(objects, stride);
            self.info[8] = 1;
            return Ok(());
        }
        let step = self.env.step(action)?;
        let i = &step.info;
        self.reward = step.reward;
        self.done = step.done;
        self.needs_reset = step.done;
        self.info = [0; FIELDS];
        let flags = [i.picked, i.ik_failure, i.collision, i.completed];
        for (k, flag) in flags.into_iter().enumerate() {
            self.info[k] = i32::from(flag);
        }
        self.info[4] = count(i.objects_left);
        self.info[5] = count(i.objects_lost);
        self.info[6] = count(i.actions);
        self.info[7] = count(i.settle_steps);
        if step.done {
            let s = self.env.episode_stats();
            let episode = [s.objects_start, s.attempts, s.successes, s.ik_failures];
            for (k, v) in episode.into_iter().chain([s.collisions, s.lost]).enumerate() {
                self.info[9 + k] = count(v);
            }
            self.episode_return = s.episode_return;
        } else {
            self.episode_return = 0.0;
        }
        Ok(())
    }
}

/// What `VecSim.step` returns: rgb, depth, valid, rewards, dones, info table, episode returns.
pub(crate) type BatchStep<'py> = (
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
);

/// K fresh bins and what every batch form needs to know about them.
pub(crate) struct Bins {
    pub(crate) slots: Vec<Slot>,
    /// Objects per episode.
    pub(crate) objects: usize,
    /// `(height, width)` of the camera image.
    pub(crate) image: (usize, usize),
    /// `(height, width)` of the action map.
    pub(crate) action: (usize, usize),
    /// The effective configuration, as `pickfleet config` prints it.
    pub(crate) config_toml: String,
}

impl Bins {
    /// `num_envs` bins over `split`'s objects; the other arguments as `Sim`'s.
    pub(crate) fn new(
        num_envs: usize,
        split: &str,
        objects: Option<usize>,
        overrides: &[String],
        config_toml: &str,
        origin: &str,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let split = parse_split(split)?;
        let config = config_from(config_toml, origin, overrides)?;
        let objects = check_objects(objects.unwrap_or(config.sim.num_objects))?;
        let slots = (0..num_envs)
            .map(|i| Ok(Slot::new(Env::new(&config.sim, split).map_err(sim_error)?, i as u64)))
            .collect::<PyResult<Vec<_>>>()?;
        let obs = slots[0].env.observation();
        let image = (obs.height, obs.width);
        let (aw, ah) = slots[0].env.action_size();
        Ok(Self { slots, objects, image, action: (ah, aw), config_toml: config.to_toml() })
    }
}

/// K bins stepped together (`pickfleet_sim.VecSim`).
#[pyclass(module = "pickfleet_sim._native")]
pub struct VecSim {
    slots: Vec<Slot>,
    objects: usize,
    threads: usize,
    image: (usize, usize),
    action: (usize, usize),
    config_toml: String,
}

#[pymethods]
impl VecSim {
    /// `num_envs` bins over `split`'s objects, stepped on `threads` threads; the other
    /// arguments as `Sim`'s.
    #[new]
    #[pyo3(signature = (num_envs, split="train", objects=None, overrides=Vec::new(), config_toml="", origin="the built-in defaults", threads=1))]
    fn new(
        num_envs: usize,
        split: &str,
        objects: Option<usize>,
        overrides: Vec<String>,
        config_toml: &str,
        origin: &str,
        threads: usize,
    ) -> PyResult<Self> {
        let Bins { slots, objects, image, action, config_toml } =
            Bins::new(num_envs, split, objects, &overrides, config_toml, origin)?;
        Ok(Self { slots, objects, threads: threads.max(1), image, action, config_toml })
    }

    /// Resets every bin, bin `i` with seed `seed + i`; returns the batch `(rgb, depth, valid)`.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<ObsBuffers<'py>> {
        let (objects, stride, threads) = (self.objects, self.slots.len() as u64, self.threads);
        let slots = &mut self.slots;
        let Ok(()) = py.detach(|| {
            for_each_on_threads(slots, threads, |i, s| -> Result<(), Infallible> {
                s.start_sequence(seed.wrapping_add(i as u64), objects, stride);
                Ok(())
            })
        });
        self.observations(py)
    }

    /// One action per bin (flat action-map indices); bins whose episode ended on the previous
    /// call are reset instead. Returns `(rgb, depth, valid, rewards, dones, info, returns)`.
    fn step<'py>(&mut self, py: Python<'py>, actions: Vec<i64>) -> PyResult<BatchStep<'py>> {
        if actions.len() != self.slots.len() {
            return Err(PyValueError::new_err(format!(
                "{} actions for {} environments",
                actions.len(),
                self.slots.len()
            )));
        }
        let (ah, aw) = self.action;
        let pixels = actions.iter().map(|&a| pixel_of(a, aw, ah)).collect::<PyResult<Vec<_>>>()?;
        let (objects, stride, threads) = (self.objects, self.slots.len() as u64, self.threads);
        let slots = &mut self.slots;
        py.detach(|| {
            for_each_on_threads(slots, threads, |i, s| s.step(pixels[i], objects, stride))
        })
        .map_err(sim_error)?;
        let slots: Vec<&Slot> = self.slots.iter().collect();
        pack_step(py, &slots, self.image, self.action)
    }

    /// The seed bin `i`'s current episode was reset with.
    fn episode_seed(&self, i: usize) -> PyResult<u64> {
        let slot = self.slots.get(i).ok_or_else(|| {
            PyValueError::new_err(format!("no environment {i} of {}", self.slots.len()))
        })?;
        Ok(slot.seed_of(self.slots.len() as u64).wrapping_sub(self.slots.len() as u64))
    }

    /// Number of bins.
    #[getter]
    fn num_envs(&self) -> usize {
        self.slots.len()
    }

    /// `(height, width)` of the camera image.
    #[getter]
    fn image_shape(&self) -> (usize, usize) {
        self.image
    }

    /// `(height, width)` of the action map.
    #[getter]
    fn action_shape(&self) -> (usize, usize) {
        self.action
    }

    /// Threads a step uses.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// The effective configuration, as `pickfleet config` prints it.
    #[getter]
    fn config_toml(&self) -> &str {
        &self.config_toml
    }
}

impl VecSim {
    /// Every bin's current observation, stacked.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<ObsBuffers<'py>> {
        let slots: Vec<&Slot> = self.slots.iter().collect();
        pack_observations(py, &slots, self.image, self.action)
    }
}

/// The current observations of `slots`, stacked in that order.
pub(crate) fn pack_observations<'py>(
    py: Python<'py>,
    slots: &[&Slot],
    (h, w): (usize, usize),
    (ah, aw): (usize, usize),
) -> PyResult<ObsBuffers<'py>> {
    let (pixels, cells) = (h * w, ah * aw);
    let k = slots.len();
    let rgb = PyByteArray::new_with(py, k * pixels * 3, |b| {
        for (part, s) in b.chunks_exact_mut(pixels * 3).zip(slots) {
            part.copy_from_slice(&s.env.observation().rgb);
        }
        Ok(())
    })?;
    let depth = PyByteArray::new_with(py, k * pixels * 4, |b| {
        for (part, s) in b.chunks_exact_mut(pixels * 4).zip(slots) {
            fill_f32(part, &s.env.observation().depth);
        }
        Ok(())
    })?;
    let valid = PyByteArray::new_with(py, k * cells, |b| {
        for (part, s) in b.chunks_exact_mut(cells).zip(slots) {
            fill_mask(part, &s.env.observation().valid);
        }
        Ok(())
    })?;
    Ok((rgb, depth, valid))
}

/// What the last step of each of `slots` produced, stacked in that order: `(rgb, depth, valid,
/// rewards, dones, info, returns)`.
pub(crate) fn pack_step<'py>(
    py: Python<'py>,
    slots: &[&Slot],
    image: (usize, usize),
    action: (usize, usize),
) -> PyResult<BatchStep<'py>> {
    let (rgb, depth, valid) = pack_observations(py, slots, image, action)?;
    let k = slots.len();
    let rewards: Vec<f32> = slots.iter().map(|s| s.reward).collect();
    let returns: Vec<f32> = slots.iter().map(|s| s.episode_return).collect();
    let rewards = PyByteArray::new_with(py, 4 * k, |b| {
        fill_f32(b, &rewards);
        Ok(())
    })?;
    let dones = PyByteArray::new_with(py, k, |b| {
        for (byte, s) in b.iter_mut().zip(slots) {
            *byte = u8::from(s.done);
        }
        Ok(())
    })?;
    let info = PyByteArray::new_with(py, 4 * k * FIELDS, |b| {
        let table = b.chunks_exact_mut(4 * FIELDS);
        for (row, s) in table.zip(slots) {
            for (chunk, v) in row.chunks_exact_mut(4).zip(s.info) {
                chunk.copy_from_slice(&v.to_ne_bytes());
            }
        }
        Ok(())
    })?;
    let returns = PyByteArray::new_with(py, 4 * k, |b| {
        fill_f32(b, &returns);
        Ok(())
    })?;
    Ok((rgb, depth, valid, rewards, dones, info, returns))
}
