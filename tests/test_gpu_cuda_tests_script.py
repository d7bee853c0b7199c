"""``benchmarks/gpu_cuda_tests.sh`` finds every CUDA-only test (each is named ``*_on_cuda``) and refuses to run
where torch sees no CUDA device (where every test would be skipped and look green)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SKIP_WITHOUT_CUDA = re.compile(r"@pytest\.mark\.skipif\(not torch\.cuda\.is_available\(\).*\n(?:@.*\n)*def (\w+)\(")


def test_every_test_skipped_without_cuda_has_the_on_cuda_suffix():
    names = [m.group(1) for f in sorted((ROOT / "tests").glob("test_*.py"))
             for m in SKIP_WITHOUT_CUDA.finditer(f.read_text())]
    assert len(names) >= 9
    assert [n for n in names if not n.endswith("_on_cuda")] == []


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_the_script_refuses_without_cuda(tmp_path):
    run = subprocess.run(["bash", "benchmarks/gpu_cuda_tests.sh"], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "OUT": str(tmp_path)}, timeout=120)
    assert run.returncode == 2
    assert "no CUDA device" in run.stderr
