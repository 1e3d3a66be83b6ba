"""Observations in, distributions out: the input normalization of ``common/nets/src/input.rs``
and the masked categorical of ``policy_io.rs``.

RGB is ``(x/255 − 0.5)/0.25``; depth is relative to the mean depth of the pixels that hit
something (mean accumulated in float64), in units of 10 cm, 0 where nothing was hit. Invalid
cells get the logit −1e9; an observation without a valid cell is treated as all valid."""

from __future__ import annotations

from typing import Any

import torch

MASKED_LOGIT = -1e9
DEPTH_UNIT_M = 0.1


def _tensor(x: Any) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    import numpy as np  # only for array inputs: tensors need no numpy

    return torch.from_numpy(np.ascontiguousarray(x))


def normalized_rgbd(rgb: Any, depth: Any) -> torch.Tensor:
    """``[N, 4, H, W]`` float32 from uint8 ``rgb [N, H, W, 3]`` and metres ``depth [N, H, W]``
    (a single observation without the batch dimension is accepted too)."""
    rgb, depth = _tensor(rgb), _tensor(depth).to(torch.float32)
    if rgb.dim() == 3:
        rgb, depth = rgb.unsqueeze(0), depth.unsqueeze(0)
    colour = (rgb.permute(0, 3, 1, 2).to(torch.float32) / 255.0 - 0.5) / 0.25
    hit = depth > 0
    hits = hit.sum((1, 2)).clamp_min(1).to(torch.float64)
    mean = (depth.to(torch.float64) * hit).sum((1, 2)) / hits
    mean = mean.to(torch.float32)[:, None, None]
    d = torch.where(hit, (depth - mean) / DEPTH_UNIT_M, torch.zeros_like(depth))
    return torch.cat([colour, d.unsqueeze(1)], 1).contiguous()


def valid_mask(valid: Any, cells: int | None = None) -> torch.Tensor:
    """``[N, A]`` bool; a row with no valid cell becomes all true (the policy still returns a
    distribution, the simulator ends such episodes)."""
    valid = _tensor(valid).to(torch.bool)
    if valid.dim() == 1:
        valid = valid.unsqueeze(0)
    valid = valid.reshape(valid.shape[0], -1)
    if cells is not None and valid.shape[1] != cells:
        raise ValueError(f"valid mask has {valid.shape[1]} cells, the action map {cells}")
    empty = ~valid.any(1, keepdim=True)
    return valid | empty


def policy_input(obs: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(rgbd [N, 4, H, W], valid [N, A])`` from an observation dict of
    ``pickfleet/ClutteredBin-v0`` (single or batched)."""
    return normalized_rgbd(obs["rgb"], obs["depth"]), valid_mask(obs["valid"])


def masked_log_probs(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``[N, A]`` log-probabilities of the categorical over valid cells."""
    return logits.masked_fill(~valid, MASKED_LOGIT).log_softmax(-1)
