"""Multi-GPU scaling of KiVi training: env-steps/s of PPO + estimator training at 1, 2, 4 ... GPUs via torchrun.

    python scripts/benchmark_scaling.py                                  # GPU machine: 1, 2, 4 GPUs x 4096 envs
    python scripts/benchmark_scaling.py --gpus 1 2 4 8 --num-envs 4096 --variant kivi --terrain default
    python scripts/benchmark_scaling.py --device cpu                     # CPU smoke size: 1, 2 processes, gloo

For each world size N it launches ``torchrun --standalone --nproc-per-node N`` on this script in worker mode: every
rank builds its own env (``--num-envs`` per rank, as ``scripts/train.py --distributed``) and a KiViRunner without
logging, runs ``--warmup`` iterations (kernel compilation, CUDA graph capture, allocator), then times
``--iterations`` iterations between barriers. Result (also printed as the last stdout line): one JSON object with,
per world size, ``env_steps_per_s`` (all ranks), ``env_steps_per_s_per_gpu``, ``scaling_efficiency``
(vs N = 1, weak scaling: fixed envs per GPU), mean ``collection_s`` / ``learning_s`` per iteration (rank 0);
written to ``--out`` (default ``benchmarks/results/scaling_<device>_<time>.json``). World sizes above the visible
GPU count are reported as skipped. On the CPU all ranks share the cores (gloo): the numbers test the code path,
not the scaling.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

import sim  # noqa: E402,F401  (thread policy before torch)
from learning.safe_load import OneLineArgumentParser  # noqa: E402
from learning.variants import add_variant_arg  # noqa: E402
from sim.runtime import device_name, quiet_warp  # noqa: E402
from sim.task import add_sim_args  # noqa: E402


def build_parser() -> OneLineArgumentParser:
    p = OneLineArgumentParser(prog="benchmark_scaling.py", description=__doc__.splitlines()[0])
    add_sim_args(
        p,
        num_envs_help="4096 per rank on CUDA, 4 on the CPU",
        terrain=None,
        terrain_help="'default' on CUDA, 'flat' on the CPU",
        collision=False,
    )
    p.add_argument(
        "--gpus", type=int, nargs="+", default=None, help="world sizes to run (default: 1 2 4 on CUDA, 1 2 on CPU)"
    )
    p.add_argument("--iterations", type=int, default=None, help="timed iterations (default: 20 CUDA, 2 CPU)")
    p.add_argument("--warmup", type=int, default=None, help="untimed iterations first (default: 3 CUDA, 1 CPU)")
    add_variant_arg(p, default=None, help="default: kivi on CUDA, blind on CPU")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per world size")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)  # worker mode (under torchrun)
    return p


def parse_args(argv=None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    if args.device is None:
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.device not in ("cpu", "cuda"):  # every rank takes cuda:LOCAL_RANK
        p.error(f"argument --device: {args.device!r} is not cpu or cuda (each rank uses cuda:LOCAL_RANK)")
    cuda = args.device == "cuda"
    if cuda and not torch.cuda.is_available():
        raise SystemExit("benchmark_scaling.py: --device cuda but torch sees no CUDA device")
    defaults = dict(
        gpus=[1, 2, 4] if cuda else [1, 2],
        num_envs=4096 if cuda else 4,
        iterations=20 if cuda else 2,
        warmup=3 if cuda else 1,
        variant="kivi" if cuda else "blind",
        terrain="default" if cuda else "flat",
    )
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.num_envs <= 0 or args.iterations <= 0 or args.warmup < 0 or min(args.gpus) <= 0:
        raise SystemExit("benchmark_scaling.py: --num-envs, --iterations, --gpus must be > 0, --warmup >= 0")
    return args


# --- worker: one rank under torchrun ------------------------------------------------------------------------------
def worker(args: argparse.Namespace) -> int:
    import warp as wp

    from learning import distributed, make_runner

    sys.path.insert(0, str(ROOT / "scripts"))
    import train as train_script

    quiet_warp()
    info = distributed.dist_info()
    device = (
        distributed.device_for_rank(args.device, info.local_rank)
        if info.is_distributed
        else ("cuda:0" if args.device == "cuda" else "cpu")
    )
    torch.manual_seed(args.seed + info.rank)
    distributed.init_process_group(device, info)
    if device.startswith("cuda"):
        wp.set_device(device)
    try:
        env_args = argparse.Namespace(
            num_envs=args.num_envs, device=device, terrain=args.terrain, variant=args.variant, seed=args.seed
        )
        t0 = time.perf_counter()
        env = train_script.make_env(env_args, sim_seed=args.seed + info.rank)
        env_s = time.perf_counter() - t0
        runner = make_runner(env, args.variant, log_dir=None, device=str(env.device), save_interval=10**9)
        times: list[tuple[float, float]] = []
        log = runner.logger.log

        def record(*a, **kw):
            times.append((kw["collect_time"], kw["learn_time"]))
            return log(*a, **kw)

        runner.logger.log = record

        def sync() -> None:
            distributed.barrier()
            if env.device.type == "cuda":
                torch.cuda.synchronize(env.device)

        if args.warmup:
            runner.learn(args.warmup, init_at_random_ep_len=True)
        sync()
        t0 = time.perf_counter()
        runner.learn(args.iterations, init_at_random_ep_len=not args.warmup)
        sync()
        wall = time.perf_counter() - t0
        timed = times[len(times) - args.iterations :]
        steps = args.iterations * runner.cfg["num_steps_per_env"] * args.num_envs * info.world_size
        result = {
            "world_size": info.world_size,
            "backend": distributed.backend_for(device) if info.is_distributed else None,
            "env_steps_per_s": steps / wall,
            "env_steps_per_s_per_gpu": steps / wall / info.world_size,
            "wall_s": wall,
            "collection_s": sum(c for c, _ in timed) / len(timed),
            "learning_s": sum(lt for _, lt in timed) / len(timed),
            "env_build_s": env_s,
            "peak_gpu_memory_mb": (
                torch.cuda.max_memory_allocated(env.device) / 2**20 if env.device.type == "cuda" else None
            ),
        }
        if info.is_main and args.worker_out is not None:
            args.worker_out.write_text(json.dumps(result))
        distributed.barrier()
    finally:
        distributed.destroy_process_group()
    return 0


# --- driver --------------------------------------------------------------------------------------------------------
def run_world(args: argparse.Namespace, n: int, tmp: Path) -> dict:
    out = tmp / f"world{n}.json"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc-per-node={n}",
        __file__,
        "--device",
        args.device,
        "--num-envs",
        str(args.num_envs),
        "--iterations",
        str(args.iterations),
        "--warmup",
        str(args.warmup),
        "--variant",
        args.variant,
        "--terrain",
        args.terrain,
        "--seed",
        str(args.seed),
        "--gpus",
        str(n),
        "--worker-out",
        str(out),
    ]
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "LOCAL_RANK", "WORLD_SIZE")}
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"world_size": n, "error": f"timed out after {args.timeout:.0f} s"}
    if proc.returncode != 0 or not out.is_file():
        return {"world_size": n, "error": f"rc={proc.returncode}", "log_tail": (proc.stdout + proc.stderr)[-3000:]}
    result = json.loads(out.read_text())
    result["total_s"] = time.perf_counter() - t0
    return result


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker_out is not None:
        return worker(args)
    import tempfile

    import warp as wp

    visible = torch.cuda.device_count() if args.device == "cuda" else None
    runs = []
    with tempfile.TemporaryDirectory(prefix="kivi_scaling_") as tmp:
        for n in args.gpus:
            if visible is not None and n > visible:
                runs.append({"world_size": n, "skipped": f"only {visible} GPU(s) visible"})
                continue
            print(f"[scaling] world size {n}: {args.num_envs} envs per rank ...", flush=True)
            runs.append(run_world(args, n, Path(tmp)))
            r = runs[-1]
            print(
                f"[scaling]   {r.get('env_steps_per_s', float('nan')):.0f} env-steps/s"
                + (f" ({r['error']})" if "error" in r else ""),
                flush=True,
            )
    base = next(
        (r["env_steps_per_s_per_gpu"] for r in runs if r.get("world_size") == 1 and "env_steps_per_s" in r), None
    )
    for r in runs:
        if base and "env_steps_per_s_per_gpu" in r:
            r["scaling_efficiency"] = r["env_steps_per_s_per_gpu"] / base
    result = {
        "benchmark": "training_scaling",
        "device": args.device,
        "device_name": device_name(args.device),
        "visible_gpus": visible,
        "num_envs_per_rank": args.num_envs,
        "variant": args.variant,
        "terrain": args.terrain,
        "iterations": args.iterations,
        "warmup": args.warmup,
        "torch": torch.__version__,
        "warp": wp.__version__,
        "host": platform.node(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "runs": runs,
    }
    out = args.out or ROOT / "benchmarks" / "results" / f"scaling_{args.device}_{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"[scaling] results in {out}")
    print(json.dumps(result))
    return 0 if all("error" not in r for r in runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
