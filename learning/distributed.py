"""Multi-process (one process per GPU) training helpers: rank/world from torchrun, backend, reductions.

Launch::

    torchrun --nproc-per-node N scripts/train.py --distributed --num-envs 4096

torchrun sets ``RANK``, ``LOCAL_RANK`` and ``WORLD_SIZE``; every process builds its own Newton model and envs on
``cuda:LOCAL_RANK`` (``cpu`` on a CPU-only machine, where all ranks share the CPU). rsl-rl-lib does the rest of the
data parallelism (parameter broadcast at the start of ``learn``, gradient all-reduce, KL / learning-rate sync,
rank-0-only logging and checkpoints, all-reduced observation normalisers); :class:`learning.KiViRunner` adds what
rsl-rl hard-codes for CUDA (``init_process_group(backend="nccl")``): :func:`init_process_group` picks NCCL on CUDA
and gloo on CPU. The estimator's gradients are averaged by :class:`learning.estimator.trainer.EstimatorTrainer`.
"""

from __future__ import annotations

import datetime
import hashlib
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the job (``world_size == 1`` when not launched by torchrun)."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def dist_info(environ: Mapping[str, str] | None = None) -> DistInfo:
    """Rank, local rank and world size from the torchrun environment variables (defaults 0, 0, 1)."""
    env = os.environ if environ is None else environ
    info = DistInfo(int(env.get("RANK", "0")), int(env.get("LOCAL_RANK", "0")), int(env.get("WORLD_SIZE", "1")))
    if info.world_size < 1 or not 0 <= info.rank < info.world_size or not 0 <= info.local_rank < info.world_size:
        raise ValueError(f"inconsistent torchrun environment: {info}")
    return info


def launched_by_torchrun(environ: Mapping[str, str] | None = None) -> bool:
    env = os.environ if environ is None else environ
    return "WORLD_SIZE" in env and "LOCAL_RANK" in env


def backend_for(device: str | torch.device) -> str:
    """``nccl`` for CUDA devices, ``gloo`` for the CPU."""
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def device_for_rank(requested: str | None, local_rank: int) -> str:
    """The device of the process with ``local_rank``: ``cuda:LOCAL_RANK`` on a GPU machine, ``cpu`` otherwise.

    ``requested``: the ``--device`` argument (``None``/``cuda``/``cuda:LOCAL_RANK`` -> ``cuda:LOCAL_RANK`` when CUDA
    is available; ``cpu`` -> ``cpu`` on every rank). Another explicit GPU index is refused (one process per GPU).
    """
    if requested is None:
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    dev = torch.device(requested)
    if dev.type == "cpu":
        return "cpu"
    if dev.type != "cuda":
        raise ValueError(f"distributed training supports cpu or cuda devices, got '{requested}'")
    if not torch.cuda.is_available():
        raise ValueError(f"--device {requested} requested but torch sees no CUDA device")
    if dev.index is not None and dev.index != local_rank:
        raise ValueError(
            f"--device {requested} does not match LOCAL_RANK {local_rank}: distributed training uses "
            f"one GPU per process (cuda:LOCAL_RANK); pass --device cuda"
        )
    if local_rank >= torch.cuda.device_count():
        raise ValueError(f"LOCAL_RANK {local_rank} but only {torch.cuda.device_count()} CUDA device(s) visible")
    return f"cuda:{local_rank}"


def init_process_group(
    device: str | torch.device, info: DistInfo | None = None, timeout_s: float | None = None
) -> bool:
    """Initialise the default process group for ``device`` (NCCL on CUDA, gloo on CPU) if not done yet.

    Uses the ``env://`` rendezvous of torchrun (``MASTER_ADDR``/``MASTER_PORT``). On CUDA it also makes
    ``cuda:LOCAL_RANK`` the current device. Returns True when this call created the group; a no-op for world size 1.
    """
    info = info or dist_info()
    if not info.is_distributed:
        return False
    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if dist.is_initialized():
        if dist.get_world_size() != info.world_size or dist.get_rank() != info.rank:
            raise RuntimeError(
                f"process group already initialised with rank {dist.get_rank()}/"
                f"{dist.get_world_size()}, expected {info.rank}/{info.world_size}"
            )
        return False
    kwargs = {}
    if timeout_s is not None:
        kwargs["timeout"] = datetime.timedelta(seconds=timeout_s)
    if dev.type == "cuda":
        kwargs["device_id"] = dev  # binds NCCL's communicator to this rank's GPU (eager init)
    dist.init_process_group(backend=backend_for(dev), rank=info.rank, world_size=info.world_size, **kwargs)
    return True


def is_initialized() -> bool:
    return dist.is_available() and dist.is_initialized()


def world_size() -> int:
    return dist.get_world_size() if is_initialized() else 1


def rank() -> int:
    return dist.get_rank() if is_initialized() else 0


def barrier() -> None:
    if is_initialized():
        dist.barrier()


def broadcast_float(value: float) -> float:
    """Rank 0's ``value`` on every rank (identity without a process group), e.g. for a shared stopping decision."""
    if not is_initialized():
        return float(value)
    device = f"cuda:{torch.cuda.current_device()}" if dist.get_backend() == "nccl" else "cpu"
    t = torch.tensor([float(value)], dtype=torch.float64, device=device)
    dist.broadcast(t, src=0)
    return float(t.item())


