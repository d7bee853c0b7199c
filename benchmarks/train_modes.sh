# The training modes of benchmarks/gpu_train_session.sh (TRAIN_MODES entries) as scripts/benchmark.py arguments.
# Sourced by the session script; tests/test_train_modes.py checks it on CPU, so a typo costs no GPU call.
#
# train_mode SPEC sets TM_NAME (the result is bench_train_$TM_NAME.json) and the array TM_ARGS (estimator, overlap,
# CUDA-graph, PPO-graph and collision-interval arguments) from the estimator settings in the array SYNC_EST.
# SPEC: [EPOCHSxMINI_BATCHES:]MODE[+graph][+ppo][+act][@k]
#   MODE      sync (synchronous update), nancheck (the same with rsl-rl's per-step NaN check and its host syncs),
#             plain (update overlapped with the next rollout), priority (the same, rollout on a high-priority stream)
#   +graph    the estimator's CUDA-graph gradient step (--estimator-cuda-graph)
#   +ppo      PPO's mini-batch steps as captured CUDA graphs (--ppo-cuda-graph)
#   +act      the rollout's policy step as a captured CUDA graph (--act-cuda-graph)
#   @k        one Newton collision pass every k substeps (--collision-interval k)
#   EPOCHSxMINI_BATCHES:  other estimator epochs / mini-batches than SYNC_EST's, e.g. 1x4:priority+graph
# Returns 1 (with a message on stderr) for a malformed SPEC.
#
# TRAIN_BENCH: the training-throughput benchmark the modes run in (4096 envs, default terrain, all sensors, 50
# stepping steps); callers add --train-iterations, TM_ARGS and --out.
TRAIN_BENCH=(python3 scripts/benchmark.py --device cuda --num-envs 4096 --steps 50 --terrain default --sensors on)
train_mode() {
  local spec=$1 est_name="" em="" prev="" a mode graph_name="" ppo_name="" act_name="" pass
  local -a run_est=("${SYNC_EST[@]}") ov=() gr=() pg=() ag=() ki=()
  case $spec in
    *:*)
      em=${spec%%:*}; spec=${spec#*:}
      if ! [[ $em =~ ^[1-9][0-9]*x[1-9][0-9]*$ ]]; then
        echo "train_mode: '$em' in '$1' is not EPOCHSxMINI_BATCHES (e.g. 1x4)" >&2; return 1
      fi
      est_name=_e$em; run_est=()
      for a in "${SYNC_EST[@]}"; do  # the same settings with the epochs and mini-batches replaced
        case $prev in --estimator-epochs) a=${em%x*};; --estimator-mini-batches) a=${em#*x};; esac
        run_est+=("$a"); prev=$a
      done;;
  esac
  mode=${spec%@*}
  for pass in 1 2 3; do  # +graph, +ppo and +act in any order
    case $mode in
      *+graph) mode=${mode%+graph}; gr=(--estimator-cuda-graph); graph_name=_graph;;
      *+ppo) mode=${mode%+ppo}; pg=(--ppo-cuda-graph); ppo_name=_ppo;;
      *+act) mode=${mode%+act}; ag=(--act-cuda-graph); act_name=_act;;
    esac
  done
  case $mode in
    sync) ;;
    nancheck) ov=(--per-step-nan-check);;
    plain|priority) ov=(--estimator-overlap "$mode");;
    *) echo "train_mode: unknown mode '$mode' in '$1' (sync, nancheck, plain, priority)" >&2; return 1;;
  esac
  TM_NAME=$mode$graph_name$ppo_name$act_name$est_name
  if [ "$spec" != "${spec%@*}" ]; then
    if ! [[ ${spec#*@} =~ ^[1-9][0-9]*$ ]]; then
      echo "train_mode: collision interval '${spec#*@}' in '$1' is not a positive integer" >&2; return 1
    fi
    ki=(--collision-interval "${spec#*@}"); TM_NAME=${TM_NAME}_k${spec#*@}
  fi
  TM_ARGS=(${run_est[@]+"${run_est[@]}"} ${ov[@]+"${ov[@]}"} ${gr[@]+"${gr[@]}"} ${pg[@]+"${pg[@]}"} ${ag[@]+"${ag[@]}"} ${ki[@]+"${ki[@]}"})
}
