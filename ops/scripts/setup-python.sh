#!/usr/bin/env bash
# Makes sure the torch venv (ops/scripts/setup-torch.sh; sourced env.sh has activated it) holds
# what the Python side needs: python3-dev (apt, when the interpreter's headers are missing),
# maturin, gymnasium, numpy, pytest and kubernetes-validate (the Kubernetes manifests' offline
# schemas, ops/k8s/tests), then the `pickfleet_sim` extension (actor/sim/python,
# built by maturin into $CARGO_TARGET_DIR/wheels) and `pickfleet_torch` (ops/python).
# Idempotent and fast when done: each package is reinstalled only when the SHA-256 of the
# sources it is built from changed (stamps in the venv), so a second run builds nothing.
# Expects the caller to hold the venv's python lock (ops/scripts/test-python.sh takes it).
set -euo pipefail
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$repo_root"
: "${VIRTUAL_ENV:?source ops/scripts/env.sh first}"
python="$VIRTUAL_ENV/bin/python"
log() { printf 'setup-python: %s\n' "$*" >&2; }

# Headers of the interpreter (pyo3's abi3 build does not need them; other native builds do).
if ! "$python" -c 'import os, sysconfig, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    log "installing python3-dev (Debian package)"
    apt-get update -qq >&2 || true
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends python3-dev >&2
  else
    log "warning: Python.h missing and python3-dev cannot be installed here (needs root and apt-get)"
  fi
fi

# Build and test tools, pinned loosely; checked from installed metadata without a pip call.
# kubernetes-validate is pinned: its bundled schemas (up to Kubernetes 1.34) are what
# ops/k8s/tests validates against (that suite also reads YAML, and TOML on Python 3.10).
requirements=("maturin>=1.9.4,<2" "gymnasium>=1.0,<2" "numpy>=1.23" "pytest>=7"
              "kubernetes-validate==1.34.1" "PyYAML>=6" "tomli>=1.1; python_version < '3.11'")
if ! "$python" - "${requirements[@]}" <<'PY'
import sys
from importlib import metadata
from packaging.requirements import Requirement
for spec in sys.argv[1:]:
    req = Requirement(spec)
    if req.marker is not None and not req.marker.evaluate():
        continue
    try:
        if not req.specifier.contains(metadata.version(req.name), prereleases=True):
            sys.exit(1)
    except metadata.PackageNotFoundError:
        sys.exit(1)
PY
then
  log "installing ${requirements[*]}"
  "$python" -m pip install --disable-pip-version-check --no-input --progress-bar off "${requirements[@]}" >&2
fi

stamp_of() {
  # SHA-256 over the files a package is built from (names and contents), tests excluded.
  find "$@" -type f -not -path '*/tests/*' -not -path '*/__pycache__/*' -not -path '*/build/*' \
       -not -path '*.egg-info/*' -print0 | LC_ALL=C sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1
}
stamp_file() { echo "$VIRTUAL_ENV/.pickfleet-$1.sha256"; }
installed() { [ -f "$(stamp_file "$1")" ] && [ "$(cat "$(stamp_file "$1")")" = "$2" ]; }

target="${CARGO_TARGET_DIR:-$repo_root/target}"
sim_stamp="$(stamp_of actor/sim/python actor/sim/src actor/sim/Cargo.toml common/config Cargo.toml Cargo.lock)"
if ! installed sim "$sim_stamp"; then
  log "building and installing pickfleet_sim (actor/sim/python)"
  rm -rf "$target/wheels/pickfleet-sim"
  # Its own build folder: maturin builds pyo3 with other environment variables than the
  # workspace build, and sharing target/release would make the next `cargo build` recompile it.
  "$VIRTUAL_ENV/bin/maturin" build --release --locked --quiet -i "$python" \
    -m actor/sim/python/Cargo.toml --target-dir "$target/maturin" \
    -o "$target/wheels/pickfleet-sim" >&2
  "$python" -m pip install --disable-pip-version-check --no-input --no-deps --force-reinstall \
    "$target"/wheels/pickfleet-sim/pickfleet_sim-*.whl >&2
  echo "$sim_stamp" >"$(stamp_file sim)"
fi

torch_stamp="$(stamp_of ops/python)"
if ! installed torch "$torch_stamp"; then
  log "installing pickfleet_torch (ops/python)"
  "$python" -m pip install --disable-pip-version-check --no-input --no-deps --force-reinstall \
    --no-build-isolation ./ops/python >&2
  rm -rf ops/python/build ops/python/*.egg-info
  echo "$torch_stamp" >"$(stamp_file torch)"
fi
