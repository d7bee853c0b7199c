#!/usr/bin/env bash
# One GPU training session (issue 6), run by the device tool after install.sh, in the repo root:
#   export PYTHONPATH=/tmp/site:$PWD; MINUTES=8 bash benchmarks/gpu_train_session.sh
# 1. profile of one env step (4096 envs, default terrain, sensors) and training throughput (3 iterations);
# 2. trains kivi for MINUTES, resuming from checkpoints/kivi.pt when it exists;
# 3. leaves in $OUT: kivi.pt (the new checkpoint), curves (CSV+PNG from all TensorBoard logs), JSON results.
# Afterwards, here: copy kivi.pt to checkpoints/kivi.pt, the events file into checkpoints/kivi_tb/, and the curves
# to checkpoints/kivi_curves.{csv,png}; commit them (the checkpoint stays < 10 MB).
set -u
export PYTHONUNBUFFERED=1
out=${OUT:-/tmp/out}; mkdir -p "$out"
minutes=${MINUTES:-8}
if [ "${SKIP_BENCH:-0}" != 1 ]; then
  timeout 300 python3 scripts/benchmark.py --device cuda --num-envs 4096 --steps 100 --terrain default --sensors on \
    --profile --train-iterations 3 --out "$out/bench_profile_train.json" > "$out/bench.log" 2>&1
  echo "bench rc=$?"; grep "^|" "$out/bench.log"; tail -c 600 "$out/bench_profile_train.json"
fi
resume=()
[ -f checkpoints/kivi.pt ] && resume=(--resume checkpoints/kivi.pt)
# Iterations are bounded by time: each saves a checkpoint every 20 iterations; the newest one is kept.
timeout $((minutes * 60)) python3 scripts/train.py --num-envs 4096 --max-iterations 100000 --save-interval 20 \
  --log-dir /tmp/gl "${resume[@]}" > "$out/train.log" 2>&1
echo "train rc=$? (124 = stopped by the time budget, as planned)"
last=$(ls -t /tmp/gl/kivi/model_*.pt 2>/dev/null | head -1)
[ -n "$last" ] && cp "$last" "$out/kivi.pt"
# Curves over all sessions: the committed event files of earlier sessions (checkpoints/kivi_tb/) + this one.
mkdir -p /tmp/gl/kivi/previous && cp checkpoints/kivi_tb/* /tmp/gl/kivi/previous/ 2>/dev/null
python3 scripts/training_curves.py --log-dir /tmp/gl/kivi --out "$out/kivi_curves"
cp /tmp/gl/kivi/events.out.tfevents.* "$out/" 2>/dev/null
grep -E "Learning iteration|Mean reward|terrain_level:|Steps per second" "$out/train.log" | tail -12
