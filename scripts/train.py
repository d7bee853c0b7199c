"""Train a KiVi policy (or an ablation) with rsl-rl PPO on the Newton env.

    python scripts/train.py                      # GPU if present, else a CPU run that finishes in minutes
    python scripts/train.py --num-envs 4096      # the paper's scale (GPU)
    python scripts/train.py --variant gru --max-iterations 2000 --resume logs/kivi/gru/model_500.pt
    torchrun --nproc-per-node N scripts/train.py --distributed --num-envs 4096   # N GPUs, 4096 envs each

On a CPU-only machine the defaults shrink (16 envs, a 2 x 6 tile terrain, 10 iterations) and the script
says so.

Speed (docs/TRAINING.md, "Speed"): on a CUDA device training takes the ``fast`` acceleration preset (every CUDA graph,
the estimator update overlapped with the next rollout), on the CPU the ``eager`` one; ``--eager`` turns all of it
off, a knob flag (``--[no-]estimator-cuda-graph``, ``--estimator-overlap plain|priority|off``,
``--[no-]ppo-cuda-graph``, ``--[no-]act-cuda-graph``) overrides the preset. The resolved knobs and the estimator
schedule are printed at the start and saved in every checkpoint's config (``config["acceleration"]``).

Checkpoints (atomic, with config and curriculum state) go to ``--log-dir`` every ``--save-interval`` iterations and
at the end; TensorBoard logs go there too.

``--distributed`` (under torchrun): one process per GPU (``cuda:LOCAL_RANK``; on a CPU-only machine every rank
uses the CPU and the gloo backend), each with its own Newton model and ``--num-envs`` envs; rsl-rl averages the
gradients (PPO and estimator) and starts from rank 0's parameters. Rank r seeds torch and the sim with
``seed + r``; the terrain uses ``seed`` on every rank (identical terrain). Logs and checkpoints: rank 0 only;
``Curriculum/*`` is the mean over ranks. ``--sync-report DIR`` makes every rank write ``DIR/rank<r>.json``
(parameter/terrain digests, seeds, saved checkpoints) at the end, for tests.

Bad input fails fast, before the env is built, with one line on stderr and a non-zero exit (docs/ERRORS.md): the
arguments, the device, the log dir (created up front), and ``--resume`` (read with ``torch.load(weights_only=True)``,
``--trust-checkpoint`` for full pickle; variant, depth shape, observation groups and training state checked from
its metadata). ``--resume`` also takes a folder: its ``model_<N>.pt`` with the highest ``N``.

Ctrl-C (SIGINT, one process): training stops at the end of the current iteration, saves ``model_<it>.pt``
(atomic) and exits 130 with one line naming the file; a second Ctrl-C stops at once without saving.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
import warp as wp  # noqa: E402

import sim  # noqa: E402,F401  (thread policy before torch)
from learning.acceleration.config import (  # noqa: E402
    acceleration_from_args,
    acceleration_overrides,
    single_process_conflict,
)
from learning.checkpoint import CheckpointError, check_resumable, latest_checkpoint, load_checkpoint  # noqa: E402
from learning.estimator.config import EstimatorTrainCfg  # noqa: E402
from learning.runner_cfg import add_estimator_train_args, estimator_train_overrides  # noqa: E402
from learning.safe_load import TRUST_CHECKPOINT_HELP, OneLineArgumentParser, device_problem  # noqa: E402
from learning.variants import add_variant_arg  # noqa: E402
from sim.runtime import quiet_warp, resolve_device  # noqa: E402
from sim.task import add_sim_args, make_sim_cfg, sim_args_problem, terrain_preset  # noqa: E402


def build_parser() -> OneLineArgumentParser:
    p = OneLineArgumentParser(prog="train.py", description=__doc__.splitlines()[0])
    add_sim_args(
        p, num_envs_help="16 on the CPU, 4096 on a GPU", terrain=None, terrain_help="small on the CPU, default on a GPU"
    )
    add_variant_arg(p)
    p.add_argument("--max-iterations", type=int, default=None)
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        help="checkpoint to resume (optimizer, normalizers, curriculum, iteration count), or a folder: its "
        "model_<N>.pt with the highest N",
    )
    p.add_argument("--trust-checkpoint", action="store_true", help=TRUST_CHECKPOINT_HELP)
    p.add_argument("--log-dir", type=Path, default=ROOT / "logs")
    p.add_argument("--save-interval", type=int, default=None)
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget: stop (and save) after the last chunk of --save-interval iterations that "
        "fits, e.g. for a time-boxed GPU run that resumes later",
    )
    p.add_argument(
        "--armature-factor",
        type=float,
        nargs=2,
        metavar=("LOW", "HIGH"),
        default=(1.0, 1.0),
        help="log-uniform factor on the leg joints' armature per env (RandomizationCfg.armature_factor; default "
        "1 1: the fixed 0.01 kg m^2 the committed checkpoint trained with; 0.2 3.0 spans 0.002-0.03)",
    )
    add_estimator_train_args(p)
    p.add_argument(
        "--distributed",
        action="store_true",
        help="multi-GPU data-parallel training; launch with torchrun --nproc-per-node N "
        "(one process per GPU, --num-envs per process; gloo on CPU)",
    )
    p.add_argument(
        "--sync-report",
        type=Path,
        default=None,
        help="write DIR/rank<r>.json (parameter/terrain digests, seeds, checkpoints) at the end (tests)",
    )
    return p


def parse_args(argv=None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    problem = single_process_conflict(acceleration_overrides(args), args.distributed)
    if problem:
        raise SystemExit(f"train.py: {problem}")
    return args


def resolve_distributed(args: argparse.Namespace):
    """Rank/world of this process (``DistInfo``); with ``--distributed`` sets ``args.device`` to this rank's device."""
    from learning.distributed import DistInfo, device_for_rank, dist_info, launched_by_torchrun

    if not args.distributed:
        if int(os.environ.get("WORLD_SIZE", "1")) > 1:
            raise SystemExit("train.py: launched with WORLD_SIZE > 1 (torchrun) but without --distributed")
        return DistInfo()
    if not launched_by_torchrun():
        raise SystemExit(
            "train.py: --distributed needs the torchrun environment (WORLD_SIZE, LOCAL_RANK); "
            "launch with: torchrun --nproc-per-node N scripts/train.py --distributed ..."
        )
    info = dist_info()
    try:
        args.device = device_for_rank(args.device, info.local_rank)
    except ValueError as e:
        raise SystemExit(f"train.py: {e}") from None
    return info


