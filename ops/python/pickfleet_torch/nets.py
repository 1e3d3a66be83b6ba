"""The networks of ``common/nets/src`` in PyTorch, with pickfleet's parameter names.

* ``CodsNet`` (``cods.rs``, ``resnet.rs``): ResNet34-8s — layer3 and layer4 keep stride 1 with
  dilation 2 and 4 — and a 1×1 ``descriptor`` head; torchvision names (``conv1``, ``bn1``,
  ``layer1.0.conv1``, ``layer2.0.downsample.0``, …).
* ``PolicyNet`` (``policy.rs``): the frozen CODs stream (``cods.``) and the trainable depth
  stream (``depth.``), a 3×3 conv + BN + ReLU per level (``merge.N``), the U-Net decoder
  (``decoder.up3`` … ``up0``, two conv + BN + ReLU each), ``logits`` (1×1 conv) and the value
  head (``value.conv``, ``value.fc1``, ``value.fc2``).

Batch norm always uses its running statistics, as pickfleet's policy does in actors and learner
alike (with ``policy.norm = "group"`` the trainable part has group norm instead: groups of 4
channels, ``fold.rs`` ``group_count``), and has no ``num_batches_tracked`` (libtorch through tch stores none), so the state dict
of everything outside ``cods.`` has exactly the checkpoint's tensor names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .io import masked_log_probs, policy_input

RESNET34_BLOCKS = (3, 4, 6, 3)
LEVEL_BASE = (64, 64, 128, 256, 512)
INPUT_CHANNELS = {"rgbd": 4, "rgb": 3, "depth": 1}
VARIANTS = ("cods_depth", "depth_only", "cods_only")


def scaled_channels(base: int, width: float) -> int:
    """``resnet.rs`` ``scaled_channels``: round half away from zero, at least 1."""
    return max(int(math.floor(base * width + 0.5)), 1)


class BatchNorm2d(nn.Module):
    """Batch norm on running statistics (eps 1e-5): ``weight``, ``bias``, ``running_mean``,
    ``running_var``."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.batch_norm(
            x, self.running_mean, self.running_var, self.weight, self.bias, False, 0.0, self.eps
        )


GROUP_CHANNELS = 4


def group_count(channels: int) -> int:
    """``fold.rs`` ``group_count``: the most groups of at least 4 channels dividing evenly."""
    most = max(channels // GROUP_CHANNELS, 1)
    return next(g for g in range(most, 0, -1) if channels % g == 0)


def norm2d(channels: int, norm: str) -> nn.Module:
    """The normalization after a conv: ``batch`` (running statistics) or ``group``."""
    if norm == "batch":
        return BatchNorm2d(channels)
    if norm == "group":
        return nn.GroupNorm(group_count(channels), channels, eps=1e-5)
    raise ValueError(f"policy.norm `{norm}` is not batch or group")


def conv(c_in: int, c_out: int, k: int, stride: int = 1, padding: int = 0, dilation: int = 1,
         bias: bool = False) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, k, stride, padding, dilation, bias=bias)


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int, first_dilation: int, dilation: int,
                 norm: str = "batch"):
        super().__init__()
        self.conv1 = conv(c_in, c_out, 3, stride, first_dilation, first_dilation)
        self.bn1 = norm2d(c_out, norm)
        self.conv2 = conv(c_out, c_out, 3, 1, dilation, dilation)
        self.bn2 = norm2d(c_out, norm)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(conv(c_in, c_out, 1, stride), norm2d(c_out, norm))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        short = x if self.downsample is None else self.downsample(x)
        return F.relu(out + short)


