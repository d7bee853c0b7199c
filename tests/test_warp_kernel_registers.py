"""benchmarks/warp_kernel_registers.py: per-kernel registers / stack of an NVRTC build read from the cubin; the
heightfield depth kernel stays within its register budget, without spilling."""

from __future__ import annotations

import pytest
import warp as wp

from tests.conftest import load_script

regs = load_script("warp_kernel_registers", "benchmarks")

PTXAS_SAMPLE = """ptxas info    : 154 bytes gmem
ptxas info    : Compiling entry function 'k_cuda_kernel_forward' for 'sm_90'
ptxas info    : Function properties for k_cuda_kernel_forward
    16 bytes stack frame, 8 bytes spill stores, 12 bytes spill loads
ptxas info    : Used 72 registers, used 0 barriers, 16 bytes cumulative stack size
ptxas info    : Function properties for helper_fn
    40 bytes stack frame, 0 bytes spill stores, 0 bytes spill loads
"""


def test_ptxas_report_is_read_per_entry_function():
    out = regs.parse_ptxas_report(PTXAS_SAMPLE)
    assert out == {"k_cuda_kernel_forward": {"stack_frame": 16, "spill_stores": 8, "spill_loads": 12, "registers": 72}}


def test_non_elf_input_is_refused():
    with pytest.raises(ValueError, match="ELF"):
        regs.elf_sections(b"not a cubin at all")


def test_unknown_module_exits_with_one_line(capsys):
    wp.init()
    import warp._src.context as wp_context

    if 90 not in (wp_context.runtime.nvrtc_supported_archs or ()):
        pytest.skip("this Warp build's NVRTC cannot target sm_90")
    assert regs.main(["--module", "sim.no_such_module"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sim.no_such_module" in err[0]


def test_depth_kernel_fits_its_register_budget_without_spilling(tmp_path):
    wp.init()
    import warp._src.context as wp_context

    if 90 not in (wp_context.runtime.nvrtc_supported_archs or ()):
        pytest.skip("this Warp build's NVRTC cannot target sm_90: nothing to build ahead of time")
    from sim.raycast_depth import heightfield_raycast as hr

    cubin, ptx, options = regs.compile_module("sim.raycast_depth.heightfield_raycast", 90, tmp_path)
    assert options["block_dim"] == 256 and options["mode"] == "release"
    assert ".entry" in ptx
    kernels = regs.cubin_kernels(cubin)
    fwd = [v for k, v in kernels.items() if k.startswith("heightfield_depth_kernel") and k.endswith("_forward")]
    assert len(fwd) == 1, sorted(kernels)
    # within the budget (3 resident blocks of 256 threads per SM), with nothing in local memory (no spill)
    assert 0 < fwd[0]["registers"] <= hr.DEPTH_KERNEL_REGISTER_BUDGET, fwd[0]
    assert fwd[0]["frame_size"] == 0, fwd[0]
    assert fwd[0]["code_bytes"] > 1000
