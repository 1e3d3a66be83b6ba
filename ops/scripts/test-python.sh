#!/usr/bin/env bash
# The Python suites: sets up the venv (ops/scripts/setup-python.sh), then runs pytest on
# actor/sim/python/tests (Gymnasium env), ops/python/tests (PyTorch policy) and ops/k8s/tests
# (the Kubernetes manifests, offline, against the real command line). All use Rust
# binaries of the release build (sim-replay, policy-probs, pickfleet): ops/scripts/test.sh
# builds them first. pytest's "no tests collected" (exit 5) counts as a failure.
# The venv is shared by every clone, so set-up and tests hold its lock together: no other clone
# can swap the installed packages under a running suite.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$pickfleet_root"
exec 8>"$VIRTUAL_ENV/.pickfleet-python.lock"
flock 8
bash ops/scripts/setup-python.sh
export PICKFLEET_BIN_DIR="${CARGO_TARGET_DIR:-$pickfleet_root/target}/release"
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
status=0
for suite in actor/sim/python/tests ops/python/tests ops/k8s/tests; do
  code=0
  (cd "$suite" && python -m pytest -q -p no:cacheprovider "$@") || code=$?
  if [ "$code" -eq 5 ]; then
    echo "test-python: pytest collected no tests in $suite" >&2
  fi
  if [ "$code" -ne 0 ]; then status=1; fi
done
exit "$status"
