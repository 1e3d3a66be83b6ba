"""pickfleet_torch against pickfleet itself: a smoke checkpoint trained by `pickfleet train`,
pickfleet's action probabilities for an observation of the simulator (the `policy-probs`
binary, tests/src/bin/policy_probs.rs, through `PolicyNet::act`), and the PyTorch module that
`load_policy` rebuilds — same names, same shapes, same probabilities within 1e-4. Also the
refusals: a changed CODs file, a damaged checkpoint, a folder without one."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_support import run_json, rust_binary
from pickfleet_torch import CheckpointError, PolicyNet, PolicySpec, load_policy, read_safetensors
from pickfleet_torch.checkpoint import locate_cods, resolve_checkpoint

VARIANTS = ["cods_depth", "depth_only", "cods_only"]


def reference(ckpt, seed, objects=3, split="test"):
    got = run_json([rust_binary("policy-probs"), ckpt, "--split", split, "--objects", objects,
                    "--seed", seed])
    h, w = got["height"], got["width"]
    obs = {
        "rgb": np.array(got["rgb"], np.uint8).reshape(h, w, 3),
        "depth": np.array(got["depth"], np.float32).reshape(h, w),
        "valid": np.array(got["valid"], np.bool_),
    }
    return obs, np.array(got["probs"], np.float32), np.float32(got["value"]), got


@pytest.mark.parametrize("variant,norm", [(v, "batch") for v in VARIANTS] + [("cods_depth", "group")])
def test_probabilities_equal_pickfleets_within_1e_4(smoke_checkpoints, variant, norm):
    torch.set_num_threads(1)
    ckpt = smoke_checkpoints(variant, norm)
    policy = load_policy(ckpt)
    assert policy.spec.variant == variant and policy.spec.norm == norm
    for seed in (0, 1, 2):
        obs, probs, value, got = reference(ckpt, seed)
        assert got["checkpoint"] == str(policy.checkpoint_path)
        ours, our_value = policy.probabilities(obs)
        ours = ours[0].numpy()
        assert ours.shape == probs.shape == (got["action_map"][0] * got["action_map"][1],)
        print(f"{variant} seed {seed}: max |p - p_rust| = {np.abs(ours - probs).max():.3g}, "
              f"|v - v_rust| = {abs(float(our_value[0]) - float(value)):.3g}")
        assert np.abs(ours - probs).max() <= 1e-4, (seed, np.abs(ours - probs).max())
        assert abs(float(our_value[0]) - float(value)) <= 1e-4
        assert ours[~obs["valid"]].max(initial=0.0) == 0.0 and obs["valid"].any()
        assert abs(ours.sum() - 1.0) < 1e-5


def test_parameter_names_and_shapes_equal_the_checkpoints(smoke_checkpoints):
    ckpt = resolve_checkpoint(smoke_checkpoints("cods_depth"))
    stored = read_safetensors(ckpt / "weights.safetensors")
    policy = load_policy(ckpt)
    ours = policy.trainable_state_dict()
    assert sorted(ours) == sorted(stored)
    assert all(tuple(ours[k].shape) == tuple(stored[k].shape) for k in stored)
    assert all(torch.equal(ours[k], stored[k]) for k in stored)
    for name in ("depth.conv1.weight", "merge.0.conv.weight", "decoder.up3.0.bn.running_mean",
                 "logits.bias", "value.fc2.weight"):
        assert name in stored, name
    # The frozen stream carries the names of its CODs weights file, under `cods.`.
    cods = read_safetensors(policy.config["policy"]["cods_weights"])
    frozen = {k[5:] for k in policy.state_dict() if k.startswith("cods.")}
    assert frozen == set(cods)
    # A module built from the spec alone has the same names: nothing depends on loading.
    fresh = PolicyNet(PolicySpec.from_config(policy.config)).trainable_state_dict()
    assert sorted(fresh) == sorted(stored)


def test_the_python_env_shows_the_observation_pickfleet_evaluated(smoke_checkpoints):
    """The same bin through pickfleet_sim with the checkpoint's own config: identical pixels."""
    from pickfleet_sim import ClutteredBinEnv

    ckpt = resolve_checkpoint(smoke_checkpoints("cods_depth"))
    obs, probs, _, _ = reference(ckpt, seed=5)
    env = ClutteredBinEnv(split="test", objects=3, config=ckpt / "config.toml")
    seen, _ = env.reset(seed=5)
    assert all(np.array_equal(seen[k], obs[k]) for k in obs)
    ours, _ = load_policy(ckpt).probabilities(seen)
    assert np.abs(ours[0].numpy() - probs).max() <= 1e-4


