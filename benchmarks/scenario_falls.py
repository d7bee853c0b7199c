"""Where and how the trials of one scenario test fall: per trial the fall step, base x / y / z, roll, pitch and yaw
at the fall, and every 25 policy steps the base x / y and yaw of every env (a fallen env restarts at the spawn).

    python benchmarks/scenario_falls.py --checkpoint checkpoints/kivi.pt --scenario blocked_camera --vx 1.0 \
        --num-envs 64 --seconds 12 --device cuda --out falls.json

Prints the fall count, the median |y| at the fall (the test fields are 6 m wide: |y| near 3 m is a walk off the
side) and the median fall step; writes everything to ``--out``. ``scripts/evaluate.py scenarios`` reports the
summary of the same (``off_course``, per-trial ``final_y`` and ``yaw_rate_deg_s``) for the full tests.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from evaluation.policy_io import EvalInputError, load_policy, uses_vision  # noqa: E402
from evaluation.scenarios import SCENARIOS, ScenarioCfg, build_scenario, scenario_env  # noqa: E402
from sim.newton_env.quaternion import roll_pitch_yaw  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--variant", default="kivi")
    p.add_argument("--scenario", default="blocked_camera", choices=SCENARIOS)
    p.add_argument("--vx", type=float, default=1.0)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--seconds", type=float, default=12.0)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    if a.num_envs < 1 or a.seconds <= 0:
        print("scenario_falls.py: --num-envs must be >= 1 and --seconds > 0", file=sys.stderr)
        return 2
    cfg = ScenarioCfg(num_trials=a.num_envs, seconds=a.seconds, vx=a.vx, seed=a.seed, device=a.device)
    scn = build_scenario(a.scenario, cfg)
    env = scenario_env(scn, cfg, uses_vision(a.variant))
    try:
        policy = load_policy(env, a.variant, a.checkpoint, a.device)
    except EvalInputError as err:
        print(f"scenario_falls.py: {err}", file=sys.stderr)
        return 2
    n, steps = a.num_envs, int(round(a.seconds / env.dt))
    env.reset()
    policy.reset(torch.ones(n, dtype=torch.bool, device=env.device))
    obs = env.get_observations()
    alive = torch.ones(n, dtype=torch.bool, device=env.device)
    per_trial = {k: [None] * n for k in ("fell_step", "x", "y", "z", "roll", "pitch", "yaw")}
    trajectory = []
    t0 = time.time()
    with torch.no_grad():
        for k in range(steps):
            pos = env.base_pos.clone()
            quat = env.body_pose[:, env.layout.base_body, 3:7].clone()
            obs, _, dones, extras = env.step(policy(obs))
            policy.reset(dones)
            fell = dones.bool() & ~extras.get("time_outs", torch.zeros_like(dones)).bool() & alive
            if k % 25 == 0:
                yaw = roll_pitch_yaw(quat)[2]
                trajectory.append(dict(step=k, x=pos[:, 0].tolist(), y=pos[:, 1].tolist(), yaw=yaw.tolist()))
            for i in torch.nonzero(fell).flatten().tolist():
                r, pi, y = (float(v) for v in roll_pitch_yaw(quat[i]))
                per_trial["fell_step"][i] = k
                for key, v in zip(("x", "y", "z", "roll", "pitch", "yaw"), (*pos[i].tolist(), r, pi, y)):
                    per_trial[key][i] = v
            alive &= ~fell
    falls = int((~alive).sum())
    print(f"{a.scenario} vx {a.vx}: {falls}/{n} fell ({time.time() - t0:.0f} s)")
    ys = sorted(abs(v) for v in per_trial["y"] if v is not None)
    if ys:
        fell_steps = sorted(v for v in per_trial["fell_step"] if v is not None)
        print(
            f"  |y| at the fall: median {ys[len(ys) // 2]:.2f} m, max {ys[-1]:.2f} m; share > 2.5 m "
            f"{sum(v > 2.5 for v in ys) / len(ys):.2f}; median fall step {fell_steps[len(fell_steps) // 2]}"
        )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(argv=sys.argv, checkpoint=str(a.checkpoint), scenario=a.scenario, vx=a.vx, num_envs=n)
    json.dump(dict(meta=meta, falls=falls, per_trial=per_trial, trajectory=trajectory), open(a.out, "w"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