def destroy_process_group() -> None:
    if is_initialized():
        dist.destroy_process_group()


def all_reduce_mean(values: Mapping[str, float | torch.Tensor], device: str | torch.device = "cpu") -> dict[str, float]:
    """Mean over ranks of scalar ``values`` (keyed by name), with one ``all_reduce``; NaN entries count as missing.

    Ranks may hold different key sets (the union is agreed with one ``all_gather_object``); a key's mean is taken
    over the ranks that have a finite value for it. Identity (as floats) without a process group.
    """
    local = {k: float(v) for k, v in values.items()}
    if not is_initialized() or dist.get_world_size() == 1:
        return local
    key_sets: list = [None] * dist.get_world_size()
    dist.all_gather_object(key_sets, sorted(local))
    keys = sorted(set().union(*key_sets))
    if not keys:
        return {}
    buf = torch.zeros(2, len(keys), dtype=torch.float64, device=device)
    for i, k in enumerate(keys):
        v = local.get(k, float("nan"))
        if v == v:  # finite or inf, not NaN
            buf[0, i] = v
            buf[1, i] = 1.0
    dist.all_reduce(buf, op=dist.ReduceOp.SUM)
    sums, counts = buf.cpu().tolist()
    reduced = {k: (s / c if c > 0 else float("nan")) for k, s, c in zip(keys, sums, counts)}
    return {k: reduced[k] for k in [*local, *(k for k in keys if k not in local)]}  # this rank's key order first


def tensor_digest(tensors: Iterable[tuple[str, torch.Tensor]]) -> str:
    """SHA-256 over names, shapes, dtypes and bytes of ``(name, tensor)`` pairs (bitwise parameter agreement)."""
    h = hashlib.sha256()
    for name, t in tensors:
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
        t = t.detach().to("cpu").contiguous().reshape(-1)
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def state_digest(state_dict: Mapping[str, torch.Tensor], prefix: str = "") -> str:
    """:func:`tensor_digest` of a ``state_dict`` (keys sorted; only tensors; keys starting with ``prefix``)."""
    return tensor_digest(
        (k, v) for k, v in sorted(state_dict.items()) if isinstance(v, torch.Tensor) and k.startswith(prefix)
    )


# --- logging -------------------------------------------------------------------------------------------------------
from learning.episode_logger import DeferredEpisodeLogger  # noqa: E402


class ReducingLogger(DeferredEpisodeLogger):
    """rsl-rl :class:`Logger` (without its per-step host sync: :class:`DeferredEpisodeLogger`) that, in a
    distributed run, logs the all-reduced mean (over ranks) of the env's ``extras['log']`` entries whose name starts
    with one of ``reduce_prefixes`` (default ``Curriculum/``).

    rsl-rl only collects the env extras on rank 0 (the rank with a writer). Here the other ranks keep references
    to their matching entries per step (no device work, no host sync, no collective in the step loop); once per
    iteration, in :meth:`log`, every rank averages its entries over the steps exactly as rsl-rl does, and a single
    ``all_reduce`` (see :func:`all_reduce_mean`) gives the mean over ranks, which replaces rank 0's local values.
    Every rank has the same number of envs, so the mean of the per-rank means is the mean over all envs.
    Without a process group it is the plain rsl-rl logger.
    """

    def __init__(self, *args, reduce_prefixes: tuple[str, ...] = ("Curriculum/",), **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.reduce_prefixes = tuple(reduce_prefixes)
        self._local_extras: list[dict] = []
        self.last_local: dict[str, float] = {}
        """This rank's step means of the reduced entries at the last :meth:`log` (for inspection/tests)."""
        self.last_reduced: dict[str, float] = {}
        """Their mean over ranks at the last :meth:`log` (what rank 0 logged)."""

    @property
    def _reducing(self) -> bool:
        return bool(self.reduce_prefixes) and world_size() > 1

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
        super().process_env_step(rewards, dones, extras, intrinsic_rewards)
        if self.writer is None and self._reducing:
            log = extras["episode"] if "episode" in extras else extras.get("log")
            if log:
                self._local_extras.append({k: v for k, v in log.items() if k.startswith(self.reduce_prefixes)})

    def _local_means(self, ep_extras: list[dict]) -> dict[str, float]:
        keys = [k for k in dict.fromkeys(k for ep in ep_extras for k in ep) if k.startswith(self.reduce_prefixes)]
        if not keys:
            return {}
        means = []
        for key in keys:
            vals = [
                torch.as_tensor(ep[key], dtype=torch.float32).to(self.device).reshape(-1)
                for ep in ep_extras
                if key in ep
            ]
            means.append(torch.cat(vals).mean())
        return dict(zip(keys, torch.stack(means).tolist()))  # one host sync per iteration

    def log(self, *args, **kwargs) -> None:
        if self._reducing:
            mine = self.ep_extras if self.writer is not None else self._local_extras
            self.last_local = self._local_means(mine)
            self.last_reduced = all_reduce_mean(self.last_local, self.device)
            self._local_extras = []
            if self.writer is not None and self.ep_extras:
                stripped = [
                    {k: v for k, v in ep.items() if not k.startswith(self.reduce_prefixes)} for ep in self.ep_extras
                ]
                reduced = {k: torch.tensor(v) for k, v in self.last_reduced.items() if v == v}
                self.ep_extras[:] = stripped + ([reduced] if reduced else [])
        super().log(*args, **kwargs)
