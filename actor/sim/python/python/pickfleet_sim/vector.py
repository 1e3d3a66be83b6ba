"""``ClutteredBinVectorEnv``: K bins stepped together in Rust, with the GIL released, as a
Gymnasium ``VectorEnv`` (``gym.make_vec(..., vectorization_mode="vector_entry_point")``).

Observations are the single environment's, stacked: ``rgb`` uint8 ``[K, H, W, 3]``, ``depth``
float32 ``[K, H, W]``, ``valid`` bool ``[K, H_a·W_a]``. Autoreset is Gymnasium's default
next-step mode: the call after a bin's episode ended resets that bin (its action is ignored,
reward 0, ``infos["autoreset"]`` true). ``reset(seed=s)`` gives bin ``i`` the episodes with seeds
``s + i``, ``s + i + K``, ``s + i + 2K``, … (the first one is ``Env::reset_with(s + i, objects)``).

``infos`` holds one array per field of :data:`pickfleet_sim.INFO_FIELDS` (flags as bool), the
``action_mask`` ``[K, H_a·W_a]``, and at episode ends ``infos["metrics"]`` (each metric of
:func:`pickfleet_sim.episode_metrics` as a ``[K]`` array) with its mask ``infos["_metrics"]``.

``threads`` (default 1: one thread steps the bins in turn) spreads a step over threads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ._native import INFO_FIELDS, VecSim
from .env import observation_space, sim_arguments

_FLAGS = {"picked", "ik_failure", "collision", "completed", "autoreset"}


class ClutteredBinVectorEnv(gym.vector.VectorEnv):
    """K cluttered bins (see the module documentation)."""

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 2,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        split: str = "train",
        objects: int | None = None,
        resolution: int | None = None,
        overrides: Iterable[str] = (),
        config: str | Path | None = None,
        threads: int = 1,
        render_mode: str | None = "rgb_array",
    ) -> None:
        args = sim_arguments(split, objects, resolution, overrides, config)
        self._sim = VecSim(int(num_envs), threads=int(threads), **args)
        self.num_envs = self._sim.num_envs
        self._image = self._sim.image_shape
        self._action = self._sim.action_shape
        self._cells = self._action[0] * self._action[1]
        self.single_observation_space = observation_space(self._image, self._action)
        self.single_action_space = spaces.Discrete(self._cells)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self._seeded = False
        self._obs: dict[str, np.ndarray] | None = None

    @property
    def sim(self) -> VecSim:
        """The native batch (config, shapes, threads)."""
        return self._sim

    def _observation(self, rgb: bytearray, depth: bytearray, valid: bytearray) -> dict:
        self._obs = batch_observation(rgb, depth, valid, self.num_envs, self._image, self._cells)
        return self._obs

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict, dict]:
        if options:
            raise ValueError(f"reset options are not supported by the vector form: {options}")
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError("seed must be one int (bin i gets seed + i) or None")
        if seed is not None or not self._seeded:
            self._np_random, _ = seeding.np_random(None if seed is None else int(seed))
            self._seeded = True
        base = int(seed) if seed is not None else int(self._np_random.integers(0, 2**63 - 1))
        obs = self._observation(*self._sim.reset(base))
        infos = {
            "episode_seed": base + np.arange(self.num_envs, dtype=np.uint64),
            "action_mask": obs["valid"].copy(),
        }
        return obs, infos

    def step(self, actions: Any) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        result = batch_step(self._sim.step(actions.tolist()), self.num_envs, self._image, self._cells)
        self._obs = result[0]
        return result

    def render(self) -> np.ndarray | None:
        """The current RGB frames ``[K, H, W, 3]`` in ``rgb_array`` mode."""
        if self.render_mode is None or self._obs is None:
            return None
        return self._obs["rgb"].copy()


def batch_observation(rgb: bytearray, depth: bytearray, valid: bytearray, n: int,
                      image: tuple[int, int], cells: int) -> dict:
    """The observations of ``n`` bins from the native buffers, one row per bin."""
    h, w = image
    return {
        "rgb": np.frombuffer(rgb, np.uint8).reshape(n, h, w, 3),
        "depth": np.frombuffer(depth, np.float32).reshape(n, h, w),
        "valid": np.frombuffer(valid, np.bool_).reshape(n, cells),
    }


def batch_step(raw: tuple, n: int, image: tuple[int, int], cells: int) -> tuple:
    """``(obs, rewards, terminated, truncated, infos)`` of ``n`` bins from what the native
    batch step returns (``rgb, depth, valid, rewards, dones, info, returns``)."""
    rgb, depth, valid, rewards, dones, info, returns = raw
    obs = batch_observation(rgb, depth, valid, n, image, cells)
    rewards = np.frombuffer(rewards, np.float32).astype(np.float64)
    terminated = np.frombuffer(dones, np.uint8).astype(np.bool_)
    infos = batch_infos(info, returns, obs["valid"], terminated)
    return obs, rewards, terminated, np.zeros(n, dtype=np.bool_), infos


def batch_infos(info: bytearray, returns: bytearray, valid: np.ndarray, terminated: np.ndarray) -> dict:
    """The ``infos`` of a batch step from the native info table and episode returns (one row
    per bin, in the batch's order)."""
    n = len(terminated)
    table = np.frombuffer(info, np.int32).reshape(n, len(INFO_FIELDS))
    infos: dict[str, Any] = {}
    for k, name in enumerate(INFO_FIELDS):
        if not name.startswith("episode_"):
            column = table[:, k].copy()
            infos[name] = column.astype(np.bool_) if name in _FLAGS else column
    infos["action_mask"] = valid.copy()
    if terminated.any():
        col = {name: table[:, k] for k, name in enumerate(INFO_FIELDS)}
        attempts = col["episode_attempts"]
        successes = col["episode_successes"]
        infos["metrics"] = {
            "completion": col["completed"].astype(np.float64),
            "picked": successes.copy(),
            "attempts": attempts.copy(),
            "success_rate": np.where(attempts > 0, successes / np.maximum(attempts, 1), 0.0),
            "ik_failures": col["episode_ik_failures"].copy(),
            "collisions": col["episode_collisions"].copy(),
            "objects_lost": col["episode_lost"].copy(),
            "objects_start": col["episode_objects_start"].copy(),
            "episode_return": np.frombuffer(returns, np.float32).astype(np.float64),
        }
        infos["_metrics"] = terminated.copy()
    return infos
