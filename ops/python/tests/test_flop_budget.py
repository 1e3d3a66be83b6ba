"""``ops/bench/flop_budget.py``: its accounting of an update's work (the frozen CODs forward plus
``epochs`` forward and backward passes, less the merge convs' input gradient for the frozen half
that pickfleet does not compute), checked against torch's own FLOP counter, and its report's
ceilings against that accounting."""

import importlib.util
import json
import subprocess
import sys

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from torch_support import REPO
from pickfleet_torch import PolicyNet, PolicySpec, normalized_rgbd
from pickfleet_torch.config import load_config

TOOL = REPO / "ops" / "bench" / "flop_budget.py"


def load_tool():
    spec = importlib.util.spec_from_file_location("flop_budget", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_frozen_halfs_merge_input_gradient_is_what_torch_counts_for_it():
    tool = load_tool()
    config = load_config(REPO / "config" / "bench.toml", REPO / "config" / "default.toml")
    net = PolicyNet(PolicySpec.from_config(config))
    gen = torch.Generator().manual_seed(0)
    res = int(config["sim"]["camera"]["resolution"])
    rgb = torch.randint(0, 256, (2, res, res, 3), dtype=torch.uint8, generator=gen)
    rgbd = normalized_rgbd(rgb, 0.4 + 0.1 * torch.rand(2, res, res, generator=gen))
    want = 0
    for merge, level in zip(net.merge, net.cods_levels(rgbd)):
        # The input gradient of the merge conv's frozen slice, counted by torch.
        x = level.clone().requires_grad_(True)
        w = merge.conv.weight[:, :level.shape[1]].detach()
        y = F.conv2d(x, w, padding=1)
        with FlopCounterMode(display=False) as counter:
            torch.autograd.grad(y, x, torch.ones_like(y))
        want += counter.get_total_flops()
    assert want > 0
    assert tool.merge_input_grad_flop(net, rgbd) == want


def test_the_report_adds_up():
    out = subprocess.run([sys.executable, str(TOOL), "--reps", "1", "--actor-core-ms", "20",
                          "--cores", "2"], check=True, capture_output=True, text=True).stdout
    report = json.loads(out.strip().splitlines()[-1])
    g = report["update_gflop"]
    assert 0 < g["pickfleet"] < g["mirror"]
    assert abs(g["mirror"] - g["pickfleet"] - g["frozen_merge_input_grad"]) < 0.02
    epochs = report["epochs"]
    assert abs(g["frozen_cods_forward"] + epochs * g["per_epoch_forward_backward"]
               - g["pickfleet"]) < 0.05
    steps = report["batch_steps"]
    ceiling = report["ceiling"]
    assert set(ceiling) == {"epochs_1", "epochs_2", f"epochs_{epochs}"}
    for e in (1, 2, epochs):
        row = ceiling[f"epochs_{e}"]
        want = (g["frozen_cods_forward"] + e * g["per_epoch_forward_backward"]) / steps
        assert abs(row["gflop_per_env_step"] - want) < 0.01
        assert abs(row["learner_env_steps_per_core_s"]
                   - report["bound_gflops"] / row["gflop_per_env_step"]) < 0.5
        # Two cores shared by the actor (20 ms an env step) and the learner.
        fleet = 2 / (0.020 + row["gflop_per_env_step"] / report["bound_gflops"])
        assert abs(row["fleet_env_steps_per_s"] - fleet) < 0.2
    assert ceiling["epochs_1"]["gflop_per_env_step"] < ceiling[f"epochs_{epochs}"]["gflop_per_env_step"]
    # One inference is the frozen forward and one trainable forward of one step.
    assert 0 < report["inference_gflop_per_step"] < g["per_epoch_forward_backward"] / steps + \
        g["frozen_cods_forward"] / steps