def resolve_defaults(args: argparse.Namespace, verbose: bool = True) -> argparse.Namespace:
    try:
        args.device = resolve_device(args.device)
    except ValueError as err:
        raise SystemExit(f"train.py: {err}") from None
    problem = device_problem(args.device)
    if problem:
        raise SystemExit(f"train.py: {problem}")
    cpu = args.device == "cpu"
    shrunk = []
    if args.num_envs is None:
        args.num_envs = 16 if cpu else 4096
        shrunk.append(f"num_envs={args.num_envs}")
    if args.max_iterations is None:
        args.max_iterations = 10 if cpu else 1500
        shrunk.append(f"max_iterations={args.max_iterations}")
    if args.terrain is None:
        args.terrain = "small" if cpu else "default"
        shrunk.append(f"terrain={args.terrain}")
    if args.save_interval is None:
        args.save_interval = 5 if cpu else 100
    problem = sim_args_problem(args)
    if problem:
        raise SystemExit(f"train.py: {problem}")
    if args.max_iterations <= 0:
        raise SystemExit(f"train.py: --max-iterations must be > 0, got {args.max_iterations}")
    if args.save_interval <= 0:
        raise SystemExit(f"train.py: --save-interval must be > 0, got {args.save_interval}")
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise SystemExit(f"train.py: --max-minutes must be > 0, got {args.max_minutes}")
    lo, hi = args.armature_factor
    if not 0 < lo <= hi:
        raise SystemExit(f"train.py: --armature-factor must be 0 < LOW <= HIGH, got {lo} {hi}")
    try:
        args.estimator_train = estimator_train_overrides(args)
        args.acceleration_cfg = acceleration_from_args(args, args.device, distributed=args.distributed)
        args.estimator_schedule = EstimatorTrainCfg(**args.estimator_train)
    except ValueError as err:
        raise SystemExit(f"train.py: {err}") from None
    if args.resume is not None and not args.resume.exists():
        raise SystemExit(f"train.py: --resume checkpoint {args.resume} does not exist")
    if cpu and shrunk and verbose:
        print(f"[train] no GPU: CPU defaults {', '.join(shrunk)} (a smoke-scale run that finishes in minutes)")
    return args


