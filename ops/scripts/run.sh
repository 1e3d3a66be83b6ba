#!/usr/bin/env bash
# pickfleet's run command. On a fresh machine it sets everything up itself (venv with
# torch==2.13.0, release build), then runs `pickfleet` with the given arguments — or, with none,
# the main job on the built-in defaults.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$pickfleet_root"
pickfleet_build >&2
if [ "$#" -eq 0 ]; then
  # The main job: `pickfleet pipeline` in runs/default/ (with a trained CODs model in
  # policy.cods_weights straight to fleet training), resuming what an earlier run left.
  # Ctrl-C checkpoints and stops it.
  set -- pipeline
fi
# torch's OpenMP threads sleep rather than spin while waiting: `train` and a fleet run more busy
# threads than a small machine has cores (spinning made updates 5x slower on 2 cores).
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
exec "${CARGO_TARGET_DIR:-target}/release/pickfleet" "$@"
