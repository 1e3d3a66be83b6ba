"""Helpers of the pickfleet_torch tests: the repository root, the Rust binaries built by
`cargo build --release --workspace --all-targets` (ops/scripts/test.sh does it before pytest),
and smoke checkpoints trained by the real `pickfleet train --config config/smoke.toml`."""

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def rust_binary(name: str) -> Path:
    """`<target>/release/<name>`: $PICKFLEET_BIN_DIR, else $CARGO_TARGET_DIR/release, else
    target/release of the repository. A missing binary fails the test (it is not skipped)."""
    if os.environ.get("PICKFLEET_BIN_DIR"):
        folder = Path(os.environ["PICKFLEET_BIN_DIR"])
    else:
        target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
        folder = (target if target.is_absolute() else REPO / target) / "release"
    path = folder / name
    if not path.is_file():
        pytest.fail(f"{path} not found: build it first (ops/scripts/test.sh does)")
    return path


def run_json(args: list, timeout: int = 900) -> dict:
    """Runs a binary from the repository root and returns the JSON of its last stdout line."""
    env = dict(os.environ, RUST_LOG="warn", OMP_WAIT_POLICY="PASSIVE")
    env.pop("LD_LIBRARY_PATH", None)
    out = subprocess.run([str(a) for a in args], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, f"{args[0]} exited {out.returncode}: {out.stderr[-4000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


