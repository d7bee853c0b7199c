"""Build Warp's CUDA kernels ahead of time, on a machine without a GPU, for a GPU host (docs/OFFLINE_GPU_HOST.md).

    python benchmarks/warp_cuda_cache.py [--arch 90] [--out .gpu/warp_cuda_cache.tgz]
        [--collision mujoco,newton,newton-noreduce]
        [--merge-with .gpu/warp_cuda_cache.tgz]

A fresh GPU machine spends 3-4 minutes of its device time compiling the env's Warp modules (MuJoCo-Warp, Newton,
our ray-casters). This script steps a small CPU env (generated terrain, sensors on) so that every module the env
uses is loaded, then compiles each of them with NVRTC for ``sm_<arch>`` (``wp.compile_aot_module``; 90 = H100 and
H200) at the module's default block size, and packs the results in the layout of Warp's kernel cache
(``wp_<module>_<hash>/wp_<module>_<hash>.sm<arch>.cubin`` + ``.meta``): extracted into the GPU host's kernel
cache (``WARP_CACHE_PATH``, or ``wp.config.kernel_cache_dir``) before anything compiles. Modules that a CUDA run builds
differently (another block size, CUDA-only code paths) are simply compiled there as before; Warp's load lines on
the GPU ("(cached)" / "(compiled)") show the hit rate. ``--collision``: one env per ``SimCfg.collision`` value (and
``newton-noreduce``: Newton's pipeline without contact reduction), so every pipeline's modules are built;
``--merge-with``: also pack the files of an earlier archive (e.g. one packed from a GPU host's own cache, which
holds the CUDA-only modules) that this build does not replace. One JSON line (modules,
failures, seconds) to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tarfile
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

import sim  # noqa: E402,F401  (thread policy before torch)
from sim.runtime import quiet_warp  # noqa: E402


def loaded_modules(collisions=("mujoco",)) -> list:
    """The Warp modules a few steps of a small CPU env per collision pipeline load (generated terrain, sensors on);
    "newton-noreduce" is Newton's pipeline with ``SimCfg.contact_reduction = False`` (other narrow-phase kernels)."""
    import warp._src.context as wp_context

    from sim.newton_env import EnvCfg, KiViEnv, SimCfg, TerrainSceneCfg
    from sim.newton_env.sensors import SensorsCfg
    from terrains import TerrainCfg

    for spec in collisions:
        collision, reduction = (spec, True) if spec != "newton-noreduce" else ("newton", False)
        cfg = EnvCfg(
            sim=SimCfg(num_envs=4, device="cpu", seed=0, collision=collision, contact_reduction=reduction),
            sensors=SensorsCfg(),
            terrain=TerrainSceneCfg(
                kind="generated", generator=TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0, border_size=1.0)
            ),
        )
        env = KiViEnv(cfg)
        env.reset()
        for _ in range(6):  # past a depth render (every 5 steps) and a reset
            env.step(torch.zeros(env.num_envs, env.num_actions))
    return [m for m in wp_context.user_modules.values() if m.execs]


def compile_into(modules: list, arch: int, cache_dir: Path) -> tuple[int, list[str]]:
    """Compile ``modules`` for ``sm_<arch>`` into ``cache_dir`` in the kernel-cache layout; (built, failures)."""
    import warp as wp

    built, failures = 0, []
    with tempfile.TemporaryDirectory() as flat:
        for m in modules:
            try:
                paths = wp.compile_aot_module(m, arch=arch, module_dir=flat)
            except Exception as err:  # a module NVRTC cannot build here is left to the GPU
                failures.append(f"{m.name}: {type(err).__name__}: {str(err)[:120]}")
                continue
            ident = paths[0].name.split(f".sm{arch}")[0]
            target = cache_dir / ident
            target.mkdir(parents=True, exist_ok=True)
            for f in Path(flat).iterdir():
                if f.suffix in (".cubin", ".ptx", ".meta"):
                    shutil.move(str(f), target / f.name)
                else:
                    f.unlink()
            built += 1
    return built, failures


def unpack_into(archive: Path, cache_dir: Path) -> None:
    """Extract a kernel-cache archive into ``cache_dir`` (before a build, whose files then replace same-named ones)."""
    with tarfile.open(archive, "r:gz") as tar:
        tar.extractall(cache_dir, filter="data")


def pack(cache_dir: Path, out: Path) -> None:
    """Every file below ``cache_dir`` into the gzipped tar ``out``, paths relative to ``cache_dir``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(out, "w:gz") as tar:
        for f in sorted(cache_dir.rglob("*")):
            if f.is_file():
                tar.add(f, arcname=f"./{f.relative_to(cache_dir)}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--arch", type=int, default=90, help="CUDA compute capability x 10 (90: H100 / H200)")
    p.add_argument("--out", type=Path, default=ROOT / ".gpu" / "warp_cuda_cache.tgz")
    p.add_argument(
        "--collision",
        default="mujoco,newton,newton-noreduce",
        help="comma-separated SimCfg.collision values, newton-noreduce: newton without contact reduction",
    )
    p.add_argument("--merge-with", type=Path, default=None, help="an earlier cache archive to include")
    args = p.parse_args(argv)
    if args.merge_with is not None and not args.merge_with.is_file():
        raise SystemExit(f"warp_cuda_cache.py: --merge-with {args.merge_with}: no such file")
    quiet_warp()
    t0 = time.perf_counter()
    modules = loaded_modules(tuple(c.strip() for c in args.collision.split(",")))
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp)
        if args.merge_with is not None:
            unpack_into(args.merge_with, cache)
        built, failures = compile_into(modules, args.arch, cache)
        pack(cache, args.out)
    result = dict(
        arch=args.arch,
        modules=len(modules),
        built=built,
        failures=failures,
        seconds=round(time.perf_counter() - t0, 1),
        out=str(args.out),
        out_mb=round(args.out.stat().st_size / 2**20, 1),
    )
    print(json.dumps(result))
    return 0 if built else 1


if __name__ == "__main__":
    raise SystemExit(main())
