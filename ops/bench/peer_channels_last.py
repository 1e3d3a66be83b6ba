"""The PyTorch mirror (../shared/bench/peer_torch_policy.py) with its networks and inputs made
channels-last (torch.channels_last), as a PyTorch user could run it: not the mirror the
throughput targets are read against, the same change pickfleet makes to its own inputs.

Usage: python ops/bench/peer_channels_last.py PATH/TO/peer_torch_policy.py [its arguments, e.g. --threads 1 --bf16]
"""
import sys

import torch  # noqa: F401  (the mirror's own import; torch.channels_last is used below)

path = sys.argv[1]
sys.argv = sys.argv[1:]
source = open(path).read()
hook = "gen = torch.Generator().manual_seed(args.seed + 1)"
if hook not in source:
    sys.exit(f"peer_channels_last: {path} has no line {hook!r} to hook into (a different mirror?)")
source = source.replace(hook, """_from_obs_nchw = from_obs
def from_obs(rgb_u8, depth_m):
    return _from_obs_nchw(rgb_u8, depth_m).contiguous(memory_format=torch.channels_last)
cods.to(memory_format=torch.channels_last)
net.to(memory_format=torch.channels_last)
""" + hook)
exec(compile(source, path, "exec"))
