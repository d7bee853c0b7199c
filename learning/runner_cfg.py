"""rsl-rl runner config for a variant, and the runner (OnPolicyRunner + checkpoint metadata/atomic save/env hook).

Usage::

    from learning import make_runner
    runner = make_runner(env, "kivi", log_dir="logs/kivi", device="cuda:0")
    runner.learn(num_learning_iterations=10000)
    runner = make_runner(env, "kivi", log_dir=..., device=..., resume="logs/kivi/model_500.pt")

Stopping early (e.g. on Ctrl-C, see ``scripts/train.py``): ``runner.request_stop()`` from a signal handler makes
``learn`` stop at the end of the current iteration and save ``model_<it>.pt`` (atomic) in the log dir; its path is
``runner.stop_checkpoint``.
"""

from __future__ import annotations

import copy
import os
from itertools import chain

from rsl_rl.env import VecEnv
from rsl_rl.runners import OnPolicyRunner

from learning.acceleration.config import (
    ALGORITHM_FIELDS,
    ESTIMATOR_FIELDS,
    AccelerationCfg,
    acceleration_overrides,
    add_acceleration_args,
    knobs_of_train_cfg,
)
from learning.checkpoint import (
    ENV_STATE_KEY,
    META_KEY,
    CheckpointMismatchError,
    build_meta,
    check_compatible,
    env_state_dict,
    load_checkpoint,
    load_env_state,
    save_atomic,
)
from learning.distributed import ReducingLogger, dist_info, init_process_group
from learning.estimator.config import EstimatorTrainCfg
from learning.variants import get_variant, obs_groups_for


def _merge(base: dict, overrides: dict | None) -> dict:
    out = copy.deepcopy(base)
    for k, v in (overrides or {}).items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def make_train_cfg(
    variant: str = "kivi",
    num_steps_per_env: int = 24,
    save_interval: int = 50,
    experiment_name: str = "kivi",
    actor_hidden_dims: tuple[int, ...] = (512, 256, 128),
    critic_hidden_dims: tuple[int, ...] = (512, 256, 128),
    activation: str = "elu",
    init_noise_std: float = 1.0,
    estimator_overrides: dict | None = None,
    estimator_train: dict | None = None,
    algorithm_overrides: dict | None = None,
    obs_groups: dict[str, list[str]] | None = None,
    logger: str | dict = "tensorboard",
    acceleration: AccelerationCfg | None = None,
) -> dict:
    """The rsl-rl runner config dict of ``variant`` (standard PPO defaults, KiVi actor/algorithm classes).

    Args:
        estimator_overrides: :class:`EstimatorCfg` field overrides (architecture).
        estimator_train: :class:`EstimatorTrainCfg` fields (lr, epochs, mini-batches, depth_dtype, loss weights).
        algorithm_overrides: PPO keyword overrides (e.g. ``{"num_learning_epochs": 2}``).
        obs_groups: replaces the default ``obs_groups`` (see :func:`learning.variants.obs_groups_for`).
        acceleration: the performance knobs (:class:`learning.acceleration.config.AccelerationCfg`, what the scripts
            resolve from the device and their flags); then ``estimator_train`` and ``algorithm_overrides`` must not
            set them. None: the knobs those two set, else all off (the eager path).

    The config's ``"acceleration"`` entry records the knobs the run uses (``acceleration.to_dict()``, or with
    ``acceleration=None`` the values read back from the config with ``preset`` None), so a checkpoint says how it
    was trained.

    Raises:
        ValueError: a knob set both by ``acceleration`` and by ``estimator_train`` / ``algorithm_overrides``; a bad
            field value.
    """
    est_cfg = get_variant(variant, estimator_overrides)  # validates name and overrides
    if acceleration is not None:
        clash = sorted(set(estimator_train or {}) & set(ESTIMATOR_FIELDS)) + sorted(
            set(algorithm_overrides or {}) & set(ALGORITHM_FIELDS)
        )
        if clash:
            raise ValueError(f"make_train_cfg: {', '.join(clash)} given beside acceleration, which sets them")
        estimator_train = {**(estimator_train or {}), **acceleration.estimator_train_fields()}
        algorithm_overrides = {**(algorithm_overrides or {}), **acceleration.algorithm_fields()}
    train = EstimatorTrainCfg(**(estimator_train or {}))
    algorithm = {
        "class_name": "learning.kivi_ppo:KiViPPO",
        "num_learning_epochs": 5,
        "num_mini_batches": 4,
        "learning_rate": 1e-3,
        "schedule": "adaptive",
        "desired_kl": 0.01,
        "gamma": 0.99,
        "lam": 0.95,
        "clip_param": 0.2,
        "entropy_coef": 0.01,
        "value_loss_coef": 1.0,
        "use_clipped_value_loss": True,
        "max_grad_norm": 1.0,
        "optimizer": "adam",
        "check_for_nan": True,
        "cuda_graph_update": False,
        "cuda_graph_act": False,
        "estimator_cfg": train.to_dict(),
    }
    cfg = {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": save_interval,
        "experiment_name": experiment_name,
        "run_name": variant,
        "logger": logger,
        # rsl-rl's NaN check syncs with the device at every step; KiViPPO's checks once per iteration, before the
        # update (algorithm "check_for_nan").
        "check_for_nan": False,
        "torch_compile_mode": None,
        # Isaac Lab's init_at_random_ep_len: the first rollout of every run (a resumed one too) starts each env at a
        # random episode length in [0, max_episode_length), so time-outs are spread over the steps instead of all
        # landing on the same one (spikes in the curves, value targets biased by synchronised resets).
        "init_at_random_ep_len": True,
        "obs_groups": copy.deepcopy(obs_groups)
        if obs_groups is not None
        else obs_groups_for(variant, estimator_overrides=estimator_overrides),
        "actor": {
            "class_name": "learning.models:KiViActor",
            "variant": variant,
            "estimator_cfg": {k: v for k, v in (estimator_overrides or {}).items()},
            "hidden_dims": list(actor_hidden_dims),
            "activation": activation,
            "obs_normalization": True,
            # rsl-rl's GaussianDistribution, sampled without torch.normal's host read (learning/action_distribution.py)
            "distribution_cfg": {
                "class_name": "learning.action_distribution:SyncFreeGaussianDistribution",
                "init_std": init_noise_std,
                "std_type": "scalar",
            },
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(critic_hidden_dims),
            "activation": activation,
            "obs_normalization": True,
        },
        "algorithm": _merge(algorithm, algorithm_overrides),
        "kivi": {"variant": variant, "estimator": est_cfg.to_dict()},
    }
    if acceleration is not None:
        cfg["acceleration"] = acceleration.to_dict()
    else:
        cfg["acceleration"] = {"preset": None, **knobs_of_train_cfg(cfg), "sources": {"preset": "none (library call)"}}
    return cfg


