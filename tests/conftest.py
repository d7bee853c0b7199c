"""Shared test set-up: Warp on the CPU, quiet, with its kernel cache where CI keeps it."""

import os
import sys
from pathlib import Path

# Torch's OpenMP threads spin-wait by default and then starve Warp's CPU kernels (100x slow-downs on 2 cores).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import warp as wp  # noqa: E402

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING  # no per-module load lines
if os.environ.get("WARP_CACHE_PATH"):
    wp.config.kernel_cache_dir = os.environ["WARP_CACHE_PATH"]

REFERENCE_URDF = ROOT.parent / "shared" / "reference" / "lite3" / "Lite3.urdf"


@pytest.fixture(scope="session")
def reference_urdf() -> Path:
    if not REFERENCE_URDF.is_file():
        pytest.skip(f"reference URDF not found at {REFERENCE_URDF} (../shared is absent): comparison skipped")
    return REFERENCE_URDF
