"""The single environment: Gymnasium's own checker, spaces and shapes, the action layout,
rendering, configuration and its refusals, episode metrics, and a 1,000-step random rollout."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pickfleet_sim
from pickfleet_sim import ClutteredBinEnv, aggregate

SMALL = dict(split="train", objects=3, resolution=32)
REWARDS = {np.float32(0.1), np.float32(-0.1), np.float32(-1.0)}


def test_check_env_passes_without_warnings():
    env = gym.make("pickfleet/ClutteredBin-v0", **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_spaces_shapes_and_the_action_mask():
    env = gym.make("pickfleet/ClutteredBin-v0", split="test", objects=4, resolution=48)
    assert env.action_space == gym.spaces.Discrete(24 * 24)  # default action_stride = 2
    obs, info = env.reset(seed=3)
    assert obs["rgb"].shape == (48, 48, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (48, 48) and obs["depth"].dtype == np.float32
    assert obs["valid"].shape == (24 * 24,) and obs["valid"].dtype == np.bool_
    assert obs in env.observation_space
    assert np.array_equal(info["action_mask"], obs["valid"])
    assert info["action_mask"] is not obs["valid"]
    assert obs["valid"].any(), "a bin with objects has pickable cells"
    assert (obs["depth"] > 0).mean() > 0.9, "the camera sees the table and basket"
    assert info["episode_seed"] == 3 and info["objects_left"] + info["objects_lost"] == 4
    assert np.array_equal(env.unwrapped.action_masks(), obs["valid"])
    frame = env.render()
    assert frame.dtype == np.uint8 and np.array_equal(frame, obs["rgb"])


def test_action_index_is_row_major_over_the_action_map():
    env = ClutteredBinEnv(split="train", objects=3, resolution=32, overrides=["sim.camera.action_stride=4"])
    assert env.sim.action_shape == (8, 8) and env.action_space.n == 64
    env.reset(seed=1)
    _, _, _, _, info = env.step(8 * 7 + 2)  # y = 7, x = 2
    with pytest.raises(ValueError, match="outside the 8 × 8 action map"):
        env.step(64)
    with pytest.raises(ValueError, match="outside"):
        env.step(-1)


def test_overrides_and_config_files_use_pickfleets_loader(tmp_path):
    env = ClutteredBinEnv(objects=2, overrides=["sim.camera.resolution=40", "sim.camera.action_stride=4"])
    assert env.sim.image_shape == (40, 40) and env.sim.action_shape == (10, 10)
    assert "resolution = 40" in env.sim.config_toml
    with pytest.raises(ValueError, match="unknown config key `sim.num_objetcs`.*--set sim.num_objetcs=3"):
        ClutteredBinEnv(overrides=["sim.num_objetcs=3"])
    with pytest.raises(ValueError, match="camera.resolution"):
        ClutteredBinEnv(resolution=4)
    file = tmp_path / "bin.toml"
    file.write_text("[sim]\nnum_objects = 2\n[sim.camera]\nresolution = 24\naction_stride = 3\n")
    env = ClutteredBinEnv(config=file)
    assert env.sim.objects == 2 and env.sim.image_shape == (24, 24) and env.sim.action_shape == (8, 8)
    with pytest.raises(ValueError, match="unknown split `kitchen`"):
        ClutteredBinEnv(split="kitchen")
    with pytest.raises(ValueError, match="objects must be between 1 and 200"):
        ClutteredBinEnv(objects=0)
    with pytest.raises(ValueError, match="unknown reset options"):
        ClutteredBinEnv(**SMALL).reset(seed=0, options={"object": 2})


def test_seeds_follow_pickfleet_eval_and_options_change_the_count():
    env = ClutteredBinEnv(**SMALL)
    first, info = env.reset(seed=10)
    again, info_again = env.reset()
    assert info["episode_seed"] == 10 and info_again["episode_seed"] == 11
    direct, _ = env.reset(seed=11)
    assert all(np.array_equal(again[k], direct[k]) for k in again)
    assert not np.array_equal(first["rgb"], again["rgb"])
    _, info = env.reset(seed=10, options={"objects": 1})
    assert info["objects_left"] + info["objects_lost"] == 1
    unseeded = ClutteredBinEnv(**SMALL)
    _, info = unseeded.reset()
    assert isinstance(info["episode_seed"], int)


def test_an_episode_ends_with_its_metrics_and_refuses_more_steps():
    env = ClutteredBinEnv(split="train", objects=2, resolution=32)
    env.reset(seed=4)
    picks, rewards, terminated = 0, [], False
    while not terminated:
        mask = env.action_masks()
        action = int(np.flatnonzero(mask)[0]) if mask.any() else 0
        _, reward, terminated, truncated, info = env.step(action)
        assert truncated is False and type(terminated) is bool
        assert np.float32(reward) in REWARDS
        picks += info["picked"]
        rewards.append(reward)
    m = info["metrics"]
    assert m["picked"] == picks and m["attempts"] == len(rewards) == info["actions"]
    assert m["episode_return"] == pytest.approx(sum(rewards), abs=1e-5)
    assert m["completion"] == (1.0 if info["completed"] else 0.0)
    assert m["success_rate"] == pytest.approx(picks / len(rewards))
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(0)


def test_a_random_policy_runs_1000_steps():
    env = gym.make("pickfleet/ClutteredBin-v0", split="test", objects=5, resolution=64)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=100)
    episodes, steps_in_episode, rewards = [], 0, []
    for _ in range(1000):
        valid = np.flatnonzero(obs["valid"])
        action = int(rng.choice(valid)) if valid.size else int(rng.integers(env.action_space.n))
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs in env.observation_space and not truncated
        assert np.float32(reward) in REWARDS
        steps_in_episode += 1
        rewards.append(reward)
        if terminated:
            m = info["metrics"]
            assert m["attempts"] == steps_in_episode
            assert m["episode_return"] == pytest.approx(sum(rewards), abs=1e-4)
            episodes.append(m)
            obs, _ = env.reset()
            steps_in_episode, rewards = 0, []
    summary = aggregate(episodes)
    assert summary["episodes"] == len(episodes) >= 50
    assert 0 < summary["success_rate_all"] < 1
    assert summary["avg_picked"] > 0
    # A random valid pick ends most episodes by an arm collision (README, Baselines).
    assert summary["collisions"] > len(episodes) / 2


def test_the_package_registers_the_vector_entry_point():
    spec = gym.spec("pickfleet/ClutteredBin-v0")
    assert spec.entry_point == "pickfleet_sim.env:ClutteredBinEnv"
    assert spec.vector_entry_point == "pickfleet_sim.vector:ClutteredBinVectorEnv"
    assert pickfleet_sim.INFO_FIELDS[0] == "picked"
