"""Throughput benchmark of the KiVi env: physics, sensors, full env step, rollout and training.

    python scripts/benchmark.py --device cpu|cuda --num-envs N --steps K [--terrain flat|default]
                                [--sensors on|off] [--train-iterations I] [--out FILE]

Steps the env with random actions after a warm-up and prints, as its last stdout line, one JSON object:
``device``, ``num_envs``, ``env_steps_per_s`` (full env step: physics + sensors + rewards + resets),
``physics_steps_per_s`` (200 Hz substeps per second, all worlds), ``physics_only_env_steps_per_s`` (the
captured physics graph alone, same model), ``peak_memory_mb``, ``terrain``, ``terrain_generation_s``,
``terrain_triangles``, ``depth_rays_per_s``, ``scan_rays_per_s``, ``depth_resolution``, with
``--train-iterations`` ``rollout_env_steps_per_s``, ``train_env_steps_per_s`` (the timed iterations and the rest of
the last background estimator update, which ``--estimator-overlap`` leaves in flight) and
``train_steady_env_steps_per_s`` (the timed iterations alone: that rest is waited for once per run, so this is the
rate of a long run), ``train_timed_s`` (the timed span, s, that rest included), and with ``--physics-breakdown``
``physics_breakdown`` (collision passes vs the whole physics step; on CUDA the heaviest kernels), and with
``--policy-checkpoint`` ``policy_env_steps_per_s`` and ``policy_physics_breakdown`` (stepping with a trained
policy's actions, the state training collects from).

Training runs with the acceleration ``scripts/train.py`` would use (``--acceleration fast`` on CUDA, ``eager`` on
the CPU; ``--eager`` and the knob flags as there); the JSON records it under ``acceleration`` and the estimator
schedule as ``estimator_epochs`` / ``estimator_mini_batches``. Every JSON also holds ``argv`` (the exact command
line), ``commit`` and ``date`` (``sim.runtime.provenance``). Memory: ``peak_memory_mb`` is the device memory in use
at the end (on CUDA torch's and Warp's allocations together, ``total - free``; on the CPU the peak resident set),
``torch_peak_allocated_mb`` / ``torch_peak_reserved_mb`` torch's CUDA allocator peaks.
"""

from __future__ import annotations

import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

import sim  # noqa: E402,F401  (sets thread policy before torch)
from learning.acceleration.config import acceleration_from_args  # noqa: E402
from learning.runner_cfg import add_estimator_train_args, estimator_train_overrides  # noqa: E402
from learning.safe_load import OneLineArgumentParser  # noqa: E402
from learning.variants import add_variant_arg  # noqa: E402
from sim.runtime import device_name, emit_json, quiet_warp, resolve_device, seconds_per_call  # noqa: E402
from sim.runtime import synchronize as sync  # noqa: E402
from sim.task import add_sim_args, make_sim_cfg, sim_args_problem, terrain_preset  # noqa: E402


def peak_memory_mb(device: str) -> float:
    if device.startswith("cuda"):
        free, total = torch.cuda.mem_get_info(torch.device(device))
        return round((total - free) / 2**20, 1)  # device-wide: Warp's and torch's allocations together
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def build_env(args):
    from sim.newton_env import EnvCfg, KiViEnv
    from sim.newton_env.sensors import SensorsCfg

    terrain = None
    terrain_info = {"terrain": args.terrain, "terrain_generation_s": 0.0, "terrain_triangles": 2}
    # the terrain keeps TerrainCfg's seed (0) whatever --seed, which seeds the sim
    gen_cfg, terrain_cfg = terrain_preset(args.terrain, num_rows=args.terrain_rows, num_cols=args.terrain_cols)
    if gen_cfg is not None:
        from terrains import generate_terrain
        from terrains.heightfield_mesh import heightfield_triangle_count

        t0 = time.perf_counter()
        terrain = generate_terrain(gen_cfg)
        terrain_info["terrain_generation_s"] = round(time.perf_counter() - t0, 3)
        terrain_info["terrain_triangles"] = heightfield_triangle_count(*terrain.heights.shape)
        terrain_info["terrain_tiles"] = f"{gen_cfg.num_rows}x{gen_cfg.num_cols} of {gen_cfg.tile_size:g} m"
    cfg = EnvCfg(
        sim=make_sim_cfg(args),
        terrain=terrain_cfg,
        sensors=SensorsCfg() if args.sensors == "on" else None,
    )
    return KiViEnv(cfg, terrain=terrain), terrain_info


