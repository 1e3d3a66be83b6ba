"""Puts the suites' shared helpers (tests/python: `rust_binary`) on the import path."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tests" / "python"))
