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

try:
    import warp as wp  # noqa: E402
except ModuleNotFoundError:
    # A GPU machine given only torch + rsl-rl (benchmarks/run_cuda_tests.sh ONLY_IMPORTABLE=1) runs the tests that
    # need no Warp; every other test module fails at its own `import warp` / `import sim...`, naming it.
    wp = None
if wp is not None:
    from sim.runtime import quiet_warp

    quiet_warp()
    if os.environ.get("WARP_CACHE_PATH"):
        wp.config.kernel_cache_dir = os.environ["WARP_CACHE_PATH"]

REFERENCE_URDF = ROOT.parent / "shared" / "reference" / "lite3" / "Lite3.urdf"


@pytest.fixture(scope="session")
def reference_urdf() -> Path:
    if not REFERENCE_URDF.is_file():
        pytest.skip(f"reference URDF not found at {REFERENCE_URDF} (../shared is absent): comparison skipped")
    return REFERENCE_URDF


def load_script(name: str, folder: str = "scripts"):
    """Import ``<folder>/<name>.py`` (``scripts/`` or ``benchmarks/``) as a module (neither is a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"_kivi_{folder}_{name}", ROOT / folder / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def kivi_ckpt(tmp_path_factory) -> Path:
    """An untrained 1-iteration kivi checkpoint made by scripts/train.py on the small terrain (CPU)."""
    log = tmp_path_factory.mktemp("train")
    assert (
        load_script("train").main(
            ["--max-iterations", "1", "--num-envs", "2", "--device", "cpu", "--log-dir", str(log)]
        )
        == 0
    )
    ckpts = sorted((log / "kivi").glob("model_*.pt"))
    assert ckpts
    return ckpts[-1]
