#!/usr/bin/env bash
# pickfleet's learner and inference against the PyTorch mirror of the same policy and update
# (ops/bench/torch_mirror.py, or $PEER) at one thread, both on config/bench.toml, alternating rounds: pickfleet, mirror fp32, mirror bf16 autocast, …,
# ROUNDS times (default 3), with OMP_WAIT_POLICY=PASSIVE. Prints every round, then one JSON line
# of medians and ratios: learner = pickfleet / mirror samples/s, inference = mirror ms /
# pickfleet ms (> 1: pickfleet is faster), against each mirror precision and the faster one.
#
# CLOCK=wall (default) times wall-clock seconds, as both benchmarks print them. CLOCK=cpu times
# the CPU seconds of the one computing thread instead (pickfleet reports them; the mirror is run
# with time.perf_counter replaced by time.thread_time): on a machine other work keeps busy this
# leaves out the time the core was given to others. Both use one torch thread, so the thread's
# CPU time is all of the work.
#
# Usage: ops/bench/vs_pytorch.sh [ROUNDS] [-- extra pickfleet args, e.g. --set learner.precision=bf16]
# Environment: PICKFLEET (binary; default $CARGO_TARGET_DIR/release/pickfleet, else
# target/release/pickfleet), PEER (mirror script), BENCH_ITERS (inference iterations, default 5),
# CONFIG (default config/bench.toml), CLOCK (wall or cpu).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
rounds="${1:-3}"
shift || true
[ "${1:-}" = "--" ] && shift
extra=("$@")
# shellcheck source=../scripts/env.sh
source "$repo/ops/scripts/env.sh"
bin="${PICKFLEET:-${CARGO_TARGET_DIR:-$repo/target}/release/pickfleet}"
peer="${PEER:-$repo/ops/bench/torch_mirror.py}"
config="${CONFIG:-$repo/config/bench.toml}"
iters="${BENCH_ITERS:-5}"
clock="${CLOCK:-wall}"
python="$VIRTUAL_ENV/bin/python"
export OMP_WAIT_POLICY=PASSIVE
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

[ -x "$bin" ] || { echo "vs_pytorch: no binary at $bin (cargo build --release -p pickfleet)" >&2; exit 1; }
[ -f "$peer" ] || { echo "vs_pytorch: no mirror at $peer (set PEER)" >&2; exit 1; }
case "$clock" in
  wall) p_sps=.learner_samples_per_s_median; p_ms=.inference_ms_median ;;
  cpu) p_sps=.learner_samples_per_cpu_s_median; p_ms=.inference_cpu_ms_median ;;
  *) echo "vs_pytorch: CLOCK must be wall or cpu, not $clock" >&2; exit 1 ;;
esac

mirror() {
  if [ "$clock" = cpu ]; then
    "$python" -c 'import runpy, sys, time
time.perf_counter = time.thread_time
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")' "$peer" --threads 1 --infer-iters "$iters" \
      --config "$config" "$@"
  else
    "$python" "$peer" --threads 1 --infer-iters "$iters" --config "$config" "$@"
  fi
}

r2() { jq -r "$1*100|round/100" <<<"$2"; }
for r in $(seq 1 "$rounds"); do
  p=$("$bin" train --bench "$iters" --config "$config" --set "checkpoint.dir=$work/ckpt" \
    "${extra[@]}" --json 2>/dev/null | tail -n 1)
  f=$(mirror 2>/dev/null | tail -n 1)
  b=$(mirror --bf16 2>/dev/null | tail -n 1)
  echo "$p" >>"$work/pickfleet.jsonl"
  echo "$f" >>"$work/f32.jsonl"
  echo "$b" >>"$work/bf16.jsonl"
  printf 'round %s (%s): pickfleet %s samples/s %s ms | mirror f32 %s samples/s %s ms | mirror bf16 %s samples/s %s ms\n' \
    "$r" "$clock" "$(r2 "$p_sps" "$p")" "$(r2 "$p_ms" "$p")" \
    "$(r2 .learner_samples_per_s "$f")" "$(r2 .inference_ms_median "$f")" \
    "$(r2 .learner_samples_per_s "$b")" "$(r2 .inference_ms_median "$b")"
done

median() { jq -s "map($1) | sort | if length % 2 == 1 then .[length/2|floor] else (.[length/2-1] + .[length/2]) / 2 end" "$2"; }
jq -n -c --arg clock "$clock" --argjson rounds "$rounds" --arg extra "${extra[*]}" \
  --argjson p_sps "$(median "$p_sps" "$work/pickfleet.jsonl")" \
  --argjson p_ms "$(median "$p_ms" "$work/pickfleet.jsonl")" \
  --argjson f_sps "$(median .learner_samples_per_s "$work/f32.jsonl")" \
  --argjson f_ms "$(median .inference_ms_median "$work/f32.jsonl")" \
  --argjson b_sps "$(median .learner_samples_per_s "$work/bf16.jsonl")" \
  --argjson b_ms "$(median .inference_ms_median "$work/bf16.jsonl")" \
  --slurpfile p <(tail -n 1 "$work/pickfleet.jsonl") '{
    clock: $clock, rounds: $rounds, pickfleet_args: $extra,
    pickfleet_learner_precision: ($p[0].learner_precision // "f32"),
    pickfleet_inference_precision: ($p[0].inference_precision // "f32"),
    pickfleet_samples_per_s: $p_sps, pickfleet_inference_ms: $p_ms,
    mirror_f32_samples_per_s: $f_sps, mirror_f32_inference_ms: $f_ms,
    mirror_bf16_samples_per_s: $b_sps, mirror_bf16_inference_ms: $b_ms,
    learner_ratio_vs_f32: ($p_sps / $f_sps), learner_ratio_vs_bf16: ($p_sps / $b_sps),
    learner_ratio_vs_faster: ($p_sps / ([$f_sps, $b_sps] | max)),
    inference_speedup_vs_f32: ($f_ms / $p_ms), inference_speedup_vs_bf16: ($b_ms / $p_ms),
    inference_speedup_vs_faster: (([$f_ms, $b_ms] | min) / $p_ms)
  }'
