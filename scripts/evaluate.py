"""Evaluate KiVi policies: the scenario tests (paper Table III) and joint power under corrupted depth.

    python scripts/evaluate.py scenarios --checkpoints checkpoints/ [--num-envs 200 --vx 1.0 --device cuda]
    python scripts/evaluate.py power --checkpoints checkpoints/ [--num-envs 256 --conditions clean,full_block]
    python scripts/evaluate.py scenarios --checkpoint kivi=checkpoints/kivi.pt --checkpoint gru=logs/gru/model_2999.pt

Checkpoints: ``--checkpoints DIR`` (repeatable) takes every variant found under a folder (every ``*.pt`` file, the
variant named by its metadata; of several of one variant the highest stored iteration, the others named; two at the
same highest iteration are refused). ``--checkpoint`` (repeatable) takes ``variant=file`` (refused if the file is of
another variant), a file (variant read from it) or a folder (as ``--checkpoints``). ``--variants`` picks the
columns (default: all); a variant without a checkpoint is reported as "not trained".

Outputs go to ``--out`` (default ``logs/eval/<command>``): scenarios -> scenarios.md (the table: successes/trials
with a 95 % Wilson score interval per cell, criteria, checkpoints), scenarios.csv, scenarios.json; power ->
power.png, power_summary.csv, power.json (per depth condition and variant: mean, spread and variance of joint power,
falls). Every JSON records argv, commit, device and date. A progress bar over the jobs (test or condition x
variant) goes to stderr (``--no-progress``: none). Every finished job is kept in ``--out/cells/``; ``--resume``
reuses those with the same settings, checkpoint, device and commit, so a run cut off (a time-boxed GPU call) goes on
where it stopped when run again with ``--resume``.

Checkpoints are read with ``torch.load(weights_only=True)`` (``--trust-checkpoint``: full pickle, runs code in the
files). Bad input (a missing, unreadable or foreign checkpoint, one of the wrong variant, an unknown variant,
scenario or condition, a value out of range, an ``--out`` that cannot be created) is one line on stderr and exit 2,
before any env is built (docs/ERRORS.md).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sim  # noqa: E402,F401  (thread policy before torch)


def build_parser() -> argparse.ArgumentParser:
    from evaluation.depth_conditions import CONDITION_NAMES
    from evaluation.scenarios import SCENARIOS
    from learning.safe_load import TRUST_CHECKPOINT_HELP, OneLineArgumentParser
    from learning.variants import variant_names
    from sim.task import add_sim_args

    p = OneLineArgumentParser(prog="evaluate.py", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, envs: int, seconds: float, vx: float, envs_help: str):
        sp.add_argument(
            "--checkpoints",
            action="append",
            default=[],
            metavar="DIR",
            help="a folder: every variant found in it (by each checkpoint's metadata; highest iteration per "
            "variant) (repeatable)",
        )
        sp.add_argument(
            "--checkpoint",
            action="append",
            default=[],
            help="variant=path, a checkpoint file, or a folder to search (repeatable)",
        )
        sp.add_argument(
            "--variants",
            default=None,
            help=f"comma-separated variants of {', '.join(variant_names())} (default: all)",
        )
        # the power / scenario terrains are the command's own; the collision settings are SimCfg's defaults
        add_sim_args(sp, num_envs=envs, num_envs_help=envs_help, terrains=(), collision=False)
        sp.add_argument("--seconds", type=float, default=seconds, help=f"seconds per trial (default {seconds:g})")
        sp.add_argument("--vx", type=float, default=vx, help=f"constant forward command, m/s (default {vx:g})")
        sp.add_argument("--out", type=Path, default=None, help="output directory (default logs/eval/<command>)")
        sp.add_argument(
            "--resume",
            action="store_true",
            help="reuse the jobs of an earlier run in --out/cells/ that had the same settings, checkpoint, device "
            "and commit (a run cut off goes on where it stopped)",
        )
        sp.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
        sp.add_argument("--trust-checkpoint", action="store_true", help=TRUST_CHECKPOINT_HELP)

    pw = sub.add_parser("power", help="joint power under clean and corrupted depth on rough terrain")
    common(pw, envs=256, seconds=10.0, vx=0.8, envs_help="256 per depth condition")
    pw.add_argument(
        "--conditions",
        default=None,
        help=f"comma-separated depth conditions of {', '.join(CONDITION_NAMES)} (default: all)",
    )
    pw.add_argument(
        "--warmup",
        type=float,
        default=1.0,
        help="seconds excluded from the summary statistics (spawn transient; at most half the run)",
    )
    sc = sub.add_parser("scenarios", help="scenario tests (high platform, obstacle, tall grass, blocked camera)")
    common(sc, envs=20, seconds=20.0, vx=0.6, envs_help="20: the trials of each test and variant")
    sc.add_argument(
        "--scenarios", default=None, help=f"comma-separated subset of {', '.join(SCENARIOS)} (default: all)"
    )
    sc.add_argument("--platform-height", type=float, default=0.28, help="high-platform height (m)")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _fail(msg: str) -> int:
    print(f"evaluate.py: error: {msg}", file=sys.stderr)
    return 2


def _names(text: str | None, known, what: str) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]`` (None / "" / "all": every known name, in their order); an unknown name raises."""
    from evaluation.policy_io import EvalInputError

    if text is None or text.strip() in ("", "all"):
        return list(known)
    names = [n.strip() for n in text.split(",") if n.strip()]
    for n in names:
        if n not in known:
            raise EvalInputError(f"unknown {what} '{n}'; known {what}s: {', '.join(known)}")
    return list(dict.fromkeys(names))


