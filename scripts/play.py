"""Run a policy for a few envs and look at it: per-env progress, a chase-camera video, an animated USD.

    python scripts/play.py --checkpoint logs/kivi/model_100.pt [--num-envs 4 --seconds 5 --device cpu]
        [--command 0.6,0,0] [--terrain small|default|flat|high_platform|obstacle|tall_grass|blocked_camera]
        [--collision mujoco|newton] [--collision-interval 4] [--contact-gap 0.005] [--foot-contact-gap 0.035]
        [--leg-collider pipeline] [--video out.mp4 [--follow 0 --fps 25]] [--usd out.usda]

``--video``: left, a chase camera rendered by our own Warp ray caster (shaded heightfield + the robot's
collision primitives, 320x240); right, the robot's own depth view (newest delivered frame, colormapped; near =
red). Written with OpenCV (mp4v). ``--usd``: Newton's ViewerUSD, time-sampled transforms of every shape.
Robots spawn facing +x (the terrain's goal direction); the command is constant.

The checkpoint is read with ``torch.load(weights_only=True)`` (``--trust-checkpoint``: full pickle, runs code in the
file). Bad input (a missing or unreadable checkpoint, a value out of range, an output that cannot be written) is
one line on stderr and exit 2, before the env is built (docs/ERRORS.md); so is a flag that would do nothing
(``--follow`` without ``--video``, ``--fps`` without ``--video`` or ``--usd``).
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

import torch  # noqa: E402

import sim  # noqa: E402,F401  (thread policy before torch)


def terrain_choices() -> list[str]:
    """``--terrain``: the presets (``sim.task.TERRAIN_PRESETS``), then the scenario terrains
    (``evaluation.scenarios.SCENARIOS``)."""
    from evaluation.scenarios import SCENARIOS
    from sim.task import terrain_names

    return terrain_names() + list(SCENARIOS)


DEFAULT_FPS = 25.0
"""Frames per second of ``--video`` / ``--usd`` without ``--fps``."""


def build_parser() -> argparse.ArgumentParser:
    from learning.safe_load import TRUST_CHECKPOINT_HELP, OneLineArgumentParser
    from learning.variants import add_variant_arg
    from sim.task import add_sim_args

    p = OneLineArgumentParser(prog="play.py", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="checkpoint file (model_<iter>.pt)")
    p.add_argument("--trust-checkpoint", action="store_true", help=TRUST_CHECKPOINT_HELP)
    add_variant_arg(p, default=None, help="the checkpoint's expected variant, default: read from it", check=False)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--command", default="0.6,0,0", help="vx,vy,yaw_rate (m/s, m/s, rad/s), constant")
    add_sim_args(p, num_envs=4, terrains=terrain_choices(), terrain="small", check_terrain=False)
    p.add_argument("--video", type=Path, default=None, help="write a chase-camera + depth video (mp4)")
    p.add_argument("--follow", type=int, default=None, help="env the video follows (with --video; default 0)")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help=f"video / USD frame rate, <= 50 (the policy rate; with --video or --usd; default {DEFAULT_FPS:g})",
    )
    p.add_argument("--usd", type=Path, default=None, help="write an animated USD stage (.usda / .usdc)")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _fail(msg: str) -> int:
    print(f"play.py: error: {msg}", file=sys.stderr)
    return 2


def make_terrain(name: str, seed: int, seconds: float, vx: float):
    """``(terrain or None, curriculum?)`` for a --terrain name: a preset (``sim.task.terrain_preset``; the generated
    ones with the training curriculum) or a scenario's terrain (``evaluation.scenarios``, a ``Scenario``)."""
    from sim.task import TERRAIN_PRESETS, terrain_preset

    if name in TERRAIN_PRESETS:
        generator, _ = terrain_preset(name, seed=seed)
        if generator is None:
            return None, False
        from terrains import generate_terrain

        return generate_terrain(generator), True
    from evaluation.scenarios import ScenarioCfg, build_scenario

    return build_scenario(name, ScenarioCfg(seconds=seconds, vx=vx, seed=seed)), False


