"""The asynchronous pool: each bin plays what it plays in the vector form for the same actions,
in whatever order the bins come back, and bad calls are refused with their reason."""

import numpy as np
import pytest

from pickfleet_sim import ClutteredBinEnvPool, ClutteredBinVectorEnv

KW = dict(split="test", objects=3, resolution=32)


def rule(valid_row, t):
    valid = np.flatnonzero(valid_row)
    return int(valid[(5 * t + 1) % valid.size]) if valid.size else 0


def vector_trace(k, steps, seed):
    """Per bin: (action, reward, terminated, autoreset, depth) of each step of the vector form."""
    envs = ClutteredBinVectorEnv(num_envs=k, **KW)
    obs, _ = envs.reset(seed=seed)
    trace = [[] for _ in range(k)]
    for t in range(steps):
        actions = [rule(obs["valid"][i], t) for i in range(k)]
        obs, rewards, terminated, _, infos = envs.step(actions)
        for i in range(k):
            row = (actions[i], rewards[i], terminated[i], infos["autoreset"][i], obs["depth"][i])
            trace[i].append(row)
    return trace


def pool_trace(k, steps, seed, batch_size, threads):
    pool = ClutteredBinEnvPool(num_envs=k, batch_size=batch_size, threads=threads, **KW)
    obs, infos = pool.reset(seed=seed)
    trace = [[] for _ in range(k)]
    actions = [rule(obs["valid"][i], 0) for i in range(k)]
    pool.send(actions, infos["env_id"])
    last = dict(enumerate(actions))
    order = []
    while any(len(t) < steps for t in trace):
        obs, rewards, terminated, truncated, infos = pool.recv()
        assert len(infos["env_id"]) == batch_size and not truncated.any()
        again_ids, again = [], []
        for row, i in enumerate(infos["env_id"]):
            order.append(int(i))
            if len(trace[i]) < steps:
                depth = obs["depth"][row]
                trace[i].append((last[i], rewards[row], terminated[row], infos["autoreset"][row], depth))
            # Every bin goes on (past `steps` too) so that `batch_size` are always in flight.
            last[i] = rule(obs["valid"][row], len(trace[i]))
            again_ids.append(i)
            again.append(last[i])
        pool.send(again, again_ids)
    return trace, order


@pytest.mark.parametrize("batch_size,threads", [(2, 2), (1, 3), (4, 1)])
def test_each_bin_plays_what_it_plays_in_the_vector_form(batch_size, threads):
    k, steps, seed = 4, 15, 11
    want = vector_trace(k, steps, seed)
    got, _ = pool_trace(k, steps, seed, batch_size, threads)
    for i in range(k):
        assert len(got[i]) == steps
        for t, (w, g) in enumerate(zip(want[i], got[i])):
            assert w[0] == g[0] and np.float32(w[1]) == np.float32(g[1]), (i, t)
            assert w[2] == g[2] and w[3] == g[3], (i, t)
            assert np.array_equal(w[4], g[4]), (i, t)
    assert any(row[3] for bin_trace in got for row in bin_trace), "the rollout crosses a reset"


def test_bad_calls_are_refused_and_lose_nothing():
    pool = ClutteredBinEnvPool(num_envs=3, batch_size=2, threads=2, **KW)
    obs, infos = pool.reset(seed=1)
    with pytest.raises(ValueError, match="recv\\(2\\) with 0 environments in flight"):
        pool.recv()
    with pytest.raises(ValueError, match="no environment 3 of 3"):
        pool.send([0], [3])
    with pytest.raises(ValueError, match="environment 1 already has an action"):
        pool.send([0, 0], [1, 1])
    with pytest.raises(ValueError, match="2 actions for 1 environment ids"):
        pool.send([0, 0], [1])
    with pytest.raises(ValueError, match="must not be negative"):
        pool.send([0], [-1])
    valid = np.flatnonzero(obs["valid"][0])
    pool.send([int(valid[0])], [0])
    with pytest.raises(ValueError, match="environment 0 already has an action"):
        pool.send([int(valid[0])], [0])
    with pytest.raises(ValueError, match="reset with 1 environments in flight"):
        pool.reset(seed=2)
    pool.send([int(np.flatnonzero(obs["valid"][2])[0])], [2])
    obs, rewards, terminated, truncated, infos = pool.recv()
    assert sorted(infos["env_id"].tolist()) == [0, 2]
    assert obs["rgb"].shape == (2, 32, 32, 3) and infos["action_mask"].shape == (2, 256)
    obs, infos = pool.reset(seed=2)
    assert infos["env_id"].tolist() == [0, 1, 2] and obs["depth"].shape == (3, 32, 32)
    with pytest.raises(ValueError, match="batch_size must be 1 to num_envs"):
        ClutteredBinEnvPool(num_envs=2, batch_size=3, **KW)


def test_a_pool_dropped_with_bins_in_flight_stops_its_workers():
    pool = ClutteredBinEnvPool(num_envs=4, batch_size=1, threads=2, **KW)
    obs, infos = pool.reset(seed=5)
    pool.send([rule(obs["valid"][i], 0) for i in range(4)], infos["env_id"])
    obs, *_ = pool.recv()
    del pool  # three bins still in flight: the workers finish their step and end
    again = ClutteredBinEnvPool(num_envs=2, threads=2, **KW)
    obs, infos = again.reset(seed=5)
    assert obs["depth"].shape == (2, 32, 32)
