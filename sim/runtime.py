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


def synchronize(device: str) -> None:
    """Wait for all Warp and torch work on ``device`` (benchmarks and profiling only, never in a step)."""
    import torch
    import warp as wp

    wp.synchronize_device(device)
    if str(device).startswith("cuda"):
        torch.cuda.synchronize(device)


def device_name(device: str) -> str:
    """Human-readable device name for benchmark results: the GPU model, or the CPU model and core count."""
    import os
    import platform
    from pathlib import Path

    if str(device).startswith("cuda"):
        import torch

        return torch.cuda.get_device_name(torch.device(device))
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"CPU: {line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return f"CPU: {platform.processor() or platform.machine()} ({os.cpu_count()} cores)"


def emit_json(result: dict, out=None) -> None:
    """Print ``result`` as one JSON line (a benchmark's last stdout line) and write it to ``out`` (a path) too."""
    import json
    from pathlib import Path

    line = json.dumps(result)
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(line + "\n")
    print(line)
