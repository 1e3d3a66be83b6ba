"""pickfleet's learner update in PyTorch: the clipped actor-critic step of ``learner/src/ac/``.

``Trainer.update(batch)`` does what ``Trainer::update`` (``update.rs``) does with a batch:

* the frozen CODs stream's levels of every sample once, ``minibatch_steps`` rows at a time, no
  graph (``cods_levels``);
* ``epochs`` passes over the samples in an order shuffled by SplitMix64 (the Rust trainer's
  Fisher–Yates with the same seed, so both visit the same minibatches), minibatches of
  ``minibatch_steps``;
* per minibatch (``minibatch_loss``, ``loss.rs``): the masked categorical's log-probabilities
  and entropy, advantages normalized (``learner.normalize_advantages``), the clipped surrogate,
  a smooth-L1 value loss against the returns, the entropy bonus, and — when the batch has the
  planner's labels — the safety and safety-margin terms with their weights;
* backward, the global gradient-norm clip of ``clip_grad_norm`` (norm accumulated in float64,
  scale ``max_norm / (norm + 1e-6)``), one Adam step (``adam.rs``: β 0.9 / 0.999, ε 1e-8, no
  weight decay, which is ``torch.optim.Adam``'s arithmetic) on the trainable part only.

A ``Batch`` holds one row per trained step, as ``BatchTensors`` does: normalized ``rgbd
[N, 4, H, W]``, ``valid [N, A]``, the taken ``actions [N]`` (flat action-map index), the
behaviour log-probabilities, GAE advantages and returns ``[N]``, and optionally the planner's
``unsafe_cells [N, A]`` and which rows are ``labelled [N]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .io import masked_log_probs
from .nets import PolicyNet

MASK64 = (1 << 64) - 1


@dataclass(frozen=True)
class LearnerSpec:
    """The ``[learner]`` keys the update reads; ``from_config`` takes them from a config (the
    defaults here are ``config/bench.toml``'s: the paper's loss, no safety terms)."""

    lr: float = 5e-4
    clip_epsilon: float = 0.2
    value_coef: float = 0.5
    entropy_coef: float = 0.001
    safety_coef: float = 0.0
    safety_margin_coef: float = 0.0
    safety_margin: float = 4.0
    epochs: int = 3
    minibatch_steps: int = 16
    max_grad_norm: float = 0.5
    normalize_advantages: bool = True

    @classmethod
    def from_config(cls, config: dict) -> "LearnerSpec":
        """The spec of a pickfleet config's ``[learner]`` table (every key present)."""
        learner = config["learner"]
        return cls(**{name: type(getattr(cls, name))(learner[name])
                      for name in cls.__dataclass_fields__})


@dataclass
class Batch:
    rgbd: torch.Tensor
    valid: torch.Tensor
    actions: torch.Tensor
    old_log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    unsafe_cells: torch.Tensor | None = None
    labelled: torch.Tensor | None = None

    def rows(self, index: torch.Tensor) -> "Batch":
        pick = lambda t: None if t is None else t.index_select(0, index)  # noqa: E731
        return Batch(*(pick(getattr(self, f)) for f in self.__dataclass_fields__))

    def __len__(self) -> int:
        return self.actions.shape[0]


def splitmix64(state: int) -> tuple[int, int]:
    """One SplitMix64 step: ``(new state, output)``."""
    state = (state + 0x9E3779B97F4A7C15) & MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return state, z ^ (z >> 31)


