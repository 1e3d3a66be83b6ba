"""``ClutteredBinEnv``: one simulated bin with the Gymnasium API.

Observation: ``Dict(rgb=uint8 H×W×3, depth=float32 H×W in metres from the camera plane, 0 where
nothing was hit, valid=bool[H_a·W_a] action mask)``; the mask is also ``info["action_mask"]``
(and ``action_masks()``, for maskable policies). Action: ``Discrete(H_a·W_a)``, index
``y·W_a + x`` of the action map. Rewards and episode ends are pickfleet's (+0.1 pick, −0.1
failed pick, −1 on an end without clearing the bin; the end comes with an empty bin, after
2 × objects actions, or on an IK failure or collision). The action budget is part of the task
(it earns the −1), so every end is ``terminated``; the environment never sets ``truncated``
(wrap it in ``TimeLimit`` for a shorter horizon).

Seeding: ``reset(seed=s)`` plays the bin ``Env::reset_with(s, objects)`` of the Rust simulator,
and each later ``reset()`` the next seed (s + 1, s + 2, …), so ``reset(seed=0)`` followed by
49 ``reset()`` calls meets the 50 bins of ``pickfleet eval`` (seeds 0–49). Without any seed the
first one is drawn from ``self.np_random``. ``options={"objects": n}`` changes the count for one
episode.

At the end of an episode ``info["metrics"]`` holds the paper's metrics for it
(:func:`episode_metrics`); :func:`aggregate` combines many as ``pickfleet eval`` reports them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._native import Sim

# Depth has no physical upper bound worth stating; a finite one keeps Box sampling usable.
DEPTH_HIGH = float(np.finfo(np.float32).max)


def sim_arguments(
    split: str,
    objects: int | None,
    resolution: int | None,
    overrides: Iterable[str],
    config: str | Path | None,
) -> dict[str, Any]:
    """The keyword arguments of ``Sim``/``VecSim`` for the environments' keyword arguments."""
    sets = [str(o) for o in overrides]
    if resolution is not None:
        sets.append(f"sim.camera.resolution={int(resolution)}")
    if config is None:
        text, origin = "", "the built-in defaults"
    else:
        text, origin = Path(config).read_text(), str(config)
    return dict(split=split, objects=objects, overrides=sets, config_toml=text, origin=origin)


def observation_space(image: Sequence[int], action: Sequence[int]) -> spaces.Dict:
    """The observation space for an image of ``(H, W)`` and an action map of ``(H_a, W_a)``."""
    h, w = image
    cells = action[0] * action[1]
    return spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0.0, DEPTH_HIGH, (h, w), np.float32),
            "valid": spaces.Box(0, 1, (cells,), np.bool_),
        }
    )


def episode_metrics(stats: dict[str, Any]) -> dict[str, Any]:
    """The paper's metrics of one finished episode from ``Sim.episode_stats()``: completion (1.0
    when every object was picked), picked objects, success rate (successes / attempts), and the
    failure counters."""
    attempts = int(stats["attempts"])
    successes = int(stats["successes"])
    return {
        "completion": 1.0 if stats["completed"] else 0.0,
        "picked": successes,
        "attempts": attempts,
        "success_rate": successes / attempts if attempts else 0.0,
        "ik_failures": int(stats["ik_failures"]),
        "collisions": int(stats["collisions"]),
        "objects_lost": int(stats["lost"]),
        "objects_start": int(stats["objects_start"]),
        "episode_return": float(stats["episode_return"]),
    }


def aggregate(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Metrics over many episodes (each an ``info["metrics"]``), defined as ``pickfleet eval``'s:
    completion share, mean objects picked, success rate averaged over the completed episodes
    (None without one), successes / attempts over all, failure totals, mean return."""
    n = len(episodes)
    if n == 0:
        return {"episodes": 0}
    done = [e for e in episodes if e["completion"] == 1.0]
    attempts = sum(e["attempts"] for e in episodes)
    successes = sum(e["picked"] for e in episodes)
    return {
        "episodes": n,
        "completion": len(done) / n,
        "avg_picked": successes / n,
        "success_rate": sum(e["success_rate"] for e in done) / len(done) if done else None,
        "success_rate_all": successes / attempts if attempts else 0.0,
        "ik_failures": sum(e["ik_failures"] for e in episodes),
        "collisions": sum(e["collisions"] for e in episodes),
        "objects_lost": sum(e["objects_lost"] for e in episodes),
        "mean_return": sum(e["episode_return"] for e in episodes) / n,
    }


class ClutteredBinEnv(gym.Env):
    """One cluttered bin (see the module documentation)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        split: str = "train",
        objects: int | None = None,
        resolution: int | None = None,
        overrides: Iterable[str] = (),
        config: str | Path | None = None,
        render_mode: str | None = "rgb_array",
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._sim = Sim(**sim_arguments(split, objects, resolution, overrides, config))
        self._image = self._sim.image_shape
        self._action = self._sim.action_shape
        self.observation_space = observation_space(self._image, self._action)
        self.action_space = spaces.Discrete(self._action[0] * self._action[1])
        self.render_mode = render_mode
        self._next_seed: int | None = None
        self._obs: dict[str, np.ndarray] | None = None

    @property
    def sim(self) -> Sim:
        """The native simulator (config, shapes, episode counters)."""
        return self._sim

    def _observation(self, rgb: bytearray, depth: bytearray, valid: bytearray) -> dict:
        h, w = self._image
        obs = {
            "rgb": np.frombuffer(rgb, np.uint8).reshape(h, w, 3),
            "depth": np.frombuffer(depth, np.float32).reshape(h, w),
            "valid": np.frombuffer(valid, np.bool_),
        }
        self._obs = obs
        return obs

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        objects = options.pop("objects", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)} (known: objects)")
        if seed is not None:
            episode_seed = int(seed)
        elif self._next_seed is None:
            episode_seed = int(self.np_random.integers(0, 2**63 - 1))
        else:
            episode_seed = self._next_seed
        self._next_seed = (episode_seed + 1) % 2**64
        obs = self._observation(*self._sim.reset(episode_seed, objects))
        stats = self._sim.episode_stats()
        info = {
            "episode_seed": episode_seed,
            "objects_left": int(stats["objects_start"]),
            "objects_lost": int(stats["lost"]),
            "action_mask": obs["valid"].copy(),
        }
        return obs, info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        rgb, depth, valid, reward, done, info = self._sim.step(int(action))
        obs = self._observation(rgb, depth, valid)
        info["action_mask"] = obs["valid"].copy()
        if done:
            info["metrics"] = episode_metrics(self._sim.episode_stats())
        return obs, float(reward), bool(done), False, info

    def action_masks(self) -> np.ndarray:
        """The valid-action mask of the current observation (for maskable policies)."""
        if self._obs is None:
            raise RuntimeError("call reset() first")
        return self._obs["valid"].copy()

    def render(self) -> np.ndarray | None:
        """The current RGB frame (H×W×3 uint8) in ``rgb_array`` mode; None without a mode."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._obs is None:
            h, w = self._image
            return np.frombuffer(self._sim.observation()[0], np.uint8).reshape(h, w, 3)
        return self._obs["rgb"].copy()
