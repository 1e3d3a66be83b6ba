"""A pickfleet config file as a dict: the file's tables over ``config/default.toml``, which spells
out every key with its default (what ``pickfleet --config FILE`` reads, without ``--set``)."""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _merged(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        nested = isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = _merged(out[key], value) if nested else value
    return out


def load_config(path: str | Path, defaults: str | Path) -> dict:
    """``path`` over ``defaults`` (the repository's ``config/default.toml``)."""
    with open(defaults, "rb") as f:
        config = tomllib.load(f)
    with open(path, "rb") as f:
        return _merged(config, tomllib.load(f))
