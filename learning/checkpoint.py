"""Checkpoint metadata, safe loading, atomic saving, compatibility checks and the env-state (curriculum) hook.

Every checkpoint is read through :func:`load_checkpoint`: ``torch.load(weights_only=True)``, which unpickles only
tensors, containers and plain values, so a file cannot run code when it is loaded. A file that needs more (an old
checkpoint holding a pickled object, or a malicious one) is refused with :class:`UnsafeCheckpointError`, naming
the global torch refused; the scripts' ``--trust-checkpoint`` (:func:`trusted_checkpoints`) loads it with full
pickle instead.
"""

from __future__ import annotations

import contextlib
import contextvars
import copy
import os
import re
import warnings
from collections.abc import Iterator
from pathlib import Path

import torch

CHECKPOINT_FORMAT = 1
META_KEY = "kivi"
ENV_STATE_KEY = "env_state"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message is one line naming the file and what is wrong."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint does not fit the requested variant / observation shapes."""


class CheckpointLoadError(CheckpointError):
    """A checkpoint file that cannot be read: missing, empty, truncated, not a torch file, not a dict."""


class UnsafeCheckpointError(CheckpointLoadError):
    """A checkpoint that only full pickle can load (it holds objects beyond tensors and plain values)."""


TRUST_CHECKPOINT_HELP = (
    "load the checkpoint(s) with full pickle (torch.load weights_only=False) instead of the safe loader: this RUNS "
    "ANY CODE stored in the file; only for an old checkpoint from a source you trust that the safe loader refuses"
)
"""``--trust-checkpoint`` help of the scripts."""

_TRUST = contextvars.ContextVar("kivi_trust_checkpoints", default=False)
_ITER = re.compile(r"^model_(\d+)\.pt$")
_BOILERPLATE = ("Weights only load failed", "(1)", "(2)", "In PyTorch", "Check the documentation")


@contextlib.contextmanager
def trusted_checkpoints(enabled: bool = True) -> Iterator[None]:
    """Within the block, :func:`load_checkpoint` calls that pass no ``trust`` load with full pickle when
    ``enabled`` (``--trust-checkpoint`` of the scripts, reaching library code that loads on its own)."""
    token = _TRUST.set(bool(enabled))
    try:
        yield
    finally:
        _TRUST.reset(token)


def _unsafe_reason(message: str) -> str:
    """What torch's weights-only unpickler refused, e.g. ``Unsupported global: GLOBAL io.open``."""
    m = re.search(r"WeightsUnpickler error: ([^\n]*)", message)
    if m:
        reason = m.group(1)
    else:
        lines = [ln.strip() for ln in message.splitlines() if ln.strip()]
        lines = [ln for ln in lines if not ln.startswith(_BOILERPLATE)]
        reason = lines[0] if lines else message.strip()
    reason = re.split(r" was not an allowed global| Please use", reason)[0]
    return reason.rstrip(". ")


def _describe_load_failure(path: str, exc: Exception) -> str:
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        return f"checkpoint {path} cannot be read: {e.strerror or e}"
    if head.startswith(b"PK"):
        if "central directory" in first or "zip archive" in first:
            return f"checkpoint {path} is truncated or corrupted (an incomplete zip archive: {first.split('.')[0]})"
        return f"checkpoint {path} is a damaged torch file ({type(exc).__name__}: {first[:200]})"
    if not head.startswith(b"\x80"):
        return f"checkpoint {path} is not a torch checkpoint (neither a torch zip archive nor a pickle)"
    return f"checkpoint {path} cannot be read ({type(exc).__name__}: {first[:200] or 'ran out of input'})"


def load_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device | None = "cpu", trust: bool | None = None
) -> dict:
    """Load a checkpoint dict; ``torch.load(weights_only=True)`` unless ``trust`` (default: the
    :func:`trusted_checkpoints` setting, off).

    Raises:
        CheckpointLoadError: one line naming the file: missing, a directory, empty, truncated, not a torch file,
            or not a dict.
        UnsafeCheckpointError: loading needs full pickle; names what torch refused (e.g.
            ``Unsupported global: GLOBAL io.open``) and ``--trust-checkpoint``.
    """
    path = os.fspath(path)
    trust = _TRUST.get() if trust is None else bool(trust)
    if not os.path.exists(path):
        raise CheckpointLoadError(f"checkpoint {path} does not exist")
    if os.path.isdir(path):
        raise CheckpointLoadError(f"checkpoint {path} is a directory, not a checkpoint file")
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise CheckpointLoadError(f"checkpoint {path} cannot be read: {e.strerror}") from None
    if size == 0:
        raise CheckpointLoadError(f"checkpoint {path} is empty (0 bytes)")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=not trust)
    except PermissionError as e:
        raise CheckpointLoadError(f"checkpoint {path} cannot be read: {e.strerror}") from None
    except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
        if not trust and "Weights only load failed" in str(e):
            raise UnsafeCheckpointError(
                f"checkpoint {path} was refused by the safe loader (torch.load weights_only=True): it holds more "
                f"than tensors and plain values ({_unsafe_reason(str(e))}), and loading it with full pickle could "
                f"run code stored in the file; if you trust its source, pass --trust-checkpoint"
            ) from None
        raise CheckpointLoadError(_describe_load_failure(path, e)) from None
    if not isinstance(ckpt, dict):
        raise CheckpointLoadError(f"checkpoint {path} holds a {type(ckpt).__name__}, not a checkpoint dict")
    return ckpt


def checkpoint_iteration(path: str | os.PathLike) -> int | None:
    """``N`` of a file named ``model_<N>.pt`` (None for any other name, e.g. a ``model_5.pt.tmp.<pid>``)."""
    m = _ITER.match(os.path.basename(os.fspath(path)))
    return int(m.group(1)) if m else None


