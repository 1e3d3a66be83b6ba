#!/usr/bin/env bash
# pickfleet's test command. On a fresh machine it sets everything up itself: the venv with
# torch==2.13.0 (ops/scripts/setup-torch.sh), the release build of the `pickfleet` binary that the
# end-to-end tests start as real processes, then every test of the workspace.
# Extra arguments go to `cargo test` (e.g. `ops/scripts/test.sh -p pickfleet-sim`).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$pickfleet_root"
cargo build --release --locked -p pickfleet --bins
if [ "$#" -eq 0 ]; then set -- --workspace; fi
cargo test --release --locked "$@"
