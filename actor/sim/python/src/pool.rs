//! [`AsyncVecSim`]: K bins stepped in the background by worker threads, in the asynchronous form
//! EnvPool made common: `send` hands actions to some bins and returns at once, `recv` waits (the
//! GIL released) for the first `n` bins whose step is done, in the order they finished. A call of
//! [`VecSim`](crate::batch::VecSim)'s `step` waits for its slowest bin, and step times are
//! heavy-tailed (a long re-settle costs tens of ordinary steps); here a free thread always takes
//! the next bin that has an action.
//!
//! A bin's trajectory is the same as in `VecSim` for the same actions: the same seeds (bin `i`'s
//! `j`-th episode after `reset(seed)` has seed `seed + i + j·K`) and the same next-step autoreset
//! (the step after an episode ended resets that bin, its action ignored). Only the order in which
//! the bins come back depends on timing.

use crate::batch::{BatchStep, Bins, Slot, pack_observations, pack_step};
use crate::convert::ObsBuffers;
use crate::pixel_of;
use pickfleet_sim::Pixel;
use pickfleet_sim::parallel::for_each_on_threads;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;

/// What the workers and the caller share.
struct Shared {
    slots: Vec<Mutex<Slot>>,
    queues: Mutex<Queues>,
    /// Signalled when an action is queued or the pool stops.
    work: Condvar,
    /// Signalled when a bin's step is done.
    ready: Condvar,
    objects: usize,
}

#[derive(Default)]
struct Queues {
    /// Bins with an action, in the order they were sent.
    pending: VecDeque<(usize, Pixel)>,
    /// Bins whose step is done, in the order they finished, with its error if it failed.
    done: VecDeque<(usize, Option<String>)>,
    /// Bins sent and not yet received.
    in_flight: Vec<bool>,
    stop: bool,
}

impl Queues {
    fn flying(&self) -> usize {
        self.in_flight.iter().filter(|f| **f).count()
    }
}

/// A lock whose holder panicked is still the data it guards (a step never panics on purpose).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Shared {
    fn stride(&self) -> u64 {
        self.slots.len() as u64
    }

    /// A worker: takes the next bin with an action, steps it, reports it done.
    fn work(&self) {
        loop {
            let (i, pixel) = {
                let mut q = lock(&self.queues);
                loop {
                    if q.stop {
                        return;
                    }
                    if let Some(job) = q.pending.pop_front() {
                        break job;
                    }
                    q = self.work.wait(q).unwrap_or_else(PoisonError::into_inner);
                }
            };
            // A panic is reported as this bin's error, so that `recv` does not wait for it forever.
            let step = || lock(&self.slots[i]).step(pixel, self.objects, self.stride());
            let error = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(step)) {
                Ok(Ok(())) => None,
                Ok(Err(e)) => Some(e.to_string()),
                Err(_) => Some("the step panicked".to_string()),
            };
            lock(&self.queues).done.push_back((i, error));
            self.ready.notify_all();
        }
    }
}

/// K bins stepped in the background (`pickfleet_sim.AsyncVecSim`).
#[pyclass(module = "pickfleet_sim._native")]
pub struct AsyncVecSim {
    shared: Arc<Shared>,
    workers: Vec<JoinHandle<()>>,
    image: (usize, usize),
    action: (usize, usize),
    config_toml: String,
}