class CodsNet(nn.Module):
    """ResNet34-8s with a D-channel descriptor head (``cods.rs``)."""

    # (stride, dilation of the first 3×3 conv, dilation of the others) per layer
    SHAPES = ((1, 1, 1), (2, 1, 1), (1, 1, 2), (1, 2, 4))

    def __init__(self, in_channels: int, width: float, descriptor_dim: int,
                 norm: str = "batch") -> None:
        super().__init__()
        stem = scaled_channels(64, width)
        stage = [scaled_channels(c, width) for c in (64, 128, 256, 512)]
        self.conv1 = conv(in_channels, stem, 7, 2, 3)
        self.bn1 = norm2d(stem, norm)
        inputs = [stem] + stage[:3]
        for i, (stride, first, dil) in enumerate(self.SHAPES):
            blocks = [BasicBlock(inputs[i], stage[i], stride, first, dil, norm)]
            blocks += [BasicBlock(stage[i], stage[i], 1, dil, dil, norm)
                       for _ in range(RESNET34_BLOCKS[i] - 1)]
            self.add_module(f"layer{i + 1}", nn.Sequential(*blocks))
        self.descriptor = conv(stage[3], descriptor_dim, 1, bias=True)
        self.channels = [stem] + stage

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """conv1 (stride 2), layer1 (stride 4), layer2–4 (stride 8)."""
        c1 = F.relu(self.bn1(self.conv1(x)))
        l1 = self.layer1(F.max_pool2d(c1, 3, 2, 1))
        l2 = self.layer2(l1)
        l3 = self.layer3(l2)
        return [c1, l1, l2, l3, self.layer4(l3)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, D, H, W]`` descriptors at the input resolution."""
        d = self.descriptor(self.features(x)[4])
        return F.interpolate(d, size=x.shape[2:], mode="bilinear", align_corners=False)


class ConvBnRelu(nn.Module):
    def __init__(self, c_in: int, c_out: int, norm: str = "batch") -> None:
        super().__init__()
        self.conv = conv(c_in, c_out, 3, padding=1)
        self.bn = norm2d(c_out, norm)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x)))


def double_conv(c_in: int, c_out: int, norm: str) -> nn.Sequential:
    return nn.Sequential(ConvBnRelu(c_in, c_out, norm), ConvBnRelu(c_out, c_out, norm))


class ValueHead(nn.Module):
    def __init__(self, c_in: int, hidden: int, norm: str) -> None:
        super().__init__()
        self.conv = ConvBnRelu(c_in, hidden, norm)
        self.fc1 = nn.Linear(hidden, hidden)
        self.fc2 = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = F.adaptive_avg_pool2d(self.conv(x), 1).flatten(1)
        return self.fc2(F.relu(self.fc1(pooled))).squeeze(1)


class Decoder(nn.Module):
    def __init__(self, level: list[int], norm: str) -> None:
        super().__init__()
        self.up3 = double_conv(level[4] + level[3], level[3], norm)
        self.up2 = double_conv(level[3] + level[2], level[2], norm)
        self.up1 = double_conv(level[2] + level[1], level[1], norm)
        self.up0 = double_conv(level[1] + level[0], level[0], norm)

    def forward(self, merged: list[torch.Tensor]) -> torch.Tensor:
        # Levels 4, 3, 2 share one resolution (dilated): merged without upsampling.
        x = self.up3(torch.cat([merged[4], merged[3]], 1))
        x = self.up2(torch.cat([x, merged[2]], 1))
        for i, block in ((1, self.up1), (0, self.up0)):
            up = F.interpolate(x, size=merged[i].shape[2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([up, merged[i]], 1))
        return x


@dataclass(frozen=True)
class PolicySpec:
    """Everything that fixes the policy's shapes (``PolicySpec::from_config``)."""

    variant: str = "cods_depth"
    cods_input: str = "rgbd"
    cods_width: float = 0.25
    descriptor_dim: int = 8
    depth_width: float = 0.125
    decoder_width: float = 0.125
    value_hidden: int = 64
    action_size: tuple[int, int] = (64, 64)
    norm: str = "batch"

    @classmethod
    def from_config(cls, config: dict) -> "PolicySpec":
        """The spec of a pickfleet config (a parsed ``config.toml``, every key present)."""

        def key(path: str):
            node = config
            for part in path.split("."):
                if not isinstance(node, dict) or part not in node:
                    raise KeyError(f"config has no `{path}`")
                node = node[part]
            return node

        side = int(key("sim.camera.resolution")) // int(key("sim.camera.action_stride"))
        return cls(
            variant=str(key("policy.variant")),
            cods_input=str(key("cods.net.input")),
            cods_width=float(key("cods.net.width")),
            descriptor_dim=int(key("cods.net.descriptor_dim")),
            depth_width=float(key("policy.depth_width")),
            decoder_width=float(key("policy.decoder_width")),
            value_hidden=int(key("policy.value_hidden")),
            action_size=(side, side),
            # Checkpoints written before `policy.norm` existed have batch norm.
            norm=str(config.get("policy", {}).get("norm", "batch")),
        )

    @property
    def has_cods(self) -> bool:
        return self.variant != "depth_only"

    @property
    def has_depth(self) -> bool:
        return self.variant != "cods_only"


