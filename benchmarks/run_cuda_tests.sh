#!/usr/bin/env bash
# The CUDA-only tests (named *_on_cuda; skipped on a CPU machine), each in its own Python process, on a GPU machine:
#   bash benchmarks/run_cuda_tests.sh        (docs/OFFLINE_GPU_HOST.md: on a GPU host without network access)
# One process per test because a failed CUDA graph capture leaves torch's default CUDA generator flagged as
# capturing for the whole process: every later test that draws a random number then fails too ("Offset increment
# outside graph capture", seen on an H100 on 2026-12-15), which hides which test broke. Logs:
# $OUT/cuda_tests/<test>.log; a summary line per test and the count at the end; exit status 1 if any failed.
# TIMEOUT (s, default 120) per test.
# ONLY_IMPORTABLE=1: only the tests whose module imports here (the others are listed as not run, with the missing
# module): on a GPU machine with torch and rsl-rl-lib but without Warp and Newton, the tests that need torch + rsl-rl
# alone. DRY_RUN=1: print the tests it would run and exit (no GPU needed). TESTS="file::test ...": only these, in
# this order (an id that is not a CUDA test is refused, exit 2). BUDGET=s: the whole run's seconds; a test is not
# started with less than 30 s left (listed as not run, counted as failed).
set -u
export PYTHONUNBUFFERED=1
mapfile -t ids < <(grep -n "^def test_.*_on_cuda(" tests/test_*.py | sed -E 's/^([^:]+):[0-9]+:def ([a-z0-9_]+)\(.*/\1::\2/')
[ ${#ids[@]} -gt 0 ] || { echo "run_cuda_tests.sh: no *_on_cuda tests found under tests/" >&2; exit 2; }
[[ "${BUDGET:-0}" =~ ^[0-9]+$ ]] || { echo "run_cuda_tests.sh: BUDGET=$BUDGET is not a whole number of seconds" >&2; exit 2; }
if [ -n "${TESTS:-}" ]; then
  for id in $TESTS; do
    [[ " ${ids[*]} " == *" $id "* ]] || { echo "run_cuda_tests.sh: TESTS names $id, not a CUDA test (tests/*::*_on_cuda)" >&2; exit 2; }
  done
  mapfile -t ids < <(printf '%s\n' $TESTS)
fi
missing_module() {  # tests/test_x.py -> "No module named '...'" where it does not import (after conftest), else ""
  python3 -c "import importlib, sys; sys.path[:0] = ['.', 'tests']; import conftest
importlib.import_module(sys.argv[1])" "$(basename "$1" .py)" 2>&1 | tail -1 | grep -oE "No module named '[^']+'"
}
not_run=0
if [ "${ONLY_IMPORTABLE:-0}" = 1 ]; then
  declare -A missing; keep=()
  for id in "${ids[@]}"; do
    f=${id%%::*}; [ -v "missing[$f]" ] || missing[$f]=$(missing_module "$f")
    if [ -z "${missing[$f]}" ]; then keep+=("$id")
    else echo "NOT RUN $id: its module does not import here (${missing[$f]})"; not_run=$((not_run + 1)); fi
  done
  ids=(${keep[@]+"${keep[@]}"})
fi
if [ "${DRY_RUN:-0}" = 1 ]; then printf 'would run %s\n' ${ids[@]+"${ids[@]}"}; exit 0; fi
python3 -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)" \
  || { echo "run_cuda_tests.sh: torch sees no CUDA device here; these tests only run on a GPU machine" >&2; exit 2; }
out=${OUT:-/tmp/out}/cuda_tests; mkdir -p "$out"
failed=0; start=$(date +%s)
for id in "${ids[@]}"; do
  name=${id##*::}; t0=$(date +%s); limit=${TIMEOUT:-120}
  if [ -n "${BUDGET:-}" ]; then
    left=$(( BUDGET - (t0 - start) ))
    if [ $left -lt 30 ]; then failed=$((failed + 1)); echo "not run (BUDGET=$BUDGET s spent) $id"; continue; fi
    [ $left -lt "$limit" ] && limit=$left
  fi
  timeout "$limit" python3 -m pytest -q -rs -p no:cacheprovider --tb=short "$id" > "$out/$name.log" 2>&1
  rc=$?
  if [ $rc = 0 ] && grep -q " skipped" "$out/$name.log"; then failed=$((failed + 1)); echo "SKIPPED $id: $(grep -m1 SKIPPED "$out/$name.log")"
  elif [ $rc = 0 ]; then echo "passed  $id ($(( $(date +%s) - t0 )) s)"
  else failed=$((failed + 1)); echo "FAILED  $id (rc $rc): $(grep -E '^E ' "$out/$name.log" | head -1)"; fi
done
echo "$(( ${#ids[@]} - failed )) passed, $failed failed or skipped of ${#ids[@]} CUDA tests run" \
  "($not_run not run: their modules do not import here)"
[ $failed = 0 ]
