"""Diverged worlds per collision pipeline: a policy on the default terrain with MuJoCo-Warp's and Newton's collisions.

    python benchmarks/collision_divergence.py [--checkpoint checkpoints/kivi.pt] [--num-envs 64] [--steps 500]
        [--collision mujoco,newton,newton:4] [--device cpu] [--out benchmarks/results/....json]

Each pipeline runs the same policy (mean actions), terrain (``TerrainCfg(seed=0)``, training curriculum tiles) and
seed at a constant command of 0.8 m/s; ``newton:k`` is Newton's pipeline with ``SimCfg.collision_interval = k``
(one collision pass every k substeps). A diverged world (non-finite state, a joint speed > 100 rad/s or a base
speed > 20 m/s; the env terminates and resets it) is recorded with its terrain type and level, its episode step and
its joint / base speeds before and after the step. One JSON object per pipeline to stdout, all of them to ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402


def run(spec: str, args) -> dict:
    """Roll the policy out with the pipeline ``spec`` ("mujoco", "newton", "newton:k"); return the counts and the
    diverged worlds."""
    from sim.evaluation.eval_env import make_eval_env
    from sim.evaluation.policy_io import load_policy
    from sim.runtime import device_name
    from terrains import TerrainCfg, generate_terrain

    collision, _, interval = spec.partition(":")
    terrain = generate_terrain(TerrainCfg(seed=0))
    env = make_eval_env("kivi", terrain, num_envs=args.num_envs, seconds=args.steps * 0.02 + 1.0,
                        command=(0.8, 0.0, 0.0), device=args.device, seed=args.seed, curriculum=True,
                        collision=collision, collision_interval=int(interval or 1))
    policy = load_policy(env, "kivi", args.checkpoint, args.device)
    events: list[dict] = []
    refresh = env._refresh_derived
    before: dict[str, torch.Tensor] = {}

    def recording_refresh(check_health: bool = False) -> torch.Tensor:  # the env's own test, recording rejections
        if not check_health:
            return refresh(False)
        after = env._qd.clone()  # the physics' result, before the check zeroes the rejected worlds
        ok = refresh(True)
        for i in (~ok).nonzero().flatten().tolist():
            events.append(dict(
                env=i, episode_step=int(env.episode_length_buf[i]),
                type=env.curriculum.env_type_name(i),
                level=int(env.curriculum.levels[i]),
                joint_speed_before=round(float(before["qd"][i, 6:].abs().max()), 1),
                joint_speed_after=round(float(after[i, 6:].abs().max()), 1),
                base_speed_after=round(float(after[i, :3].norm()), 2),
            ))
        return ok

    env._refresh_derived = recording_refresh
    env.reset()
    policy.reset(torch.ones(env.num_envs, dtype=torch.bool))
    obs = env.get_observations()
    terminations, vx = 0, 0.0
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(args.steps):
            before["qd"] = env._qd.clone()
            obs, _, dones, extras = env.step(policy(obs))
            policy.reset(dones)
            terminations += int((dones & ~extras["time_outs"]).sum())
            vx += float(env.base_lin_vel[:, 0].mean())
    wall = time.perf_counter() - t0
    env_steps = args.steps * env.num_envs
    return dict(
        device=device_name(args.device), collision=collision, collision_interval=env.cfg.sim.collision_interval,
        num_envs=env.num_envs, steps=args.steps,
        checkpoint=str(args.checkpoint), env_steps=env_steps, diverged=len(events),
        diverged_per_env_step=len(events) / env_steps, diverged_per_type=dict(collections.Counter(e["type"] for e in events)),
        terminations=terminations, mean_forward_speed=round(vx / args.steps, 3),
        env_steps_per_s=round(env_steps / wall, 1), events=events,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, default=ROOT / "checkpoints" / "kivi.pt")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--collision", default="mujoco,newton",
                   help="comma-separated pipelines: SimCfg.collision values, 'newton:k' for collision_interval k")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if not args.checkpoint.is_file():
        raise SystemExit(f"collision_divergence.py: no checkpoint at {args.checkpoint}")
    if args.num_envs <= 0 or args.steps <= 0:
        p.error("--num-envs and --steps must be > 0")
    results = []
    for collision in args.collision.split(","):
        result = run(collision.strip(), args)
        print(json.dumps({k: v for k, v in result.items() if k != "events"}), flush=True)
        results.append(result)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
