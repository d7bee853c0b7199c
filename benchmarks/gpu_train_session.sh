#!/usr/bin/env bash
# One GPU training session (issue 6), run by the device tool after install.sh, in the repo root:
#   export PYTHONPATH=/tmp/site:$PWD; MINUTES=8 bash benchmarks/gpu_train_session.sh
# 1. (unless SKIP_BENCH=1) the estimator update alone (unless EST_BENCH=0), a profile of one env step (4096 envs,
#    default terrain, sensors) with training throughput (3 iterations), (CAPS=1:) stepping with solver caps 4 / 6,
#    stepping runs (STEP_RUNS, default k1pipe k4 k4pipe: every substep with the legs through Newton's pipeline
#    instead of the closed-form leg kernel (SimCfg.leg_collider), one collision pass per policy step with the
#    default gaps (feet 0.035 m, the rest 0.005 m), the same with the legs through the pipeline; also k4gap005 (every
#    gap at 0.005 m), k4gap02 (every gap at 0.02 m), k4spec (speculative contacts), other (the other collision
#    pipeline), k4noreduce), each with its physics split (--physics-breakdown:
#    collision passes vs the rest, triangle pairs, the heaviest CUDA kernels) and stepping with the committed
#    policy's actions (--policy-checkpoint: the walking state); then training throughput (TRAIN_MODES, default
#    priority priority@4; also sync, nancheck: rsl-rl's per-step NaN check, plain: overlapped on the default
#    streams; mode@k at --collision-interval k; bench_train_<mode>[_k<k>].json);
# 2. trains kivi for MINUTES (0: none), resuming from /tmp/gl/kivi (earlier call, same machine) or checkpoints/kivi.pt;
#    DISTRIBUTED=1 runs it through `torchrun --nproc-per-node 1 ... --distributed` (issue 8), plain if that fails;
# 3. leaves in $OUT: warp_cuda_cache.tgz (see below), kivi.pt (the new checkpoint), kivi_curves.{csv,png} (all
#    sessions), kivi_tb_new.tgz (this session's TensorBoard files), bench.tgz (estimator_update.jsonl,
#    bench_profile_train.json, [bench_caps_4_6.json,] bench_collision_<other>.json,
#    bench_collision_newton_interval4[_gap005|_gap02|_speculative|_noreduce].json, bench.log; the JSON files are also copied to $OUT as soon as
#    they exist), train.log.
# Afterwards, here: copy kivi.pt to checkpoints/kivi.pt, unpack kivi_tb_new.tgz into checkpoints/kivi_tb/, copy the
# curves to checkpoints/kivi_curves.{csv,png}; commit them (the checkpoint stays < 10 MB).
set -u
export PYTHONUNBUFFERED=1
out=${OUT:-/tmp/out}; mkdir -p "$out"
minutes=${MINUTES:-8}
# Estimator update size (passes x env mini-batches per rollout), the same for the benchmark and the training.
# EST_COMPILE=1 (or =step): torch.compile the transformer step (H100, estimator update alone: 0.66 -> 0.51-0.55 s;
# session 4 trained 440 iterations with it on an H200; 24 s of compilation on the first update of every call);
# EST_COMPILE=sequence: the whole segment after the depth CNN as one compiled graph (EstimatorTrainCfg.compile_scope).
est=(--estimator-epochs "${EST_EPOCHS:-5}" --estimator-mini-batches "${EST_MINI_BATCHES:-1}")
case "${EST_COMPILE:-0}" in 1|step) est+=(--estimator-compile step);; sequence) est+=(--estimator-compile sequence);; esac
# EST_BF16=1: the estimator update's forward pass under bfloat16 autocast (EstimatorTrainCfg.precision).
[ "${EST_BF16:-0}" = 1 ] && est+=(--estimator-bf16)
# EST_GRAPH=1: every estimator gradient step one captured CUDA graph (EstimatorTrainCfg.cuda_graph; not with EST_COMPILE).
[ "${EST_GRAPH:-0}" = 1 ] && est+=(--estimator-cuda-graph)
# EST_OVERLAP=1 (or =plain): the estimator update in the background during the next rollout
# (EstimatorTrainCfg.overlap; session 6: +7 % in training); EST_OVERLAP=priority: with the rollout on a
# highest-priority CUDA stream (EstimatorTrainCfg.overlap_priority).
overlap=()
# PPO_GRAPH=1: every PPO mini-batch step one captured CUDA graph (train.py --ppo-cuda-graph; session 12: PPO's update
# 0.23 -> 0.08 s per iteration at 4096 envs on an H100).
ppo=(); [ "${PPO_GRAPH:-0}" = 1 ] && ppo=(--ppo-cuda-graph)
# ACT_GRAPH=1: the rollout's policy step one captured CUDA graph (train.py --act-cuda-graph).
[ "${ACT_GRAPH:-0}" = 1 ] && ppo+=(--act-cuda-graph)
case "${EST_OVERLAP:-0}" in 1|plain) overlap=(--estimator-overlap plain);; priority) overlap=(--estimator-overlap priority);; esac
sync_est=("${est[@]}")  # the estimator settings without EST_OVERLAP (the benchmark's training modes add their own)
est+=(${overlap[@]+"${overlap[@]}"})
# COLLISION=mujoco|newton: SimCfg.collision for the profile benchmark and the training (default: SimCfg's, newton:
# Newton's CollisionPipeline; session 5 trained 520 iterations with it on an H100, no diverged worlds).
# COLLISION_INTERVAL=k: SimCfg.collision_interval (one Newton collision pass every k substeps; 2-core CPU, 64 standing
# robots: 925 -> 1,983 env-steps/s of bare physics at k = 4).
coll=(); [ -n "${COLLISION:-}" ] && coll=(--collision "$COLLISION")
[ -n "${COLLISION_INTERVAL:-}" ] && coll+=(--collision-interval "$COLLISION_INTERVAL")
# Warp's CUDA kernel cache: the first compile of the env takes 3-4 min on a fresh machine. .gpu/warp_cuda_cache.tgz
# (git-ignored; built without a GPU by benchmarks/warp_cuda_cache.py, or the $OUT/warp_cuda_cache.tgz an earlier
# call returned), carried with the install call, is restored before anything compiles (modules that differ
# recompile; Warp's "(cached)" / "(compiled)" load lines in bench.log / train.log show which).
cache=$(python3 -c "import warp as wp; wp.config.quiet = True; wp.init(); print(wp.config.kernel_cache_dir)" | tail -1)
if [ -f .gpu/warp_cuda_cache.tgz ]; then
  mkdir -p "$cache" && tar xzf .gpu/warp_cuda_cache.tgz -C "$cache" && echo "restored Warp CUDA cache into $cache"
