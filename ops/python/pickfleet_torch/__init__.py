"""pickfleet's picking policy in PyTorch.

``PolicyNet`` is the two-stream network of ``common/nets/src/policy.rs`` as a ``torch.nn.Module``:
its parameter and buffer names outside ``cods.`` are exactly the tensor names of a checkpoint's
``weights.safetensors``, and ``cods.`` holds the frozen CODs stream under the names of its own
weights file. ``load_policy(checkpoint_dir)`` rebuilds it from a checkpoint as
``pickfleet eval --policy CKPT`` does::

    from pickfleet_torch import load_policy
    policy = load_policy("runs/policy/checkpoints")   # newest whole checkpoint
    probs, value = policy.probabilities(obs)           # obs from pickfleet/ClutteredBin-v0

``pickfleet_torch.update`` is the learner's clipped actor-critic update (``Trainer``) and
``pickfleet_torch.config`` reads a config file over ``config/default.toml``.
"""

from .checkpoint import CheckpointError, UnsupportedFormat, load_policy, read_safetensors
from .io import masked_log_probs, normalized_rgbd, policy_input
from .nets import CodsNet, PolicyNet, PolicySpec

__all__ = [
    "CheckpointError",
    "CodsNet",
    "PolicyNet",
    "PolicySpec",
    "load_policy",
    "masked_log_probs",
    "normalized_rgbd",
    "policy_input",
    "read_safetensors",
    "UnsupportedFormat",
]
