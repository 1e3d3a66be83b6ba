"""The pickfleet_torch tests' fixture: smoke checkpoints trained by the real `pickfleet train`;
the suites' shared helpers (tests/python: `rust_binary`) on the import path."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tests" / "python"))

from torch_support import rust_binary, run_json  # noqa: E402


@pytest.fixture(scope="session")
def smoke_checkpoints(tmp_path_factory):
    """(variant, norm) -> checkpoint folder of a `pickfleet train --config config/smoke.toml` run."""
    made = {}

    def make(variant: str, norm: str = "batch") -> Path:
        if (variant, norm) not in made:
            out = tmp_path_factory.mktemp(f"train-{variant}-{norm}")
            ckpt = out / "ckpt"
            summary = run_json([
                rust_binary("pickfleet"), "train", "--config", "config/smoke.toml",
                "--set", f"checkpoint.dir={ckpt}", "--set", f"policy.variant={variant}",
                "--set", f"policy.norm={norm}",
                "--out", out, "--json",
            ])
            assert summary["updates"] >= 1, summary
            made[(variant, norm)] = ckpt
        return made[(variant, norm)]

    return make
