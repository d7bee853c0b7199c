"""Scaling of KiVi training: env-steps/s of PPO + estimator training over env counts (one GPU) or GPUs (torchrun).

    python scripts/benchmark_scaling.py --env-counts 1024 2048 4096 8192 16384   # one GPU: the scaling table
    python scripts/benchmark_scaling.py                                  # GPU machine: 1, 2, 4 GPUs x 4096 envs
    python scripts/benchmark_scaling.py --gpus 1 2 4 8 --num-envs 4096 --variant kivi --terrain default
    python scripts/benchmark_scaling.py --device cpu                     # CPU smoke size: 1, 2 processes, gloo

``--env-counts N...`` (one device): for each N a fresh ``scripts/benchmark.py --num-envs N --terrain default
--sensors on --train-iterations I`` process (its own CUDA context, so each row's memory is that size's alone) with
the default acceleration of ``scripts/train.py`` (fast on CUDA; ``--eager`` or ``--acceleration`` pass through);
per row ``train_env_steps_per_s``, ``train_steady_env_steps_per_s``, ``rollout_env_steps_per_s``,
``env_steps_per_s``, ``physics_only_env_steps_per_s``, ``peak_memory_mb`` (device memory in use at the end, torch's
and Warp's), ``torch_peak_allocated_mb``, ``iteration_parts_s``, the resolved ``acceleration`` and the estimator
schedule, or ``error`` and the log's tail. The JSON (``benchmark: "training_env_scaling"``, ``--out``, default
``benchmarks/results/<date>_<device>_train_scaling.json``) holds ``argv``, ``commit``, ``device`` and ``date``; a
Markdown table is printed.

Without ``--env-counts`` (GPUs via torchrun):

For each world size N it launches ``torchrun --standalone --nproc-per-node N`` on this script in worker mode: every
rank builds its own env (``--num-envs`` per rank, as ``scripts/train.py --distributed``) and a KiViRunner without
logging, runs ``--warmup`` iterations (kernel compilation, CUDA graph capture, allocator), then times
``--iterations`` iterations between barriers. Result (also printed as the last stdout line): one JSON object with,
per world size, ``env_steps_per_s`` (all ranks), ``env_steps_per_s_per_gpu``, ``scaling_efficiency``
(vs N = 1, weak scaling: fixed envs per GPU), mean ``collection_s`` / ``learning_s`` per iteration (rank 0);
written to ``--out`` (default ``benchmarks/results/scaling_<device>_<time>.json``). World sizes above the visible
GPU count are reported as skipped. On the CPU all ranks share the cores (gloo): the numbers test the code path,
not the scaling. Every world size trains with the acceleration ``scripts/train.py --distributed`` resolves (every
knob off, so that N = 1 and N > 1 run the same code), recorded as ``acceleration``.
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
    p.add_argument(
        "--warmup",
        type=int,
        default=None,
        help="untimed iterations first (default: 3 CUDA, 1 CPU); with --env-counts benchmark.py's untimed env steps "
        "(default: 20 CUDA, 1 CPU; benchmark.py runs one untimed training iteration itself)",
    )
    add_variant_arg(p, default=None, help="default: kivi on CUDA, blind on CPU")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per world size or env count")
    p.add_argument(
        "--env-counts",
        type=int,
        nargs="+",
        default=None,
        help="one device: the training throughput and memory of scripts/benchmark.py at each of these env counts "
        "(e.g. 1024 2048 4096 8192 16384), instead of the GPU scaling",
    )
    p.add_argument("--steps", type=int, default=None, help="--env-counts: env steps timed (default 100 CUDA, 5 CPU)")
    p.add_argument(
        "--sensors", choices=("on", "off"), default="on", help="--env-counts: benchmark.py --sensors (default on)"
    )
    p.add_argument(
        "--benchmark-arg",
        action="append",
        default=[],
        help="--env-counts: one more argument for benchmark.py (repeatable), e.g. --benchmark-arg=--eager",
    )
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
        warmup=(20 if cuda else 1) if args.env_counts is not None else (3 if cuda else 1),
        variant="kivi" if cuda else "blind",
        terrain="default" if cuda else "flat",
    )
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.steps is None:
        args.steps = 100 if cuda else 5
    if args.num_envs <= 0 or args.iterations <= 0 or args.warmup < 0 or min(args.gpus) <= 0 or args.steps <= 0:
        raise SystemExit("benchmark_scaling.py: --num-envs, --iterations, --gpus, --steps must be > 0, --warmup >= 0")
    if args.env_counts is not None and min(args.env_counts) <= 0:
        raise SystemExit(f"benchmark_scaling.py: --env-counts must be > 0, got {args.env_counts}")
    if args.env_counts is not None and args.terrain not in ("flat", "default"):
        raise SystemExit(
            f"benchmark_scaling.py: --env-counts runs benchmark.py: --terrain flat or default, not {args.terrain}"
        )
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
    from learning.acceleration.config import resolve_acceleration

    acceleration = resolve_acceleration(device, distributed=True)
    try:
        env_args = argparse.Namespace(
            num_envs=args.num_envs, device=device, terrain=args.terrain, variant=args.variant, seed=args.seed
        )
        t0 = time.perf_counter()
        env = train_script.make_env(env_args, sim_seed=args.seed + info.rank)
        env_s = time.perf_counter() - t0
        runner = make_runner(
            env, args.variant, log_dir=None, device=str(env.device), save_interval=10**9, acceleration=acceleration
        )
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
            "acceleration": acceleration.to_dict(),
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


ROW_KEYS = (
    "num_envs",
    "train_env_steps_per_s",
    "train_steady_env_steps_per_s",
    "rollout_env_steps_per_s",
    "env_steps_per_s",
    "physics_only_env_steps_per_s",
    "peak_memory_mb",
    "torch_peak_allocated_mb",
    "torch_peak_reserved_mb",
    "iteration_parts_s",
    "train_iterations",
    "acceleration",
    "estimator_epochs",
    "estimator_mini_batches",
    "build_s",
    "device",
    "commit",
)
"""What a ``--env-counts`` row keeps of benchmark.py's JSON."""