def latest_checkpoint(directory: str | os.PathLike) -> Path | None:
    """The ``model_<N>.pt`` of ``directory`` with the highest ``N`` (None if there is none); files of another name,
    such as the ``.tmp.<pid>`` file a killed :func:`save_atomic` leaves, are never picked."""
    best, best_n = None, -1
    for p in Path(directory).iterdir():
        n = checkpoint_iteration(p)
        if n is not None and n > best_n and p.is_file():
            best, best_n = p, n
    return best


def _fmt(shape: tuple[int, ...] | list[int]) -> str:
    return "(" + ",".join(str(int(s)) for s in shape) + ")"


def build_meta(variant: str, obs_shapes: dict[str, tuple[int, ...]], cfg: dict) -> dict:
    """Metadata stored under ``checkpoint["kivi"]``: format, variant, per-group shapes (no batch dim), config."""
    return {
        "format": CHECKPOINT_FORMAT,
        "variant": variant,
        "obs_shapes": {k: list(v) for k, v in obs_shapes.items()},
        "config": copy.deepcopy(cfg),
    }


def check_compatible(checkpoint: dict, variant: str, obs_shapes: dict[str, tuple[int, ...]], path: str = "") -> None:
    """Refuse a checkpoint of another variant or with other observation shapes.

    Raises:
        CheckpointMismatchError: e.g. ``checkpoint variant 'gru' != requested 'kivi'`` or
            ``obs group 'depth' shape (2,48,64) != (2,58,87)`` (checkpoint first, requested second).
    """
    where = f" ({path})" if path else ""
    meta = checkpoint.get(META_KEY)
    if not isinstance(meta, dict):
        raise CheckpointMismatchError(f"checkpoint{where} has no '{META_KEY}' metadata (not saved by KiViRunner)")
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointMismatchError(f"checkpoint{where} format {meta.get('format')} != supported {CHECKPOINT_FORMAT}")
    for key in ("variant", "obs_shapes"):
        if key not in meta:
            raise CheckpointMismatchError(f"checkpoint{where} '{META_KEY}' metadata lacks '{key}'")
    if meta["variant"] != variant:
        raise CheckpointMismatchError(f"checkpoint variant '{meta['variant']}' != requested '{variant}'{where}")
    saved = meta["obs_shapes"]
    for group, shape in obs_shapes.items():
        if group not in saved:
            raise CheckpointMismatchError(f"obs group '{group}' {_fmt(shape)} is not in the checkpoint{where}")
        if tuple(saved[group]) != tuple(shape):
            raise CheckpointMismatchError(f"obs group '{group}' shape {_fmt(saved[group])} != {_fmt(shape)}{where}")


TRAINING_KEYS = (
    "actor_state_dict",
    "critic_state_dict",
    "optimizer_state_dict",
    "estimator_optimizer_state_dict",
    "iter",
)
"""What :meth:`learning.runner_cfg.KiViRunner.load` reads besides the metadata."""


def check_resumable(
    checkpoint: dict,
    variant: str,
    obs_groups: dict[str, list[str]],
    known_shapes: dict[str, tuple[int, ...]] | None = None,
    path: str = "",
) -> None:
    """What can be checked of a training checkpoint before the env exists: the variant and format
    (:func:`check_compatible` on ``known_shapes``, the groups whose shape is known without an env), that every
    observation group the config reads (``obs_groups`` values) has a saved shape, and the training state entries.

    Raises:
        CheckpointMismatchError: naming the first problem.
    """
    check_compatible(checkpoint, variant, known_shapes or {}, path)
    where = f" ({path})" if path else ""
    saved = checkpoint[META_KEY]["obs_shapes"]
    for groups in obs_groups.values():
        for group in groups:
            if group not in saved:
                raise CheckpointMismatchError(
                    f"obs group '{group}' is not in the checkpoint{where} (saved groups: {', '.join(saved)})"
                )
    for key in TRAINING_KEYS:
        if key not in checkpoint:
            raise CheckpointMismatchError(f"checkpoint{where} has no '{key}' (not a training checkpoint)")


def save_atomic(obj: dict, path: str) -> None:
    """``torch.save`` to ``path + '.tmp.<pid>'``, fsync, ``os.replace``, fsync of the folder: a crash (even SIGKILL)
    never leaves a torn ``path``; ``path`` holds the old or the new checkpoint, and a killed save leaves at most the
    ``.tmp.<pid>`` file, which :func:`latest_checkpoint` and the ``model_<N>.pt`` searches never pick."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = f"{path}.tmp.{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        try:
            fd = os.open(directory, os.O_RDONLY)
        except OSError:
            fd = None
        if fd is not None:
            try:
                os.fsync(fd)  # the rename itself survives a power loss
            except OSError:
                pass
            finally:
                os.close(fd)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def env_state_dict(env) -> dict | None:
    """The env's resumable state (e.g. terrain curriculum) if it has a callable ``state_dict()``, else None."""
    fn = getattr(env, "state_dict", None)
    return fn() if callable(fn) else None


def load_env_state(env, state: dict | None) -> bool:
    """Give ``state`` to ``env.load_state_dict`` if both exist; returns whether it was restored.

    Raises:
        CheckpointError: the state does not fit this env (e.g. a curriculum of another terrain size), naming why.
    """
    if state is None:
        return False
    fn = getattr(env, "load_state_dict", None)
    if not callable(fn):
        warnings.warn("checkpoint holds an env state but the env has no load_state_dict(); not restored", stacklevel=2)
        return False
    try:
        fn(state)
    except (KeyError, ValueError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        raise CheckpointError(
            f"its env state does not fit this env: {msg} (resume with the terrain it trained on)"
        ) from e
    return True