ESTIMATOR_TRAIN_FLAGS = {"estimator_epochs": "num_learning_epochs", "estimator_mini_batches": "num_mini_batches"}
"""Command-line flags (``--estimator-epochs``, ``--estimator-mini-batches``) -> :class:`EstimatorTrainCfg` fields."""


def add_estimator_train_args(parser) -> None:
    """Add the estimator's method flags ``--estimator-epochs``, ``--estimator-mini-batches`` (default: the
    :class:`EstimatorTrainCfg` schedule), ``--estimator-compile [step|sequence]`` (``EstimatorTrainCfg.compile_scope``),
    ``--estimator-bf16`` (``EstimatorTrainCfg.precision = "bfloat16"``), and the performance flags of
    :func:`learning.acceleration.config.add_acceleration_args`: ``--acceleration fast|eager`` / ``--eager`` and the
    knobs ``--estimator-cuda-graph``, ``--estimator-overlap``, ``--ppo-cuda-graph``, ``--act-cuda-graph`` (each
    overriding the preset; resolve them with :func:`learning.acceleration.config.acceleration_from_args`)."""
    defaults = EstimatorTrainCfg()
    parser.add_argument(
        "--estimator-epochs",
        type=int,
        default=None,
        help="estimator passes over each rollout (EstimatorTrainCfg.num_learning_epochs; default "
        f"{defaults.num_learning_epochs}, under every --acceleration preset)",
    )
    parser.add_argument(
        "--estimator-mini-batches",
        type=int,
        default=None,
        help="env mini-batches per estimator pass (EstimatorTrainCfg.num_mini_batches; default "
        f"{defaults.num_mini_batches}, under every --acceleration preset)",
    )
    parser.add_argument(
        "--estimator-compile",
        nargs="?",
        const="step",
        default=None,
        choices=("step", "sequence"),
        help="torch.compile the estimator update's memory-transformer step (step, the default) or "
        "its whole segment after the depth CNN (sequence); EstimatorTrainCfg.compile_scope; "
        "turns the fast preset's estimator graph off",
    )
    parser.add_argument(
        "--estimator-bf16",
        action="store_true",
        help="run the estimator update's forward pass under bfloat16 autocast "
        "(EstimatorTrainCfg.precision; parameters and loss stay float32)",
    )
    add_acceleration_args(parser)


