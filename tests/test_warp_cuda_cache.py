"""benchmarks/warp_cuda_cache.py: CUDA kernels built with NVRTC on a CPU-only machine land in Warp's cache layout."""

from __future__ import annotations

import pytest
import warp as wp

from tests.conftest import load_script

compile_into = load_script("warp_cuda_cache", "benchmarks").compile_into


def test_aot_build_uses_the_cache_layout_a_cuda_load_looks_for(tmp_path):
    import warp._src.context as wp_context

    wp.init()
    if 90 not in (wp_context.runtime.nvrtc_supported_archs or ()):
        pytest.skip("this Warp build's NVRTC cannot target sm_90: nothing to build ahead of time")
    import sim.raycast_depth.heightfield_raycast  # noqa: F401  (a small module of ours)

    module = wp.get_module("sim.raycast_depth.heightfield_raycast")
    built, failures = compile_into([module], 90, tmp_path)
    assert (built, failures) == (1, [])
    block_dim = module.options["block_dim"]
    ident = module.get_module_identifier(block_dim)  # the directory Module.load uses on a CUDA device
    files = sorted(p.name for p in (tmp_path / ident).iterdir())
    assert files == sorted([f"{ident}.sm90.cubin", module._get_meta_name(block_dim=block_dim)]), files
    assert (tmp_path / ident / f"{ident}.sm90.cubin").stat().st_size > 1000


def test_merge_keeps_the_earlier_archive_and_lets_the_build_replace_its_files(tmp_path):
    """--merge-with: the GPU's returned cache (CUDA-only modules) survives a rebuild here; rebuilt files win."""
    import tarfile

    mod = load_script("warp_cuda_cache", "benchmarks")
    earlier = tmp_path / "earlier"
    for name, text in (("wp_a_1/wp_a_1.sm90.cubin", "old a"), ("wp_b_2/wp_b_2.sm90.cubin", "gpu-only b")):
        (earlier / name).parent.mkdir(parents=True, exist_ok=True)
        (earlier / name).write_text(text)
    mod.pack(earlier, tmp_path / "earlier.tgz")
    cache = tmp_path / "cache"
    mod.unpack_into(tmp_path / "earlier.tgz", cache)
    (cache / "wp_a_1" / "wp_a_1.sm90.cubin").write_text("rebuilt a")  # what compile_into would write
    mod.pack(cache, tmp_path / "merged.tgz")
    with tarfile.open(tmp_path / "merged.tgz") as tar:
        files = {m.name: tar.extractfile(m).read().decode() for m in tar.getmembers() if m.isfile()}
    assert files == {"./wp_a_1/wp_a_1.sm90.cubin": "rebuilt a", "./wp_b_2/wp_b_2.sm90.cubin": "gpu-only b"}
