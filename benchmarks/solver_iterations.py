"""Accuracy and cost of MuJoCo-Warp's iteration caps (``SimCfg.solver_iterations`` / ``ls_iterations``).

    python benchmarks/solver_iterations.py [--device cpu] [--num-envs 16] [--out FILE]

For each cap, the same 1 s of random actions (nominal robot, no randomization) from the same reset is compared
with a converged reference (50 / 50 iterations): base-position and joint-position errors at the end, on flat
ground and on a small generated terrain; and the physics-only rate of the cap (env steps/s, 100 steps after 50 of
warm-up). One JSON line per (terrain, cap) to stdout and ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

import sim  # noqa: E402,F401  (thread policy before torch)
from sim.runtime import device_name, quiet_warp, resolve_device, seconds_per_call  # noqa: E402

CAPS = ((10, 10), (4, 6), (2, 4))  # the default first
REFERENCE = (50, 50)


def make_env(terrain: str, n: int, device: str, caps: tuple[int, int]):
    from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg, SimCfg, TerrainSceneCfg
    from terrains import TerrainCfg

    scene = (
        TerrainSceneCfg(kind="flat")
        if terrain == "flat"
        else TerrainSceneCfg(
            kind="generated", generator=TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0, border_size=1.0)
        )
    )
    cfg = EnvCfg(
        sim=SimCfg(num_envs=n, device=device, seed=0, solver_iterations=caps[0], ls_iterations=caps[1]),
        terrain=scene,
        sensors=None,
        randomization=RandomizationCfg.nominal(),
    )
    return KiViEnv(cfg)


def trajectory_end(env, actions: torch.Tensor) -> torch.Tensor:
    """``(N, 3 + 12)`` base position and joint positions after the action sequence ``(T, N, 12)``."""
    for a in actions:
        env.step(a)
    return torch.cat([env.base_pos, env.joint_pos], dim=1).cpu()


def physics_rate(env, device: str) -> float:
    gen = torch.Generator(device=env.device).manual_seed(0)
    for _ in range(50):
        env.step(torch.randn(env.num_envs, 12, generator=gen, device=env.device) * 0.5)
    return env.num_envs / seconds_per_call(env._run_physics, 100, device)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    device = resolve_device(args.device)
    quiet_warp()
    actions = torch.randn(50, args.num_envs, 12, generator=torch.Generator().manual_seed(1)) * 0.3
    lines = []
    for terrain in ("flat", "small"):
        ref = trajectory_end(make_env(terrain, args.num_envs, device, REFERENCE), actions.to(device))
        for caps in CAPS:
            env = make_env(terrain, args.num_envs, device, caps)
            err = trajectory_end(env, actions.to(device)) - ref
            base = err[:, :3].norm(dim=1)
            lines.append(
                dict(
                    device=device_name(device),
                    terrain=terrain,
                    num_envs=args.num_envs,
                    solver_iterations=caps[0],
                    ls_iterations=caps[1],
                    reference=list(REFERENCE),
                    seconds=1.0,
                    base_pos_err_mean_m=round(float(base.mean()), 6),
                    base_pos_err_max_m=round(float(base.max()), 6),
                    joint_pos_err_mean_rad=round(float(err[:, 3:].abs().mean()), 6),
                    physics_only_env_steps_per_s=round(physics_rate(env, device), 1),
                )
            )
            print(json.dumps(lines[-1]))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
