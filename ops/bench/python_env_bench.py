#!/usr/bin/env python3
"""Env steps per second from Python: pickfleet_sim's single environment, its vector form (K bins
stepped in Rust by one call, GIL released) and the PyBullet reference bin
(ops/bench/pybullet_bin.py), in one process, alternating rounds, medians.

All play 30-object bins at 128² RGB-D with pseudo-random valid actions. Only `step` is timed;
resets are not (as in `pickfleet sim bench`). Each round the single environment and the vector
form play the *same* transitions: the vector form resets with seed s (bin i gets s + i) and makes
T calls; the single environment plays bin i = 0 … K−1 in turn, T steps each, with the same
actions and the same seeds after an episode end, so both do identical simulator work (the
tests show the trajectories are equal) and their ratio is what vectorizing buys. The
asynchronous pool (`ClutteredBinEnvPool`, `--pool-batch` bins per `recv`) plays the same
transitions too; its resets overlap other bins' steps, so it is compared under `with_autoresets`,
where every call of all three is timed, autoresets included. A call in which
the vector form reset a bin is left out of both. PyBullet plays its own bins (at most T steps
each, as the others), random valid actions.

pickfleet runs with `sim.arm.check_collisions=false` and `sim.grasp.plan_mask=false` by default:
the PyBullet bin has no arm, and with the arm checks a random pick ends most episodes within a few
steps (`--arm` keeps them, and the planned valid mask).
Pin it to one core for per-core figures: `taskset -c 0 python ops/bench/python_env_bench.py`.
Prints one JSON object: per-round rates, medians, per-step times, ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

from pickfleet_sim import ClutteredBinEnv, ClutteredBinEnvPool, ClutteredBinVectorEnv


def rule(valid: np.ndarray, key: int) -> int:
    """A pseudo-random valid cell, fixed by `key` (so two contenders can pick alike)."""
    cells = np.flatnonzero(valid)
    if not cells.size:
        return 0
    return int(cells[(key * 2654435761 + 12345) % 2**32 % cells.size])


def vector_round(envs, seed, calls):
    """Per-call wall times, per-call 'some bin was reset' flags, per-(call, bin) picked."""
    k = envs.num_envs
    obs, _ = envs.reset(seed=seed)
    times, resets, picks = [], [], []
    for t in range(calls):
        actions = [rule(obs["valid"][i], seed + t * k + i) for i in range(k)]
        start = time.perf_counter()
        obs, _, _, _, infos = envs.step(actions)
        times.append(time.perf_counter() - start)
        resets.append(bool(infos["autoreset"].any()))
        picks.append(infos["picked"].copy())
    return times, resets, picks


def single_round(env, seed, calls, k):
    """The vector form's transitions, one bin after the other: times[t][i] (None at a reset)."""
    times = [[None] * k for _ in range(calls)]
    resets = [[0.0] * k for _ in range(calls)]
    picks = [[False] * k for _ in range(calls)]
    for i in range(k):
        episode = 0
        obs, _ = env.reset(seed=seed + i)
        ended = False
        for t in range(calls):
            if ended:  # the vector form resets this bin on this call
                episode += 1
                start = time.perf_counter()
                obs, _ = env.reset(seed=seed + i + episode * k)
                resets[t][i] = time.perf_counter() - start
                ended = False
                continue
            action = rule(obs["valid"], seed + t * k + i)
            start = time.perf_counter()
            obs, _, ended, _, info = env.step(action)
            times[t][i] = time.perf_counter() - start
            picks[t][i] = info["picked"]
    return times, resets, picks


def pool_round(pool, seed, calls):
    """The vector form's transitions through the asynchronous pool: every bin plays `calls`
    steps with the same actions (a bin's t-th action is the vector form's t-th call's); the wall
    time of all of them, the autoresets included (they overlap the other bins' steps)."""
    k = pool.num_envs
    obs, infos = pool.reset(seed=seed)
    done = [0] * k
    start = time.perf_counter()
    pool.send([rule(obs["valid"][i], seed + i) for i in range(k)], list(range(k)))
    flying = k
    while flying:
        obs, _, _, _, infos = pool.recv(min(pool.batch_size, flying))
        ids, actions = [], []
        for row, i in enumerate(infos["env_id"]):
            done[i] += 1
            if done[i] < calls:
                ids.append(int(i))
                actions.append(rule(obs["valid"][row], seed + done[i] * k + int(i)))
        flying -= len(infos["env_id"]) - len(ids)
        if ids:
            pool.send(actions, ids)
    return time.perf_counter() - start