def main(argv=None) -> int:
    args = parse_args(argv)
    from evaluation.policy_io import EvalInputError, read_meta
    from learning.safe_load import device_problem, output_file_problem
    from learning.variants import variant_problem
    from sim.runtime import quiet_warp, resolve_device
    from sim.task import sim_args_problem, sim_overrides, terrain_problem

    quiet_warp()
    try:
        args.device = resolve_device(args.device)
    except ValueError as err:
        return _fail(str(err))
    problem = device_problem(args.device)
    if problem:
        return _fail(problem)
    if not args.checkpoint.exists():
        return _fail(f"--checkpoint {args.checkpoint} does not exist")
    if not args.checkpoint.is_file():
        return _fail(f"--checkpoint {args.checkpoint} is a folder; give a checkpoint file (model_<iter>.pt)")
    if args.variant is not None and variant_problem(args.variant):
        return _fail(f"--variant: {variant_problem(args.variant)}")
    problem = terrain_problem(args.terrain, terrain_choices())
    if problem:
        return _fail(problem)
    try:
        command = tuple(float(x) for x in args.command.split(","))
    except ValueError:
        command = ()
    if len(command) != 3:
        return _fail(f"--command must be vx,vy,yaw_rate (three numbers), got {args.command!r}")
    problem = sim_args_problem(args)
    if problem:
        return _fail(problem)
    if not args.seconds > 0:
        return _fail(f"--seconds must be > 0, got {args.seconds}")
    if args.follow is not None and not 0 <= args.follow < args.num_envs:
        return _fail(f"--follow must be in [0, {args.num_envs - 1}], got {args.follow}")
    if args.fps is not None and not 0 < args.fps <= 50:
        return _fail(f"--fps must be in (0, 50], got {args.fps}")
    if args.follow is not None and args.video is None:
        return _fail("--follow picks the env of the video: it needs --video")
    if args.fps is not None and args.video is None and args.usd is None:
        return _fail("--fps is the frame rate of --video / --usd: it needs one of them")
    args.follow = 0 if args.follow is None else args.follow
    args.fps = DEFAULT_FPS if args.fps is None else args.fps
    for flag, path in (("--video", args.video), ("--usd", args.usd)):
        problem = output_file_problem(path, flag) if path is not None else None
        if problem:
            return _fail(problem)
    if args.usd is not None and args.usd.suffix not in (".usd", ".usda", ".usdc"):
        return _fail(f"--usd {args.usd}: the file name must end in .usd, .usda or .usdc")
    try:
        variant = read_meta(args.checkpoint, trust=args.trust_checkpoint)["variant"]
    except EvalInputError as exc:
        return _fail(str(exc))
    if args.variant is not None and args.variant != variant:
        return _fail(f"--checkpoint {args.checkpoint} is a checkpoint of variant '{variant}', not '{args.variant}'")

    from evaluation.eval_env import make_eval_env
    from evaluation.policy_io import load_policy

    terrain, curriculum = make_terrain(args.terrain, args.seed, args.seconds, command[0])
    scenario = None
    if hasattr(terrain, "criterion"):  # a Scenario
        scenario, terrain = terrain, terrain.terrain
    t0 = time.perf_counter()
    try:
        env = make_eval_env(
            variant,
            terrain,
            args.num_envs,
            args.seconds,
            command=command,
            disturbances=scenario.disturbances if scenario is not None else None,
            device=args.device,
            seed=args.seed,
            spawn_spread=0.1 if scenario is not None else 0.0,
            curriculum=curriculum,
            depth_hook=scenario.depth_hook if scenario is not None and variant != "blind" else None,
            **sim_overrides(args),
        )
    except ValueError as exc:  # a config value out of range (e.g. --collision-interval 3 at decimation 4)
        return _fail(str(exc))
    try:
        policy = load_policy(env, variant, args.checkpoint, args.device, trust=args.trust_checkpoint)
    except EvalInputError as exc:
        return _fail(str(exc))
    print(
        f"[play] {variant} iteration {policy.iteration} ({args.checkpoint}); {args.num_envs} envs on {args.device}, "
        f"terrain {args.terrain}, collision {env.cfg.sim.collision} (pass every {env.cfg.sim.collision_interval} "
        f"substeps, gap {env.cfg.sim.contact_gap:g} m, feet {env.cfg.sim.foot_contact_gap:g} m, "
        f"{env.cfg.sim.leg_collider}), command {command}; ready in {time.perf_counter() - t0:.1f} s"
    )
    return run(env, policy, args)


