#!/usr/bin/env bash
# Issue 6 in one call on a GPU machine (the last of the calls that carry .gpu/p1..pN: carry the last part,
# .gpu/install.sh and .gpu/warp_cuda_cache.tgz with it), in the repo root:
#   TOTAL=570 MINUTES=7 bash benchmarks/gpu_fix_then_train.sh
# 1. installs the packed wheels (.gpu/install.sh) unless Warp and Newton already import from /tmp/site;
# 2. runs four CUDA tests as a gate: the two of the captured-graph normaliser fix (session 15), PPO's replayed
#    graph against the same step run uncaptured (session 34) and PPO's graph across a checkpoint save (session 35);
# 3. only if all passed and MINUTES > 0: trains kivi for MINUTES (fewer where they would not fit in TOTAL) with
#    the fastest settings (every graph, 1 x 4 estimator update overlapped on a priority stream, no benchmark),
#    through benchmarks/gpu_train_session.sh (which restores .gpu/warp_cuda_cache.tgz and leaves kivi.pt, the curves
#    and the TensorBoard files in $OUT);
# 4. the other CUDA tests while they fit in TOTAL seconds (from the start of this script).
# More training on the same warm machine afterwards: SKIP_BENCH=1 ... MINUTES=8 bash benchmarks/gpu_train_session.sh
# with the settings of step 3 (it resumes from the checkpoint this call left in /tmp/gl/kivi).
# Exit status: 0 if the gate passed (and training, where asked, ended cleanly), 1 otherwise.
set -u
export PYTHONUNBUFFERED=1
t0=$(date +%s); total=${TOTAL:-570}; minutes=${MINUTES:-0}
[[ "$total" =~ ^[0-9]+$ && "$minutes" =~ ^[0-9]+$ ]] || { echo "gpu_fix_then_train.sh: TOTAL and MINUTES must be whole numbers" >&2; exit 2; }
out=${OUT:-/tmp/out}; mkdir -p "$out"
left() { local s=$(( total - ($(date +%s) - t0) )); echo $(( s > 0 ? s : 0 )); }  # seconds of TOTAL left, >= 0
if ! PYTHONPATH=/tmp/site python3 -c "import warp, newton" 2>/dev/null; then
  bash .gpu/install.sh || { echo "gpu_fix_then_train.sh: .gpu/install.sh failed" >&2; exit 3; }
fi
export PYTHONPATH=/tmp/site:$PWD
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/gpu.txt"
echo "installed at $(( $(date +%s) - t0 )) s"
gate="tests/test_graphed_ppo_update.py::test_captured_update_trains_like_rsl_rls_update_on_cuda
tests/test_graphed_call.py::test_captured_policy_step_follows_the_training_on_cuda
tests/test_graphed_ppo_update.py::test_captured_update_replays_the_uncaptured_update_on_cuda
tests/test_graphed_ppo_update.py::test_captured_update_goes_on_after_a_checkpoint_save_on_cuda"
TESTS="$gate" BUDGET=$(left) bash benchmarks/gpu_cuda_tests.sh | tee "$out/cuda_tests_gate.txt"
gate_ok=${PIPESTATUS[0]}
status=1
if [ "$gate_ok" = 0 ]; then
  status=0
  s_left=$(left); fit=$(( (s_left - 150) / 60 ))  # gpu_train_session.sh needs ~2.5 min besides MINUTES (env, outputs)
  [ $fit -lt 0 ] && fit=0
  if [ "$minutes" -gt $fit ]; then
    echo "gpu_fix_then_train.sh: MINUTES=$minutes does not fit in the $s_left s left of TOTAL=$total; training $fit"
    minutes=$fit
  fi
  if [ "$minutes" -gt 0 ]; then
    EST_GRAPH=1 EST_EPOCHS=1 EST_MINI_BATCHES=4 PPO_GRAPH=1 ACT_GRAPH=1 EST_OVERLAP=priority SKIP_BENCH=1 \
      MINUTES=$minutes timeout $(( $(left) - 10 )) bash benchmarks/gpu_train_session.sh || status=1
    echo "training done at $(( $(date +%s) - t0 )) s (status $status)"
  fi
else
  echo "gpu_fix_then_train.sh: the fix's CUDA tests did not pass (logs: $out/cuda_tests/); no training"
fi
rest=$(DRY_RUN=1 bash benchmarks/gpu_cuda_tests.sh | sed -n 's/^would run //p' | grep -vxF "$gate")
[ -n "$rest" ] && TESTS="$rest" BUDGET=$(left) bash benchmarks/gpu_cuda_tests.sh | tee "$out/cuda_tests_rest.txt"
echo "done at $(( $(date +%s) - t0 )) s"
exit $status