def speed_summary(args: argparse.Namespace) -> str:
    """One line: the resolved acceleration knobs (``args.acceleration_cfg``) and the estimator schedule."""
    epochs, batches = args.estimator_schedule.num_learning_epochs, args.estimator_schedule.num_mini_batches
    return (
        f"acceleration {args.acceleration_cfg.summary()}; estimator schedule {epochs} epoch{'s' * (epochs != 1)} x "
        f"{batches} mini-batch{'es' * (batches != 1)} (EstimatorTrainCfg, the same under every preset)"
    )


def prepare_outputs(args: argparse.Namespace, is_main: bool = True) -> None:
    """Create the log dir (main rank) and the ``--sync-report`` folder now, so that a path that cannot be created
    fails before the env is built."""
    targets = [("--log-dir", args.log_dir, args.log_dir / args.variant)] if is_main else []
    if args.sync_report is not None:
        targets.append(("--sync-report", args.sync_report, args.sync_report))
    for flag, given, folder in targets:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise SystemExit(f"train.py: {flag} {given}: cannot create folder {folder}: {e.strerror or e}") from None
        if not os.access(folder, os.W_OK | os.X_OK):
            raise SystemExit(f"train.py: {flag} {given}: folder {folder} is not writable")


def check_resume(args: argparse.Namespace) -> None:
    """Read ``--resume`` (a folder: its newest ``model_<N>.pt``) and check what fits without the env: the variant,
    the depth shape of ``make_env``'s sensors, that every observation group the config reads was saved, the
    training state. The obs shapes are checked again against the env when the runner loads it.

    Raises:
        SystemExit: one line naming the file and the problem.
    """
    if args.resume is None:
        return
    if args.resume.is_dir():
        latest = latest_checkpoint(args.resume)
        if latest is None:
            raise SystemExit(f"train.py: --resume {args.resume}: no model_<N>.pt checkpoint in this folder")
        args.resume = latest
    from learning.runner_cfg import make_train_cfg
    from sim.newton_env.sensors import SensorsCfg

    try:
        ckpt = load_checkpoint(args.resume, "cpu", trust=args.trust_checkpoint)
        known = {} if args.variant == "blind" else {"depth": SensorsCfg().depth_shape}
        check_resumable(ckpt, args.variant, make_train_cfg(args.variant)["obs_groups"], known, str(args.resume))
    except CheckpointError as e:
        raise SystemExit(f"train.py: --resume: {e}") from None
    problem = terrain_grid_problem(ckpt, args.terrain)
    if problem:
        raise SystemExit(f"train.py: --resume {args.resume}: {problem}")