def _meta(args, argv: list[str]) -> dict:
    """Provenance and settings recorded in every output: argv, commit, date (UTC), device and its name."""
    from sim.runtime import device_name, provenance

    meta = dict(provenance(), argv=["scripts/evaluate.py", *argv])
    meta.update(command=args.command, device=args.device, device_name=device_name(args.device), seed=args.seed)
    return meta


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    from evaluation.policy_io import EvalInputError, parse_variants, select_checkpoints
    from learning.checkpoint import trusted_checkpoints
    from learning.safe_load import device_problem, output_dir_problem
    from sim.runtime import quiet_warp, resolve_device
    from sim.task import sim_args_problem

    quiet_warp()
    try:
        args.device = resolve_device(args.device)
    except ValueError as err:
        return _fail(str(err))
    problem = device_problem(args.device)
    if problem:
        return _fail(problem)
    problem = sim_args_problem(args)
    if problem:
        return _fail(problem)
    if not args.seconds > 0 or args.seconds == float("inf"):
        return _fail(f"--seconds must be > 0 (and finite), got {args.seconds}")
    if not abs(args.vx) < float("inf"):
        return _fail(f"--vx must be a finite number (m/s), got {args.vx}")
    if args.command == "power" and not 0 <= args.warmup < float("inf"):
        return _fail(f"--warmup must be >= 0 s (at most half the run counts), got {args.warmup}")
    if args.command == "scenarios" and not 0 < args.platform_height < float("inf"):
        return _fail(f"--platform-height must be > 0 (m), got {args.platform_height}")
    if not args.checkpoints and not args.checkpoint:
        return _fail("no checkpoint given: pass --checkpoints DIR (e.g. checkpoints/) or --checkpoint variant=path")
    out = args.out if args.out is not None else ROOT / "logs" / "eval" / args.command
    # every checkpoint load below (also inside the power / scenario runs) follows --trust-checkpoint
    with trusted_checkpoints(args.trust_checkpoint):
        try:
            variants = parse_variants(args.variants)
            jobs = _job_names(args)
            selections = select_checkpoints(args.checkpoint, variants, args.checkpoints)
        except EvalInputError as exc:
            return _fail(str(exc))
        if all(s is None for s in selections.values()):
            return _fail(f"no checkpoint of any requested variant ({', '.join(variants)}) was found")
        problem = output_dir_problem(out, "--out")
        if problem:
            return _fail(problem)
        for v, sel in selections.items():
            print(f"[evaluate] {v:10s} {sel.describe() if sel is not None else 'not trained (no checkpoint)'}")
        meta = _meta(args, argv)
        try:
            if args.command == "power":
                return _power(args, selections, jobs, out, meta)
            return _scenarios(args, selections, jobs, out, meta)
        except EvalInputError as exc:
            return _fail(str(exc))


