"""What the command-line scripts check before they load or build anything expensive: one-line argument errors,
the device, and whether their output folders can be written. Checkpoint files themselves are read safely by
:func:`learning.checkpoint.load_checkpoint`.

Every check returns ``None`` when the input is fine, else a one-line message that names the flag, the value, what is
wrong and what is allowed; the scripts print it and exit non-zero (see docs/ERRORS.md).
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path

from learning.checkpoint import TRUST_CHECKPOINT_HELP  # noqa: F401  (re-exported for the scripts)

_CUDA = re.compile(r"^cuda(?::(\d+))?$")


class OneLineArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line (``prog: error: ... (see prog --help)``), exit 2,
    instead of the usage block followed by the error."""

    def error(self, message: str):  # noqa: D401 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def device_problem(device: str) -> str | None:
    """``cpu``, ``cuda`` or ``cuda:N`` with a GPU ``N`` torch sees; anything else is named."""
    import torch

    if device == "cpu":
        return None
    m = _CUDA.match(str(device))
    if m is None:
        return f"--device {device!r} is not a device; use cpu, cuda or cuda:N"
    if not torch.cuda.is_available():
        return f"--device {device} requested but torch sees no CUDA device; use --device cpu"
    count = torch.cuda.device_count()
    if m.group(1) is not None and int(m.group(1)) >= count:
        return f"--device {device}: torch sees {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
    return None


def output_dir_problem(path: Path | str, flag: str, given: Path | str | None = None) -> str | None:
    """Can folder ``path`` hold outputs (created with its parents if missing)? Creates nothing. ``given``: the
    value the user typed, if ``path`` was derived from it (default ``path``)."""
    path = Path(path)
    head = f"{flag} {given if given is not None else path}"
    probe = path
    while not probe.exists():
        if probe.is_symlink():
            return f"{head}: {probe} is a broken symbolic link"
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if not probe.is_dir():
        if probe == path:
            return f"{head}: {path} exists and is not a folder"
        return f"{head}: {probe} exists and is not a folder, so folder {path} cannot be created"
    if not os.access(probe, os.W_OK | os.X_OK):
        if probe == path:
            return f"{head}: folder {path} is not writable"
        return f"{head}: folder {path} cannot be created ({probe} is not writable)"
    return None


def output_file_problem(path: Path | str, flag: str) -> str | None:
    """Can file ``path`` be written (its folder created if missing)? Creates nothing."""
    path = Path(path)
    if path.is_dir():
        return f"{flag} {path} is a folder; give a file path"
    if path.exists() and not os.access(path, os.W_OK):
        return f"{flag} {path} exists and is not writable"
    return output_dir_problem(path.parent, flag, given=path)


def positive_problem(flag: str, value, allow_zero: bool = False) -> str | None:
    """``value`` > 0 (``allow_zero``: >= 0) and finite, else the message."""
    ok = value is not None and math.isfinite(float(value)) and (value >= 0 if allow_zero else value > 0)
    if ok:
        return None
    return f"{flag} must be {'>= 0' if allow_zero else '> 0'}, got {value}"
