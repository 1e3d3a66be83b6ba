"""A seeded episode in Python equals the same episode through the Rust path, step for step.

Python chooses the actions with a fixed rule over the valid cells; the `sim-replay` binary
(tests/src/bin/sim_replay.rs) replays them on `Env::new` + `Env::reset_with(seed, objects)` +
`Env::step`, the calls `pickfleet eval` makes, and the two traces must agree on every reward,
done flag and counter and on the SHA-256 of every observation."""

import hashlib
import json
import subprocess

import numpy as np
import pytest

from rust_bins import rust_binary
from pickfleet_sim import ClutteredBinEnv

CASES = [
    # split, objects, seed, overrides
    ("train", 3, 0, ["sim.camera.resolution=32"]),
    ("test", 6, 11, ["sim.camera.resolution=64"]),
    ("novel", 4, 5, ["sim.camera.resolution=48", "sim.camera.action_stride=4"]),
    ("test", 8, 42, []),
]


def hashes(obs):
    return {
        "rgb_sha256": hashlib.sha256(obs["rgb"].tobytes()).hexdigest(),
        "depth_sha256": hashlib.sha256(obs["depth"].astype("<f4").tobytes()).hexdigest(),
        "valid_sha256": hashlib.sha256(obs["valid"].astype(np.uint8).tobytes()).hexdigest(),
        "valid_count": int(obs["valid"].sum()),
    }


def python_episode(split, objects, seed, overrides):
    """Plays one episode; action t is valid cell number (7t + 3) mod (number of valid cells)."""
    env = ClutteredBinEnv(split=split, objects=objects, overrides=overrides)
    obs, _ = env.reset(seed=seed)
    trace = {"reset": hashes(obs), "steps": []}
    t, terminated = 0, False
    while not terminated:
        valid = np.flatnonzero(obs["valid"])
        action = int(valid[(7 * t + 3) % valid.size]) if valid.size else 0
        obs, reward, terminated, truncated, info = env.step(action)
        assert truncated is False
        row = {"action": action, "reward": reward, "done": terminated}
        for key in ("picked", "ik_failure", "collision", "completed", "objects_left",
                    "objects_lost", "actions", "settle_steps"):
            row[key] = info[key]
        row.update(hashes(obs))
        trace["steps"].append(row)
        t += 1
    return trace, env.sim.episode_stats()


def rust_episode(split, objects, seed, overrides, actions):
    args = [str(rust_binary("sim-replay")), "--split", split, "--objects", str(objects),
            "--seed", str(seed), "--actions", ",".join(map(str, actions))]
    for o in overrides:
        args += ["--set", o]
    out = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("split,objects,seed,overrides", CASES)
def test_python_episode_equals_the_rust_episode(split, objects, seed, overrides):
    trace, stats = python_episode(split, objects, seed, overrides)
    actions = [s["action"] for s in trace["steps"]]
    rust = rust_episode(split, objects, seed, overrides, actions)
    assert rust["reset"] == trace["reset"]
    assert len(rust["steps"]) == len(trace["steps"])
    for t, (py, rs) in enumerate(zip(trace["steps"], rust["steps"])):
        assert np.float32(py.pop("reward")) == np.float32(rs.pop("reward")), f"reward at step {t}"
        assert py == rs, f"step {t}"
    assert rust["steps"][-1]["done"] is True
    episode = rust["episode"]
    assert np.float32(episode.pop("episode_return")) == np.float32(stats.pop("episode_return"))
    assert episode == stats


def test_the_cases_pick_something():
    """The comparison covers successful picks (and so re-settles), not only failures."""
    picked = sum(
        step["picked"]
        for case in CASES
        for step in python_episode(*case)[0]["steps"]
    )
    assert picked >= 2
