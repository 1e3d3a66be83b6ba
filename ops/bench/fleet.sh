#!/usr/bin/env bash
# Two pickfleet binaries' `pickfleet bench fleet` on their own defaults, alternating rounds (base,
# new, base, new, …), ROUNDS times each (default 3). A round is one real fleet (learner, the
# binary's own `fleet.actors` actors, the evaluator) over shm, measured over a short window after
# a warm-up. Prints the CPU (lscpu's model name, its AVX-512 / BF16 / AMX flags, and whether
# ONEDNN_MAX_CPU_ISA caps oneDNN), the load average before and after, every round's trained env
# steps/s (the steps the learner trained on) and, for a binary that exports them, where its
# actor's steps went (inference, physics, labels, other environment work, transport), then one
# JSON line of the medians and the ratio new / base.
#
# Usage: ops/bench/fleet.sh [--avx2] [ROUNDS] [-- extra bench-fleet args, e.g. --set actor.envs=2]
#   --avx2   run both binaries under ONEDNN_MAX_CPU_ISA=AVX2 (a proxy for an AVX2-only CPU: oneDNN
#            uses no AVX-512 kernels, and pickfleet's bf16 falls back to f32 as on such a CPU)
# Environment: BASE (the binary compared against; required), NEW (default
# $CARGO_TARGET_DIR/release/pickfleet, else target/release/pickfleet), WARM (warm-up seconds,
# default 20), SECS (window seconds, default 45; the learner counts trained steps a
# batch of learner.batch_steps at a time, so a window should hold several updates), ACTORS (actor count for both; default each
# binary's own fleet.actors), BASE_ARGS / NEW_ARGS (extra bench-fleet args for one side only,
# split on spaces: BASE=NEW=target/release/pickfleet NEW_ARGS="--set learner.minibatch_steps=64"
# compares a setting on one binary).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
avx2=false
if [ "${1:-}" = "--avx2" ]; then
  avx2=true
  shift
fi
rounds="${1:-3}"
shift || true
[ "${1:-}" = "--" ] && shift
extra=("$@")
# shellcheck source=../scripts/env.sh
source "$repo/ops/scripts/env.sh"
base="${BASE:-}"
new="${NEW:-${CARGO_TARGET_DIR:-$repo/target}/release/pickfleet}"
warm="${WARM:-20}"
secs="${SECS:-45}"
[ -n "$base" ] || { echo "fleet.sh: set BASE to the binary to compare against" >&2; exit 1; }
for b in "$base" "$new"; do
  [ -x "$b" ] || { echo "fleet.sh: no binary at $b" >&2; exit 1; }
done
case "$rounds" in
  '' | *[!0-9]*) echo "fleet.sh: ROUNDS must be a number, not $rounds" >&2; exit 1 ;;
esac
if $avx2; then
  export ONEDNN_MAX_CPU_ISA=AVX2
fi
export OMP_WAIT_POLICY=PASSIVE
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

model="$(lscpu | sed -n 's/^Model name:[[:space:]]*//p' | head -n 1)"
flags="$(grep -m 1 '^flags' /proc/cpuinfo || true)"
units=""
for f in avx2 avx512f avx512_bf16 amx_bf16; do
  case " $flags " in *" $f "*) units="$units $f" ;; esac
done
cap="${ONEDNN_MAX_CPU_ISA:-${DNNL_MAX_CPU_ISA:-none}}"
echo "cpu: $model, $(nproc) cores, flags:${units:- none of avx2 avx512f avx512_bf16 amx_bf16}; ONEDNN_MAX_CPU_ISA: $cap"
load_before="$(cut -d ' ' -f 1-3 /proc/loadavg)"
echo "load average before: $load_before"

# The actor count of a binary's own defaults (its `fleet.actors`), unless ACTORS is set.
actors_of() {
  if [ -n "${ACTORS:-}" ]; then
    echo "$ACTORS"
  else
    "$1" config "${extra[@]}" --json 2>/dev/null | tail -n 1 | jq -r '.fleet.actors'
  fi
}

