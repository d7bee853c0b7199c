"""Evaluate KiVi policies: joint power under corrupted vision, and the scenario tests (paper Table III).

    python scripts/evaluate.py power --checkpoint logs/ [--variants kivi,gru,blind] [--num-envs 16 --seconds 10]
    python scripts/evaluate.py power --checkpoint kivi=logs/kivi/model_1500.pt --checkpoint gru=logs/gru/model_1500.pt
    python scripts/evaluate.py scenarios --checkpoint logs/ [--scenarios high_platform,obstacle]
        [--num-envs 20 --seconds 20]

``--checkpoint`` (repeatable): ``variant=file``, a checkpoint file (variant read from it) or a directory
(searched for ``model_<iter>.pt``). Requested variants without a checkpoint are reported as "not trained".
Outputs go to ``--out`` (default ``logs/eval/<command>``): power -> power.png, power_summary.csv, power.json;
scenarios -> scenarios.md (successes/trials table + criteria) and scenarios.json.

Checkpoints are read with ``torch.load(weights_only=True)`` (``--trust-checkpoint``: full pickle, runs code in the
files). Bad input (a missing, unreadable or foreign checkpoint, an unknown variant or scenario, a value out of range,
an ``--out`` that cannot be created) is one line on stderr and exit 2, before any env is built (docs/ERRORS.md).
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


def build_parser() -> argparse.ArgumentParser:
    from learning.safe_load import TRUST_CHECKPOINT_HELP, OneLineArgumentParser
    from learning.variants import variant_names
    from sim.task import add_sim_args

    p = OneLineArgumentParser(prog="evaluate.py", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, envs: int, seconds: float, vx: float):
        sp.add_argument(
            "--checkpoint",
            action="append",
            default=[],
            help="variant=path, a checkpoint file, or a directory to search (repeatable)",
        )
        sp.add_argument(
            "--variants",
            default=None,
            help=f"comma-separated variants of {', '.join(variant_names())} (default: all)",
        )
        # the power / scenario terrains are the command's own; the collision settings are SimCfg's defaults
        add_sim_args(sp, num_envs=envs, terrains=(), collision=False)
        sp.add_argument("--seconds", type=float, default=seconds)
        sp.add_argument("--vx", type=float, default=vx, help="constant forward command (m/s)")
        sp.add_argument("--out", type=Path, default=None, help="output directory (default logs/eval/<command>)")
        sp.add_argument("--trust-checkpoint", action="store_true", help=TRUST_CHECKPOINT_HELP)

    pw = sub.add_parser("power", help="joint power under corrupted vision on rough terrain")
    common(pw, envs=16, seconds=10.0, vx=0.8)
    pw.add_argument(
        "--warmup",
        type=float,
        default=1.0,
        help="seconds excluded from the summary statistics (spawn transient; at most half the run)",
    )
    sc = sub.add_parser("scenarios", help="scenario tests (high platform, obstacle, tall grass, blocked camera)")
    common(sc, envs=20, seconds=20.0, vx=0.6)
    sc.add_argument("--scenarios", default=None, help="comma-separated subset (default: all)")
    sc.add_argument("--platform-height", type=float, default=0.28, help="high-platform height (m)")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _fail(msg: str) -> int:
    print(f"evaluate.py: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    args = parse_args(argv)
    from evaluation.policy_io import EvalInputError, parse_variants, resolve_checkpoints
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
    out = args.out if args.out is not None else ROOT / "logs" / "eval" / args.command
    # every checkpoint load below (also inside the power / scenario runs) follows --trust-checkpoint
    with trusted_checkpoints(args.trust_checkpoint):
        try:
            variants = parse_variants(args.variants)
            ckpts = resolve_checkpoints(args.checkpoint, variants)
        except EvalInputError as exc:
            return _fail(str(exc))
        problem = output_dir_problem(out, "--out")
        if problem:
            return _fail(problem)
        for v, p in ckpts.items():
            print(f"[evaluate] {v:10s} {p if p is not None else 'not trained (no checkpoint)'}")
        try:
            if args.command == "power":
                return _power(args, variants, ckpts, out)
            return _scenarios(args, variants, ckpts, out)
        except EvalInputError as exc:
            return _fail(str(exc))


def _power(args, variants, ckpts, out: Path) -> int:
    from evaluation.power import evaluate_power_variant, not_trained, power_terrain, write_power_outputs

    terrain = power_terrain(args.seed)
    results = []
    for v in variants:
        if ckpts[v] is None:
            results.append(not_trained(v))
            continue
        t0 = time.perf_counter()
        r = evaluate_power_variant(
            v, ckpts[v], args.num_envs, args.seconds, args.vx, args.device, args.seed, terrain, warmup_s=args.warmup
        )
        results.append(r)
        print(
            f"[power] {v:10s} P mean {r['power_mean_w']:.3g} W, peak {r['power_peak_w']:.3g} W, p95 "
            f"{r['power_p95_w']:.3g} W | var mean {r['power_var_mean']:.3g}, p95 {r['power_var_p95']:.3g} W^2 | "
            f"falls {r['falls']}/{r['num_envs']} ({time.perf_counter() - t0:.1f} s)"
        )
    meta = dict(
        command="power",
        vx=args.vx,
        warmup_s=args.warmup,
        num_envs=args.num_envs,
        seconds=args.seconds,
        device=args.device,
        seed=args.seed,
        terrain="rough only, amplitude 0.05-0.08 m",
        disturbances="corrupted_vision_cfg()",
    )
    paths = write_power_outputs(results, out, meta)
    for v in variants:
        if ckpts[v] is None:
            print(f"[power] {v:10s} not trained")
    print("[power] wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def _scenarios(args, variants, ckpts, out: Path) -> int:
    from evaluation.policy_io import EvalInputError
    from evaluation.scenarios import (
        SCENARIOS,
        ScenarioCfg,
        build_scenario,
        markdown_table,
        run_scenario,
        write_scenario_outputs,
    )

    names = list(SCENARIOS) if args.scenarios in (None, "", "all") else [s.strip() for s in args.scenarios.split(",")]
    for s in names:
        if s not in SCENARIOS:
            raise EvalInputError(f"unknown scenario '{s}'; known scenarios: {', '.join(SCENARIOS)}")
    cfg = ScenarioCfg(
        num_trials=args.num_envs,
        seconds=args.seconds,
        vx=args.vx,
        platform_height=args.platform_height,
        seed=args.seed,
        device=args.device,
    )
    results, criteria = [], {}
    print(f"[scenarios] {args.num_envs} trials per test and variant, {args.seconds:g} s, vx = {args.vx} m/s")
    for s in names:
        scn = build_scenario(s, cfg)
        criteria[s] = scn.criterion
        print(f"[scenarios] {s}: success = {scn.criterion}")
        for v in variants:
            if ckpts[v] is None:
                results.append(dict(scenario=s, variant=v, status="not trained", checkpoint=None))
                continue
            t0 = time.perf_counter()
            r = run_scenario(scn, v, ckpts[v], cfg)
            results.append(r)
            print(
                f"[scenarios]   {v:10s} {r['successes']}/{r['trials']} (falls {r['falls']}, mean distance "
                f"{r['mean_distance_m']:.2f} m, {time.perf_counter() - t0:.1f} s)"
            )
    meta = dict(
        command="scenarios",
        vx=args.vx,
        num_trials=args.num_envs,
        seconds=args.seconds,
        device=args.device,
        seed=args.seed,
        platform_height=args.platform_height,
    )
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
