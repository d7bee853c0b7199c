"""Torch ops per env step, by part of the step, and per policy step of the training rollout (CPU or GPU).

    python benchmarks/step_op_count.py [--device cpu] [--num-envs 16] [--steps 20] [--collision-interval 4]
                                       [--act-cuda-graph]

On a GPU every counted op is at least one kernel launch of a few microseconds, however small the tensors, so the
count is what fusing (Warp kernels, CUDA graphs, torch.compile) could remove. Counted: ATen ops that compute, at
the top level (an op called inside another op is part of it), without views and allocations (``view``, ``slice``,
``empty``, ...). The env's step parts are its ``StepProfiler`` sections; the policy step is ``KiViPPO.act`` plus
``KiViPPO.process_env_step``. Warp launches (physics graph, sensors) are not torch ops and are not counted. With
``--act-cuda-graph`` the policy step's captured function (``KiViPPO._policy_step``; eager on a CPU) is counted apart
(``policy_graphed_ops``): on a GPU it is one graph launch, so ``policy_step_ops`` is what stays outside it. One
JSON object to stdout and ``--out``.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
from contextlib import contextmanager
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from torch.profiler import ProfilerActivity, profile, record_function  # noqa: E402

import sim  # noqa: E402,F401  (thread policy before torch)
from sim.runtime import device_name, emit_json, quiet_warp, resolve_device  # noqa: E402

NOT_COMPUTE = {
    "aten::view",
    "aten::slice",
    "aten::select",
    "aten::as_strided",
    "aten::expand",
    "aten::unsqueeze",
    "aten::reshape",
    "aten::t",
    "aten::permute",
    "aten::squeeze",
    "aten::alias",
    "aten::detach",
    "aten::lift_fresh",
    "aten::_unsafe_view",
    "aten::transpose",
    "aten::unbind",
    "aten::split",
    "aten::chunk",
    "aten::narrow",
    "aten::flatten",
    "aten::view_as",
    "aten::expand_as",
    "aten::result_type",
    "aten::empty",
    "aten::empty_like",
    "aten::empty_strided",
    "aten::resolve_conj",
    "aten::resolve_neg",
    "aten::contiguous",
    "aten::to",
    "aten::_to_copy",
    "aten::movedim",
    "aten::diagonal",
    "aten::is_nonzero",
    "aten::item",
    "aten::_local_scalar_dense",
}
"""ATen ops that launch no kernel of their own (views, metadata, allocation, dispatch wrappers)."""

SECTION = "section::"


class SectionLabels:
    """Stands in for the env's ``StepProfiler``: labels each step part for the torch profiler (no timing)."""

    def __init__(self) -> None:
        self.steps = 0

    @contextmanager
    def section(self, name: str):
        with record_function(SECTION + name):
            yield


def _section_of(event) -> str | None:
    """Innermost labelled section above ``event``, or None."""
    p = event.cpu_parent
    while p is not None:
        if p.name.startswith(SECTION):
            return p.name[len(SECTION) :]
        p = p.cpu_parent
    return None


def _is_top_level_compute(event) -> bool:
    if not event.name.startswith("aten::") or event.name in NOT_COMPUTE:
        return False
    p = event.cpu_parent
    while p is not None:
        if p.name.startswith("aten::"):
            return False
        p = p.cpu_parent
    return True


def count_ops(prof, steps: int) -> tuple[dict[str, float], list[tuple[str, float]]]:
    """``(ops per step by section ('other' outside any), top op names per step)`` of a finished profile."""
    by_section: collections.Counter = collections.Counter()
    by_name: collections.Counter = collections.Counter()
    for e in prof.events():
        if _is_top_level_compute(e):
            by_section[_section_of(e) or "other"] += 1
            by_name[e.name] += 1
    return (
        {k: round(v / steps, 1) for k, v in by_section.items()},
        [(k, round(v / steps, 1)) for k, v in by_name.most_common(10)],
    )


def build(args):
    """The env of ``scripts/train.py`` for ``--terrain`` (its ``make_env``) and a kivi runner without logging."""
    from learning.runner_cfg import make_runner

    sys.path.insert(0, str(ROOT / "scripts"))
    import train as train_script

    env_args = argparse.Namespace(
        num_envs=args.num_envs,
        device=args.device,
        terrain=args.terrain,
        variant="kivi",
        seed=0,
        collision_interval=args.collision_interval,
    )
    env = train_script.make_env(env_args)
    overrides = {"cuda_graph_act": True} if args.act_cuda_graph else {}
    return env, make_runner(env, "kivi", log_dir=None, device=args.device, algorithm_overrides=overrides)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda if available)")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--terrain", choices=["small", "flat"], default="small")
    p.add_argument("--collision-interval", type=int, default=1)
    p.add_argument(
        "--act-cuda-graph",
        action="store_true",
        help="the policy step through KiViPPO's cuda_graph_act (its captured function counted apart)",
    )
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.num_envs <= 0 or args.steps <= 0:
        p.error("--num-envs and --steps must be > 0")
    try:
        args.device = resolve_device(args.device)
    except ValueError as err:
        p.error(str(err))
    quiet_warp()
    env, runner = build(args)
    alg = runner.alg
    alg.train_mode()
    if alg.graphed_act is not None:  # label the captured function: its ops are one graph launch on a GPU
        graphed = alg.graphed_act.fn

        def labelled(*inputs):
            with record_function(SECTION + "policy/graphed"):
                return graphed(*inputs)

        alg.graphed_act.fn = labelled
    obs = env.get_observations()
    env.profiler = SectionLabels()
    with torch.inference_mode():
        for _ in range(5):  # warm-up: first-call allocations and caches
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.storage.clear()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(args.steps):
                with record_function(SECTION + "policy/act"):
                    actions = alg.act(obs)
                with record_function(SECTION + "env_step"):
                    obs, rewards, dones, extras = env.step(actions)
                with record_function(SECTION + "policy/process_env_step"):
                    alg.process_env_step(obs, rewards, dones, extras)
                if alg.storage.step >= alg.storage.num_transitions_per_env:
                    alg.storage.clear()
    sections, top = count_ops(prof, args.steps)
    env_parts = {k: v for k, v in sections.items() if not k.startswith("policy/") and k != "other"}
    result = {
        "device": device_name(args.device),
        "num_envs": args.num_envs,
        "steps": args.steps,
        "collision_interval": args.collision_interval,
        "terrain": args.terrain,
        "env_step_ops": round(sum(env_parts.values()), 1),
        "env_step_ops_by_part": env_parts,
        "policy_step_ops": round(sections.get("policy/act", 0.0) + sections.get("policy/process_env_step", 0.0), 1),
        "policy_step_ops_by_part": {
            k: v for k, v in sections.items() if k.startswith("policy/") and k != "policy/graphed"
        },
        "act_cuda_graph": args.act_cuda_graph,
        "policy_graphed_ops": sections.get("policy/graphed", 0.0),
        "other_ops": sections.get("other", 0.0),
        "top_ops": top,
    }
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