def time_env_steps(env, steps: int, device: str, warmup: int = 0) -> float:
    """Wall seconds of ``steps`` env steps with random actions, after ``warmup`` untimed ones."""
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = iter(torch.randn(warmup + steps, env.num_envs, 12, generator=gen, device=env.device) * 0.5)
    for _ in range(warmup):
        env.step(next(actions))
    return steps * seconds_per_call(lambda: env.step(next(actions)), steps, device)


def time_policy_rollout(env, policy, obs, steps: int, device: str, warmup: int = 0) -> float:
    """Wall seconds of ``steps`` env steps driven by ``policy`` from observations ``obs`` (inference and the
    policy's per-env resets included), after ``warmup`` untimed ones."""

    def policy_step() -> None:
        nonlocal obs
        obs, _, dones, _ = env.step(policy(obs))
        policy.reset(dones)

    with torch.inference_mode():
        for _ in range(warmup):
            policy_step()
        return steps * seconds_per_call(policy_step, steps, device)


def time_physics_only(env, steps: int, device: str) -> float:
    return steps * seconds_per_call(env._run_physics, steps, device)


def time_policy_steps(env, checkpoint: Path, steps: int, device: str) -> dict:
    """Stepping with a trained policy's actions (``checkpoint``, variant kivi, inference included) after resetting
    every env (the random-action runs before leave robots lying on the terrain) and ``steps`` warm-up steps: the
    state training collects from, with fewer bodies on the ground than under random actions. Also the physics graph
    and its collision passes replayed at that state."""
    from evaluation.policy_io import EvalInputError, load_policy
    from sim.newton_env.profiling import physics_breakdown

    try:
        policy = load_policy(env, "kivi", checkpoint, str(env.device))
    except EvalInputError as err:
        raise SystemExit(f"benchmark.py: --policy-checkpoint: {err}") from None
    obs, _ = env.reset()
    policy.reset(torch.ones(env.num_envs, dtype=torch.bool, device=env.device))
    dt = time_policy_rollout(env, policy, obs, steps, device, warmup=steps)
    breakdown = physics_breakdown(env, max(5, steps // 4))
    return dict(
        policy_iteration=policy.iteration,
        policy_env_steps_per_s=round(steps * env.num_envs / dt, 1),
        policy_physics_breakdown=breakdown,
    )


def time_training(env, args) -> dict:
    from learning.runner_cfg import make_runner, make_train_cfg

    cfg = make_train_cfg(args.variant, estimator_train=args.estimator_train, acceleration=args.acceleration_cfg)
    if args.per_step_nan_check:  # rsl-rl's check at every step (a host sync each), as before 2026-12-13
        cfg["check_for_nan"], cfg["algorithm"]["check_for_nan"] = True, False
    runner = make_runner(env, args.variant, log_dir=None, device=str(env.device), train_cfg=cfg)
    # Rollout: env stepping with policy inference (estimator + actor), no learning.
    policy = runner.get_inference_policy()
    dt = time_policy_rollout(env, policy, env.get_observations(), args.steps, args.device, warmup=args.warmup)
    rollout = args.steps * env.num_envs / dt
    runner.learn(num_learning_iterations=1, init_at_random_ep_len=True)  # warm-up
    spent = time_update_parts(runner.alg, args.device)
    # With EstimatorTrainCfg.overlap the timed span starts and ends with no update in flight: it holds the timed
    # iterations' updates, the last of them not overlapped with any rollout (a conservative figure).
    overlap = runner.alg.overlap
    if overlap is not None:
        overlap.finish()
    sync(args.device)
    t0 = time.perf_counter()
    runner.learn(num_learning_iterations=args.train_iterations)
    sync_main_streams(args.device)
    t1 = time.perf_counter()
    if overlap is not None:
        overlap.finish()
    sync(args.device)
    dt = time.perf_counter() - t0
    tail = time.perf_counter() - t1  # the last background update's rest (overlap), else ~0
    steps = args.train_iterations * runner.cfg["num_steps_per_env"] * env.num_envs
    per_it = {k: round(v / args.train_iterations, 4) for k, v in spent.items()}
    per_it["ppo_update_s"] = round(per_it.pop("update_s") - per_it["estimator_update_s"], 4)
    per_it["collection_s"] = round(
        (dt - tail) / args.train_iterations - per_it["ppo_update_s"] - per_it["estimator_update_s"], 4
    )
    if overlap is not None:
        per_it["estimator_tail_s"] = round(tail, 4)
    return {
        "rollout_env_steps_per_s": round(rollout, 1),
        "train_env_steps_per_s": round(steps / dt, 1),
        "train_steady_env_steps_per_s": round(steps / (dt - tail), 1),
        "train_timed_s": round(dt, 4),
        "train_iterations": args.train_iterations,
        "variant": args.variant,
        "iteration_parts_s": per_it,
        "estimator_overlap": overlap is not None,
        "estimator_overlap_priority": overlap is not None and runner.alg.estimator_cfg.overlap_priority,
        "per_step_nan_check": args.per_step_nan_check,
        "estimator_cuda_graph": runner.alg.estimator_cfg.cuda_graph,
        "ppo_cuda_graph": runner.alg.graphed_update is not None,
        "act_cuda_graph": runner.alg.graphed_act is not None,
        "acceleration": args.acceleration_cfg.to_dict(),
        "estimator_epochs": runner.alg.estimator_cfg.num_learning_epochs,
        "estimator_mini_batches": runner.alg.estimator_cfg.num_mini_batches,
    }


def sync_main_streams(device: str) -> None:
    """Wait for torch's current stream and Warp's stream of ``device`` (not for other CUDA streams)."""
    if device.startswith("cuda"):
        import warp as wp

        torch.cuda.current_stream(device).synchronize()
        wp.synchronize_stream(wp.get_stream(device))


def time_update_parts(alg, device: str) -> dict[str, float]:
    """Wrap ``alg.update`` (PPO + estimator) and ``alg.update_estimator`` with timers synchronised with the main
    streams (torch's current and Warp's: a background estimator update on its own stream keeps running, and
    ``estimator_update_s`` is the time the iteration waits for it); returns the dict of accumulated seconds that the
    wrappers fill in."""
    spent = {"update_s": 0.0, "estimator_update_s": 0.0}

    def timed(fn, key):
        def wrapper(*a, **kw):
            sync_main_streams(device)
            t = time.perf_counter()
            out = fn(*a, **kw)
            sync_main_streams(device)
            spent[key] += time.perf_counter() - t
            return out

        return wrapper

    alg.update_estimator = timed(alg.update_estimator, "estimator_update_s")
    alg.update = timed(alg.update, "update_s")
    return spent


def build_parser() -> OneLineArgumentParser:
    p = OneLineArgumentParser(prog="benchmark.py", description=__doc__.splitlines()[0])
    add_sim_args(p, num_envs=16, terrains=("flat", "default"), terrain="flat", solver=True)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument(
        "--terrain-rows", type=int, default=10, help="difficulty rows of the default terrain (TerrainCfg.num_rows)"
    )
    p.add_argument(
        "--terrain-cols", type=int, default=20, help="type columns of the default terrain (TerrainCfg.num_cols)"
    )
    p.add_argument("--sensors", choices=["on", "off"], default="on")
    p.add_argument("--train-iterations", type=int, default=0)
    add_variant_arg(p, help="default kivi (the variant --train-iterations trains)")
    add_estimator_train_args(p)
    p.add_argument("--profile", action="store_true", help="also time the parts of the env step (synchronised)")
    p.add_argument(
        "--per-step-nan-check",
        action="store_true",
        help="training: rsl-rl's NaN check at every rollout step (a host sync each) instead of KiViPPO's "
        "once per iteration, for comparison",
    )
    p.add_argument(
        "--physics-breakdown",
        action="store_true",
        help="also time the collision passes apart from the physics step (and, on CUDA, its kernels)",
    )
    p.add_argument(
        "--policy-checkpoint",
        type=Path,
        default=None,
        help="also time stepping with this kivi checkpoint's actions (policy_env_steps_per_s) and split "
        "the physics step at that state (policy_physics_breakdown)",
    )
    p.add_argument("--out", type=Path, default=None)
    return p


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    problem = sim_args_problem(args)
    if problem:
        p.error(problem)
    if args.steps <= 0:
        p.error(f"--steps must be > 0 (got {args.steps})")
    if args.warmup < 0:
        p.error(f"--warmup must be >= 0 (got {args.warmup})")
    if args.policy_checkpoint is not None and not args.policy_checkpoint.is_file():
        p.error(f"--policy-checkpoint {args.policy_checkpoint} does not exist")
    try:
        args.estimator_train = estimator_train_overrides(args)
    except ValueError as err:
        p.error(str(err))
    try:
        args.device = resolve_device(args.device)
        args.acceleration_cfg = acceleration_from_args(args, args.device)
    except ValueError as err:
        p.error(str(err))
    quiet_warp()

    t0 = time.perf_counter()
    env, result = build_env(args)
    build_s = time.perf_counter() - t0
    env_dt = time_env_steps(env, args.steps, args.device, warmup=args.warmup)
    phys_dt = time_physics_only(env, args.steps, args.device)
    n = env.num_envs
    result.update(
        argv=["scripts/benchmark.py", *(sys.argv[1:] if argv is None else list(argv))],  # the exact command line
        device=device_name(args.device),
        num_envs=n,
        steps=args.steps,
        sensors=args.sensors,
        solver_iterations=env.cfg.sim.solver_iterations,
        ls_iterations=env.cfg.sim.ls_iterations,
        collision=env.cfg.sim.collision,
        collision_interval=env.cfg.sim.collision_interval,
        contact_gap=env.cfg.sim.contact_gap,
        foot_contact_gap=env.cfg.sim.foot_contact_gap,
        speculative_gap_max=env.cfg.sim.speculative_gap_max,
        leg_collider=env.cfg.sim.leg_collider,
        nconmax=env.cfg.sim.nconmax,
        contact_reduction=env.cfg.sim.contact_reduction,
        build_s=round(build_s, 2),
        env_steps_per_s=round(args.steps * n / env_dt, 1),
        physics_steps_per_s=round(args.steps * n * env.cfg.sim.decimation / phys_dt, 1),
        physics_only_env_steps_per_s=round(args.steps * n / phys_dt, 1),
    )
    if args.profile:
        from sim.newton_env.profiling import StepProfiler

        env.profiler = StepProfiler(args.device)
        time_env_steps(env, args.steps, args.device)
        result["step_profile_ms"] = env.profiler.table()
        print(env.profiler.markdown())
        env.profiler = None
    if args.physics_breakdown:
        from sim.newton_env.profiling import physics_breakdown

        result["physics_breakdown"] = physics_breakdown(env, args.steps)
    if args.policy_checkpoint is not None:
        result.update(time_policy_steps(env, args.policy_checkpoint, args.steps, args.device))
    if env.sensors is not None:
        from sim.raycast_depth import measure_sensor_throughput

        sens = measure_sensor_throughput(env.sensors.scene, n, args.device, iters=max(5, min(args.steps, 20)))
        result.update({k: sens[k] for k in ("depth_rays_per_s", "scan_rays_per_s", "depth_resolution")})
    if args.train_iterations > 0:
        result.update(time_training(env, args))
    result["peak_memory_mb"] = peak_memory_mb(args.device)
    if args.device.startswith("cuda"):
        result["torch_peak_allocated_mb"] = round(torch.cuda.max_memory_allocated(args.device) / 2**20, 1)
        result["torch_peak_reserved_mb"] = round(torch.cuda.max_memory_reserved(args.device) / 2**20, 1)
    emit_json(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