def terrain_grid_problem(ckpt: dict, terrain: str) -> str | None:
    """``None`` if the checkpoint's curriculum (if any) was saved on a terrain of preset ``terrain``'s rows x
    columns, else one line naming both (the curriculum's levels only mean something on the same grid)."""
    from learning.checkpoint import ENV_STATE_KEY

    saved = (ckpt.get(ENV_STATE_KEY) or {}).get("curriculum") if isinstance(ckpt, dict) else None
    if not isinstance(saved, dict) or "num_rows" not in saved:
        return None
    generator, _ = terrain_preset(terrain)
    if generator is None:
        return None  # flat ground: no curriculum to restore
    grid, want = (saved["num_rows"], saved.get("num_cols")), (generator.num_rows, generator.num_cols)
    if grid == want:
        return None
    return (
        f"its curriculum is for a {grid[0]} x {grid[1]} terrain, --terrain {terrain} is {want[0]} x {want[1]} "
        "(resume with the terrain it trained on, e.g. --terrain default)"
    )


class StopOnSigint:
    """While active (one process): the first SIGINT asks the runner to stop after the current iteration (it saves
    a checkpoint), a second one raises KeyboardInterrupt at once."""

    def __init__(self, runner, tag: str) -> None:
        self.runner, self.tag, self.previous = runner, tag, None

    def _handler(self, signum, frame) -> None:
        if self.runner.stop_requested:
            raise KeyboardInterrupt
        self.runner.request_stop()
        # os.write, not print: the handler may run while the main thread is inside a print to stdout
        os.write(
            2,
            f"{self.tag} Ctrl-C: stopping after this iteration and saving a checkpoint "
            f"(Ctrl-C again: stop now, unsaved)\n".encode(),
        )

    def __enter__(self):
        self.previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        signal.signal(signal.SIGINT, self.previous)


def make_env(args, sim_seed: int | None = None):
    """The env of ``args``; ``sim_seed`` (default ``args.seed``) seeds the sim (``seed + rank`` when distributed),
    the terrain always uses ``args.seed`` so that every rank trains on the same terrain."""
    from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg
    from sim.newton_env.sensors import SensorsCfg

    sim_seed = args.seed if sim_seed is None else sim_seed
    _, terrain = terrain_preset(args.terrain, seed=args.seed)
    # Namespaces without the collision flags (benchmark_scaling.py's) leave them to SimCfg.
    cfg = EnvCfg(
        sim=make_sim_cfg(args, seed=sim_seed),
        terrain=terrain,
        sensors=None if args.variant == "blind" else SensorsCfg(),
        randomization=RandomizationCfg(armature_factor=tuple(getattr(args, "armature_factor", (1.0, 1.0)))),
    )
    return KiViEnv(cfg)


def terrain_digest(env) -> str:
    """SHA-256 of the env's terrain (heights, tile origins and types); ``"flat"`` for the plane."""
    terrain = getattr(env, "terrain", None)
    if terrain is None:
        return "flat"
    from learning.distributed import tensor_digest

    return tensor_digest(
        (name, torch.as_tensor(getattr(terrain, name))) for name in ("heights", "tile_origins", "tile_type_ids")
    )


def model_digests(runner) -> dict:
    """Digests of the actor (without estimator), estimator and critic parameters, and of their full state
    (parameters + normaliser buffers), plus the plain parameter sum."""
    from learning.distributed import state_digest, tensor_digest

    actor, critic = runner.alg._raw_actor, runner.alg._raw_critic
    named = dict(actor.named_parameters())
    params = list(named.values()) + list(critic.parameters())
    return {
        "policy_params": tensor_digest((n, p) for n, p in named.items() if not n.startswith("estimator.")),
        "estimator_params": tensor_digest((n, p) for n, p in named.items() if n.startswith("estimator.")),
        "critic_params": tensor_digest(critic.named_parameters()),
        "actor_state": state_digest(actor.state_dict()),
        "critic_state": state_digest(critic.state_dict()),
        "param_sum": float(sum(p.detach().double().sum() for p in params)),
    }


