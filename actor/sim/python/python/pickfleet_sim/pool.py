"""``ClutteredBinEnvPool``: K bins stepped in the background by Rust worker threads, in EnvPool's
asynchronous form. ``send(actions, env_ids)`` hands actions to some bins and returns at once;
``recv()`` waits (the GIL released) for the first ``batch_size`` bins whose step is done and
returns their results with ``infos["env_id"]`` saying which bins they are::

    pool = ClutteredBinEnvPool(num_envs=8, batch_size=4, threads=2, objects=30)
    obs, infos = pool.reset(seed=0)
    pool.send(policy(obs), infos["env_id"])
    while training:
        obs, rewards, terminated, truncated, infos = pool.recv()
        pool.send(policy(obs), infos["env_id"])

The synchronous vector form waits for its slowest bin at every call, and a step that re-settles
a disturbed pile can cost tens of ordinary ones; here a free thread always takes the next bin
that has an action. Each bin plays exactly what it plays in ``ClutteredBinVectorEnv`` for the
same actions (the same seeds ``seed + i + j·K``, the same next-step autoreset: the step after an
episode ended resets that bin, its action ignored, ``infos["autoreset"]`` true); only the order in
which bins come back depends on timing. Observations, rewards and ``infos`` are the vector form's,
one row per returned bin.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ._native import AsyncVecSim
from .env import observation_space, sim_arguments
from .vector import batch_observation, batch_step


class ClutteredBinEnvPool:
    """K cluttered bins stepped asynchronously (see the module documentation)."""

    def __init__(
        self,
        num_envs: int = 8,
        batch_size: int | None = None,
        split: str = "train",
        objects: int | None = None,
        resolution: int | None = None,
        overrides: Iterable[str] = (),
        config: str | Path | None = None,
        threads: int = 1,
    ) -> None:
        batch_size = num_envs if batch_size is None else int(batch_size)
        if not 1 <= batch_size <= num_envs:
            raise ValueError(f"batch_size must be 1 to num_envs ({num_envs}), got {batch_size}")
        args = sim_arguments(split, objects, resolution, overrides, config)
        self._sim = AsyncVecSim(int(num_envs), threads=int(threads), **args)
        self.num_envs = self._sim.num_envs
        self.batch_size = batch_size
        self._image = self._sim.image_shape
        self._action = self._sim.action_shape
        self._cells = self._action[0] * self._action[1]
        self.single_observation_space = observation_space(self._image, self._action)

    @property
    def sim(self) -> AsyncVecSim:
        """The native pool (config, shapes, threads)."""
        return self._sim

    def reset(self, *, seed: int = 0) -> tuple[dict, dict]:
        """Resets every bin (bin ``i`` with seed ``seed + i``); all bins' observations in bin
        order. Refused while bins are in flight."""
        obs = batch_observation(*self._sim.reset(int(seed)), self.num_envs, self._image, self._cells)
        ids = np.arange(self.num_envs)
        infos = {
            "env_id": ids,
            "episode_seed": int(seed) + ids.astype(np.uint64),
            "action_mask": obs["valid"].copy(),
        }
        return obs, infos

    def send(self, actions: Any, env_ids: Any) -> None:
        """One action (flat action-map index) for each bin of ``env_ids``; returns at once."""
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        env_ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if (env_ids < 0).any():
            raise ValueError(f"environment ids must not be negative: {env_ids.tolist()}")
        self._sim.send(actions.tolist(), env_ids.tolist())

    def recv(self, n: int | None = None) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        """The first ``n`` (default ``batch_size``) bins done: ``(obs, rewards, terminated,
        truncated, infos)``, one row per bin, ``infos["env_id"]`` naming them."""
        n = self.batch_size if n is None else int(n)
        ids, raw = self._sim.recv(n)
        obs, rewards, terminated, truncated, infos = batch_step(raw, len(ids), self._image, self._cells)
        infos["env_id"] = np.asarray(ids, dtype=np.int64)
        return obs, rewards, terminated, truncated, infos
