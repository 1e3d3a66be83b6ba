#!/usr/bin/env bash
# pickfleet's test command. On a fresh machine it sets everything up itself: the venv with
# torch==2.13.0 (ops/scripts/setup-torch.sh), the release build of the `pickfleet` binary that the
# end-to-end tests start as real processes, then every test of the workspace and the Python
# suites (ops/scripts/test-python.sh). Extra arguments go to `cargo test` instead (e.g.
# `ops/scripts/test.sh -p pickfleet-sim`), without the Python suites.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$pickfleet_root"

# System tools the end-to-end tests use for real: a Prometheus server (scrapes a running fleet),
# iproute2 (`ip netns`: learner and actors on two network namespaces; `tc netem`: delay and
# loss) and nftables (`nft`: a silent one-way drop). Missing ones are installed (Debian
# packages, as root); if any is still missing the script stops, naming it.
missing() {
  local need=()
  command -v prometheus >/dev/null 2>&1 || need+=(prometheus)
  command -v ip >/dev/null 2>&1 || need+=(iproute2)
  command -v tc >/dev/null 2>&1 || need+=(iproute2)
  command -v nft >/dev/null 2>&1 || need+=(nftables)
  # One word per package, each followed by a space; nothing at all when nothing is missing.
  if [ "${#need[@]}" -gt 0 ]; then printf '%s\n' "${need[@]}" | sort -u | tr '\n' ' '; fi
}
need=$(missing)
if [ -n "$need" ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "test.sh: installing $need(Debian packages)" >&2
  apt-get update -qq >&2 || true
  # shellcheck disable=SC2086 # one word per package
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $need >&2 || true
  need=$(missing)
fi
if [ -n "$need" ]; then
  echo "test.sh: missing system tools: $need(install them: the end-to-end tests need them; installing needs root and apt-get)" >&2
  exit 1
fi
# Every target of the workspace in one build (the `pickfleet` binary the end-to-end tests start
# among them), so `cargo test` below finds everything built with the same features.
pickfleet_build

# Every part runs even when one before it failed (`--no-fail-fast`: one failing test binary does
# not hide the others' results); the script fails if any part did, and its last line adds up the
# passed and failed tests of all parts. A part that failed without a failed test (a build error,
# a test binary killed by a signal) counts as one failure and is named.
logs=$(mktemp -d)
trap 'rm -rf "$logs"' EXIT
parts=()
failed_parts=()
run_part() {
  local name=$1 code
  shift
  parts+=("$name")
  set +e
  "$@" 2>&1 | tee "$logs/$name.log"
  code=${PIPESTATUS[0]}
  set -e
  if [ "$code" -ne 0 ]; then failed_parts+=("$name"); fi
  echo "$code" >"$logs/$name.code"
}
# passed and failed counts of one part's log: cargo's `test result:` lines and pytest's summaries.
count_part() {
  python3 - "$1" <<'PY'
import re, sys
passed = failed = 0
for line in open(sys.argv[1], errors="replace"):
    cargo = re.search(r"test result: \w+\. (\d+) passed; (\d+) failed", line)
    if cargo:
        passed += int(cargo.group(1))
        failed += int(cargo.group(2))
    elif re.search(r"^[= ]*\d+ (passed|failed|errors?|skipped)\b.* in [\d.]+s\b", line):
        for n, what in re.findall(r"(\d+) (passed|failed|errors?)\b", line):
            if what == "passed":
                passed += int(n)
            else:
                failed += int(n)
print(passed, failed)
PY
}
if [ "$#" -gt 0 ]; then
  run_part cargo cargo test --release --locked --no-fail-fast "$@"
else
  run_part cargo cargo test --release --locked --workspace --no-fail-fast
  # The Python side: the Gymnasium env pickfleet_sim and the PyTorch policy pickfleet_torch,
  # against the binaries just built.
  run_part python bash ops/scripts/test-python.sh
fi
total_passed=0
total_failed=0
for name in "${parts[@]}"; do
  read -r p f < <(count_part "$logs/$name.log")
  if [ "$(cat "$logs/$name.code")" -ne 0 ] && [ "$f" -eq 0 ]; then
    echo "test.sh: $name exited $(cat "$logs/$name.code") with no failed test counted (a build error or a crash): counted as one failure" >&2
    f=1
  fi
  echo "test.sh: $name: $p passed, $f failed"
  total_passed=$((total_passed + p))
  total_failed=$((total_failed + f))
done
if [ "${#failed_parts[@]}" -gt 0 ]; then
  echo "test.sh: failed: ${failed_parts[*]}"
fi
echo "test.sh: $total_passed passed, $total_failed failed"
[ "${#failed_parts[@]}" -eq 0 ]
