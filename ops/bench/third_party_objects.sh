#!/usr/bin/env bash
# Held-out evaluation on objects the project did not make: the 1 000 procedurally generated
# "random URDF" objects that ship in PyBullet's `pybullet_data` (zlib licence, the PyBullet
# wheel's LICENSE.txt), taken from the PyPI wheel `pybullet==3.2.7`. The first OBJECTS of them
# (000, 001, …; default 100) become one imported object set (`sim.objects.dir`, every object in
# the novel split), and each policy plays EPISODES bins of NUM objects on it (eval.set = test,
# seeds 2 000 000 000…, greedy for checkpoints). The set is kept out of training, of every
# decision and of CI: this script is run by hand, and its table is reported, never tuned on.
#
#   ops/bench/third_party_objects.sh [POLICY...]        # default: oracle heuristic and the shipped policy
#   EPISODES=50 NUM=20 OBJECTS=100 ops/bench/third_party_objects.sh models/policy-cods-depth-128-e1/checkpoint
#
# The wheel (about 100 MB, a registry download like the Python packages) is kept under
# ~/.cache/pickfleet/third-party/ and unpacked once; PICKFLEET names the binary (default: the
# release build, made by ops/scripts/env.sh's pickfleet_build when missing).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/../scripts/env.sh"
cd "$pickfleet_root"

episodes=${EPISODES:-50}
num=${NUM:-20}
objects=${OBJECTS:-100}
version=3.2.7
cache=${PICKFLEET_CACHE:-$HOME/.cache/pickfleet}/third-party
set_dir=$cache/pybullet-$version-random-urdfs-$objects
if [ "$#" -gt 0 ]; then policies=("$@"); else
  policies=(oracle heuristic models/policy-cods-depth-128-e1/checkpoint)
fi

if [ ! -d "$set_dir" ]; then
  mkdir -p "$cache/wheel"
  wheel=$(ls "$cache"/wheel/pybullet-$version-*.whl 2>/dev/null | head -1 || true)
  if [ -z "$wheel" ]; then
    echo "third_party_objects: downloading the pybullet==$version wheel from PyPI (about 100 MB)" >&2
    python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
      --platform manylinux2014_x86_64 -d "$cache/wheel" "pybullet==$version"
    wheel=$(ls "$cache"/wheel/pybullet-$version-*.whl | head -1)
  fi
  tmp=$(mktemp -d "$cache/unpack.XXXXXX")
  python3 - "$wheel" "$tmp" "$objects" <<'PY'
import sys, zipfile
wheel, out, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
keep = {f"{i:03d}" for i in range(count)}
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        parts = name.split("/")
        if name.endswith("dist-info/LICENSE.txt"):
            z.extract(name, out)
        elif parts[:2] == ["pybullet_data", "random_urdfs"] and len(parts) == 4 and parts[2] in keep:
            z.extract(name, out)
PY
  mkdir -p "$tmp/set"
  mv "$tmp"/pybullet_data/random_urdfs/* "$tmp/set/"
  cp "$tmp"/pybullet-$version.dist-info/LICENSE.txt "$tmp/set/LICENSE.txt"
  found=$(find "$tmp/set" -name '*.urdf' | wc -l)
  if [ "$found" -ne "$objects" ]; then
    echo "third_party_objects: the wheel holds $found of the $objects objects asked for" >&2
    exit 1
  fi
  mv "$tmp/set" "$set_dir"
  rm -rf "$tmp"
fi

bin=${PICKFLEET:-}
if [ -z "$bin" ]; then
  pickfleet_build
  bin=$pickfleet_root/target/release/pickfleet
fi
echo "third_party_objects: $objects objects of pybullet==$version random_urdfs ($set_dir), novel-$num, $episodes episodes, eval.set=test; CPU: $(lscpu | sed -n 's/^Model name: *//p' | head -1)" >&2
for policy in "${policies[@]}"; do
  greedy=()
  case $policy in oracle | heuristic | random) ;; *) greedy=(--greedy) ;; esac
  echo "== $policy" >&2
  "$bin" eval --policy "$policy" "${greedy[@]}" --split novel --objects "$num" --episodes "$episodes" \
    --set eval.set=test --set "sim.objects.dir=$set_dir" --set 'sim.objects.split_ratio=[0.0, 0.0, 1.0]'
done