def masked_entropy(log_probs: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``[N]`` entropy of the categorical over the valid cells (``policy_io.rs``)."""
    return -(log_probs.exp() * log_probs).masked_fill(~valid, 0.0).sum(-1)


def normalize_advantages(a: torch.Tensor) -> torch.Tensor:
    """Mean 0, unit standard deviation (unbiased); one sample as is, no spread only centred."""
    if a.shape[0] < 2:
        return a
    centred = a - a.mean()
    std = a.std(unbiased=True).item()
    return centred / (std + 1e-8) if std > 1e-8 else centred


def clip_grad_norm(params: list[torch.Tensor], max_norm: float) -> float:
    """Scales the gradients to a global L2 norm of at most ``max_norm``; the norm before."""
    with torch.no_grad():
        grads = [p.grad for p in params if p.grad is not None]
        norm = math.sqrt(sum(g.square().sum(dtype=torch.float64).item() for g in grads))
        if norm > max_norm:
            for g in grads:
                g.mul_(max_norm / (norm + 1e-6))
        return norm


def clipped_loss(new_lp, old_lp, advantages, values, returns, entropy, spec: LearnerSpec):
    """``(total, parts)``: policy + value_coef·value − entropy_coef·entropy (``clipped_loss``)."""
    eps = spec.clip_epsilon
    log_ratio = new_lp - old_lp
    ratio = log_ratio.exp()
    policy = -torch.minimum(ratio * advantages, ratio.clamp(1 - eps, 1 + eps) * advantages).mean()
    value = F.smooth_l1_loss(values, returns, reduction="mean", beta=1.0)
    ent = entropy.mean()
    total = policy + value * spec.value_coef - ent * spec.entropy_coef
    with torch.no_grad():
        parts = {
            "policy_loss": policy.item(), "value_loss": value.item(), "entropy": ent.item(),
            "clip_fraction": ((ratio - 1).abs() > eps).float().mean().item(),
            "approx_kl": (-log_ratio).mean().item(),
        }
    return total, parts


def safety_loss(log_probs, unsafe_cells, labelled):
    """−log(1 − p_unsafe) over the labelled rows, and the mean p_unsafe (``safety_loss``)."""
    p_unsafe = log_probs.exp().masked_fill(~unsafe_cells, 0.0).sum(-1)
    weight = labelled.float()
    count = weight.sum().clamp_min(1.0)
    term = (-(1.0 - p_unsafe).clamp_min(1e-6).log() * weight).sum() / count
    return term, ((p_unsafe * weight).sum() / count).item()


def safety_margin_loss(log_probs, valid, unsafe_cells, labelled, margin: float):
    """max(0, margin − (ℓ_safe − ℓ_unsafe)) over the labelled rows, and the share inside the
    margin (``safety_margin_loss``)."""
    safe_cells = valid & ~unsafe_cells
    best = lambda cells: log_probs.masked_fill(~cells, -1e30).max(-1).values  # noqa: E731
    both = unsafe_cells.any(-1) & safe_cells.any(-1) & labelled
    gap = torch.where(both, best(safe_cells) - best(unsafe_cells), torch.tensor(margin))
    hinge = (margin - gap).clamp_min(0.0)
    weight = labelled.float()
    count = weight.sum().clamp_min(1.0)
    return (hinge * weight).sum() / count, ((hinge > 0).float().sum() / count).item()


class Trainer:
    """The policy's trainable part and its Adam; ``seed`` drives the minibatch order."""

    def __init__(self, policy: PolicyNet, spec: LearnerSpec, seed: int = 0,
                 autocast: bool = False) -> None:
        self.policy = policy
        self.spec = spec
        self.rng = seed & MASK64
        self.autocast = autocast
        # Batch norm on running statistics everywhere, as in pickfleet (gradients still flow).
        policy.eval()
        self.params = [p for p in policy.parameters() if p.requires_grad]
        self.adam = torch.optim.Adam(self.params, lr=spec.lr, betas=(0.9, 0.999), eps=1e-8)

    def _bf16(self):
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.autocast)

    def shuffled(self, n: int) -> list[int]:
        """Fisher–Yates with SplitMix64, as ``Trainer::shuffled``."""
        order = list(range(n))
        for i in range(n - 1, 0, -1):
            self.rng, word = splitmix64(self.rng)
            j = word % (i + 1)
            order[i], order[j] = order[j], order[i]
        return order

    def cods_levels(self, rgbd: torch.Tensor) -> list[torch.Tensor] | None:
        """Every row's CODs levels, ``minibatch_steps`` rows at a time."""
        step = max(self.spec.minibatch_steps, 1)
        with self._bf16():
            parts = [self.policy.cods_levels(rgbd[i:i + step]) for i in range(0, len(rgbd), step)]
        if parts and parts[0] is None:
            return None
        return [torch.cat([p[k] for p in parts], 0) for k in range(5)]

    def minibatch_loss(self, rows: Batch, cods: list[torch.Tensor] | None):
        with self._bf16():
            logits, value = self.policy.forward_with(rows.rgbd, cods)
        log_probs = masked_log_probs(logits.float(), rows.valid)
        new_lp = log_probs.gather(1, rows.actions.unsqueeze(1)).squeeze(1)
        entropy = masked_entropy(log_probs, rows.valid)
        advantages = rows.advantages
        if self.spec.normalize_advantages:
            advantages = normalize_advantages(advantages)
        total, parts = clipped_loss(new_lp, rows.old_log_probs, advantages, value.float(),
                                    rows.returns, entropy, self.spec)
        parts.update(safety_loss=0.0, unsafe_mass=0.0, margin_inside=0.0)
        if rows.unsafe_cells is not None:
            s = self.spec
            with torch.set_grad_enabled(s.safety_coef > 0):
                term, parts["unsafe_mass"] = safety_loss(log_probs, rows.unsafe_cells,
                                                         rows.labelled)
            parts["safety_loss"] = term.item()
            if s.safety_coef > 0:
                total = total + term * s.safety_coef
            with torch.set_grad_enabled(s.safety_margin_coef > 0):
                term, parts["margin_inside"] = safety_margin_loss(
                    log_probs, rows.valid, rows.unsafe_cells, rows.labelled, s.safety_margin)
            if s.safety_margin_coef > 0:
                total = total + term * s.safety_margin_coef
        return total, parts

    def update(self, batch: Batch) -> dict:
        """One update on ``batch``; the means over its minibatches (``UpdateStats``)."""
        cods = self.cods_levels(batch.rgbd)
        sums: dict[str, float] = {}
        minibatches = 0
        for _ in range(self.spec.epochs):
            order = self.shuffled(len(batch))
            for start in range(0, len(order), self.spec.minibatch_steps):
                index = torch.tensor(order[start:start + self.spec.minibatch_steps])
                rows = batch.rows(index)
                levels = None if cods is None else [lv.index_select(0, index) for lv in cods]
                total, parts = self.minibatch_loss(rows, levels)
                self.adam.zero_grad()
                total.backward()
                parts["grad_norm"] = clip_grad_norm(self.params, self.spec.max_grad_norm)
                self.adam.step()
                for k, v in parts.items():
                    sums[k] = sums.get(k, 0.0) + v
                minibatches += 1
        stats = {k: v / max(minibatches, 1) for k, v in sums.items()}
        return dict(stats, samples=len(batch), minibatches=minibatches)
