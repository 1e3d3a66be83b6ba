#!/usr/bin/env bash
# pickfleet's test command. On a fresh machine it sets everything up itself: the venv with
# torch==2.13.0 (ops/scripts/setup-torch.sh), the release build of the `pickfleet` binary that the
# end-to-end tests start as real processes, then every test of the workspace and the Python
# suites (ops/scripts/test-python.sh). Extra arguments go to `cargo test` instead (e.g.
# `ops/scripts/test.sh -p pickfleet-sim`), without the Python suites.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$pickfleet_root"

# System tools the end-to-end tests use for real: a Prometheus server (scrapes a running fleet)
# and iproute2 (`ip netns`: learner and actors on two network namespaces).
need=()
command -v prometheus >/dev/null 2>&1 || need+=(prometheus)
command -v ip >/dev/null 2>&1 || need+=(iproute2)
if [ "${#need[@]}" -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: installing ${need[*]} (Debian packages)" >&2
    apt-get update -qq >&2 || true
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >&2
  else
    echo "test.sh: warning: ${need[*]} missing and cannot be installed here (needs root and apt-get); the tests that use them will fail" >&2
  fi
fi
# Every target of the workspace in one build (the `pickfleet` binary the end-to-end tests start
# among them), so `cargo test` below finds everything built with the same features.
pickfleet_build
if [ "$#" -gt 0 ]; then
  cargo test --release --locked "$@"
  exit 0
fi
cargo test --release --locked --workspace
# The Python side: the Gymnasium env pickfleet_sim and the PyTorch policy pickfleet_torch, against
# the binaries just built.
bash ops/scripts/test-python.sh
