# Sourced by the other scripts: makes sure torch is installed (ops/scripts/setup-torch.sh) and
# exports what tch's build needs (LIBTORCH_USE_PYTORCH=1 inside that venv).
# shellcheck shell=bash
pickfleet_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
if ! command -v cargo >/dev/null 2>&1; then
  echo "pickfleet: cargo not found; install Rust (https://rustup.rs) first" >&2
  exit 1
fi
venv="$(bash "$pickfleet_root/ops/scripts/setup-torch.sh" | tail -n 1)" || exit 1
export VIRTUAL_ENV="$venv"
export PATH="$venv/bin:$PATH"
export LIBTORCH_USE_PYTORCH=1
unset LIBTORCH LIBTORCH_LIB LIBTORCH_INCLUDE

# The one build both README commands use: every target of the workspace, so `run.sh` after
# `test.sh` (or the other way round, or either twice) finds everything built with the same
# features and compiles nothing. (Building only `-p pickfleet --bins` unified features
# differently and rebuilt the torch crates.)
pickfleet_build() {
  (cd "$pickfleet_root" && cargo build --release --locked --workspace --all-targets "$@")
}