def test_refusals_name_what_is_wrong(smoke_checkpoints, tmp_path):
    source = resolve_checkpoint(smoke_checkpoints("cods_depth"))
    policy = load_policy(source)
    with pytest.raises(CheckpointError, match="no checkpoint in"):
        load_policy(tmp_path)
    # A CODs file that changed since training.
    cods = tmp_path / "cods.safetensors"
    shutil.copy(policy.config["policy"]["cods_weights"], cods)
    with cods.open("r+b") as f:
        f.seek(-4, 2)
        f.write(b"\x00\x00\x80\x3f")
    with pytest.raises(CheckpointError, match="trained with CODs weights of SHA-256"):
        load_policy(source, cods_weights=cods)
    # A damaged checkpoint: the manifest no longer matches; the folder falls back to none.
    store = tmp_path / "store"
    damaged = store / source.name
    shutil.copytree(source, damaged)
    with (damaged / "weights.safetensors").open("r+b") as f:
        f.seek(-4, 2)
        f.write(b"\x00\x00\x00\x00")
    with pytest.raises(CheckpointError, match="weights.safetensors does not match its SHA-256"):
        load_policy(damaged)
    with pytest.warns(UserWarning, match="skipped damaged checkpoint"):
        with pytest.raises(CheckpointError, match="no checkpoint in"):
            load_policy(store)
    # A weights file of another shape, manifest rewritten to match: refused by tensor name.
    other = store / "ckpt-00000000000000000099"
    shutil.copytree(source, other)
    config = (other / "config.toml").read_text().replace("value_hidden = 8", "value_hidden = 9")
    (other / "config.toml").write_text(config)
    manifest = json.loads((other / "MANIFEST.json").read_text())
    manifest["config.toml"] = hashlib.sha256((other / "config.toml").read_bytes()).hexdigest()
    (other / "MANIFEST.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="tensor `value.conv.conv.weight` has shape"):
        load_policy(other)


def test_a_checkpoint_of_another_format_is_refused_not_skipped(smoke_checkpoints, tmp_path):
    from pickfleet_torch import UnsupportedFormat

    source = resolve_checkpoint(smoke_checkpoints("cods_depth"))
    other = tmp_path / "store" / source.name
    shutil.copytree(source, other)
    manifest = json.loads((other / "MANIFEST.json").read_text())
    manifest["format"] = "pickfleet-checkpoint/9"
    (other / "MANIFEST.json").write_text(json.dumps(manifest))
    for path in (other, other.parent):
        with pytest.raises(UnsupportedFormat, match="format `pickfleet-checkpoint/9`"):
            load_policy(path)


def write_safetensors(path, tensors):
    """A safetensors file of F32 tensors (names sorted, as pickfleet writes them)."""
    header, blobs, offset = {}, [], 0
    for name in sorted(tensors):
        raw = tensors[name].contiguous().numpy().astype("<f4").tobytes()
        header[name] = {"dtype": "F32", "shape": list(tensors[name].shape),
                        "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    path.write_bytes(len(text).to_bytes(8, "little") + text + b"".join(blobs))


@pytest.mark.parametrize("variant", ["cods_depth", "depth_only"])
def test_probabilities_agree_for_random_weights_far_from_uniform(smoke_checkpoints, tmp_path, variant):
    """A smoke checkpoint is nearly untrained (its distribution is almost flat over the valid
    cells), so the same check on a checkpoint whose trainable weights were redrawn at a large
    scale: pickfleet reads it (manifest rewritten), both must still agree within 1e-4."""
    torch.set_num_threads(1)
    source = resolve_checkpoint(smoke_checkpoints(variant))
    ckpt = tmp_path / source.name
    shutil.copytree(source, ckpt)
    gen = torch.Generator().manual_seed(7)
    tensors = {}
    for name, t in read_safetensors(ckpt / "weights.safetensors").items():
        noise = torch.randn(t.shape, generator=gen)
        if name.endswith("running_var"):
            tensors[name] = 1.0 + 0.5 * noise.abs()
        elif name.endswith("weight") and t.dim() > 1:  # conv / linear: He-scaled
            tensors[name] = noise * (2.0 / t[0].numel()) ** 0.5
        elif name.endswith("weight"):  # batch-norm scale
            tensors[name] = 1.0 + 0.2 * noise
        else:  # biases, running means
            tensors[name] = 0.2 * noise
    tensors["logits.weight"] *= 50.0  # sharpen the action distribution
    write_safetensors(ckpt / "weights.safetensors", tensors)
    manifest = json.loads((ckpt / "MANIFEST.json").read_text())
    manifest["weights.safetensors"] = hashlib.sha256((ckpt / "weights.safetensors").read_bytes()).hexdigest()
    (ckpt / "MANIFEST.json").write_text(json.dumps(manifest))
    policy = load_policy(ckpt)
    obs, probs, value, _ = reference(ckpt, seed=3)
    ours, our_value = policy.probabilities(obs)
    ours = ours[0].numpy()
    valid = obs["valid"]
    assert probs[valid].max() > 3 * probs[valid].min() and probs.max() < 0.99, "neither flat nor one-hot"
    print(f"{variant} random weights: max p = {probs.max():.3g}, "
          f"max |p - p_rust| = {np.abs(ours - probs).max():.3g}")
    assert np.abs(ours - probs).max() <= 1e-4
    assert abs(float(our_value[0]) - float(value)) <= 1e-4 * max(1.0, abs(float(value)))


def test_a_relative_cods_path_is_found_above_the_checkpoint(tmp_path, monkeypatch):
    """pickfleet's rule: from the working directory, else from the folders above the checkpoint."""
    clone = tmp_path / "clone"
    (clone / "models").mkdir(parents=True)
    (clone / "models" / "cods.safetensors").write_bytes(b"")
    checkpoint = clone / "runs" / "r" / "checkpoints" / "ckpt-1"
    checkpoint.mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert locate_cods("models/cods.safetensors", checkpoint) == clone / "models" / "cods.safetensors"
    assert locate_cods("models/missing.safetensors", checkpoint) == Path("models/missing.safetensors")
    monkeypatch.chdir(clone)
    assert locate_cods("models/cods.safetensors", checkpoint) == Path("models/cods.safetensors")