fi
mkdir -p "$cache"; touch /tmp/cache_marker
save_cache() {  # written as soon as the kernels are built, so a call cut short later still returns it
  echo "Warp modules compiled on this machine: $(find "$cache" -name "*.cubin" -newer /tmp/cache_marker | wc -l)," \
    "restored from the archive: $(find "$cache" -name "*.cubin" ! -newer /tmp/cache_marker | wc -l)"
  (cd "$cache" && find . \( -name "*.cubin" -o -name "*.ptx" -o -name "*.meta" \) | tar czf "$out/warp_cuda_cache.tgz" -T -)
  echo "Warp CUDA cache: $(du -h "$out/warp_cuda_cache.tgz" | cut -f1) (keep as .gpu/warp_cuda_cache.tgz for the next session)"
}
if [ "${SKIP_BENCH:-0}" != 1 ]; then
  b=/tmp/bench; mkdir -p $b
  # The estimator update alone (no env, about a minute): distinct-frame CNN vs every frame vs compiled step
  # (EST_BENCH_SEQUENCE=1: also the compiled segment, +2.5 min of compilation; EST_BENCH_BF16=1: also bf16).
  # Copied to $OUT at once, so a call cut short later keeps it.
  # EST_BENCH_GRAPH=1: also the captured CUDA-graph step (and its losses against eager); EST_BENCH_COMPILE=0: without
  # the compiled step (24 s of compilation).
  extra=(); [ "${EST_BENCH_BF16:-0}" = 1 ] && extra=(--bf16)
  [ "${EST_BENCH_SEQUENCE:-0}" = 1 ] && extra+=(--compile-sequence)
  [ "${EST_BENCH_GRAPH:-0}" = 1 ] && extra+=(--cuda-graph)
  [ "${EST_BENCH_COMPILE:-1}" = 1 ] && extra+=(--compile-step)
  # EST_BENCH=0 skips it (measured in sessions 3-5; the training iterations below time the update too).
  [ "${EST_BENCH:-1}" = 0 ] && EST_BENCH_MINI_BATCHES=""
  for mb in ${EST_BENCH_MINI_BATCHES-1}; do
    timeout 240 python3 benchmarks/estimator_update.py --device cuda --num-envs 4096 --epochs "${EST_EPOCHS:-5}" \
      --mini-batches $mb ${extra[@]+"${extra[@]}"} >> $b/estimator_update.jsonl 2>> $b/bench.log
  done
  [ -s $b/estimator_update.jsonl ] && cat $b/estimator_update.jsonl && cp $b/estimator_update.jsonl "$out/"
  timeout 300 python3 scripts/benchmark.py --device cuda --num-envs 4096 --steps 100 --terrain default --sensors on \
    --profile --physics-breakdown --train-iterations 3 "${est[@]}" ${coll[@]+"${coll[@]}"} --out $b/bench_profile_train.json >> $b/bench.log 2>&1
  echo "bench rc=$?"; grep "^|" $b/bench.log; tail -c 600 $b/bench_profile_train.json
  cp $b/bench_profile_train.json "$out/" 2>/dev/null; save_cache
  if [ "${CAPS:-0}" = 1 ]; then
    # MuJoCo-Warp's iteration caps 4 / 6 instead of 10 / 10 (stepping only; kernels are cached by now; session 3: +9 %).
    timeout 150 python3 scripts/benchmark.py --device cuda --num-envs 4096 --steps 100 --terrain default --sensors on \
      --train-iterations 0 --solver-iterations 4 --ls-iterations 6 --out $b/bench_caps_4_6.json >> $b/bench.log 2>&1
    echo "caps 4/6 rc=$?"; tail -c 400 $b/bench_caps_4_6.json
  fi
  # Stepping only, before the training runs, with physics breakdowns; STEP_RUNS picks among: other (the other
  # collision pipeline: MuJoCo-Warp's unless COLLISION=mujoco was profiled above), k4 (Newton's pipeline, one
  # collision pass per policy step, SimCfg.collision_interval = 4: feet at a 0.035 m contact gap, the rest at 0.005 m), k4gap005 (every gap at 0.005 m,
  # as session 7 trained), k4gap02 (every gap at 0.02 m), k4spec (every gap at 0.005 m with Newton's speculative
  # contacts up to 0.03 m), k4noreduce (k4 without Newton's per-pair contact reduction); k1pipe / k4pipe: the feet
  # and shanks through Newton's pipeline (SimCfg.leg_collider = "pipeline") at k = 1 / 4.
  for run in ${STEP_RUNS:-k1pipe k4 k4pipe}; do
    case $run in
      k1pipe) args=(--collision newton --leg-collider pipeline); name=collision_newton_pipeline_feet;;
      k4pipe) args=(--collision newton --collision-interval 4 --leg-collider pipeline)
              name=collision_newton_interval4_pipeline_feet;;
      other) other=mujoco; [ "${COLLISION:-newton}" = mujoco ] && other=newton
             args=(--collision $other); name=collision_$other;;
      k4) args=(--collision newton --collision-interval 4); name=collision_newton_interval4;;
      k4gap005) args=(--collision newton --collision-interval 4 --foot-contact-gap 0.005)
                name=collision_newton_interval4_gap005;;
      k4gap02) args=(--collision newton --collision-interval 4 --contact-gap 0.02 --foot-contact-gap 0.02)
               name=collision_newton_interval4_gap02;;
      k4spec) args=(--collision newton --collision-interval 4 --foot-contact-gap 0.005 --speculative-gap-max 0.03)
              name=collision_newton_interval4_speculative;;
      k4noreduce) args=(--collision newton --collision-interval 4 --contact-reduction off)
                  name=collision_newton_interval4_noreduce;;
      *) echo "unknown STEP_RUNS entry $run"; continue;;
    esac
    timeout 200 python3 scripts/benchmark.py --device cuda --num-envs 4096 --steps 100 --terrain default --sensors on \
      --train-iterations 0 --physics-breakdown --policy-checkpoint checkpoints/kivi.pt "${args[@]}" \
      --out $b/bench_$name.json >> $b/bench.log 2>&1
    echo "stepping ($run) rc=$?"; tail -c 400 $b/bench_$name.json; cp $b/bench_$name.json "$out/" 2>/dev/null
  done
  # Training throughput, 5 timed iterations each, kernels cached by now: TRAIN_MODES entries as read by
  # benchmarks/train_modes.sh (synchronous, with rsl-rl's per-step NaN check, overlapped on the default streams or with
  # the rollout on a high-priority stream; +graph, +ppo, +act, @k and EPOCHSxMINI_BATCHES: variants). The default runs the
  # training configurations in use (all four modes ran in session 7).
  source "$(dirname "$0")/train_modes.sh"
  SYNC_EST=("${sync_est[@]}")
  for spec in ${TRAIN_MODES:-priority priority@4}; do
    train_mode "$spec" || continue
    timeout 200 "${TRAIN_BENCH[@]}" --train-iterations 5 "${TM_ARGS[@]}" ${coll[@]+"${coll[@]}"} --out $b/bench_train_$TM_NAME.json >> $b/bench.log 2>&1
    echo "train ($spec) rc=$?"; tail -c 700 $b/bench_train_$TM_NAME.json; cp $b/bench_train_$TM_NAME.json "$out/" 2>/dev/null
  done
  (cd $b && tar czf "$out/bench.tgz" *)
  save_cache
