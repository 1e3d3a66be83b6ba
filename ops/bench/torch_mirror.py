#!/usr/bin/env python3
"""pickfleet's policy and learner update in PyTorch (``ops/python/pickfleet_torch``: ``PolicyNet``
and ``update.Trainer``), timed the way ``pickfleet train --bench N`` (ops/src/cmd/bench/train.rs)
times pickfleet's, at the sizes of a pickfleet config (default ``config/bench.toml`` over
``config/default.toml``):

* inference: batch 1, no grad, input normalization, the full forward (both streams), the masked
  log-softmax, probabilities and an inverse-CDF sample; one warm-up, median of --infer-iters.
* learner: ``--updates`` updates (default 3, no warm-up) of ``learner.batch_steps`` one-step
  terminal samples (advantage = return = reward, as the bench's chunks with value 0 give):
  the frozen CODs levels once per update, then ``learner.epochs`` passes of shuffled
  minibatches — loss, backward, gradient-norm clip, Adam. samples/s = batch_steps / update time.

Random inputs of the right shapes (uint8 RGB, depth 0.4–0.5 m, about half of the action map
valid). Prints one JSON line. ``--bf16`` runs the forward passes under CPU bfloat16 autocast
(losses, Adam and weights stay f32); ``--channels-last`` makes the networks and inputs
channels-last, as pickfleet does with its own inputs.

Usage: ops/bench/torch_mirror.py [--config FILE] [--threads 1] [--infer-iters 5] [--updates 3]
       [--bf16] [--channels-last] [--seed 0]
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
warnings.filterwarnings("ignore", message="Failed to initialize NumPy")

import torch  # noqa: E402

from pickfleet_torch import PolicyNet, PolicySpec, masked_log_probs, normalized_rgbd  # noqa: E402
from pickfleet_torch.config import load_config  # noqa: E402
from pickfleet_torch.update import Batch, LearnerSpec, Trainer  # noqa: E402


def random_obs(n, res, cells, gen):
    rgb = torch.randint(0, 256, (n, res, res, 3), dtype=torch.uint8, generator=gen)
    depth = 0.4 + 0.1 * torch.rand(n, res, res, generator=gen)
    valid = torch.rand(n, cells, generator=gen) < 0.5
    return rgb, depth, valid


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=REPO / "config" / "bench.toml")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--infer-iters", type=int, default=5)
    p.add_argument("--updates", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--channels-last", action="store_true")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    torch.manual_seed(args.seed)
    config = load_config(args.config, REPO / "config" / "default.toml")
    spec = PolicySpec.from_config(config)
    learner = LearnerSpec.from_config(config)
    batch_steps = int(config["learner"]["batch_steps"])
    net = PolicyNet(spec)
    trainer = Trainer(net, learner, seed=args.seed, autocast=args.bf16)
    memory = torch.channels_last if args.channels_last else torch.contiguous_format
    net.to(memory_format=memory)
    res = int(config["sim"]["camera"]["resolution"])
    map_h, map_w = spec.action_size
    cells = map_h * map_w
    gen = torch.Generator().manual_seed(args.seed + 1)
    bf16 = torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16)

    # Inference: pickfleet's PolicyNet::act on one observation.
    rgb, depth, valid = random_obs(max(args.infer_iters, 1), res, cells, gen)

    def act(i: int, u: float) -> int:
        with torch.no_grad():
            x = normalized_rgbd(rgb[i:i + 1], depth[i:i + 1]).contiguous(memory_format=memory)
            with bf16:
                logits, value = net(x)
            probs = masked_log_probs(logits.float(), valid[i:i + 1]).exp()
            _ = value.float().tolist()
            cdf = probs[0].double().cumsum(0)
            return int(torch.searchsorted(cdf, torch.tensor([u], dtype=torch.float64))
                       .clamp_max(cells - 1))

    act(0, 0.5)  # warm-up
    infer_ms = []
    for i in range(args.infer_iters):
        t0 = time.perf_counter()
        act(i, (i * 0.37) % 1.0)
        infer_ms.append((time.perf_counter() - t0) * 1e3)

    # Learner: the bench's batches of one-step terminal chunks.
    b_rgb, b_depth, b_valid = random_obs(batch_steps, res, cells, gen)
    rgbd = normalized_rgbd(b_rgb, b_depth).contiguous(memory_format=memory)

    def batch(round_: int) -> Batch:
        i = torch.arange(batch_steps)
        actions = ((i * 3) % map_h) * map_w + (i * 7 + round_) % map_w
        v = b_valid.clone()
        v[i, actions] = True  # the taken action is a valid cell
        rewards = torch.where(i % 3 == 0, 0.1, -0.1).float()
        old = torch.full((batch_steps,), -math.log(cells))
        return Batch(rgbd, v, actions, old, rewards.clone(), rewards.clone())

    sps = []
    for r in range(args.updates):
        b = batch(r)
        t0 = time.perf_counter()
        stats = trainer.update(b)
        sps.append(stats["samples"] / (time.perf_counter() - t0))

    params = lambda m: sum(t.numel() for t in m.parameters()) if m is not None else 0  # noqa: E731
    print(json.dumps({
        "peer": "pytorch",
        "precision": "bf16-autocast" if args.bf16 else "f32",
        "channels_last": args.channels_last,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "config": str(args.config),
        "variant": spec.variant,
        "resolution": res,
        "action_map": [map_h, map_w],
        "trainable_parameters": sum(t.numel() for t in trainer.params),
        "frozen_parameters": params(net.cods),
        "inference_ms_median": statistics.median(infer_ms),
        "inference_ms": [round(v, 3) for v in infer_ms],
        "learner_samples_per_s": statistics.median(sps),
        "learner_samples_per_s_all": [round(v, 3) for v in sps],
        "learner_epochs": learner.epochs,
        "learner_batch_steps": batch_steps,
        "learner_minibatch_steps": learner.minibatch_steps,
    }))


if __name__ == "__main__":
    main()
