"""The Rust binaries the Python test suites run (actor/sim/python/tests, ops/python/tests,
ops/k8s/tests), built by `cargo build --release --workspace --all-targets` as
ops/scripts/test.sh does before ops/scripts/test-python.sh. Each suite's conftest.py puts this
folder on `sys.path`."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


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
