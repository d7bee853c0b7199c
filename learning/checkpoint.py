"""Checkpoint metadata, atomic saving, compatibility checks and the env-state (curriculum) hook."""

from __future__ import annotations

import copy
import os
import warnings

import torch

CHECKPOINT_FORMAT = 1
META_KEY = "kivi"
ENV_STATE_KEY = "env_state"


class CheckpointMismatchError(ValueError):
    """A checkpoint does not fit the requested variant / observation shapes."""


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
    if meta is None:
        raise CheckpointMismatchError(f"checkpoint{where} has no '{META_KEY}' metadata (not saved by KiViRunner)")
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointMismatchError(
            f"checkpoint{where} format {meta.get('format')} != supported {CHECKPOINT_FORMAT}"
        )
    if meta["variant"] != variant:
        raise CheckpointMismatchError(f"checkpoint variant '{meta['variant']}' != requested '{variant}'{where}")
    saved = meta["obs_shapes"]
    for group, shape in obs_shapes.items():
        if group not in saved:
            raise CheckpointMismatchError(f"obs group '{group}' {_fmt(shape)} is not in the checkpoint{where}")
        if tuple(saved[group]) != tuple(shape):
            raise CheckpointMismatchError(
                f"obs group '{group}' shape {_fmt(saved[group])} != {_fmt(shape)}{where}"
            )


def save_atomic(obj: dict, path: str) -> None:
    """``torch.save`` to ``path + '.tmp'``, fsync, then ``os.replace`` (a crash never leaves a torn checkpoint)."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    tmp = f"{path}.tmp.{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def env_state_dict(env) -> dict | None:
    """The env's resumable state (e.g. terrain curriculum) if it has a callable ``state_dict()``, else None."""
    fn = getattr(env, "state_dict", None)
    return fn() if callable(fn) else None


def load_env_state(env, state: dict | None) -> bool:
    """Give ``state`` to ``env.load_state_dict`` if both exist; returns whether it was restored."""
    if state is None:
        return False
    fn = getattr(env, "load_state_dict", None)
    if not callable(fn):
        warnings.warn("checkpoint holds an env state but the env has no load_state_dict(); not restored")
        return False
    fn(state)
    return True