class PolicyNet(nn.Module):
    """The two-stream picking policy (see the module documentation)."""

    def __init__(self, spec: PolicySpec) -> None:
        super().__init__()
        if spec.variant not in VARIANTS:
            raise ValueError(f"policy.variant `{spec.variant}` is not one of {VARIANTS}")
        if spec.cods_input not in INPUT_CHANNELS:
            raise ValueError(f"cods.net.input `{spec.cods_input}` is not rgbd, rgb or depth")
        self.spec = spec
        self.cods = None
        self.depth = None
        if spec.has_cods:
            self.cods = CodsNet(INPUT_CHANNELS[spec.cods_input], spec.cods_width,
                                spec.descriptor_dim)
            self.cods.requires_grad_(False)
        if spec.has_depth:
            self.depth = CodsNet(1, spec.depth_width, 1, spec.norm)
        level = [scaled_channels(c, spec.decoder_width) for c in LEVEL_BASE]
        streams = [s for s in (self.cods, self.depth) if s is not None]
        self.merge = nn.ModuleList(
            ConvBnRelu(sum(s.channels[i] for s in streams), level[i], spec.norm)
            for i in range(5))
        self.decoder = Decoder(level, spec.norm)
        self.logits = conv(level[0], 1, 1, bias=True)
        self.value = ValueHead(level[4], spec.value_hidden, spec.norm)

    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        """The tensors a checkpoint's ``weights.safetensors`` holds (everything but ``cods.``)."""
        return {k: v for k, v in self.state_dict().items() if not k.startswith("cods.")}

    def _cods_input(self, rgbd: torch.Tensor) -> torch.Tensor:
        return {"rgbd": rgbd, "rgb": rgbd[:, 0:3], "depth": rgbd[:, 3:4]}[self.spec.cods_input]

    def forward(self, rgbd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits [N, H_a·W_a], value [N])`` for normalized ``rgbd [N, 4, H, W]``."""
        return self.forward_with(rgbd, self.cods_levels(rgbd))

    def cods_levels(self, rgbd: torch.Tensor) -> list[torch.Tensor] | None:
        """The frozen CODs stream's five feature levels, without a graph (``PolicyNet::
        cods_levels``; ``None`` for ``depth_only``). The learner computes them once per update."""
        if self.cods is None:
            return None
        with torch.no_grad():
            return self.cods.features(self._cods_input(rgbd))

    def forward_with(self, rgbd: torch.Tensor,
                     cods: list[torch.Tensor] | None) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` with the CODs levels of ``rgbd`` computed before (``cods_levels``)."""
        levels = []
        if cods is not None:
            levels.append(cods)
        if self.depth is not None:
            levels.append(self.depth.features(rgbd[:, 3:4]))
        merged = [self.merge[i](torch.cat([lv[i] for lv in levels], 1)) for i in range(5)]
        value = self.value(merged[4])
        logits = self.logits(self.decoder(merged))
        h, w = self.spec.action_size
        if logits.shape[2:] != (h, w):
            logits = F.interpolate(logits, size=(h, w), mode="bilinear", align_corners=False)
        return logits.flatten(1), value

    @torch.no_grad()
    def probabilities(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(probs [N, H_a·W_a], value [N])`` of the masked categorical for an observation dict
        of ``pickfleet/ClutteredBin-v0`` (single or batched), as ``PolicyNet::act`` computes
        them."""
        device = next(self.parameters()).device
        rgbd, valid = policy_input(obs)
        logits, value = self(rgbd.to(device))
        return masked_log_probs(logits, valid.to(device)).exp(), value