#[pymethods]
impl AsyncVecSim {
    /// `num_envs` bins over `split`'s objects, stepped by `threads` worker threads; the other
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
        let slots: Vec<Mutex<Slot>> = slots.into_iter().map(Mutex::new).collect();
        let queues = Queues { in_flight: vec![false; num_envs], ..Queues::default() };
        let shared = Arc::new(Shared {
            slots,
            queues: Mutex::new(queues),
            work: Condvar::new(),
            ready: Condvar::new(),
            objects,
        });
        let workers = (0..threads.clamp(1, num_envs))
            .map(|n| {
                let shared = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("pickfleet-bins-{n}"))
                    .spawn(move || shared.work())
                    .map_err(|e| PyRuntimeError::new_err(format!("starting a worker: {e}")))
            })
            .collect::<PyResult<Vec<_>>>()?;
        Ok(Self { shared, workers, image, action, config_toml })
    }

    /// Resets every bin, bin `i` with seed `seed + i`; returns the batch `(rgb, depth, valid)`
    /// in bin order. Refused while bins are in flight (`recv` them first).
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<ObsBuffers<'py>> {
        self.refuse_in_flight("reset")?;
        let shared = &self.shared;
        let (objects, stride) = (shared.objects, shared.stride());
        let mut slots: Vec<&Mutex<Slot>> = shared.slots.iter().collect();
        let threads = self.workers.len();
        let reset = |i: usize, slot: &mut &Mutex<Slot>| -> Result<(), Infallible> {
            lock(slot).start_sequence(seed.wrapping_add(i as u64), objects, stride);
            Ok(())
        };
        let Ok(()) = py.detach(|| for_each_on_threads(&mut slots, threads, reset));
        let guards: Vec<MutexGuard<'_, Slot>> = shared.slots.iter().map(lock).collect();
        let slots: Vec<&Slot> = guards.iter().map(|g| &**g).collect();
        pack_observations(py, &slots, self.image, self.action)
    }

    /// Queues one action (a flat action-map index) for each bin of `env_ids` and returns at once.
    /// A bin whose episode ended on its previous step is reset instead. Refused for a bin that is
    /// still in flight, named twice or out of range.
    fn send(&mut self, actions: Vec<i64>, env_ids: Vec<usize>) -> PyResult<()> {
        let k = self.shared.slots.len();
        if actions.len() != env_ids.len() {
            return Err(PyValueError::new_err(format!(
                "{} actions for {} environment ids",
                actions.len(),
                env_ids.len()
            )));
        }
        let (ah, aw) = self.action;
        let pixels = actions.iter().map(|&a| pixel_of(a, aw, ah)).collect::<PyResult<Vec<_>>>()?;
        let mut q = lock(&self.shared.queues);
        let mut named = vec![false; k];
        for &i in &env_ids {
            if i >= k {
                return Err(PyValueError::new_err(format!("no environment {i} of {k}")));
            }
            if q.in_flight[i] || named[i] {
                return Err(PyValueError::new_err(format!(
                    "environment {i} already has an action (recv it first)"
                )));
            }
            named[i] = true;
        }
        for (&i, pixel) in env_ids.iter().zip(pixels) {
            q.in_flight[i] = true;
            q.pending.push_back((i, pixel));
        }
        drop(q);
        self.shared.work.notify_all();
        Ok(())
    }

    /// Waits for `n` bins' steps (the GIL released) and returns `(env_ids, rgb, depth, valid,
    /// rewards, dones, info, returns)` for them, in the order they finished. Refused when fewer
    /// than `n` bins are in flight; a failed step is raised once its bin is received.
    fn recv<'py>(&mut self, py: Python<'py>, n: usize) -> PyResult<(Vec<usize>, BatchStep<'py>)> {
        let shared = &self.shared;
        let flying = lock(&shared.queues).flying();
        if n == 0 || n > flying {
            return Err(PyValueError::new_err(format!(
                "recv({n}) with {flying} environments in flight"
            )));
        }
        let done: Vec<(usize, Option<String>)> = py.detach(|| {
            let mut q = lock(&shared.queues);
            while q.done.len() < n {
                q = shared.ready.wait(q).unwrap_or_else(PoisonError::into_inner);
            }
            let done: Vec<_> = q.done.drain(..n).collect();
            for (i, _) in &done {
                q.in_flight[*i] = false;
            }
            done
        });
        if let Some((i, Some(error))) = done.iter().find(|(_, e)| e.is_some()) {
            return Err(PyRuntimeError::new_err(format!("environment {i}: {error}")));
        }
        let ids: Vec<usize> = done.iter().map(|(i, _)| *i).collect();
        let guards: Vec<MutexGuard<'_, Slot>> =
            ids.iter().map(|&i| lock(&shared.slots[i])).collect();
        let slots: Vec<&Slot> = guards.iter().map(|g| &**g).collect();
        Ok((ids, pack_step(py, &slots, self.image, self.action)?))
    }

    /// Number of bins.
    #[getter]
    fn num_envs(&self) -> usize {
        self.shared.slots.len()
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

    /// Worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.workers.len()
    }

    /// The effective configuration, as `pickfleet config` prints it.
    #[getter]
    fn config_toml(&self) -> &str {
        &self.config_toml
    }
}

impl AsyncVecSim {
    fn refuse_in_flight(&self, what: &str) -> PyResult<()> {
        let flying = lock(&self.shared.queues).flying();
        if flying > 0 {
            return Err(PyValueError::new_err(format!(
                "{what} with {flying} environments in flight (recv them first)"
            )));
        }
        Ok(())
    }
}

impl Drop for AsyncVecSim {
    fn drop(&mut self) {
        lock(&self.shared.queues).stop = true;
        self.shared.work.notify_all();
        for worker in self.workers.drain(..) {
            // A worker ends at its next look at the queue; a panicked one has nothing to return.
            let _ = worker.join();
        }
    }
}
