"""Cost of one estimator update (truncated BPTT over the rollout segments) on synthetic rollout data.

    python benchmarks/estimator_update.py [--device cuda] [--num-envs 4096] [--epochs 5] [--mini-batches 2]
        [--compile-step] [--compile-sequence] [--bf16] [--cuda-graph]

The kivi estimator at the env's dimensions (45-d o_t, 10-step history, 2 x 48 x 64 depth, 187-point height scan,
4 x 9 foot scan), a 24-step rollout whose depth changes every 5 steps (10 Hz depth, 50 Hz policy), timed
``EstimatorTrainer.update`` (after one warm-up update) with the distinct-frame CNN encoding and, for comparison,
with the CNN over every step's frames, (``--compile-step``) with the ``torch.compile``-d transformer step,
(``--compile-sequence``) with the whole segment after the CNN compiled as one graph, (``--bf16``) under bfloat16
autocast and (``--cuda-graph``) with every gradient step one captured CUDA graph (``EstimatorTrainCfg.cuda_graph``; with
``--bf16`` also under bfloat16). One JSON object to stdout and ``--out``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import sys
import time
from pathlib import Path
from unittest import mock

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from learning.estimator import Estimator, EstimatorDims, EstimatorTrainCfg  # noqa: E402
from learning.estimator import estimator as estimator_module  # noqa: E402
from learning.estimator.rollout import EstimatorRollout  # noqa: E402
from learning.estimator.trainer import EstimatorTrainer  # noqa: E402
from learning.variants import get_variant  # noqa: E402
from sim.runtime import device_name, emit_json  # noqa: E402  (no Warp import: this benchmark runs without Warp)

DIMS = EstimatorDims(
    obs_dim=45, history_len=10, explicit_group_dim=11, depth_shape=(2, 48, 64), height_scan_dim=187, foot_scan_dim=36
)
GROUPS = {
    "estimator_history": "h",
    "estimator_depth": "d",
    "estimator_explicit": "e",
    "estimator_height_scan": "s",
    "estimator_foot_scan": "f",
    "estimator_next_obs": "p",
}


def synthetic_rollout(n: int, steps: int, depth_period: int, device: str) -> tuple[Estimator, EstimatorRollout]:
    torch.manual_seed(0)
    est = Estimator(get_variant("kivi"), DIMS).to(device).train()
    ro = EstimatorRollout(n, steps, DIMS, GROUPS, est.state_shape, "float16", device)
    ro.history.normal_()
    ro.explicit.normal_()
    ro.next_obs.normal_()
    ro.height_scan.uniform_(-0.5, 0.5)  # type: ignore[union-attr]
    ro.foot_scan.uniform_(-0.5, 0.5)  # type: ignore[union-attr]
    ro.dones.copy_(torch.rand(steps, n, device=device) < 0.005)
    frames = torch.rand(steps // depth_period + 1, n, *DIMS.depth_shape, device=device)  # type: ignore[misc]
    for t in range(steps):
        ro.depth[t].copy_(frames[t // depth_period])  # type: ignore[index]
    with torch.no_grad():  # recorded data, like the rollout's (no autograd path into the estimator)
        ro.initial_state.copy_(est.initial_state(n))  # type: ignore[union-attr]
    return est, ro


def every_frame(encoder, depth):
    """The reference path: the CNN over all T * B frames."""
    return encoder(depth.reshape(-1, *depth.shape[2:]))


def time_update(trainer: EstimatorTrainer, ro: EstimatorRollout, device: str, repeats: int) -> float:
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    trainer.update(ro)  # warm-up (allocator, kernels)
    sync()
    t0 = time.perf_counter()
    for _ in range(repeats):
        trainer.update(ro)
    sync()
    return (time.perf_counter() - t0) / repeats


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--num-envs", type=int, default=None, help="default 4096 on CUDA, 64 on CPU")
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--depth-period", type=int, default=5, help="policy steps per depth frame")
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--mini-batches", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--compile-step",
        action="store_true",
        help="also time the update with EstimatorTrainCfg.compile_scope='step' (compiling is in the warm-up)",
    )
    p.add_argument(
        "--compile-sequence",
        action="store_true",
        help="also time the update with EstimatorTrainCfg.compile_scope='sequence' (the whole segment)",
    )
    p.add_argument(
        "--bf16",
        action="store_true",
        help="also time the update with EstimatorTrainCfg.precision='bfloat16' (with --compile-step: "
        "also compiled + bfloat16)",
    )
    p.add_argument(
        "--cuda-graph",
        action="store_true",
        help="also time the update with EstimatorTrainCfg.cuda_graph (the capture is in the warm-up)",
    )
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    n = args.num_envs or (4096 if args.device.startswith("cuda") else 64)
    if args.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise SystemExit("estimator_update.py: --device cuda but torch sees no GPU")
        torch.cuda.reset_peak_memory_stats()
    name = device_name(args.device)
    est, ro = synthetic_rollout(n, args.steps, args.depth_period, args.device)
    cfg = EstimatorTrainCfg(num_learning_epochs=args.epochs, num_mini_batches=args.mini_batches)
    result = dict(
        device=name,
        num_envs=n,
        steps=args.steps,
        depth_period=args.depth_period,
        epochs=args.epochs,
        mini_batches=args.mini_batches,
    )
    result["update_s"] = time_update(EstimatorTrainer(est, cfg), ro, args.device, args.repeats)
    with mock.patch.object(estimator_module, "encode_distinct_frames", every_frame):
        result["update_every_frame_s"] = time_update(EstimatorTrainer(est, cfg), ro, args.device, args.repeats)

    def variant(key: str, **changes) -> None:
        """Time the update with ``EstimatorTrainCfg`` ``changes`` (a compile happens in the warm-up) as
        ``update_<key>_s``, with ``<key>_warmup_and_timing_s`` and ``speedup_<key>_vs_eager``."""
        t0 = time.perf_counter()
        trainer = EstimatorTrainer(est, dataclasses.replace(cfg, **changes))
        result[f"update_{key}_s"] = time_update(trainer, ro, args.device, args.repeats)
        result[f"{key}_warmup_and_timing_s"] = time.perf_counter() - t0
        result[f"speedup_{key}_vs_eager"] = result["update_s"] / result[f"update_{key}_s"]

    if args.bf16:
        variant("bf16", precision="bfloat16")
    if args.compile_step:
        variant("compiled", compile_scope="step")
        if args.bf16:
            variant("compiled_bf16", compile_scope="step", precision="bfloat16")
    if args.compile_sequence:
        variant("compiled_sequence", compile_scope="sequence")
    if args.cuda_graph:
        # Same training from the same start and seeds: the captured step against the eager one (total loss of
        # 3 updates: the first holds the eager warm-up steps and the capture, the others only replays).
        for key, changes in (("eager", {}), ("cuda_graph", {"cuda_graph": True})):
            trainer = EstimatorTrainer(copy.deepcopy(est), dataclasses.replace(cfg, **changes))
            totals = []
            for u in range(3):
                torch.manual_seed(u)
                torch.cuda.manual_seed_all(u)
                totals.append(trainer.update(ro)["total"])
            result[f"total_loss_3_updates_{key}"] = totals
        variant("cuda_graph", cuda_graph=True)
        if args.bf16:
            variant("cuda_graph_bf16", cuda_graph=True, precision="bfloat16")
    grad_steps = args.epochs * args.mini_batches
    result["grad_step_s"] = result["update_s"] / grad_steps
    result["speedup_vs_every_frame"] = result["update_every_frame_s"] / result["update_s"]
    if args.device.startswith("cuda"):
        result["peak_memory_gb"] = torch.cuda.max_memory_allocated() / 1e9
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