def estimator_train_overrides(args) -> dict:
    """The method fields of :func:`make_train_cfg`'s ``estimator_train`` given by the flags (schedule, compile scope,
    precision; unset flags are left out). The performance knobs are an
    :class:`~learning.acceleration.config.AccelerationCfg` (``make_train_cfg(acceleration=...)``).

    Raises:
        ValueError: naming the flag, for a value <= 0.
    """
    out = {}
    for flag, field_name in ESTIMATOR_TRAIN_FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            if value <= 0:
                raise ValueError(f"--{flag.replace('_', '-')} must be > 0, got {value}")
            out[field_name] = value
    if getattr(args, "estimator_compile", None):
        out["compile_scope"] = args.estimator_compile
    if getattr(args, "estimator_bf16", False):
        out["precision"] = "bfloat16"
    return out


def ppo_update_overrides(args) -> dict:
    """``algorithm_overrides`` of :func:`make_train_cfg` from the PPO / act graph flags given on the command line
    (``--[no-]ppo-cuda-graph``, ``--[no-]act-cuda-graph``; empty when unset), without any preset: for a config
    built without an :class:`~learning.acceleration.config.AccelerationCfg`."""
    given = acceleration_overrides(args)
    names = {"ppo_cuda_graph": "cuda_graph_update", "act_cuda_graph": "cuda_graph_act"}
    return {field_name: given[knob] for knob, field_name in names.items() if knob in given}


class _StopRequested(Exception):
    """Raised at the end of an iteration after :meth:`KiViRunner.request_stop` (caught by ``KiViRunner.learn``)."""


class _IterationEndLogger(ReducingLogger):
    """:class:`ReducingLogger` that calls ``on_iteration_end()`` after logging each iteration (rsl-rl logs once per
    iteration, after the update and before the periodic save)."""

    on_iteration_end = None

    def log(self, *args, **kwargs) -> None:
        super().log(*args, **kwargs)
        if self.on_iteration_end is not None:
            self.on_iteration_end()