def benchmark_command(args: argparse.Namespace, num_envs: int, out: Path) -> list[str]:
    """The ``scripts/benchmark.py`` command line of one ``--env-counts`` row."""
    return [
        "scripts/benchmark.py", "--device", args.device, "--num-envs", str(num_envs), "--terrain", args.terrain,
        "--sensors", args.sensors, "--variant", args.variant, "--seed", str(args.seed), "--steps", str(args.steps),
        "--warmup", str(args.warmup), "--train-iterations", str(args.iterations), *args.benchmark_arg,
        "--out", str(out),
    ]  # fmt: skip


def run_env_count(args: argparse.Namespace, num_envs: int, tmp: Path) -> dict:
    """One ``--env-counts`` row: benchmark.py in a fresh process; its numbers, or the error and the log's tail."""
    out = tmp / f"envs{num_envs}.json"
    cmd = benchmark_command(args, num_envs, out)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, *cmd], cwd=ROOT, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"num_envs": num_envs, "command": cmd, "error": f"timed out after {args.timeout:.0f} s"}
    row: dict = {"num_envs": num_envs, "command": cmd[:-2], "wall_s": round(time.perf_counter() - t0, 1)}
    if proc.returncode != 0 or not out.is_file():
        row.update(error=f"rc={proc.returncode}", log_tail=(proc.stdout + proc.stderr)[-3000:])
        return row
    result = json.loads(out.read_text())
    row.update({k: result[k] for k in ROW_KEYS if k in result})
    return row


def markdown_table(rows: list[dict]) -> str:
    """The ``--env-counts`` rows as a Markdown table (k env-steps/s, GB)."""

    def k(v) -> str:
        return f"{v / 1000:.1f} k" if isinstance(v, (int, float)) else "-"

    def gb(v) -> str:
        return f"{v / 1024:.1f} GB" if isinstance(v, (int, float)) else "-"

    lines = [
        "| envs | training env-steps/s | steady | rollout | env stepping | device memory in use | torch peak |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['num_envs']} | {r['error']} | | | | | |")
            continue
        lines.append(
            f"| {r['num_envs']} | {k(r.get('train_env_steps_per_s'))} | {k(r.get('train_steady_env_steps_per_s'))} | "
            f"{k(r.get('rollout_env_steps_per_s'))} | {k(r.get('env_steps_per_s'))} | {gb(r.get('peak_memory_mb'))} | "
            f"{gb(r.get('torch_peak_allocated_mb'))} |"
        )
    return "\n".join(lines)


def env_count_scaling(args: argparse.Namespace, argv: list[str]) -> int:
    import tempfile

    from sim.runtime import emit_json

    sys.path.insert(0, str(ROOT / "scripts"))
    from benchmark_parity import device_slug

    rows = []
    with tempfile.TemporaryDirectory(prefix="kivi_env_scaling_") as tmp:
        for n in args.env_counts:
            print(f"[scaling] {n} envs ...", flush=True)
            rows.append(run_env_count(args, n, Path(tmp)))
            r = rows[-1]
            print(
                f"[scaling]   {r.get('train_env_steps_per_s', float('nan')):.0f} training env-steps/s, "
                f"{r.get('peak_memory_mb', float('nan')):.0f} MB" + (f" ({r['error']})" if "error" in r else ""),
                flush=True,
            )
    name = device_name(args.device if args.device == "cpu" else "cuda:0")
    result = {
        "argv": argv,
        "benchmark": "training_env_scaling",
        "device": name,
        "terrain": args.terrain,
        "sensors": args.sensors,
        "variant": args.variant,
        "train_iterations": args.iterations,
        "steps": args.steps,
        "warmup": args.warmup,
        "benchmark_args": args.benchmark_arg,
        "torch": torch.__version__,
        "host": platform.node(),
        "rows": rows,
    }
    from sim.runtime import provenance

    out = (
        args.out
        or ROOT / "benchmarks" / "results" / f"{provenance()['date'][:10]}_{device_slug(name)}_train_scaling.json"
    )
    print(markdown_table(rows))
    emit_json(result, out)
    print(f"[scaling] results in {out}", file=sys.stderr)
    return 0 if all("error" not in r for r in rows) else 1


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker_out is not None:
        return worker(args)
    command = ["scripts/benchmark_scaling.py", *(sys.argv[1:] if argv is None else list(argv))]
    if args.env_counts is not None:
        return env_count_scaling(args, command)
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
    from sim.runtime import provenance

    result = {
        **provenance(),
        "argv": command,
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
