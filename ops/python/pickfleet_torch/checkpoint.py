"""Restoring a policy from a pickfleet checkpoint (``common/nets/src/checkpoint``).

A checkpoint directory holds ``weights.safetensors`` (the trainable tensors), ``optimizer``,
``state.json`` (counters, and the SHA-256 of the CODs weights it trained with, ``cods_sha256``),
``config.toml`` (the training run's whole config; older checkpoints headed it by
``# cods_sha256 = …`` instead) and ``MANIFEST.json`` (SHA-256 of each, written last). ``load_policy``
verifies the manifest, rebuilds the network from the stored config, loads the CODs weights
file that config names after checking its SHA-256 against the recorded one, and loads the
trainable weights by name with every shape checked — the steps ``pickfleet eval --policy``
takes.
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import warnings
from pathlib import Path

import torch

from .nets import PolicyNet, PolicySpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FILES = ("weights.safetensors", "optimizer.safetensors", "state.json", "config.toml")
CHECKPOINT_DIR = re.compile(r"^ckpt-\d+$")
# The format pickfleet records in MANIFEST.json ("format"); checkpoints without it are older and
# have the same layout.
FORMAT = "pickfleet-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint, CODs file or weights file that cannot be used; the message names it."""


class UnsupportedFormat(CheckpointError):
    """A whole checkpoint of a format this package does not read (not skipped as damaged)."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_safetensors(path: str | Path) -> dict[str, torch.Tensor]:
    """The F32 tensors of a safetensors file, by name (no dependency beyond torch)."""
    path = Path(path)
    data = path.read_bytes()
    if len(data) < 8:
        raise CheckpointError(f"{path} is not a safetensors file (too short)")
    n = int.from_bytes(data[:8], "little")
    try:
        header = json.loads(data[8 : 8 + n])
    except (ValueError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path} is not a safetensors file: {e}") from None
    tensors = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        if meta.get("dtype") != "F32":
            raise CheckpointError(f"{path}: tensor `{name}` is {meta.get('dtype')}, expected F32")
        start, end = meta["data_offsets"]
        raw = bytearray(data[8 + n + start : 8 + n + end])
        tensor = torch.frombuffer(raw, dtype=torch.float32) if raw else torch.empty(0)
        tensors[name] = tensor.reshape(meta["shape"])
    return tensors


def _verify(directory: Path) -> None:
    manifest_path = directory / "MANIFEST.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"damaged checkpoint {directory}: MANIFEST.json: {e}") from None
    found = manifest.get("format")
    if found is not None and found != FORMAT:
        raise UnsupportedFormat(f"checkpoint {directory} has format `{found}`; this package reads `{FORMAT}`")
    for name in FILES:
        if name not in manifest:
            raise CheckpointError(f"damaged checkpoint {directory}: MANIFEST.json does not list {name}")
        try:
            found = _sha256(directory / name)
        except OSError as e:
            raise CheckpointError(f"damaged checkpoint {directory}: cannot read {name}: {e}") from None
        if found != manifest[name]:
            raise CheckpointError(
                f"damaged checkpoint {directory}: {name} does not match its SHA-256 in MANIFEST.json")


def resolve_checkpoint(path: str | Path) -> Path:
    """``path`` itself when it is a checkpoint (has ``MANIFEST.json``), else the newest whole
    ``ckpt-N`` below it (damaged newer ones are skipped with a warning)."""
    path = Path(path)
    if (path / "MANIFEST.json").exists():
        _verify(path)
        return path
    candidates = sorted(p for p in path.glob("ckpt-*") if p.is_dir() and CHECKPOINT_DIR.match(p.name))
    for candidate in reversed(candidates):
        try:
            _verify(candidate)
            return candidate
        except UnsupportedFormat:
            raise
        except CheckpointError as e:
            warnings.warn(f"skipped damaged checkpoint: {e}", stacklevel=3)
    raise CheckpointError(f"no checkpoint in {path}")


def _assign(targets: dict[str, torch.Tensor], tensors: dict[str, torch.Tensor], origin: Path) -> None:
    """Copies ``tensors`` into ``targets`` (state-dict tensors by name), refusing a missing,
    extra or differently shaped tensor by name."""
    missing = sorted(set(targets) - set(tensors))
    extra = sorted(set(tensors) - set(targets))
    if missing or extra:
        raise CheckpointError(
            f"{origin}: tensors do not match the network (missing {missing[:5]}, "
            f"unexpected {extra[:5]})")
    for name, target in targets.items():
        if tuple(tensors[name].shape) != tuple(target.shape):
            raise CheckpointError(
                f"{origin}: tensor `{name}` has shape {list(tensors[name].shape)}, the network "
                f"expects {list(target.shape)}")
    with torch.no_grad():
        for name, target in targets.items():
            target.copy_(tensors[name])


def _recorded_cods_sha256(directory: Path, config_text: str) -> str | None:
    """The CODs SHA-256 a checkpoint records: ``state.json``'s ``cods_sha256``, else (older
    checkpoints) the ``# cods_sha256 = …`` line atop ``config.toml``."""
    try:
        state = json.loads((directory / "state.json").read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{directory / 'state.json'} does not read: {e}") from None
    if isinstance(state, dict) and state.get("cods_sha256"):
        return str(state["cods_sha256"])
    match = re.search(r"^# cods_sha256 = *([0-9a-f]+)\s*$", config_text, re.MULTILINE)
    return match.group(1) if match else None


def locate_cods(stored: str | Path, directory: Path) -> Path:
    """Where a checkpoint's CODs file is, by pickfleet's own rule (``load_policy`` in
    ``common/nets/src/checkpoint/policy.rs``): the stored path when it exists from the working
    directory (or is absolute), else the first folder above the checkpoint that holds the stored
    relative path (runs keep their checkpoints inside the clone whose ``models/`` they name)."""
    stored = Path(stored)
    if stored.is_absolute() or stored.exists():
        return stored
    for folder in directory.absolute().parents:
        if (folder / stored).is_file():
            return folder / stored
    return stored


def load_policy(checkpoint: str | Path, cods_weights: str | Path | None = None,
                device: str | torch.device = "cpu") -> PolicyNet:
    """The policy of a checkpoint directory (or of the newest whole one in a checkpoint folder),
    in eval mode on ``device``. ``cods_weights`` overrides the CODs file the stored config names
    (its SHA-256 must still be the recorded one). The returned module also carries ``config``
    (the stored config as a dict), ``state`` (``state.json``) and ``checkpoint_path``."""
    directory = resolve_checkpoint(checkpoint)
    text = (directory / "config.toml").read_text()
    try:
        config = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CheckpointError(f"{directory / 'config.toml'} is not valid TOML: {e}") from None
    try:
        spec = PolicySpec.from_config(config)
    except KeyError as e:
        raise CheckpointError(f"{directory / 'config.toml'}: {e.args[0]}") from None
    policy = PolicyNet(spec)
    if spec.has_cods:
        cods = (Path(cods_weights) if cods_weights is not None
                else locate_cods(config["policy"]["cods_weights"], directory))
        if not cods.is_file():
            raise CheckpointError(f"CODs weights file {cods} (named by {directory}) does not exist")
        recorded = _recorded_cods_sha256(directory, text)
        found = _sha256(cods)
        if recorded and recorded != found:
            raise CheckpointError(
                f"checkpoint {directory} was trained with CODs weights of SHA-256 "
                f"{recorded}, but {cods} now has {found}")
        frozen = {k[len("cods."):]: v for k, v in policy.state_dict().items() if k.startswith("cods.")}
        _assign(frozen, read_safetensors(cods), cods)
    weights = directory / "weights.safetensors"
    _assign(policy.trainable_state_dict(), read_safetensors(weights), weights)
    policy.config = config
    policy.state = json.loads((directory / "state.json").read_text())
    policy.checkpoint_path = directory
    return policy.eval().to(device)
