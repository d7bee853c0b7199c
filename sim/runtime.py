"""Process-level set-up shared by the command-line scripts: device choice and Warp's console output."""

from __future__ import annotations


def quiet_warp() -> None:
    """Silence Warp's start-up banner and per-module load lines (warnings and errors still print)."""
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING


def resolve_device(device: str | None) -> str:
    """``device`` or, when None, ``cuda`` if torch sees a GPU else ``cpu``.

    Raises:
        ValueError: a CUDA device was requested but torch sees none.
    """
    import torch

    if device is None:
        return "cuda" if torch.cuda.is_available() else "cpu"
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {device} requested but torch sees no CUDA device")
    return str(device)