def _job_names(args) -> list[str]:
    """The depth conditions (power) or tests (scenarios) asked for; unknown names raise EvalInputError."""
    if args.command == "power":
        from evaluation.depth_conditions import CONDITION_NAMES

        return _names(args.conditions, CONDITION_NAMES, "condition")
    from evaluation.scenarios import SCENARIOS

    return _names(args.scenarios, SCENARIOS, "scenario")


def _policy_steps(seconds: float) -> int:
    from sim.newton_env import SimCfg

    sim_cfg = SimCfg()
    return max(1, int(round(seconds / (sim_cfg.physics_dt * sim_cfg.decimation))))


def _bar(args, tag: str, num_jobs: int):
    from evaluation.progress import ProgressBar

    return ProgressBar(tag, num_jobs, _policy_steps(args.seconds), enabled=not args.no_progress)


def _power(args, selections, conditions: list[str], out: Path, meta: dict) -> int:
    from evaluation.cells import CellStore
    from evaluation.policy_io import uses_vision
    from evaluation.power import PowerCfg, run_power_evaluation
    from evaluation.power_report import write_power_outputs

    cfg = PowerCfg(
        num_envs=args.num_envs,
        seconds=args.seconds,
        vx=args.vx,
        warmup_s=args.warmup,
        seed=args.seed,
        device=args.device,
    )
    trained = [v for v, s in selections.items() if s is not None]
    num_jobs = sum(1 for v in trained if not uses_vision(v)) + len(conditions) * sum(map(uses_vision, trained))
    print(
        f"[power] {args.num_envs} envs x {args.seconds:g} s per depth condition ({', '.join(conditions)}), "
        f"vx = {args.vx} m/s on {args.device}: {num_jobs} rollouts"
    )
    meta.update(
        vx=args.vx,
        warmup_s=args.warmup,
        num_envs=args.num_envs,
        seconds=args.seconds,
        conditions=conditions,
        terrain="rough only, amplitude 0.05-0.08 m",
    )
    key_base = dict(command="power", commit=meta["commit"])
    bar = _bar(args, "power", num_jobs)
    rows = run_power_evaluation(selections, conditions, cfg, CellStore(out, args.resume), bar, key_base)
    bar.close()
    paths = write_power_outputs(rows, conditions, list(selections), out, meta)
    print("[power] wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _scenarios(args, selections, names: list[str], out: Path, meta: dict) -> int:
    from evaluation.cells import CellStore
    from evaluation.scenario_report import markdown_table, write_scenario_outputs
    from evaluation.scenarios import ScenarioCfg, run_scenario_evaluation

    cfg = ScenarioCfg(
        num_trials=args.num_envs,
        seconds=args.seconds,
        vx=args.vx,
        platform_height=args.platform_height,
        seed=args.seed,
        device=args.device,
    )
    trained = [v for v, s in selections.items() if s is not None]
    num_jobs = len(names) * len(trained)
    print(
        f"[scenarios] {args.num_envs} trials per test and variant, {args.seconds:g} s, vx = {args.vx} m/s on "
        f"{args.device}: {num_jobs} rollouts"
    )
    meta.update(
        vx=args.vx,
        num_trials=args.num_envs,
        seconds=args.seconds,
        platform_height=args.platform_height,
        scenarios=names,
    )
    key_base = dict(command="scenarios", commit=meta["commit"])
    bar = _bar(args, "scenarios", num_jobs)
    results, criteria = run_scenario_evaluation(selections, names, cfg, CellStore(out, args.resume), bar, key_base)
    bar.close()
    variants = list(selections)
    paths = write_scenario_outputs(results, variants, names, criteria, out, meta)
    print(markdown_table(results, variants, names))
    print("[scenarios] wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("evaluate.py: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
