"""Train a KiVi policy (or an ablation) with rsl-rl PPO on the Newton env.

    python scripts/train.py                      # GPU if present, else a CPU run that finishes in minutes
    python scripts/train.py --num-envs 4096      # the paper's scale (GPU)
    python scripts/train.py --variant gru --max-iterations 2000 --resume logs/kivi/gru/model_500.pt

On a CPU-only machine the defaults shrink (16 envs, a 2 x 6 tile terrain, 10 iterations) and the script
says so. Checkpoints (atomic, with config and curriculum state) go to ``--log-dir`` every
``--save-interval`` iterations and at the end; TensorBoard logs go there too.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401  (thread policy before torch)
import torch  # noqa: E402
import warp as wp  # noqa: E402

VARIANTS = ("kivi", "no_kin", "no_memory", "gru", "blind")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda if available)")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--variant", choices=VARIANTS, default="kivi")
    p.add_argument("--max-iterations", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", type=Path, default=None, help="checkpoint to resume (optimizer, normalizers, curriculum)")
    p.add_argument("--log-dir", type=Path, default=ROOT / "logs")
    p.add_argument("--save-interval", type=int, default=None)
    p.add_argument("--terrain", choices=["default", "small", "flat"], default=None,
                   help="default: 10 x 20 tiles of 8 m; small: 2 x 6 tiles of 4 m (CPU default); flat: a plane")
    p.add_argument("--headless", action="store_true", default=True, help="always headless (no viewer); kept for familiarity")
    args = p.parse_args(argv)
    return args


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    if args.device is None:
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("train.py: --device cuda requested but torch sees no CUDA device")
    cpu = args.device == "cpu"
    shrunk = []
    if args.num_envs is None:
        args.num_envs = 16 if cpu else 4096
        shrunk.append(f"num_envs={args.num_envs}")
    if args.max_iterations is None:
        args.max_iterations = 10 if cpu else 1500
        shrunk.append(f"max_iterations={args.max_iterations}")
    if args.terrain is None:
        args.terrain = "small" if cpu else "default"
        shrunk.append(f"terrain={args.terrain}")
    if args.save_interval is None:
        args.save_interval = 5 if cpu else 100
    if args.num_envs <= 0:
        raise SystemExit(f"train.py: --num-envs must be > 0, got {args.num_envs}")
    if args.max_iterations <= 0:
        raise SystemExit(f"train.py: --max-iterations must be > 0, got {args.max_iterations}")
    if args.resume is not None and not args.resume.is_file():
        raise SystemExit(f"train.py: --resume checkpoint {args.resume} does not exist")
    if cpu and shrunk:
        print(f"[train] no GPU: CPU defaults {', '.join(shrunk)} (a smoke-scale run that finishes in minutes)")
    return args


def make_env(args):
    from sim.newton_env import EnvCfg, KiViEnv, SimCfg, TerrainSceneCfg
    from sim.newton_env.sensors import SensorsCfg
    from terrains import TerrainCfg

    if args.terrain == "flat":
        terrain = TerrainSceneCfg(kind="flat")
    elif args.terrain == "small":
        terrain = TerrainSceneCfg(kind="generated", generator=TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0,
                                                                          border_size=1.0, seed=args.seed))
    else:
        terrain = TerrainSceneCfg(kind="generated", generator=TerrainCfg(seed=args.seed))
    cfg = EnvCfg(
        sim=SimCfg(num_envs=args.num_envs, device=args.device, seed=args.seed),
        terrain=terrain,
        sensors=None if args.variant == "blind" else SensorsCfg(),
    )
    return KiViEnv(cfg)


def main(argv=None) -> int:
    args = resolve_defaults(parse_args(argv))
    wp.config.quiet = True
    torch.manual_seed(args.seed)
    from learning import make_runner

    t0 = time.perf_counter()
    env = make_env(args)
    log_dir = args.log_dir / args.variant
    print(f"[train] env ready in {time.perf_counter() - t0:.1f} s: {args.num_envs} envs on {args.device}, "
          f"terrain={args.terrain}, variant={args.variant}; logs and checkpoints in {log_dir}")
    runner = make_runner(env, args.variant, log_dir=str(log_dir), device=str(env.device),
                         save_interval=args.save_interval,
                         resume=str(args.resume) if args.resume is not None else None)
    if args.resume is not None:
        print(f"[train] resumed {args.resume} at iteration {runner.current_learning_iteration}")
    runner.learn(num_learning_iterations=args.max_iterations, init_at_random_ep_len=args.resume is None)
    checkpoints = sorted(log_dir.glob("model_*.pt"), key=lambda p: p.stat().st_mtime)
    last = checkpoints[-1] if checkpoints else None
    print(f"[train] done: {runner.alg.completed_iterations} iterations completed; last checkpoint {last}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