def run(env, policy, args) -> int:
    import numpy as np

    steps = max(1, int(round(args.seconds / env.dt)))
    every = max(1, int(round(1.0 / (args.fps * env.dt))))
    fps = 1.0 / (every * env.dt)
    writer = cam = usd = None
    if args.video is not None:
        import cv2

        from sim.render import ChaseCamera, depth_panel

        args.video.parent.mkdir(parents=True, exist_ok=True)
        cam = ChaseCamera(env)
        size = (cam.cfg.width * 2, cam.cfg.height)
        writer = cv2.VideoWriter(str(args.video), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not writer.isOpened():
            return _fail(f"--video: OpenCV cannot write {args.video} (mp4v)")
    if args.usd is not None:
        from sim.render.usd_recorder import UsdRecorder

        usd = UsdRecorder(env.model, args.usd, fps)
    n = env.num_envs
    env.reset()
    policy.reset(torch.ones(n, dtype=torch.bool, device=env.device))
    obs = env.get_observations()
    start = env.base_pos.clone()
    falls = torch.zeros(n, dtype=torch.long, device=env.device)
    lin_err = torch.zeros(n, device=env.device)  # sums over the steps of |v_xy - cmd_xy| (m/s), |w_z - cmd| (rad/s)
    yaw_err = torch.zeros(n, device=env.device)
    frames = 0

    def frame(k: int) -> None:
        nonlocal frames
        if writer is not None:
            chase = cam.render(args.follow)
            depth = depth_panel(env, args.follow, (cam.cfg.width, cam.cfg.height))
            img = np.ascontiguousarray(np.hstack([chase, depth])[:, :, ::-1])
            cv2.putText(
                img,
                f"t={k * env.dt:4.1f}s env {args.follow}",
                (6, 16),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (255, 255, 255),
                1,
            )
            writer.write(img)
        if usd is not None:
            usd.record(env.state, frames * every * env.dt)
        frames += 1

    t0 = time.perf_counter()
    report_every = max(1, int(round(1.0 / env.dt)))
    with torch.no_grad():
        frame(0)
        for k in range(1, steps + 1):
            obs, _, dones, extras = env.step(policy(obs))
            policy.reset(dones)
            fell = dones & ~extras["time_outs"]
            falls += fell.long()
            lin_err += torch.norm(env.base_lin_vel[:, :2] - env.commands[:, :2], dim=1)
            yaw_err += (env.base_ang_vel[:, 2] - env.commands[:, 2]).abs()
            start = torch.where(dones[:, None], env.base_pos, start)  # distance restarts after a reset
            if k % every == 0:
                frame(k)
            if k % report_every == 0 or k == steps:
                dist = torch.norm(env.base_pos[:, :2] - start[:, :2], dim=1)
                speed = torch.norm(env.base_lin_vel[:, :2], dim=1)
                lvl = env.curriculum.levels if env.curriculum is not None else None
                print(f"[play] t={k * env.dt:5.2f} s")
                for i in range(n):
                    level = f"{int(lvl[i])}" if lvl is not None else "-"
                    print(
                        f"    env {i}: distance {float(dist[i]):5.2f} m  |v_xy| {float(speed[i]):4.2f} m/s  "
                        f"vx_b {float(env.base_lin_vel[i, 0]):+5.2f}  terrain level {level}  falls {int(falls[i])}"
                    )
    if writer is not None:
        writer.release()
        print(f"[play] video: {args.video} ({frames} frames at {fps:g} fps, {2 * cam.cfg.width}x{cam.cfg.height})")
    if usd is not None:
        usd.close()
        print(f"[play] usd: {args.usd} ({usd.frames} time samples at {fps:g} fps)")
    print(f"[play] {steps} steps in {time.perf_counter() - t0:.1f} s; falls per env {falls.tolist()}")
    fmt = lambda t: "[" + ", ".join(f"{v:.3f}" for v in (t / steps).tolist()) + "]"  # noqa: E731
    print(
        f"[play] tracking error (mean over the run) per env: |v_xy - cmd| {fmt(lin_err)} m/s, "
        f"|w_z - cmd| {fmt(yaw_err)} rad/s"
    )
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:
        print("play.py: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
