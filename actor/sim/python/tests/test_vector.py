"""The vector form: shapes and spaces, next-step autoreset with each bin's seed sequence, every
bin equal to the single environment with the same seed, and threads changing nothing."""

import gymnasium as gym
import numpy as np
import pytest

import pickfleet_sim  # noqa: F401  (registers the environments)
from pickfleet_sim import ClutteredBinEnv, ClutteredBinVectorEnv

KW = dict(split="test", objects=3, resolution=32)


def rule(valid_row, t):
    valid = np.flatnonzero(valid_row)
    return int(valid[(5 * t + 1) % valid.size]) if valid.size else 0


def rollout(envs, steps, seed):
    obs, _ = envs.reset(seed=seed)
    out = []
    for t in range(steps):
        actions = [rule(obs["valid"][i], t) for i in range(envs.num_envs)]
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        out.append((actions, obs, rewards, terminated, infos))
    return out


def test_make_vec_gives_batched_spaces_and_observations():
    envs = gym.make_vec("pickfleet/ClutteredBin-v0", num_envs=3, vectorization_mode="vector_entry_point", **KW)
    assert isinstance(envs.unwrapped, ClutteredBinVectorEnv)
    assert envs.num_envs == 3 and envs.single_action_space == gym.spaces.Discrete(256)
    obs, infos = envs.reset(seed=7)
    assert obs["rgb"].shape == (3, 32, 32, 3) and obs["depth"].shape == (3, 32, 32)
    assert obs["valid"].shape == (3, 256) and obs in envs.observation_space
    assert list(infos["episode_seed"]) == [7, 8, 9]
    obs, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
    assert rewards.shape == (3,) and terminated.dtype == np.bool_ and not truncated.any()
    assert infos["action_mask"].shape == (3, 256) and infos["picked"].dtype == np.bool_
    assert envs.render().shape == (3, 32, 32, 3)
    with pytest.raises(ValueError, match="2 actions for 3 environments"):
        envs.unwrapped.step([0, 0])


def test_each_bin_equals_the_single_env_with_its_seed_sequence():
    k, seed, steps = 3, 20, 25
    trace = rollout(ClutteredBinVectorEnv(num_envs=k, **KW), steps, seed)
    for i in range(k):
        env = ClutteredBinEnv(**KW)
        obs, _ = env.reset(seed=seed + i)
        episodes, ended = 1, False
        for t, (actions, vobs, rewards, terminated, infos) in enumerate(trace):
            if ended:  # next-step autoreset: this call reset bin i with its next seed
                assert infos["autoreset"][i] and rewards[i] == 0 and not terminated[i]
                obs, _ = env.reset(seed=seed + i + episodes * k)
                episodes += 1
                ended = False
            else:
                obs, reward, ended, _, info = env.step(actions[i])
                assert np.float32(reward) == np.float32(rewards[i]) and ended == terminated[i]
                assert info["picked"] == infos["picked"][i]
                if ended:
                    assert infos["_metrics"][i]
                    for key, value in info["metrics"].items():
                        assert infos["metrics"][key][i] == pytest.approx(value), key
            for key in obs:
                assert np.array_equal(obs[key], vobs[key][i]), (t, i, key)
        assert episodes > 1, "the rollout crosses an episode end"


def test_threads_change_nothing_but_speed():
    one = rollout(ClutteredBinVectorEnv(num_envs=4, threads=1, **KW), 12, 3)
    two = rollout(ClutteredBinVectorEnv(num_envs=4, threads=2, **KW), 12, 3)
    for (a1, o1, r1, d1, _), (a2, o2, r2, d2, _) in zip(one, two):
        assert a1 == a2 and np.array_equal(r1, r2) and np.array_equal(d1, d2)
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)
