#!/usr/bin/env bash
# Makes sure a Python virtual environment with torch==$TORCH_VERSION exists, for tch's
# LIBTORCH_USE_PYTORCH=1 build. Idempotent: when the venv already holds the right torch it
# returns in well under a second. Prints the venv path on stdout as its last line.
#
# Where the venv lives: $PICKFLEET_VENV, else a per-user cache folder shared by every clone
# (${XDG_CACHE_HOME:-$HOME/.cache}/pickfleet/venv-torch-$TORCH_VERSION), because the CUDA wheel
# is ~4.7 GB installed. The repository's .venv is a symlink to it (git-ignored).
set -euo pipefail

TORCH_VERSION="${TORCH_VERSION:-2.13.0}"
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cache_root="${XDG_CACHE_HOME:-$HOME/.cache}/pickfleet"
venv="${PICKFLEET_VENV:-$cache_root/venv-torch-$TORCH_VERSION}"
python="${PYTHON:-python3}"

log() { printf 'setup-torch: %s\n' "$*" >&2; }

installed_version() {
  # Reads the version from the dist-info metadata: importing torch would take seconds.
  local meta
  meta=$(ls -d "$venv"/lib/python3*/site-packages/torch-*.dist-info 2>/dev/null | head -n 1) || true
  [ -n "$meta" ] && [ -f "$meta/METADATA" ] || return 1
  sed -n 's/^Version: //p' "$meta/METADATA" | head -n 1
}

link_dot_venv() {
  local link="$repo_root/.venv"
  if [ "$venv" != "$link" ] && { [ -L "$link" ] || [ ! -e "$link" ]; }; then
    ln -sfn "$venv" "$link"
  fi
}

have="$(installed_version || true)"
if [ "$have" = "$TORCH_VERSION" ] && [ -f "$venv/lib/python3"*/site-packages/torch/lib/libtorch_cpu.so ] 2>/dev/null; then
  link_dot_venv
  echo "$venv"
  exit 0
fi

if ! command -v "$python" >/dev/null 2>&1; then
  log "error: $python not found; install Python 3.10+ (or set PYTHON=/path/to/python3)"
  exit 1
fi

mkdir -p "$(dirname "$venv")"
if [ ! -x "$venv/bin/python" ]; then
  log "creating virtual environment at $venv"
  "$python" -m venv "$venv"
fi

if [ -n "$have" ]; then
  log "found torch $have in $venv, need $TORCH_VERSION: reinstalling"
else
  log "installing torch==$TORCH_VERSION into $venv (about 4.7 GB; a few minutes)"
fi

# Serialize concurrent set-ups (two clones building at once share the cache).
exec 9>"$(dirname "$venv")/.setup-torch.lock"
flock 9

if ! "$venv/bin/python" -m pip install --disable-pip-version-check --no-input \
      --progress-bar off "torch==$TORCH_VERSION" >&2; then
  log "error: could not install torch==$TORCH_VERSION from the Python package index."
  log "       Check that the index is reachable (pip config list; PIP_INDEX_URL) and retry."
  exit 1
fi

have="$(installed_version || true)"
if [ "$have" != "$TORCH_VERSION" ]; then
  log "error: after installing, torch reports version '${have:-none}', expected $TORCH_VERSION"
  exit 1
fi
link_dot_venv
log "torch $TORCH_VERSION ready"
echo "$venv"
