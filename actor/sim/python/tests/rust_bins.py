"""Helpers of the pickfleet_sim tests: the repository root and the Rust binaries the
cross-checks run (built by `cargo build --release --workspace --all-targets`, as
ops/scripts/test.sh does before running pytest)."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[4]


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
        pytest.fail(
            f"{path} not found: build it first (cargo build --release -p pickfleet-tests, "
            "as ops/scripts/test.sh does)"
        )
    return path