r2() { jq -r "$1*100|round/100" <<<"$2"; }
for r in $(seq 1 "$rounds"); do
  for which in base new; do
    bin="$base"
    side="${BASE_ARGS:-}"
    if [ "$which" = new ]; then
      bin="$new"
      side="${NEW_ARGS:-}"
    fi
    read -r -a side_args <<<"$side"
    actors="$(actors_of "$bin")"
    out=$("$bin" bench fleet --actors "$actors" --warm-up-secs "$warm" --secs "$secs" \
      "${extra[@]}" "${side_args[@]}" --json 2>"$work/$which.log" | tail -n 1) || {
      echo "fleet.sh: $which's bench fleet failed; its log:" >&2
      tail -n 40 "$work/$which.log" >&2
      exit 1
    }
    fleet=$(jq -c '.fleets[0]' <<<"$out")
    echo "$fleet" >>"$work/$which.jsonl"
    printf 'round %s %-4s: %s actor(s), trained %s env steps/s (acted %s), %s updates/s, learner busy %s, transport share %s\n' \
      "$r" "$which" "$actors" "$(r2 .learner_env_steps_per_s "$fleet")" \
      "$(r2 .env_steps_per_s "$fleet")" "$(r2 .updates_per_s "$fleet")" \
      "$(jq -r 'if .learner_busy_share == null then "n/a" else .learner_busy_share*100|round/100 end' <<<"$fleet")" \
      "$(r2 .transport_share "$fleet")"
    # Where the actor's steps went (a binary that exports the time counters).
    jq -r '.per_actor[0].step_shares // empty
      | "    actor step: inference \(.inference*100|round)%, physics \(.physics*100|round)%, labels \(.labels*100|round)%, other env \(.other_env*100|round)%, transport \(.transport*100|round)%"' <<<"$fleet"
  done
done
load_after="$(cut -d ' ' -f 1-3 /proc/loadavg)"
echo "load average after: $load_after"

median() { jq -s "map($1) | sort | if length % 2 == 1 then .[length/2|floor] else (.[length/2-1] + .[length/2]) / 2 end" "$2"; }
rounds_of() { jq -s -c "map($1*100|round/100)" "$2"; }
b_med="$(median .learner_env_steps_per_s "$work/base.jsonl")"
n_med="$(median .learner_env_steps_per_s "$work/new.jsonl")"
jq -n -c --arg cpu "$model" --arg cap "$cap" --argjson rounds "$rounds" \
  --argjson warm "$warm" --argjson secs "$secs" --arg extra "${extra[*]}" \
  --arg base_args "${BASE_ARGS:-}" --arg new_args "${NEW_ARGS:-}" \
  --arg load_before "$load_before" --arg load_after "$load_after" \
  --argjson b "$b_med" --argjson n "$n_med" \
  --argjson b_rounds "$(rounds_of .learner_env_steps_per_s "$work/base.jsonl")" \
  --argjson n_rounds "$(rounds_of .learner_env_steps_per_s "$work/new.jsonl")" \
  --argjson b_updates "$(median .updates_per_s "$work/base.jsonl")" \
  --argjson n_updates "$(median .updates_per_s "$work/new.jsonl")" \
  --argjson b_acted "$(median .env_steps_per_s "$work/base.jsonl")" \
  --argjson n_acted "$(median .env_steps_per_s "$work/new.jsonl")" '{
    cpu: $cpu, onednn_max_cpu_isa: $cap, rounds: $rounds, warm_up_secs: $warm, secs: $secs,
    extra: $extra, base_args: $base_args, new_args: $new_args, load_before: $load_before, load_after: $load_after,
    base_trained_env_steps_per_s: {median: $b, rounds: $b_rounds,
      acted_median: $b_acted, updates_per_s_median: $b_updates},
    new_trained_env_steps_per_s: {median: $n, rounds: $n_rounds,
      acted_median: $n_acted, updates_per_s_median: $n_updates},
    ratio: (if $b > 0 then ($n / $b * 1000 | round / 1000) else null end)
  }'