fi
if [ "$minutes" = 0 ]; then echo "MINUTES=0: benchmark only, no training"; exit 0; fi
# Resume from this machine's newest checkpoint (an earlier call on the same warm machine), else the committed one.
resume=()
newest=$(ls -t /tmp/gl/kivi/model_*.pt 2>/dev/null | head -1)
if [ -n "$newest" ]; then resume=(--resume "$newest")
elif [ -f checkpoints/kivi.pt ]; then resume=(--resume checkpoints/kivi.pt); fi
echo "resume: ${resume[*]:-none}"
# Iterations are bounded by time: chunks of 20 iterations, each ending with a checkpoint, while they fit in
# MINUTES (train.py --max-minutes, counted from the end of the env build); `timeout` is only the safety net, with
# room for the build (a fresh machine compiles the kernels for ~4 min when SKIP_BENCH=1). The newest checkpoint is kept.
train_args=(--num-envs 4096 --max-iterations 100000 --save-interval 20 "${est[@]}" ${ppo[@]+"${ppo[@]}"} ${coll[@]+"${coll[@]}"} --log-dir /tmp/gl)
if [ "${DISTRIBUTED:-0}" = 1 ]; then
  # Issue 8 on a one-GPU machine: the same run through torchrun (one process, NCCL, rank-0 logging/checkpoints).
  # Should it fail, the plain run takes the time that is left (the kernels are compiled by then).
  t_start=$(date +%s)
  timeout $((minutes * 60 + 360)) python3 -m torch.distributed.run --standalone --nproc-per-node 1 \
    scripts/train.py --distributed "${train_args[@]}" --max-minutes "$minutes" "${resume[@]}" > "$out/train.log" 2>&1
  rc=$?; echo "torchrun --nproc-per-node 1 rc=$rc"
  if [ $rc != 0 ]; then
    left=$(( minutes * 60 + 300 - ($(date +%s) - t_start) ))  # what the run had left, the build counted as ~300 s
    grep -E "Error|error" "$out/train.log" | tail -5
    newest=$(ls -t /tmp/gl/kivi/model_*.pt 2>/dev/null | head -1); [ -n "$newest" ] && resume=(--resume "$newest")
    if [ $left -gt 60 ]; then
      # A failure inside torch.compile (dynamo / inductor) would fail the plain run too: that one runs eager.
      if grep -qiE "dynamo|inductor" "$out/train.log"; then
        eager=(); skip=0  # drop --estimator-compile and its value
        for a in "${train_args[@]}"; do
          if [ $skip = 1 ]; then skip=0; elif [ "$a" = --estimator-compile ]; then skip=1; else eager+=("$a"); fi
        done
        train_args=("${eager[@]}"); echo "plain run without --estimator-compile"
      fi
      mv "$out/train.log" /tmp/train_torchrun.log
      timeout $((left + 120)) python3 scripts/train.py "${train_args[@]}" --max-minutes "$(( left / 60 ))" \
        "${resume[@]}" > "$out/train.log" 2>&1
      echo "plain train rc=$?"
    fi
  fi
else
  timeout $((minutes * 60 + 360)) python3 scripts/train.py "${train_args[@]}" --max-minutes "$minutes" "${resume[@]}" \
    > "$out/train.log" 2>&1
  echo "train rc=$?"
fi
last=$(ls -t /tmp/gl/kivi/model_*.pt 2>/dev/null | head -1)
[ -n "$last" ] && cp "$last" "$out/kivi.pt"
# Curves over all sessions: the committed event files of earlier sessions (checkpoints/kivi_tb/) + this one.
mkdir -p /tmp/gl/kivi/previous && cp checkpoints/kivi_tb/* /tmp/gl/kivi/previous/ 2>/dev/null
python3 scripts/training_curves.py --log-dir /tmp/gl/kivi --out "$out/kivi_curves"
# One archive for this session's event files (one per chunk): the device returns only a few files per call.
(cd /tmp/gl/kivi && tar czf "$out/kivi_tb_new.tgz" events.out.tfevents.* 2>/dev/null)
grep -E "Learning iteration|Mean reward|terrain_level:|Steps per second" "$out/train.log" | tail -12
save_cache