class KiViRunner(OnPolicyRunner):
    """rsl-rl ``OnPolicyRunner`` with KiVi checkpoints.

    - ``save``: atomic (tmp + ``os.replace``); adds ``checkpoint["kivi"]`` = {format, variant, obs_shapes, config}
      and ``checkpoint["env_state"] = env.state_dict()`` when the env has one; ``iter`` is the number of completed
      iterations, so a resumed run continues with the next iteration instead of repeating the last one.
    - ``load``: refuses another variant / other obs-group shapes (:class:`CheckpointMismatchError`), restores
      models, normalisers, PPO + estimator optimizers, learning rate, iteration and ``env.load_state_dict``.
    - distributed (torchrun, ``WORLD_SIZE > 1``): process group NCCL on ``cuda:LOCAL_RANK`` / gloo on ``cpu``
      (:mod:`learning.distributed`); rsl-rl broadcasts rank 0's parameters at the start of ``learn``, averages the
      PPO gradients (KiViPPO: also the estimator's), logs and saves on rank 0 only; the ``Curriculum/*`` env log
      entries are all-reduced means over ranks (:class:`learning.distributed.ReducingLogger`).
    - ``request_stop()`` (e.g. from a SIGINT handler; one process): ``learn`` returns at the end of the current
      iteration, after saving ``model_<it>.pt`` (``stop_checkpoint``; None without a log dir).
    """

    def __init__(self, env: VecEnv, train_cfg: dict, log_dir: str | None = None, device: str = "cpu") -> None:
        super().__init__(env, train_cfg, log_dir, device)
        # Same logger, plus the all-reduced Curriculum/* means in a distributed run (see ReducingLogger) and the check
        # of the env's log entries that have a known range (learning/episode_logger.py).
        self.logger = _IterationEndLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
            log_ranges=self.env.log_value_ranges() if hasattr(self.env, "log_value_ranges") else None,
        )
        self.logger.on_iteration_end = self._check_stop
        self.saved_checkpoints: list[str] = []
        """Paths this process saved (in a distributed run only rank 0 saves)."""
        self.stop_requested = False
        """Set by :meth:`request_stop`; ``learn`` then ends after the current iteration."""
        self.stop_checkpoint: str | None = None
        """The checkpoint saved when ``learn`` stopped early (None if it did not, or without a log dir)."""
        self.variant: str = self.cfg["actor"]["variant"]
        obs = self.env.get_observations()
        used = dict.fromkeys(chain.from_iterable(self.cfg["obs_groups"].values()))
        self.obs_shapes = {g: tuple(obs[g].shape[1:]) for g in used}

    def request_stop(self) -> None:
        """End ``learn`` after the current iteration (safe to call from a signal handler: it only sets a flag)."""
        self.stop_requested = True

    def _check_stop(self) -> None:
        if self.stop_requested:
            raise _StopRequested

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """rsl-rl's ``learn``; after :meth:`request_stop` it returns at the end of the current iteration, having saved
        ``model_<it>.pt`` (``self.stop_checkpoint``) like rsl-rl's final save."""
        self.current_learning_iteration = self.alg.completed_iterations
        if self.stop_requested:
            return
        try:
            super().learn(num_learning_iterations, init_at_random_ep_len)
        except _StopRequested:
            if self.logger.writer is not None:
                path = os.path.join(self.logger.log_dir, f"model_{self.current_learning_iteration}.pt")
                self.save(path)
                self.stop_checkpoint = path
                self.logger.stop_logging_writer()

    def checkpoint_dict(self, infos: dict | None = None) -> dict:
        saved = self.alg.save()
        saved["iter"] = self.alg.completed_iterations
        saved["infos"] = infos
        saved[META_KEY] = build_meta(self.variant, self.obs_shapes, self.cfg)
        saved[ENV_STATE_KEY] = env_state_dict(self.env)
        return saved

    def save(self, path: str, infos: dict | None = None) -> None:
        saved = self.checkpoint_dict(infos)
        save_atomic(saved, path)
        self.saved_checkpoints.append(path)
        self.logger.save_model(path, saved["iter"])

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU set-up (``WORLD_SIZE``/``RANK``/``LOCAL_RANK`` from torchrun, ``cfg['multi_gpu']``),
        except that the process group is NCCL on ``cuda:LOCAL_RANK`` and gloo on the CPU (rsl-rl hard-codes NCCL
        and CUDA), and a group already initialised by the caller (e.g. ``scripts/train.py``) is reused."""
        info = dist_info()
        self.gpu_world_size = info.world_size
        self.is_distributed = info.is_distributed
        if not self.is_distributed:
            self.gpu_local_rank = self.gpu_global_rank = 0
            self.cfg["multi_gpu"] = None
            return
        self.gpu_local_rank, self.gpu_global_rank = info.local_rank, info.rank
        self.cfg["multi_gpu"] = {
            "global_rank": info.rank,
            "local_rank": info.local_rank,
            "world_size": info.world_size,
        }
        if str(self.device) not in ("cpu", f"cuda:{info.local_rank}"):
            raise ValueError(
                f"Device '{self.device}' does not match expected device for local rank "
                f"'{info.local_rank}' (cuda:{info.local_rank}, or cpu with the gloo backend)."
            )
        init_process_group(self.device, info)

    def load(
        self,
        path: str,
        load_cfg: dict | None = None,
        strict: bool = True,
        map_location: str | None = None,
        load_env_state_dict: bool = True,
        trust: bool | None = None,
    ) -> dict:
        """Load a checkpoint (:func:`learning.checkpoint.load_checkpoint`: weights only unless ``trust``).

        Raises:
            CheckpointLoadError / UnsafeCheckpointError: the file cannot be read (safely).
            CheckpointMismatchError: another variant, other obs shapes, or weights / state that do not fit.
        """
        loaded = load_checkpoint(path, map_location or self.device, trust=trust)
        check_compatible(loaded, self.variant, self.obs_shapes, path)
        try:
            restored = self.alg.load(loaded, load_cfg, strict)
        except KeyError as e:
            raise CheckpointMismatchError(f"checkpoint {path} lacks {e} (not a complete training checkpoint)") from e
        except (RuntimeError, ValueError) as e:  # load_state_dict (shapes, keys), optimizer groups
            if isinstance(e, RuntimeError) and "state_dict" not in str(e):
                raise
            detail = " ".join(ln.strip() for ln in str(e).strip().splitlines()[:2])[:300] or type(e).__name__
            raise CheckpointMismatchError(
                f"checkpoint {path} does not fit the {self.variant} model built for this env: {detail}"
            ) from e
        if restored:
            self.current_learning_iteration = loaded["iter"]
        if load_env_state_dict:
            load_env_state(self.env, loaded.get(ENV_STATE_KEY))
        return loaded["infos"]


def make_runner(
    env: VecEnv,
    variant: str = "kivi",
    log_dir: str | None = None,
    device: str = "cpu",
    train_cfg: dict | None = None,
    resume: str | None = None,
    trust_checkpoint: bool | None = None,
    **cfg_kwargs,
) -> KiViRunner:
    """Build a :class:`KiViRunner` for ``variant`` (config from :func:`make_train_cfg` with ``cfg_kwargs`` unless
    ``train_cfg`` is given); ``resume``: checkpoint path to load (refused if incompatible; ``trust_checkpoint``:
    load it with full pickle, see :func:`learning.checkpoint.load_checkpoint`)."""
    cfg = copy.deepcopy(train_cfg) if train_cfg is not None else make_train_cfg(variant, **cfg_kwargs)
    if cfg["actor"].get("variant") != variant:
        raise ValueError(f"train_cfg actor variant '{cfg['actor'].get('variant')}' != requested '{variant}'")
    runner = KiViRunner(env, cfg, log_dir=log_dir, device=device)
    if resume is not None:
        runner.load(resume, trust=trust_checkpoint)
    return runner
