"""What each reward term is worth for a trained policy in the training env: per-second means of every weighted term.

    python benchmarks/reward_terms.py --checkpoint checkpoints/kivi.pt --terrain default --level 6 \
        --num-envs 48 --steps 600 --device cpu --out terms.json

Runs the policy (deterministic actions) in the env ``scripts/train.py`` builds for ``--terrain`` with the current
reward table (``RewardsCfg()``, so terms the policy never trained with are scored too), every env's curriculum
level set to ``--level`` before the first reset, and sums each weighted term over the live env-steps (an env's
step that ends its episode is left out). Prints and writes the mean per second of every term, and each term's share
of the summed tracking reward: the size of a term against what the policy is paid for walking, for choosing a
weight before a training run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from evaluation.policy_io import EvalInputError, load_policy, read_checkpoint_info  # noqa: E402
from sim.runtime import source_commit  # noqa: E402
from sim.task import TERRAIN_PRESETS  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--variant", default="kivi")
    p.add_argument("--terrain", default="default", choices=sorted(TERRAIN_PRESETS))
    p.add_argument("--level", type=int, default=6, help="curriculum level of every env (0 = easiest)")
    p.add_argument("--num-envs", type=int, default=48)
    p.add_argument("--steps", type=int, default=600, help="policy steps (50 per second)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    if a.num_envs < 1 or a.steps < 1:
        print("reward_terms.py: --num-envs and --steps must be >= 1", file=sys.stderr)
        return 2
    sys.path.insert(0, str(ROOT / "scripts"))
    import train as train_script

    env_args = argparse.Namespace(
        num_envs=a.num_envs, device=a.device, terrain=a.terrain, variant=a.variant, seed=a.seed
    )
    env = train_script.make_env(env_args)  # the training env, as scripts/train.py builds it
    if env.curriculum is not None:
        top = env.curriculum.num_rows - 1
        if not 0 <= a.level <= top:
            print(f"reward_terms.py: --level must be in 0..{top} for --terrain {a.terrain}", file=sys.stderr)
            return 2
        env.curriculum.levels[:] = a.level
    try:
        policy = load_policy(env, a.variant, a.checkpoint, a.device)
    except EvalInputError as err:
        print(f"reward_terms.py: {err}", file=sys.stderr)
        return 2
    mgr = env.reward_manager
    names = list(mgr.terms)
    total = torch.zeros(len(names), device=env.device)
    live_steps = torch.zeros((), device=env.device)
    env.reset_all()
    obs = env.get_observations()
    policy.reset(torch.ones(a.num_envs, dtype=torch.bool, device=env.device))
    t0 = time.time()
    with torch.no_grad():
        for _ in range(a.steps):
            before = torch.stack([mgr.episode_sums[n].clone() for n in names], dim=1)
            obs, _, done, _ = env.step(policy(obs))
            policy.reset(done)
            live = ~done.bool()
            after = torch.stack([mgr.episode_sums[n] for n in names], dim=1)
            total += ((after - before) * live[:, None]).sum(dim=0)
            live_steps += live.sum()
    per_s = (total / live_steps.clamp(min=1) / env.dt).tolist()
    terms = dict(zip(names, per_s))
    tracking = sum(v for n, v in terms.items() if n.startswith("tracking_"))
    share = {n: (v / tracking if tracking else None) for n, v in terms.items()}
    for n in names:
        s = f" ({100 * share[n]:+.1f} % of tracking)" if share[n] is not None else ""
        print(f"{n:20s} {terms[n]:+.4f} per s{s}")
    meta = dict(
        argv=["benchmarks/reward_terms.py", *(sys.argv[1:] if argv is None else argv)],
        commit=source_commit(),
        date=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        device=a.device,
        checkpoint=str(a.checkpoint),
        iteration=read_checkpoint_info(a.checkpoint).iteration,
        terrain=a.terrain,
        level=a.level,
        num_envs=a.num_envs,
        steps=a.steps,
        live_env_steps=int(live_steps.item()),
        seconds=round(time.time() - t0, 1),
        weights=dict(env.rewards_cfg.weights),
    )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(dict(meta=meta, per_second=terms, share_of_tracking=share), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
