#!/usr/bin/env bash
# The CUDA-only tests (named *_on_cuda; skipped on a CPU machine), each in its own Python process, on the GPU machine:
#   export PYTHONPATH=/tmp/site:$PWD; bash benchmarks/gpu_cuda_tests.sh
# One process per test because a failed CUDA graph capture leaves torch's default CUDA generator flagged as
# capturing for the whole process: every later test that draws a random number then fails too ("Offset increment
# outside graph capture", session 13), which hides which test broke. Logs: $OUT/cuda_tests/<test>.log; a summary
# line per test and the count at the end; exit status 1 if any failed. TIMEOUT (s, default 120) per test.
set -u
export PYTHONUNBUFFERED=1
python3 -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)" \
  || { echo "gpu_cuda_tests.sh: torch sees no CUDA device here; these tests only run on a GPU machine" >&2; exit 2; }
out=${OUT:-/tmp/out}/cuda_tests; mkdir -p "$out"
mapfile -t ids < <(grep -n "^def test_.*_on_cuda(" tests/test_*.py | sed -E 's/^([^:]+):[0-9]+:def ([a-z0-9_]+)\(.*/\1::\2/')
[ ${#ids[@]} -gt 0 ] || { echo "gpu_cuda_tests.sh: no *_on_cuda tests found under tests/" >&2; exit 2; }
failed=0
for id in "${ids[@]}"; do
  name=${id##*::}; t0=$(date +%s)
  timeout "${TIMEOUT:-120}" python3 -m pytest -q -p no:cacheprovider --tb=short "$id" > "$out/$name.log" 2>&1
  rc=$?
  if [ $rc = 0 ] && grep -q " skipped" "$out/$name.log"; then failed=$((failed + 1)); echo "SKIPPED $id: $(grep -m1 SKIPPED "$out/$name.log")"
  elif [ $rc = 0 ]; then echo "passed  $id ($(( $(date +%s) - t0 )) s)"
  else failed=$((failed + 1)); echo "FAILED  $id (rc $rc): $(grep -E '^E ' "$out/$name.log" | head -1)"; fi
done
echo "$(( ${#ids[@]} - failed )) passed, $failed failed or skipped of ${#ids[@]} CUDA tests"
[ $failed = 0 ]
