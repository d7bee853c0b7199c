"""``scripts/sim2sim.py``: run an exported policy in MuJoCo on a robot MJCF over scenes x vision x commands.

Exit status: 0 done; 1 an input that cannot be used (missing / malformed policy, contract or MJCF, a model that
does not map onto the contract, an unwritable output), 2 bad arguments. Every error is one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from robot_runtime.contract import ContractError
from robot_runtime.policy import OnnxPolicy
from sim2sim.report import COMMANDS, format_table, parse_commands, summarise, write_json
from sim2sim.scenes import SCENES, parse_scenes
from sim2sim.simulation import (
    BLOCKED_FRAMES,
    DEPTH_RESOLUTIONS,
    EFFORT_SOURCES,
    PhysicsOptions,
    Sim2Sim,
    pd_schedule,
)
from sim2sim.video import ChaseVideo

PROG = "sim2sim.py"
AHEAD_KINDS = ("step", "obstacle")
"""Scene kinds whose feature lies ahead on +x: rows with a turning command are skipped there."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2
        print(f"{PROG}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _nonneg(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def _positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _count(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an int >= 1, got {text}")
    return v


def parse_args(argv=None) -> argparse.Namespace:
    p = _Parser(prog=PROG, description="Run an exported KiVi policy (ONNX + contract) in MuJoCo on a robot MJCF.")
    p.add_argument("--policy", type=Path, required=True, help="exported graph (policy.onnx)")
    p.add_argument("--contract", type=Path, default=None, help="policy.json (default: the .json next to --policy)")
    p.add_argument("--mjcf", type=Path, required=True, help="robot MJCF, e.g. DeepRobotics' Lite3.xml")
    p.add_argument("--scenes", default="all", help=f"comma list of {', '.join(SCENES)} (default all)")
    p.add_argument("--commands", default="all", help=f"comma list of {', '.join(COMMANDS)} (default all)")
    p.add_argument("--vision", default="clean,blocked", help="comma list of clean, blocked (default both)")
    p.add_argument("--episodes", type=_count, default=3, help="episodes per scene x vision x command (default 3)")
    p.add_argument("--seconds", type=_positive, default=10.0, help="episode length, s (default 10)")
    p.add_argument("--settle", type=_nonneg, default=1.0, help="s excluded from the tracking metrics (default 1)")
    p.add_argument("--seed", type=int, default=0, help="spawn and rough-ground seed (default 0)")
    p.add_argument("--timestep", type=_positive, default=0.001, help="physics step, s; divides the PD period")
    p.add_argument("--armature", type=_nonneg, default=None, help="leg joint armature, kg m^2 (default: the MJCF's)")
    p.add_argument("--damping", type=_nonneg, default=None, help="leg joint damping, N m s/rad (default: the MJCF's)")
    p.add_argument("--frictionloss", type=_nonneg, default=None, help="leg joint friction, N m (default: the MJCF's)")
    p.add_argument(
        "--pd-hz", type=_positive, default=None, help="PD rate, Hz (default: the contract's 200; a multiple of 50)"
    )
    p.add_argument("--effort-limit", choices=EFFORT_SOURCES, default="contract", help="torque limit source")
    p.add_argument(
        "--depth-resolution",
        choices=DEPTH_RESOLUTIONS,
        default="policy",
        help="ray-cast the policy's W x H (default; the training's point samples) or the raw sensor size",
    )
    p.add_argument(
        "--blocked-frame",
        choices=BLOCKED_FRAMES,
        default="no-data",
        help="blocked camera: all-zero raw frames through the contract's preprocessing (default), or a "
        "normalised image of near (0) / far (1)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the summary rows here (a JSON list)")
    p.add_argument("--video", type=Path, default=None, help="mp4 of the first episode of the first row")
    p.add_argument("--threads", type=_count, default=1, help="onnxruntime threads (default 1)")
    return p.parse_args(argv)


def _fail(msg: str, code: int = 1) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return code


def _writable(path: Path | None, flag: str) -> str | None:
    if path is None:
        return None
    if path.is_dir():
        return f"{flag} {path} is a folder"
    if not path.parent.is_dir():
        return f"{flag}: folder {path.parent} does not exist"
    return None