def write_sync_report(path: Path, info, args, env, runner, sim_seed: int, initial: dict) -> None:
    import json

    from learning.distributed import backend_for

    path.mkdir(parents=True, exist_ok=True)
    report = {
        "rank": info.rank,
        "local_rank": info.local_rank,
        "world_size": info.world_size,
        "pid": os.getpid(),
        "device": str(env.device),
        "backend": backend_for(env.device) if info.is_distributed else None,
        "seed": args.seed,
        "sim_seed": sim_seed,
        "terrain_digest": terrain_digest(env),
        "initial": initial,
        "final": model_digests(runner),
        "learning_rate": float(runner.alg.learning_rate),
        "completed_iterations": runner.alg.completed_iterations,
        "has_writer": runner.logger.writer is not None,
        "saved_checkpoints": list(runner.saved_checkpoints),
        "curriculum_local": runner.logger.last_local,
        "curriculum_reduced": runner.logger.last_reduced,
    }
    tmp = path / f"rank{info.rank}.json.tmp"
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, path / f"rank{info.rank}.json")


def learn(runner, args: argparse.Namespace, tag: str) -> None:
    """``--max-iterations`` iterations; with ``--max-minutes``, in chunks of ``--save-interval`` iterations (each
    ends with a checkpoint), stopping before a chunk that would not fit the remaining time (every rank decides
    on rank 0's clock, so distributed runs stop together). The first rollout starts at random episode lengths
    (the train config's ``init_at_random_ep_len``), resumed runs too: episodes restart at a resume anyway."""
    random_ep_len = bool(runner.cfg.get("init_at_random_ep_len", True))
    if args.max_minutes is None:
        runner.learn(num_learning_iterations=args.max_iterations, init_at_random_ep_len=random_ep_len)
        return
    from learning import distributed

    budget, t0, done, chunk_s = args.max_minutes * 60.0, time.perf_counter(), 0, 0.0
    while done < args.max_iterations and not runner.stop_requested:
        elapsed = distributed.broadcast_float(time.perf_counter() - t0)
        if done > 0 and elapsed + chunk_s > budget:
            print(
                f"{tag} time budget: {elapsed / 60:.1f} of {args.max_minutes} min used, one more chunk of "
                f"{chunk_s:.0f} s does not fit; stopping after {done} iterations"
            )
            break
        n = min(args.save_interval, args.max_iterations - done)
        t_chunk = time.perf_counter()
        runner.learn(num_learning_iterations=n, init_at_random_ep_len=random_ep_len and done == 0)
        chunk_s = time.perf_counter() - t_chunk
        done += n


