#!/usr/bin/env bash
# Issue 6's training target in one short GPU call, after install.sh, in the repo root:
#   export PYTHONPATH=/tmp/site:$PWD; bash benchmarks/gpu_fast_train_bench.sh
# Times full training (4096 envs, default terrain, all sensors) in the fastest settings, FAST_MODES (specs of
# benchmarks/train_modes.sh; default: the 1 x 4 graphed estimator update overlapped on a priority stream with PPO's
# update graphed, with and without the act graph), TRAIN_ITERATIONS (default 30) timed iterations each: enough that
# the last background update's rest (estimator_tail_s, paid once per run) is a small share of
# train_env_steps_per_s; train_steady_env_steps_per_s leaves it out. Then (CUDA_TESTS=1, the default)
# benchmarks/gpu_cuda_tests.sh. Results: $OUT/bench_train_<name>.json, $OUT/fast_bench.log, one summary line per mode.
# DEADLINE (s since the start, default 540): no benchmark starts after it, and none runs past it.
# DRY_RUN=1 prints the benchmark commands and exits (no GPU needed). Exit 1 for a malformed FAST_MODES,
# TRAIN_ITERATIONS or DEADLINE, 2 without CUDA.
set -u
export PYTHONUNBUFFERED=1
t0=$(date +%s); deadline=${DEADLINE:-540}; out=${OUT:-/tmp/out}; iterations=${TRAIN_ITERATIONS:-30}
[[ $iterations =~ ^[1-9][0-9]*$ ]] || { echo "gpu_fast_train_bench.sh: TRAIN_ITERATIONS '$iterations' is not a positive integer" >&2; exit 1; }
[[ $deadline =~ ^[1-9][0-9]*$ ]] || { echo "gpu_fast_train_bench.sh: DEADLINE '$deadline' is not a positive integer (seconds)" >&2; exit 1; }
source "$(dirname "$0")/train_modes.sh"
SYNC_EST=(--estimator-epochs 5 --estimator-mini-batches 1)
specs=(${FAST_MODES:-1x4:priority+graph+ppo+act 1x4:priority+graph+ppo})
for spec in "${specs[@]}"; do train_mode "$spec" || exit 1; done  # every spec checked before any GPU time
bench_cmd() {  # SPEC -> CMD (the benchmark's command line) and TM_NAME
  train_mode "$1"
  CMD=("${TRAIN_BENCH[@]}" --train-iterations "$iterations" "${TM_ARGS[@]}" --out "$out/bench_train_$TM_NAME.json")
}
if [ "${DRY_RUN:-0}" = 1 ]; then
  for spec in "${specs[@]}"; do bench_cmd "$spec"; echo "${CMD[*]}"; done
  exit 0
fi
python3 -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)" \
  || { echo "gpu_fast_train_bench.sh: torch sees no CUDA device here; this benchmark only runs on a GPU machine" >&2; exit 2; }
mkdir -p "$out"
for spec in "${specs[@]}"; do
  bench_cmd "$spec"
  left=$(( deadline - ($(date +%s) - t0) ))
  [ $left -lt 60 ] && { echo "skipped $TM_NAME: ${left} s left before DEADLINE"; continue; }
  timeout $left "${CMD[@]}" >> "$out/fast_bench.log" 2>&1
  echo "$TM_NAME rc=$? at $(( $(date +%s) - t0 )) s"
  python3 - "$out/bench_train_$TM_NAME.json" <<'PY'
import json, sys
try:
    d = json.load(open(sys.argv[1]))
except (OSError, ValueError) as e:
    sys.exit(f"  no result: {e}")
keys = ("device", "train_env_steps_per_s", "train_steady_env_steps_per_s", "rollout_env_steps_per_s",
        "env_steps_per_s", "physics_only_env_steps_per_s", "iteration_parts_s", "peak_memory_mb", "act_cuda_graph")
print(" ", {k: d.get(k) for k in keys})
PY
done
[ "${CUDA_TESTS:-1}" = 1 ] && TIMEOUT=60 bash "$(dirname "$0")/gpu_cuda_tests.sh"
echo "done at $(( $(date +%s) - t0 )) s"