def video_hook(video: ChaseVideo, policy_hz: float, name: str):
    """``on_step`` callback adding a frame every ``policy_hz / video.fps`` policy steps, camera on the base."""
    every = max(1, int(round(policy_hz / video.fps)))

    def hook(sim: Sim2Sim, t: float) -> None:
        if int(round(t * policy_hz)) % every == 0:
            base = sim.data.xpos[sim.jm.base_body].copy()
            video.add(sim.data, base, f"{name}  t={t:4.1f} s  x={base[0]:5.2f} m")

    return hook


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        scenes = parse_scenes(args.scenes)
        commands = parse_commands(args.commands)
        physics = PhysicsOptions(
            timestep=args.timestep,
            armature=args.armature,
            damping=args.damping,
            frictionloss=args.frictionloss,
            effort_source=args.effort_limit,
            pd_hz=args.pd_hz,
        )
    except ValueError as e:
        return _fail(str(e), 2)
    vision = [v.strip() for v in args.vision.split(",") if v.strip()]
    if not vision or set(vision) - {"clean", "blocked"}:
        return _fail(f"--vision takes a comma list of clean, blocked; got {args.vision!r}", 2)
    if not args.policy.is_file():
        return _fail(f"--policy {args.policy} does not exist")
    if not args.mjcf.is_file():
        return _fail(f"--mjcf {args.mjcf} does not exist")
    for path, flag in ((args.json, "--json"), (args.video, "--video")):
        problem = _writable(path, flag)
        if problem:
            return _fail(problem)
    try:
        policy = OnnxPolicy(args.policy, args.contract, threads=args.threads)
    except ContractError as e:
        return _fail(str(e))
    c = policy.contract
    try:
        pd_schedule(c.policy_hz, physics.pd_hz or c.pd_hz, physics.timestep)
    except ValueError as e:
        return _fail(str(e), 2)
    if "blocked" in vision and not c.uses_vision:
        vision = [v for v in vision if v != "blocked"]
        print(f"[sim2sim] variant {c.variant} has no depth input: 'blocked' rows skipped")
    if not vision:
        return _fail("nothing to run: a blind policy has only 'clean' rows", 2)
    options = {
        "policy_iteration": c.iteration,
        "seconds": args.seconds,
        "timestep": physics.timestep,
        "armature": physics.armature,
        "damping": physics.damping,
        "frictionloss": physics.frictionloss,
        "effort_limit": physics.effort_source,
        "pd_hz": physics.pd_hz or c.pd_hz,
        "blocked_frame": args.blocked_frame,
        "depth_resolution": args.depth_resolution,
        "seed": args.seed,
    }
    rows: list[dict] = []
    t_start = time.time()
    for si, spec in enumerate(scenes):
        try:
            sim = Sim2Sim(
                policy,
                args.mjcf,
                spec,
                physics,
                seed=args.seed,
                depth_resolution=args.depth_resolution,
                blocked_frame=args.blocked_frame,
            )
        except ValueError as e:  # ModelMismatchError included
            return _fail(str(e))
        if si == 0:
            jm = sim.jm
            for attr, key in (
                ("dof_armature", "armature"),
                ("dof_damping", "damping"),
                ("dof_frictionloss", "frictionloss"),
            ):
                values = np.unique(getattr(sim.model, attr)[jm.dof_adr])  # what ran: the option or the MJCF's own
                options[key] = float(values[0]) if len(values) == 1 else getattr(sim.model, attr)[jm.dof_adr].tolist()
            print(f"[sim2sim] policy {args.policy} ({c.variant}, iteration {c.iteration}); model {args.mjcf}")
            print(f"[sim2sim] model joint order: {', '.join(jm.model_order)} (mapped by name)")
            print(
                f"[sim2sim] effort limits ({physics.effort_source}): {np.round(sim.pd.effort_limit, 2).tolist()} N m;"
                f" MJCF actuators: {np.round(jm.mjcf_effort_limit, 2).tolist()} N m"
            )
            print(
                f"[sim2sim] PD {physics.pd_hz or c.pd_hz:g} Hz, timestep {physics.timestep} s "
                f"({sim.substeps} per PD tick), armature "
                f"{np.unique(sim.model.dof_armature[jm.dof_adr]).tolist()}, damping "
                f"{np.unique(sim.model.dof_damping[jm.dof_adr]).tolist()}, frictionloss "
                f"{np.unique(sim.model.dof_frictionloss[jm.dof_adr]).tolist()}; stand height {sim.stand_height:.3f} m"
            )
            for w in jm.warnings:
                print(f"[sim2sim] warning: {w}")
        cmds = [n for n in commands if COMMANDS[n][2] == 0.0 or spec.kind not in AHEAD_KINDS]
        if len(cmds) < len(commands):
            print(
                f"[sim2sim] {spec.name}: turning commands skipped (the feature lies ahead on +x, a turn never meets it)"
            )
        for vis in vision:
            for cmd_name in cmds:
                results = []
                for ep in range(args.episodes):
                    rng = np.random.default_rng([args.seed, list(SCENES).index(spec.name), ep])  # paired across rows
                    video = None
                    if args.video is not None and not rows and ep == 0:
                        try:
                            video = ChaseVideo(args.video, sim.model, sim.robot_bodies, sim.scene.terrain_group)
                        except ValueError as e:
                            return _fail(str(e))
                    hook = None if video is None else video_hook(video, c.policy_hz, f"{spec.name} {vis} {cmd_name}")
                    results.append(
                        sim.run_episode(
                            COMMANDS[cmd_name], vis == "blocked", rng, args.seconds, args.settle, on_step=hook
                        )
                    )
                    if video is not None:
                        video.close()
                        print(f"[sim2sim] wrote video {args.video} ({video.frames} frames)")
                row = summarise(spec.name, vis == "blocked", cmd_name, results, options)
                rows.append(row)
                print(
                    f"[sim2sim] {spec.name:13s} {vis:7s} {cmd_name:7s} falls {row['falls']}/{row['episodes']}"
                    f" passed {row['passed']}  ({time.time() - t_start:.0f} s)",
                    flush=True,
                )
    print()
    print(format_table(rows))
    if args.json is not None:
        try:
            write_json(rows, args.json)
        except OSError as e:
            return _fail(f"cannot write --json {args.json}: {e}")
        print(f"[sim2sim] wrote {args.json}")
    return 0