def pybullet_round(bench, steps, calls, rng):
    """`steps` timed steps, as bins of at most `calls` steps each (the pickfleet contenders' shape:
    a bin is reset after `calls` steps or at its end, so both sides play the same part of an
    episode — early steps, with more objects to render and settle, cost more)."""
    times, picks = [], []
    played = 0
    while len(times) < steps:
        if bench.obs is None or played == calls:
            bench.obs, played = bench.reset(), 0
            continue
        played += 1
        cells = np.flatnonzero(bench.obs["valid"])
        action = int(rng.choice(cells)) if cells.size else 0
        start = time.perf_counter()
        bench.obs, _, done, info = bench.step(action)
        times.append(time.perf_counter() - start)
        picks.append(info["picked"])
        if done:
            bench.obs = None
    return times, picks


def step_stats(ms, picks):
    ms, picks = np.asarray(ms), np.asarray(picks, dtype=bool)
    out = {"steps": int(ms.size), "step_ms_median": round(float(np.median(ms)), 3),
           "step_ms_mean": round(float(ms.mean()), 3), "pick_share": round(float(picks.mean()), 3)}
    if picks.any() and (~picks).any():
        out["pick_step_ms_median"] = round(float(np.median(ms[picks])), 3)
        out["failed_pick_step_ms_median"] = round(float(np.median(ms[~picks])), 3)
        out["pick_step_ms_mean"] = round(float(ms[picks].mean()), 3)
        out["failed_pick_step_ms_mean"] = round(float(ms[~picks].mean()), 3)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--objects", type=int, default=30)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--envs", type=int, default=8, help="K, bins of the vector form")
    ap.add_argument("--calls", type=int, default=60,
                    help="vector calls (steps per bin) per round; 60 = a whole 30-object episode")
    ap.add_argument("--threads", type=int, default=1, help="threads of the vector form")
    ap.add_argument("--pybullet-steps", type=int, default=360, help="PyBullet steps per round")
    ap.add_argument("--arm", action="store_true", help="keep pickfleet's arm collision checks")
    ap.add_argument("--no-pybullet", action="store_true")
    ap.add_argument("--pool-batch", type=int, default=None,
                    help="bins the asynchronous pool hands back per recv (default K / 2)")
    ap.add_argument("--no-pool", action="store_true", help="leave out the asynchronous pool")
    args = ap.parse_args()

    overrides = [] if args.arm else ["sim.arm.check_collisions=false", "sim.grasp.plan_mask=false"]
    kw = dict(split="train", objects=args.objects, resolution=args.resolution, overrides=overrides)
    k = args.envs
    single = ClutteredBinEnv(**kw)
    vector = ClutteredBinVectorEnv(num_envs=k, threads=args.threads, **kw)
    pool = None
    if not args.no_pool:
        batch = args.pool_batch or max(1, k // 2)
        pool = ClutteredBinEnvPool(num_envs=k, batch_size=batch, threads=args.threads, **kw)
    pybullet = None
    if not args.no_pybullet:
        from pybullet_bin import PyBulletBin

        pybullet = PyBulletBin(args.objects, seed=7)
        pybullet.obs = None
    pb_rng = np.random.default_rng(7)

    rates = {"pickfleet_single": [], "pickfleet_vector": [], "pybullet_single": []}
    ms = {name: [] for name in rates}
    picks = {name: [] for name in rates}
    with_resets = {"pickfleet_single": [], "pickfleet_vector": [], "pickfleet_pool": []}
    skipped = 0
    for r in range(args.rounds):
        seed = 1000 * (r + 1)
        runs = {}
        order = ["vector", "single", "pybullet", "pool"]
        order = order[r % 4:] + order[: r % 4]  # rotate who goes first
        for who in order:
            if who == "pool":
                if pool is not None:
                    runs["pool"] = pool_round(pool, seed, args.calls)
            elif who == "vector":
                runs["vector"] = vector_round(vector, seed, args.calls)
            elif who == "single":
                runs["single"] = single_round(single, seed, args.calls, k)
            elif pybullet is not None:
                runs["pybullet"] = pybullet_round(pybullet, args.pybullet_steps, args.calls, pb_rng)
        v_times, v_resets, v_picks = runs["vector"]
        s_times, s_resets, s_picks = runs["single"]
        # Every call, the autoresets included: the only way to time the pool, whose resets
        # overlap the other bins' steps.
        all_steps = args.calls * k
        s_all = sum(x for row in s_times for x in row if x is not None) + sum(map(sum, s_resets))
        with_resets["pickfleet_single"].append(all_steps / s_all)
        with_resets["pickfleet_vector"].append(all_steps / sum(v_times))
        if "pool" in runs:
            with_resets["pickfleet_pool"].append(all_steps / runs["pool"])
        kept = [t for t in range(args.calls) if not v_resets[t]]
        skipped += args.calls - len(kept)
        if not kept:
            continue
        v_total = sum(v_times[t] for t in kept)
        s_total = sum(s_times[t][i] for t in kept for i in range(k))
        rates["pickfleet_vector"].append(len(kept) * k / v_total)
        rates["pickfleet_single"].append(len(kept) * k / s_total)
        ms["pickfleet_vector"] += [1e3 * v_times[t] / k for t in kept]
        picks["pickfleet_vector"] += [float(v_picks[t].mean()) >= 0.5 for t in kept]
        ms["pickfleet_single"] += [1e3 * s_times[t][i] for t in kept for i in range(k)]
        picks["pickfleet_single"] += [s_picks[t][i] for t in kept for i in range(k)]
        if "pybullet" in runs:
            p_times, p_picks = runs["pybullet"]
            rates["pybullet_single"].append(len(p_times) / sum(p_times))
            ms["pybullet_single"] += [1e3 * x for x in p_times]
            picks["pybullet_single"] += p_picks
    rates = {name: v for name, v in rates.items() if v}
    med = {name: statistics.median(v) for name, v in rates.items()}
    detail = {name: step_stats(ms[name], picks[name]) for name in rates}
    detail["pickfleet_vector"]["note"] = "step_ms = call time / K; pick flag = half the bins picked"
    report = {
        "bench": "python_env_steps_per_s",
        "rounds": args.rounds,
        "objects": args.objects,
        "resolution": args.resolution,
        "vector_envs": k,
        "vector_threads": args.threads,
        "calls_per_round": args.calls,
        "calls_left_out_for_a_reset": skipped,
        "arm_checks": args.arm,
        "cpus_allowed": len(os.sched_getaffinity(0)),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "python": platform.python_version(),
        "steps_per_s_median": {n: round(v, 2) for n, v in med.items()},
        "steps_per_s_rounds": {n: [round(x, 2) for x in v] for n, v in rates.items()},
        "detail": detail,
        "vector_per_single": round(med["pickfleet_vector"] / med["pickfleet_single"], 3),
    }
    # The same transitions with every call timed, autoresets included (the pool's measure).
    with_resets = {name: v for name, v in with_resets.items() if v}
    med_all = {name: statistics.median(v) for name, v in with_resets.items()}
    report["with_autoresets"] = {
        "pool_batch": pool.batch_size if pool is not None else None,
        "steps_per_s_median": {n: round(v, 2) for n, v in med_all.items()},
        "steps_per_s_rounds": {n: [round(x, 2) for x in v] for n, v in with_resets.items()},
        "per_single_rounds": {
            n: [round(x / y, 3) for x, y in zip(v, with_resets["pickfleet_single"])]
            for n, v in with_resets.items() if n != "pickfleet_single"
        },
    }
    if "pybullet_single" in med:
        report["single_per_pybullet_steps_per_s"] = round(
            med["pickfleet_single"] / med["pybullet_single"], 2)
        report["single_per_pybullet_median_step"] = round(
            detail["pybullet_single"]["step_ms_median"] / detail["pickfleet_single"]["step_ms_median"], 2)
        # The two bins' random picks succeed at different shares (object sizes differ), and a
        # successful pick costs a re-settle: PyBullet's mean step re-weighted to pickfleet's share.
        pf, pb = detail["pickfleet_single"], detail["pybullet_single"]
        if "pick_step_ms_mean" in pb:
            share = pf["pick_share"]
            pb_at_share = share * pb["pick_step_ms_mean"] + (1 - share) * pb["failed_pick_step_ms_mean"]
            report["pybullet_step_ms_mean_at_pickfleet_pick_share"] = round(pb_at_share, 3)
            report["single_per_pybullet_at_equal_pick_share"] = round(pb_at_share / pf["step_ms_mean"], 2)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