def main(argv=None) -> int:
    args = parse_args(argv)
    info = resolve_distributed(args)
    args = resolve_defaults(args, verbose=info.is_main)
    check_resume(args)
    prepare_outputs(args, info.is_main)
    quiet_warp()
    tag = f"[train rank {info.rank}/{info.world_size}]" if info.is_distributed else "[train]"
    if info.is_main:
        print(f"{tag} {speed_summary(args)}")
    sim_seed = args.seed + info.rank  # per-rank torch / sim seed; the terrain keeps args.seed
    torch.manual_seed(sim_seed)
    from learning import distributed, make_runner

    if info.is_distributed:
        # Before the env: makes cuda:LOCAL_RANK current; NCCL on CUDA, gloo on CPU (KiViRunner reuses the group).
        distributed.init_process_group(args.device, info)
        if args.device.startswith("cuda"):
            wp.set_device(args.device)  # Warp allocations outside the env's ScopedDevice go to this rank's GPU too
        print(
            f"{tag} process group: backend={distributed.backend_for(args.device)}, device={args.device}, "
            f"seed={sim_seed} (terrain seed {args.seed})"
        )
    runner, training = None, False
    try:
        t0 = time.perf_counter()
        env = make_env(args, sim_seed=sim_seed)
        log_dir = args.log_dir / args.variant
        collision = env.cfg.sim.collision
        if env.cfg.sim.collision_interval > 1:
            collision += f" every {env.cfg.sim.collision_interval} substeps"
        sim_cfg = env.cfg.sim
        feet = f", {sim_cfg.leg_collider}" if sim_cfg.collision == "newton" else ""
        collision += f" (contact gap {sim_cfg.contact_gap:g} m, feet {sim_cfg.foot_contact_gap:g} m{feet}" + (
            f", speculative up to {sim_cfg.speculative_gap_max:g} m)"
            if sim_cfg.speculative_gap_max is not None
            else ")"
        )
        print(
            f"{tag} env ready in {time.perf_counter() - t0:.1f} s: {args.num_envs} envs on {args.device}, "
            f"terrain={args.terrain}, collision={collision}, variant={args.variant}; "
            f"logs and checkpoints in {log_dir}" + (" (rank 0 writes them)" if info.is_distributed else "")
        )
        try:
            runner = make_runner(
                env,
                args.variant,
                log_dir=str(log_dir),
                device=str(env.device),
                save_interval=args.save_interval,
                estimator_train=args.estimator_train,
                acceleration=args.acceleration_cfg,
                resume=str(args.resume) if args.resume is not None else None,
                trust_checkpoint=args.trust_checkpoint,
            )
        except CheckpointError as e:
            raise SystemExit(f"train.py: --resume: {e}") from None
        if args.resume is not None:
            print(f"{tag} resumed {args.resume} at iteration {runner.current_learning_iteration}")
            curriculum = getattr(env, "curriculum", None)
            if info.rank > 0 and curriculum is not None:
                # The checkpoint holds rank 0's curriculum (levels + generator); keep this rank's random stream its own.
                curriculum.generator.manual_seed(sim_seed * 1_000_003 + runner.current_learning_iteration)
        initial = model_digests(runner) if args.sync_report is not None else {}
        training = True
        if info.is_distributed:  # every rank must stop at the same iteration: Ctrl-C keeps its default here
            learn(runner, args, tag)
        else:
            with StopOnSigint(runner, tag):
                learn(runner, args, tag)
        if runner.stop_requested:
            saved = runner.stop_checkpoint or (runner.saved_checkpoints[-1] if runner.saved_checkpoints else None)
            n = runner.alg.completed_iterations
            print(
                f"train.py: interrupted; {n} iteration{'s' if n != 1 else ''} completed, "
                + (f"saved {saved} (continue with --resume {saved})" if saved else "no checkpoint saved"),
                file=sys.stderr,
            )
            return 130
        if args.sync_report is not None:
            write_sync_report(args.sync_report, info, args, env, runner, sim_seed, initial)
        distributed.barrier()  # rank 0 has written its final checkpoint
        if info.is_main:
            checkpoints = sorted(log_dir.glob("model_*.pt"), key=lambda p: p.stat().st_mtime)
            last = checkpoints[-1] if checkpoints else None
            print(f"{tag} done: {runner.alg.completed_iterations} iterations completed; last checkpoint {last}")
        else:
            print(f"{tag} done: {runner.alg.completed_iterations} iterations completed")
    except KeyboardInterrupt:
        saved = runner.saved_checkpoints[-1] if runner is not None and runner.saved_checkpoints else None
        if not training:
            when = "before training started"
        elif runner.stop_requested:
            when = "again, before the checkpoint was saved"
        else:  # --distributed: Ctrl-C is not turned into a save there
            when = "during training (no final checkpoint in a --distributed run)"
        print(
            f"train.py: interrupted {when}; " + (f"last checkpoint {saved}" if saved else "no checkpoint saved"),
            file=sys.stderr,
        )
        return 130
    finally:
        distributed.destroy_process_group()
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except KeyboardInterrupt:  # before main's own handler (argument and --resume checks)
        print("train.py: interrupted before training started; no checkpoint saved", file=sys.stderr)
        raise SystemExit(130) from None
