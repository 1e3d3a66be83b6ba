"""Helpers of the pickfleet_torch tests: the repository root, the Rust binaries (the suites'
shared `rust_binary`, tests/python/rust_bins.py) and running one for its JSON."""

import json
import os
import subprocess

from rust_bins import REPO, rust_binary

__all__ = ["REPO", "run_json", "rust_binary"]


def run_json(args: list, timeout: int = 900) -> dict:
    """Runs a binary from the repository root and returns the JSON of its last stdout line."""
    env = dict(os.environ, RUST_LOG="warn", OMP_WAIT_POLICY="PASSIVE")
    env.pop("LD_LIBRARY_PATH", None)
    out = subprocess.run([str(a) for a in args], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, f"{args[0]} exited {out.returncode}: {out.stderr[-4000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


