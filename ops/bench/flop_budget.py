#!/usr/bin/env python3
"""How many trained env steps a second this CPU's cores can give at a config's learning budget.

Counts the floating-point work of one learner update and of one inference with the PyTorch
mirror of pickfleet's policy and update (``ops/python/pickfleet_torch``, the network and update
``ops/bench/torch_mirror.py`` times; the same convolutions pickfleet runs), then times this CPU's
convolution kernels at the update's own shapes, and prints what one core can give at most:

* ``update``: the GFLOP of one update of ``learner.batch_steps`` steps — the frozen CODs
  forward (once per update), then ``learner.epochs`` forward and backward passes. pickfleet does
  a little less than the mirror: its merge convs compute no input gradient for the frozen CODs
  half (``frozen_merge_input_grad`` below is that work, left out of ``pickfleet_update``).
* ``kernels``: GFLOP/s of the 3×3 convolutions that make most of the update (each timed forward
  and forward + backward on a minibatch, median of ``--reps``), at one thread, in f32 or with
  ``--bf16`` in bfloat16; oneDNN picks its kernels for this CPU (``ONEDNN_MAX_CPU_ISA`` caps
  them).
* ``ceiling``: trained env steps/s one core could give if the whole update ran at the fastest
  forward rate measured (``bound_gflops``; no backward kernel runs that fast, so this is
  generous), and at the median forward + backward rate of the shapes (``…_typical``), for the
  config's epochs and for 1 and 2 epochs. With
  ``--actor-core-ms MS`` (the CPU time an actor spends per env step, from ``pickfleet bench
  actor``) also the fleet's ceiling on ``--cores`` cores: the env steps/s at which actor and
  learner together use every core, with nothing else running and no time lost between them.

A ceiling is an upper bound: a fleet below it may still be made faster; a target above it cannot
be reached on these cores at this learning budget, whatever the code does.

Usage: ops/bench/flop_budget.py [--config FILE] [--bf16] [--reps 15] [--actor-core-ms MS]
       [--cores N]
"""

import argparse
import json
import math
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "ops" / "python"))
warnings.filterwarnings("ignore")

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from pickfleet_torch import PolicyNet, PolicySpec, normalized_rgbd  # noqa: E402
from pickfleet_torch.config import load_config  # noqa: E402
from pickfleet_torch.update import Batch, LearnerSpec, Trainer  # noqa: E402


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def bench_batch(net: PolicyNet, spec: PolicySpec, res: int, steps: int) -> Batch:
    """The mirror bench's batch: random observations, one-step terminal samples."""
    gen = torch.Generator().manual_seed(1)
    map_h, map_w = spec.action_size
    cells = map_h * map_w
    rgb = torch.randint(0, 256, (steps, res, res, 3), dtype=torch.uint8, generator=gen)
    depth = 0.4 + 0.1 * torch.rand(steps, res, res, generator=gen)
    valid = torch.rand(steps, cells, generator=gen) < 0.5
    i = torch.arange(steps)
    actions = ((i * 3) % map_h) * map_w + (i * 7) % map_w
    valid[i, actions] = True
    rewards = torch.where(i % 3 == 0, 0.1, -0.1).float()
    rgbd = normalized_rgbd(rgb, depth).contiguous(memory_format=torch.channels_last)
    old = torch.full((steps,), -math.log(cells))
    return Batch(rgbd, valid, actions, old, rewards.clone(), rewards.clone())


def merge_input_grad_flop(net: PolicyNet, rgbd: torch.Tensor) -> int:
    """FLOP of the merge convs' input gradient for the frozen CODs half, over ``rgbd``'s rows:
    the work the mirror's backward does and pickfleet's (one conv per stream) does not."""
    if net.cods is None:
        return 0
    shapes = []

    def hook(module, args, _out):
        x = args[0]
        shapes.append((x.shape[0] * x.shape[2] * x.shape[3], module.weight.shape[0]))

    handles = [m.conv.register_forward_hook(hook) for m in net.merge]
    with torch.no_grad():
        net(rgbd)
    for h in handles:
        h.remove()
    return sum(2 * rows * c_out * c_frozen * 9
               for (rows, c_out), c_frozen in zip(shapes, net.cods.channels))


