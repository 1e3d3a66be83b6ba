"""The PyTorch mirror of the learner (``pickfleet_torch.update``, timed by
``ops/bench/torch_mirror.py``) against pickfleet itself: at ``config/bench.toml``'s sizes the
same parameter counts and action map as ``pickfleet train --bench`` reports; on the shipped
checkpoint an update whose Adam moments have the names and shapes of pickfleet's
``optimizer.safetensors`` and which changes the trainable part only; the loss on the numbers of
the Rust loss test; the minibatch order's SplitMix64 stream."""

import math

import torch

from torch_support import REPO, run_json, rust_binary
from pickfleet_torch import PolicyNet, PolicySpec, load_policy, normalized_rgbd, read_safetensors
from pickfleet_torch.config import load_config
from pickfleet_torch.update import Batch, LearnerSpec, Trainer, clipped_loss, splitmix64

SHIPPED = REPO / "models" / "policy-cods-depth-128" / "checkpoint"


def test_bench_sizes_give_pickfleets_parameter_counts_and_action_map(tmp_path):
    config = load_config(REPO / "config" / "bench.toml", REPO / "config" / "default.toml")
    spec = PolicySpec.from_config(config)
    net = PolicyNet(spec)
    trainer = Trainer(net, LearnerSpec.from_config(config))
    # The counts do not depend on the batch: a small one keeps pickfleet's bench short.
    got = run_json([rust_binary("pickfleet"), "train", "--bench", "1",
                    "--config", "config/bench.toml", "--set", f"checkpoint.dir={tmp_path}",
                    "--set", "learner.batch_steps=4", "--set", "learner.minibatch_steps=4",
                    "--set", "learner.epochs=1", "--json"])
    assert got["variant"] == spec.variant
    assert got["action_map"] == list(spec.action_size)
    assert got["trainable_parameters"] == sum(p.numel() for p in trainer.params)
    assert got["frozen_parameters"] == sum(p.numel() for p in net.cods.parameters())


def shipped_batch(policy, n, seed=0):
    gen = torch.Generator().manual_seed(seed)
    res = int(policy.config["sim"]["camera"]["resolution"])
    cells = policy.spec.action_size[0] * policy.spec.action_size[1]
    rgb = torch.randint(0, 256, (n, res, res, 3), dtype=torch.uint8, generator=gen)
    depth = 0.4 + 0.1 * torch.rand(n, res, res, generator=gen)
    valid = torch.rand(n, cells, generator=gen) < 0.5
    actions = torch.randint(0, cells, (n,), generator=gen)
    valid[torch.arange(n), actions] = True
    unsafe = valid & (torch.rand(n, cells, generator=gen) < 0.3)
    unsafe[torch.arange(n), actions] = False
    rewards = torch.where(torch.arange(n) % 3 == 0, 1.0, -0.1)
    return Batch(normalized_rgbd(rgb, depth), valid, actions, torch.full((n,), -math.log(cells)),
                 rewards.clone(), rewards.clone(), unsafe, torch.ones(n, dtype=torch.bool))


def test_an_update_on_the_shipped_checkpoint_moves_pickfleets_optimizer_tensors_only():
    torch.set_num_threads(1)
    policy = load_policy(SHIPPED)
    spec = LearnerSpec.from_config(policy.config)
    # One epoch of two minibatches keeps it short; the terms are the shipped config's.
    spec = LearnerSpec(**dict(spec.__dict__, epochs=1, minibatch_steps=2))
    trainer = Trainer(policy, spec, seed=1)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    stats = trainer.update(shipped_batch(policy, 4))
    assert stats["minibatches"] == 2 and stats["samples"] == 4
    assert stats["grad_norm"] > 0 and stats["unsafe_mass"] > 0
    assert spec.safety_coef > 0 and stats["safety_loss"] > 0
    # Adam's moments: one pair per trainable tensor, of its shape (torch's only once the tensor
    # had a gradient; the depth stream's descriptor head, which the policy does not read, has
    # none, and pickfleet keeps its moments at zero).
    names = {id(p): n for n, p in policy.named_parameters()}
    moments = {}
    for p in trainer.params:
        for kind, key in (("first", "exp_avg"), ("second", "exp_avg_sq")):
            moment = trainer.adam.state[p].get(key, torch.zeros_like(p))
            moments[f"{kind}.{names[id(p)]}"] = tuple(moment.shape)
    stored = read_safetensors(SHIPPED / "optimizer.safetensors")
    assert moments == {k: tuple(v.shape) for k, v in stored.items() if k != "step"}
    after = policy.state_dict()
    for name, value in before.items():
        moved = not torch.equal(value, after[name])
        if name.startswith("cods.") or "running_" in name:
            assert not moved, f"{name} is not trained by pickfleet but moved"
    assert any(not torch.equal(before[n], after[n]) for n in before if n.endswith("conv.weight"))


def test_the_clipped_loss_gives_the_rust_tests_numbers():
    # learner/src/ac/loss.rs clipped_surrogate_matches_hand_computation.
    old = torch.tensor([-1.0, -2.0, -0.5, -3.0])
    new = old + torch.tensor([1.5, 0.5, 1.1, 0.7]).log()
    total, parts = clipped_loss(new, old, torch.tensor([1.0, 1.0, -2.0, -1.0]),
                                torch.tensor([0.5, 3.0, 0.0, 1.0]),
                                torch.tensor([0.0, 1.0, 0.0, 1.0]),
                                torch.tensor([2.0, 2.0, 1.0, 1.0]), LearnerSpec())
    assert abs(parts["policy_loss"] - 0.325) < 1e-6
    assert abs(parts["value_loss"] - 0.40625) < 1e-6
    assert abs(parts["entropy"] - 1.5) < 1e-6 and abs(parts["clip_fraction"] - 0.75) < 1e-6
    assert abs(total.item() - (0.325 + 0.5 * 0.40625 - 0.001 * 1.5)) < 1e-6


def test_the_minibatch_order_is_splitmix64s():
    state, words = 0, []
    for _ in range(3):
        state, word = splitmix64(state)
        words.append(word)
    assert words == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]
    # The order and state of learner/src/ac/update.rs's test of its shuffle (seed 42, 10 rows).
    trainer = Trainer(PolicyNet(PolicySpec(variant="depth_only", action_size=(8, 8))),
                      LearnerSpec(), seed=42)
    assert trainer.shuffled(10) == [0, 9, 5, 8, 6, 4, 7, 2, 1, 3]
    assert trainer.rng == 10_372_713_005_361_028_327
