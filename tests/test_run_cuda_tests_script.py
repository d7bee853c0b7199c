"""``benchmarks/run_cuda_tests.sh`` finds every CUDA-only test (each is named ``*_on_cuda``) and refuses to run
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
    names = [
        m.group(1)
        for f in sorted((ROOT / "tests").glob("test_*.py"))
        for m in SKIP_WITHOUT_CUDA.finditer(f.read_text())
    ]
    assert len(names) >= 9
    assert [n for n in names if not n.endswith("_on_cuda")] == []


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_the_script_refuses_without_cuda(tmp_path):
    run = subprocess.run(
        ["bash", "benchmarks/run_cuda_tests.sh"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "OUT": str(tmp_path)},
        timeout=120,
    )
    assert run.returncode == 2
    assert "no CUDA device" in run.stderr


def _dry_run(tmp_path, **env) -> list[str]:
    run = subprocess.run(
        ["bash", "benchmarks/run_cuda_tests.sh"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "OUT": str(tmp_path), "DRY_RUN": "1", **env},
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    return run.stdout.splitlines()


def test_only_importable_leaves_out_the_tests_that_need_warp(tmp_path):
    """A machine with torch + rsl-rl but no Warp (simulated: a path hook that refuses warp, newton and mujoco, as a
    missing package does) runs the torch-only CUDA tests and names the others, with the module they lack."""
    every = [line.removeprefix("would run ") for line in _dry_run(tmp_path)]
    assert len(every) >= 10 and all("::test_" in t and t.endswith("_on_cuda") for t in every)
    (tmp_path / "sitecustomize.py").write_text(
        "import sys\n"
        "class NoWarp:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('warp', 'newton', 'mujoco', 'mujoco_warp'):\n"
        "            raise ModuleNotFoundError(f\"No module named '{name}'\", name=name)\n"
        "sys.meta_path.insert(0, NoWarp())\n"
    )
    lines = _dry_run(tmp_path, ONLY_IMPORTABLE="1", PYTHONPATH=str(tmp_path))
    run = [line.removeprefix("would run ") for line in lines if line.startswith("would run ")]
    not_run = [line for line in lines if line.startswith("NOT RUN ")]
    assert sorted(run + [line.split()[2].rstrip(":") for line in not_run]) == sorted(every)
    assert "tests/test_graphed_ppo_update.py::test_captured_update_trains_like_rsl_rls_update_on_cuda" in run
    assert "tests/test_graphed_call.py::test_captured_policy_step_follows_the_training_on_cuda" in run
    assert "tests/test_graphed_ppo_update.py::test_captured_update_replays_the_uncaptured_update_on_cuda" in run
    assert not_run and all(
        "(No module named 'warp')" in line and "test_estimator_overlap.py" in line for line in not_run
    )


TWO_TESTS = [
    "tests/test_graphed_call.py::test_captured_policy_step_follows_the_training_on_cuda",
    "tests/test_graphed_ppo_update.py::test_captured_update_trains_like_rsl_rls_update_on_cuda",
]


def test_tests_runs_the_named_tests_in_their_order_and_refuses_any_other(tmp_path):
    assert _dry_run(tmp_path, TESTS="\n".join(TWO_TESTS)) == [f"would run {t}" for t in TWO_TESTS]
    assert _dry_run(tmp_path, TESTS=" ".join(reversed(TWO_TESTS))) == [f"would run {t}" for t in reversed(TWO_TESTS)]
    for bad, named in (
        (
            dict(TESTS=f"{TWO_TESTS[0]} tests/test_graphed_call.py::test_no_such_test_on_cuda"),
            "TESTS names tests/test_graphed_call.py::test_no_such_test_on_cuda",
        ),
        (dict(BUDGET="5m"), "BUDGET=5m is not a whole number"),
    ):
        run = subprocess.run(
            ["bash", "benchmarks/run_cuda_tests.sh"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            env={**os.environ, "OUT": str(tmp_path), "DRY_RUN": "1", **bad},
            timeout=120,
        )
        assert run.returncode == 2 and named in run.stderr and "would run" not in run.stdout
