#!/usr/bin/env bash
# Env/sensor throughput on the GPU machine; each result is one JSON line in $OUT/bench.jsonl.
# Usage (device tool, after install): bash benchmarks/gpu_env_bench.sh
set -u
export PYTHONUNBUFFERED=1
out=${OUT:-/tmp/out}; mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
run() {  # run NAME ARGS...
  local name=$1; shift
  echo "=== $name: $*"
  local t0=$(date +%s)
  timeout ${BENCH_TIMEOUT:-150} python3 scripts/benchmark.py --device cuda "$@" --out "$out/$name.json" > "$out/$name.log" 2>&1
  echo "rc=$? $(( $(date +%s) - t0 ))s"; tail -1 "$out/$name.json" 2>/dev/null || tail -5 "$out/$name.log"
  cat "$out/$name.json" >> "$out/bench.jsonl" 2>/dev/null
}
run flat_4096_nosens --num-envs 4096 --steps 200 --terrain flat --sensors off
echo "=== train smoke (CUDA path): 256 envs, 2 iterations"
timeout 200 python3 scripts/train.py --num-envs 256 --max-iterations 2 --terrain small --log-dir /tmp/smoke > "$out/train_smoke.log" 2>&1
echo "rc=$?"; grep -E "Steps per second|Mean reward|done|Error|error" "$out/train_smoke.log" | tail -8
run flat_4096_sens --num-envs 4096 --steps 200 --terrain flat --sensors on
run default_4096_sens --num-envs 4096 --steps 200 --terrain default --sensors on
run default_4096_nosens --num-envs 4096 --steps 200 --terrain default --sensors off
run flat_16384_nosens --num-envs 16384 --steps 100 --terrain flat --sensors off
run default_16384_sens --num-envs 16384 --steps 100 --terrain default --sensors on
ls -la "$out"
echo "=== ray-cast backends on the default terrain, 4096 envs"
timeout 240 python3 - > "$out/raycast_backends.json" 2> "$out/raycast_backends.log" <<'PY'
import json, warp as wp
wp.config.quiet = True
from terrains import TerrainCfg, generate_terrain
from sim.raycast_depth import RaycastScene, measure_sensor_throughput
terrain = generate_terrain(TerrainCfg())
scene = RaycastScene.from_terrain(terrain, device="cuda")
res = {}
for backend in ("heightfield", "mesh"):
    res[backend] = measure_sensor_throughput(scene, 4096, "cuda", iters=50, backend=backend)
print(json.dumps(res))
PY
echo "rc=$?"; cat "$out/raycast_backends.json"; tail -3 "$out/raycast_backends.log"