def timings(fn, reps: int) -> list[float]:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def kernel_rates(shapes, dtype, reps: int) -> list[dict]:
    """GFLOP/s of a 3×3 conv forward and forward + backward at each (N, C, O, H, dilation)."""
    rows = []
    for n, c, o, h, d in shapes:
        mem = torch.channels_last
        x = torch.randn(n, c, h, h).to(dtype).contiguous(memory_format=mem).requires_grad_(True)
        w = torch.randn(o, c, 3, 3).to(dtype).contiguous(memory_format=mem).requires_grad_(True)
        flop = 2 * n * h * h * o * c * 9

        def fwd():
            with torch.no_grad():
                F.conv2d(x, w, padding=d, dilation=d)

        def fwd_bwd():
            y = F.conv2d(x, w, padding=d, dilation=d)
            torch.autograd.grad(y, (x, w), torch.ones_like(y))

        f, fb = timings(fwd, reps), timings(fwd_bwd, reps)
        rows.append({
            "shape": {"batch": n, "in": c, "out": o, "size": h, "dilation": d},
            "forward_gflops": round(flop / statistics.median(f) / 1e9, 1),
            "forward_gflops_best": round(flop / min(f) / 1e9, 1),
            "forward_backward_gflops": round(3 * flop / statistics.median(fb) / 1e9, 1),
            "forward_backward_gflops_best": round(3 * flop / min(fb) / 1e9, 1),
        })
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=REPO / "config" / "bench.toml")
    p.add_argument("--bf16", action="store_true", help="time the kernels in bfloat16")
    p.add_argument("--reps", type=int, default=15)
    p.add_argument("--actor-core-ms", type=float, default=None,
                   help="an actor's CPU ms per env step (pickfleet bench actor)")
    p.add_argument("--cores", type=int, default=os.cpu_count() or 1)
    args = p.parse_args()

    torch.set_num_threads(1)
    torch.manual_seed(0)
    config = load_config(args.config, REPO / "config" / "default.toml")
    spec = PolicySpec.from_config(config)
    learner = LearnerSpec.from_config(config)
    steps = int(config["learner"]["batch_steps"])
    res = int(config["sim"]["camera"]["resolution"])
    net = PolicyNet(spec)
    net.to(memory_format=torch.channels_last)
    trainer = Trainer(net, learner, seed=0, autocast=False)
    batch = bench_batch(net, spec, res, steps)

    with FlopCounterMode(display=False) as counter:
        trainer.update(batch)
    update = counter.get_total_flops()
    with FlopCounterMode(display=False) as counter:
        with torch.no_grad():
            net(batch.rgbd)
    forward_all = counter.get_total_flops()
    with FlopCounterMode(display=False) as counter:
        net.cods_levels(batch.rgbd)
    frozen = counter.get_total_flops()
    # One epoch's forward and backward of the trainable part over the batch (the mirror's, and
    # pickfleet's without the frozen half's merge input gradient).
    per_epoch = (update - frozen) / learner.epochs
    per_epoch_pickfleet = per_epoch - merge_input_grad_flop(net, batch.rgbd)
    pickfleet_update = frozen + learner.epochs * per_epoch_pickfleet

    dtype = torch.bfloat16 if args.bf16 else torch.float32
    mb = int(config["learner"]["minibatch_steps"])
    # The update's largest convolutions at a minibatch: the trainable stream's dilated layers,
    # the deepest merge and decoder convs (channels of these sizes), and the CODs levels at a batch.
    shapes = [(mb, 64, 64, 16, 4), (mb, 32, 32, 16, 2), (mb, 192, 64, 16, 1),
              (steps, 128, 128, 16, 4)]
    kernels = kernel_rates(shapes, dtype, args.reps)
    # The bound assumes every FLOP of the update runs at the fastest forward rate seen (faster
    # than any backward kernel ran): generous, so a target above it is out of reach.
    best = max(k["forward_gflops_best"] for k in kernels)
    typical = statistics.median(k["forward_backward_gflops"] for k in kernels)

    def per_step(epochs: int) -> float:
        return (frozen + epochs * per_epoch_pickfleet) / steps

    inference = forward_all / steps
    ceiling = {}
    for epochs in sorted({1, 2, learner.epochs}):
        gflop = per_step(epochs) / 1e9
        row = {"gflop_per_env_step": round(gflop, 3),
               "learner_env_steps_per_core_s": round(best / gflop, 1),
               "learner_env_steps_per_core_s_typical": round(typical / gflop, 1)}
        if args.actor_core_ms is not None:
            # The env steps/s at which actors (actor_core_ms each) and learner fill every core.
            core_s_per_step = args.actor_core_ms / 1e3 + gflop / best
            row["fleet_env_steps_per_s"] = round(args.cores / core_s_per_step, 1)
        ceiling[f"epochs_{epochs}"] = row

    print(json.dumps({
        "cpu": cpu_name(),
        "onednn_max_cpu_isa": os.environ.get("ONEDNN_MAX_CPU_ISA"),
        "kernel_dtype": "bf16" if args.bf16 else "f32",
        "config": str(args.config),
        "torch": torch.__version__,
        "batch_steps": steps,
        "epochs": learner.epochs,
        "minibatch_steps": mb,
        "update_gflop": {
            "mirror": round(update / 1e9, 2),
            "pickfleet": round(pickfleet_update / 1e9, 2),
            "frozen_cods_forward": round(frozen / 1e9, 2),
            "frozen_merge_input_grad": round((update - pickfleet_update) / 1e9, 2),
            "per_epoch_forward_backward": round(per_epoch_pickfleet / 1e9, 2),
        },
        "inference_gflop_per_step": round(inference / 1e9, 3),
        "kernels": kernels,
        "bound_gflops": best,
        "typical_forward_backward_gflops": typical,
        "ceiling": ceiling,
        "cores": args.cores,
        "actor_core_ms": args.actor_core_ms,
    }))


if __name__ == "__main__":
    main()
