#!/usr/bin/env python
"""Identify the Lite3's joint armature, damping, Coulomb friction and motor strength from a hanging-robot log.

    python scripts/sysid.py LOG.npz --out-json fit.json --out-png fit.png
    python scripts/sysid.py --synthetic [--synthetic-source mujoco|newton] [--legs FL,FR,HL,HR] [--duration 8]

The log format (.npz at 200 Hz) is in docs/SYSID.md. ``--synthetic`` records its own log by running DeepRobotics'
MuJoCo model (or, with ``--synthetic-source newton``, the project's Newton description) hanging, with chirp and
step targets on every joint and parameters it sets and writes to the JSON as ``true``; the fit never reads them.
Bad input (missing file or key, wrong joint count, a rate other than 200 Hz, NaNs) is one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TOLERANCE = {"armature": 0.05, "damping": 0.05, "friction": 0.10, "strength": 0.05}


def build_parser() -> argparse.ArgumentParser:
    from sysid.fit import FitConfig
    from sysid.params import PARAM_NAMES

    d = FitConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", nargs="?", help="joint log (.npz, docs/SYSID.md); omit with --synthetic")
    p.add_argument(
        "--synthetic", action="store_true", help="generate the log (parameters known) instead of reading one"
    )
    p.add_argument("--synthetic-source", choices=("mujoco", "newton"), default="mujoco", help="model that records it")
    p.add_argument("--legs", default="FL,FR,HL,HR", help="legs of the synthetic log (comma list)")
    p.add_argument("--duration", type=float, default=8.0, help="synthetic log length (s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic truth and targets")
    p.add_argument("--save-log", type=Path, default=None, help="also write the synthetic log to this .npz")
    p.add_argument(
        "--inertials",
        choices=("project", "reference"),
        default="project",
        help="link inertials of the fitted model: the project's (robots/lite3.usd, the env's) or, as a diagnostic, "
        "those of DeepRobotics' MJCF on the project's kinematics",
    )
    p.add_argument("--iterations", type=int, default=d.iterations)
    p.add_argument("--lr", type=float, default=d.lr, help="Adam step on log(parameter)")
    p.add_argument("--segment-steps", type=int, default=d.segment_steps, help="control steps per shooting segment")
    p.add_argument("--substeps", type=int, default=d.substeps, help="physics steps per 5 ms control step")
    p.add_argument("--friction-eps", type=float, default=d.friction_eps, help="tanh friction smoothing (rad/s)")
    p.add_argument("--fit", default=",".join(PARAM_NAMES), help="parameters to fit (others stay at the start)")
    p.add_argument("--out-json", type=Path, default=Path("sysid.json"))
    p.add_argument("--out-png", type=Path, default=Path("sysid.png"))
    p.add_argument("--print-every", type=int, default=25, help="iterations between progress lines (0: none)")
    return p


def _fail(msg: str) -> int:
    print(f"sysid.py: error: {msg}", file=sys.stderr)
    return 2


def _commit() -> dict[str, object]:
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "sysid", "scripts/sysid.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        )
        return {"commit": head.stdout.strip(), "sysid_tree_dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.CalledProcessError):
        return {"commit": "unknown", "sysid_tree_dirty": None}


def _output_problem(path: Path) -> str | None:
    if not path.parent.exists():
        return f"{path}: folder {path.parent} does not exist"
    if path.exists() and not os.access(path, os.W_OK):
        return f"{path}: not writable"
    return None


def _parameter_table(log, result) -> dict[str, dict[str, object]]:
    from sysid.params import PARAM_NAMES, PARAM_UNITS

    table: dict[str, dict[str, object]] = {}
    fitted = result.params.as_dict()
    start = result.initial.as_dict()
    true = log.true.as_dict() if log.true is not None else None
    for j, joint in enumerate(log.joint_names):
        for name in PARAM_NAMES:
            row: dict[str, object] = {
                "fitted": float(fitted[name][j]),
                "initial": float(start[name][j]),
                "unit": PARAM_UNITS[name],
                "free": name in result.config.fit,
            }
            if true is not None:
                row["true"] = float(true[name][j])
                row["relative_error"] = float(fitted[name][j] / true[name][j] - 1.0)
                row["within_tolerance"] = bool(abs(row["relative_error"]) <= TOLERANCE[name])
            table[f"{joint}.{name}"] = row
    return table


def _summary(table: dict[str, dict[str, object]], fit_names: tuple[str, ...]) -> dict[str, object]:
    out: dict[str, object] = {"tolerance": TOLERANCE}
    if not any("true" in row for row in table.values()):
        return out
    worst = {}
    for name in fit_names:
        errs = [abs(row["relative_error"]) for key, row in table.items() if key.endswith(f".{name}")]
        worst[name] = float(max(errs))
    out["max_abs_relative_error"] = worst
    out["all_within_tolerance"] = bool(all(worst[n] <= TOLERANCE[n] for n in worst))
    return out


def _free_run_rms(log, params, cfg, usd_path) -> dict[str, list[float]]:
    """RMS error (per joint) of one open-loop run through the whole log from its first sample."""
    import numpy as np

    from sim.newton_env.config import DEFAULT_ROBOT_USD
    from sysid.hanging import build_hanging_robot
    from sysid.rollout import simulate

    robot = build_hanging_robot(log.joint_names, 1, usd_path=usd_path or DEFAULT_ROBOT_USD, requires_grad=False)
    q, qd = simulate(
        robot,
        params,
        log.q[:1],
        log.qd[:1],
        log.q_target[:-1, None, :],
        substeps=cfg.substeps,
        kp=log.kp if log.kp is not None else cfg.kp,
        kd=log.kd if log.kd is not None else cfg.kd,
        friction_eps=cfg.friction_eps,
    )
    return {
        "q_rad": np.sqrt(np.mean((q[:, 0] - log.q) ** 2, axis=0)).round(6).tolist(),
        "qd_rad_s": np.sqrt(np.mean((qd[:, 0] - log.qd) ** 2, axis=0)).round(6).tolist(),
    }


def _randomization_centres(log, result) -> dict[str, object]:
    """What the fit implies for the env's PD randomization (docs/SYSID.md): the motor strength scales both gains
    (centre of ``kp_factor``), the joint's viscous damping adds to the PD's kd (``kd_factor`` centre = strength +
    damping / kd). Medians over the joints (a joint whose gravity load the description gets wrong biases its own fit,
    not the median); means beside them; the armature per joint kind (no randomization field: the description's)."""
    import numpy as np

    from sim import lite3

    kd = log.kd if log.kd is not None else result.config.kd
    p = result.params
    kd_factor = p.strength + p.damping / kd
    kinds = [name.split("_", 1)[1] for name in log.joint_names]
    return {
        "kp_factor_median": float(np.median(p.strength)),
        "kd_factor_median": float(np.median(kd_factor)),
        "kp_factor_mean": float(p.strength.mean()),
        "kd_factor_mean": float(kd_factor.mean()),
        "armature_median_kg_m2": {
            kind: float(np.median([a for a, k in zip(p.armature, kinds) if k == kind]))
            for kind in lite3.JOINT_KINDS
            if kind in kinds
        },
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    commit = _commit()  # the code this run loads, before anything can change it
    from sim.runtime import quiet_warp

    quiet_warp()
    from sim import lite3
    from sim.newton_env.config import RobotCfg
    from sysid.fit import FitConfig, fit_log
    from sysid.log import LogError, load_log, save_log
    from sysid.params import PARAM_NAMES

    if args.synthetic == (args.log is not None):
        return _fail("give either a log file or --synthetic (not both)")
    for out in (args.out_json, args.out_png, args.save_log):
        if out is not None and (problem := _output_problem(out)):
            return _fail(problem)
    robot_cfg = RobotCfg()
    try:
        fit_names = tuple(n.strip() for n in args.fit.split(",") if n.strip())
        cfg = FitConfig(
            segment_steps=args.segment_steps,
            substeps=args.substeps,
            iterations=args.iterations,
            lr=args.lr,
            friction_eps=args.friction_eps,
            fit=fit_names,
            kp=robot_cfg.kp,
            kd=robot_cfg.kd,
        )
    except ValueError as e:
        return _fail(str(e))
    source: dict[str, object]
    if args.synthetic:
        from sysid.synthetic import excitation_targets, mujoco_log, newton_log, synthetic_truth

        legs = tuple(leg.strip() for leg in args.legs.split(",") if leg.strip())
        bad = [leg for leg in legs if leg not in lite3.LEGS]
        if bad or not legs:
            return _fail(f"--legs: unknown legs {bad or legs}; choose from {list(lite3.LEGS)}")
        names = tuple(f"{leg}_{kind}" for leg in lite3.LEGS if leg in legs for kind in lite3.JOINT_KINDS)
        if args.duration < 0.1:
            return _fail(f"--duration must be >= 0.1 s, got {args.duration}")
        true = synthetic_truth(names, args.seed)
        t, target = excitation_targets(names, args.duration, args.seed)
        try:
            if args.synthetic_source == "mujoco":
                log = mujoco_log(names, true, t, target, kp=cfg.kp, kd=cfg.kd)
            else:
                log = newton_log(
                    names, true, t, target, kp=cfg.kp, kd=cfg.kd, substeps=cfg.substeps, friction_eps=cfg.friction_eps
                )
        except FileNotFoundError as e:
            return _fail(str(e))
        source = {
            "synthetic": args.synthetic_source,
            "model": log.meta.get("source", ""),
            "duration_s": args.duration,
            "seed": args.seed,
        }
        if args.save_log is not None:
            save_log(log, args.save_log)
    else:
        try:
            log = load_log(args.log)
        except LogError as e:
            return _fail(str(e))
        source = {"file": str(args.log)}
    usd_path = None
    if args.inertials == "reference":
        import tempfile

        from sysid.hanging import reference_inertials_usd
        from sysid.synthetic import REFERENCE_MJCF

        tmp = tempfile.TemporaryDirectory()
        try:
            usd_path = reference_inertials_usd(Path(tmp.name) / "lite3_reference_inertials.usda", REFERENCE_MJCF)
        except (FileNotFoundError, ValueError) as e:
            return _fail(str(e))
    print(
        f"sysid: {log.num_joints} joints, {log.num_samples} samples ({log.duration:.2f} s), fitting "
        f"{', '.join(cfg.fit)} over {(log.num_samples - 1) // cfg.segment_steps} segments of "
        f"{cfg.segment_steps * 5} ms, {cfg.iterations} Adam iterations",
        flush=True,
    )

    def progress(it: int, loss: float) -> None:
        if args.print_every and (it % args.print_every == 0 or it == cfg.iterations - 1):
            print(f"  iteration {it:4d}  loss {loss:.6e}", flush=True)

    try:
        result = fit_log(log, cfg, progress=progress, usd_path=usd_path)
    except (ValueError, FloatingPointError) as e:
        return _fail(str(e))
    from sysid.plot import plot_fit

    table = _parameter_table(log, result)
    report = {
        "date": datetime.date.today().isoformat(),
        "device": "cpu",
        **commit,
        "argv": ["scripts/sysid.py", *(argv if argv is not None else sys.argv[1:])],
        "log": {
            **source,
            "joint_names": list(log.joint_names),
            "samples": log.num_samples,
            "rate_hz": 200.0,
        },
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "inertials": args.inertials,
        "loss_before": result.loss_before,
        "loss_after": result.loss_after,
        "free_run_rms_before": _free_run_rms(log, result.initial, cfg, usd_path),
        "free_run_rms_after": _free_run_rms(log, result.params, cfg, usd_path),
        "parameters": table,
        "summary": _summary(table, cfg.fit),
        "randomization_centres": _randomization_centres(log, result),
        "fit_seconds": round(result.seconds, 1),
        "loss_history": [[it, loss] for it, loss in result.history if it % 10 == 0 or it == len(result.history) - 1],
    }
    args.out_json.write_text(json.dumps(report, indent=2) + "\n")
    described = ", ".join(f"{k} {v}" for k, v in source.items())
    plot_fit(
        log,
        result,
        args.out_png,
        title=f"sysid ({described}; {args.inertials} inertials): loss {result.loss_before:.3e} -> "
        f"{result.loss_after:.3e}",
    )
    print(f"loss {result.loss_before:.4e} -> {result.loss_after:.4e} in {result.seconds:.0f} s")
    header = f"{'joint':10s}" + "".join(f"{n:>22s}" for n in PARAM_NAMES)
    print(header)
    for joint in log.joint_names:
        cells = []
        for name in PARAM_NAMES:
            row = table[f"{joint}.{name}"]
            cell = f"{row['fitted']:.4g}"
            if "true" in row:
                cell += f" ({100 * row['relative_error']:+.1f}%)"
            cells.append(f"{cell:>22s}")
        print(f"{joint:10s}" + "".join(cells))
    summary = report["summary"]
    if "all_within_tolerance" in summary:
        print(
            f"max |relative error|: {summary['max_abs_relative_error']}; all within tolerance: "
            f"{summary['all_within_tolerance']}"
        )
    print(f"wrote {args.out_json} and {args.out_png}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("sysid.py: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
