"""pickfleet's cluttered-bin simulator as Gymnasium environments.

Importing the package registers ``pickfleet/ClutteredBin-v0``::

    import gymnasium as gym
    import pickfleet_sim  # noqa: F401  (registers the environments)

    env = gym.make("pickfleet/ClutteredBin-v0", split="test", objects=20)
    envs = gym.make_vec("pickfleet/ClutteredBin-v0", num_envs=8,
                        vectorization_mode="vector_entry_point", objects=20)

Keyword arguments of both: ``split`` (train, test, novel), ``objects`` (dropped per episode;
default ``sim.num_objects``), ``resolution`` (camera pixels per side, ``sim.camera.resolution``),
``overrides`` (``["sim.camera.action_stride=4", ...]``, pickfleet's ``--set`` syntax), ``config``
(a pickfleet TOML file; default: the built-in defaults). The vector form also takes ``threads``.
``ClutteredBinEnvPool`` (not registered: its ``send`` / ``recv`` are EnvPool's, not Gymnasium's)
steps K bins asynchronously.
"""

import gymnasium

from ._native import INFO_FIELDS, AsyncVecSim, Sim, VecSim
from .env import ClutteredBinEnv, aggregate, episode_metrics
from .pool import ClutteredBinEnvPool
from .vector import ClutteredBinVectorEnv

__all__ = [
    "AsyncVecSim",
    "ClutteredBinEnv",
    "ClutteredBinEnvPool",
    "ClutteredBinVectorEnv",
    "INFO_FIELDS",
    "Sim",
    "VecSim",
    "aggregate",
    "episode_metrics",
]

ENV_ID = "pickfleet/ClutteredBin-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="pickfleet_sim.env:ClutteredBinEnv",
        vector_entry_point="pickfleet_sim.vector:ClutteredBinVectorEnv",
        nondeterministic=False,
    )
