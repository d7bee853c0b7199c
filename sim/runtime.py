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

    wp.init()  # no-op once Warp is up; a timer may run before any Warp work
    wp.synchronize_device(device)
    if str(device).startswith("cuda"):
        torch.cuda.synchronize(device)


def seconds_per_call(fn, calls: int, device: str, repeats: int = 1, before=None) -> float:
    """Wall seconds per call of ``fn()``: the best of ``repeats`` runs of ``calls`` calls, each run bracketed by
    ``synchronize(device)`` and preceded by ``before()`` when given (untimed; e.g. restoring a state the calls move).
    With ``repeats > 1`` a run the OS preempted (another process on a small CPU) does not count.

    Raises:
        ValueError: ``calls`` or ``repeats`` below 1.
    """
    import time

    if calls < 1 or repeats < 1:
        raise ValueError(f"seconds_per_call needs calls >= 1 and repeats >= 1 (got calls={calls}, repeats={repeats})")
    best = float("inf")
    for _ in range(repeats):
        if before is not None:
            before()
        synchronize(device)
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        synchronize(device)
        best = min(best, time.perf_counter() - t0)
    return best / calls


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


def source_commit() -> str:
    """The commit the code runs at: the ``KIVI_COMMIT`` environment variable where set (a copy of the tree sent to an
    offline GPU host, whose ``.git`` may be missing or older than the files), else ``git rev-parse --short HEAD``
    (with ``+dirty`` for a modified tree), else ``"unknown"``."""
    import os
    import subprocess
    from pathlib import Path

    if os.environ.get("KIVI_COMMIT"):
        return os.environ["KIVI_COMMIT"]
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict:
    """What every results JSON records beside its numbers: ``argv`` (the exact command line, a list), ``commit``
    (:func:`source_commit`) and ``date`` (UTC, ISO 8601)."""
    import datetime
    import sys

    return {
        "argv": list(sys.argv),
        "commit": source_commit(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def emit_json(result: dict, out=None) -> None:
    """Print ``result`` with :func:`provenance` (keys the result sets itself win) as one JSON line (a benchmark's
    last stdout line) and write it to ``out`` (a path) too."""
    import json
    from pathlib import Path

    line = json.dumps({**provenance(), **result})
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(line + "\n")
    print(line)
