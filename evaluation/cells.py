"""Finished evaluation jobs on disk, so that a command cut off (e.g. at the end of a time-boxed GPU call) can be
run again with ``--resume`` and only runs the jobs still missing.

Every job (one scenario test or one power condition for one variant) writes ``<out>/cells/<name>.json`` as soon as
it is done: ``{"key": {...}, "result": {...}}``. ``key`` holds everything the result depends on: the command and
its settings, the job, the variant, the checkpoint's path and SHA-256, the device and the source commit. With
``--resume`` a cell is reused only when its key equals the new job's key exactly; otherwise the job runs again and
its cell is overwritten.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from pathlib import Path

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def json_safe(value):
    """``value`` with every non-finite float (NaN, inf) replaced by None, recursively (strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class CellStore:
    """The ``cells/`` folder of one ``--out`` folder."""

    def __init__(self, out_dir: Path, resume: bool) -> None:
        self.folder = Path(out_dir) / "cells"
        self.resume = resume

    def path(self, name: str) -> Path:
        return self.folder / f"{_UNSAFE.sub('_', name)}.json"

    def load(self, name: str, key: dict) -> dict | None:
        """The stored result of job ``name`` if ``--resume`` is on and its key equals ``key``; else None (a missing,
        unreadable or stale cell is simply run again)."""
        if not self.resume:
            return None
        try:
            with open(self.path(name)) as f:
                cell = json.load(f)
        except (OSError, ValueError):
            return None
        if not isinstance(cell, dict) or cell.get("key") != json_safe(json.loads(json.dumps(key))):
            return None
        result = cell.get("result")
        return result if isinstance(result, dict) else None

    def save(self, name: str, key: dict, result: dict) -> Path:
        """Write the cell atomically (``os.replace``); returns its path."""
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.path(name)
        tmp = path.with_name(path.name + f".tmp.{os.getpid()}")
        tmp.write_text(json.dumps(json_safe({"key": key, "result": result}), allow_nan=False))
        os.replace(tmp, path)
        return path
