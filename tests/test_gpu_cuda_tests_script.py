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


def _dry_run(tmp_path, **env) -> list[str]:
    run = subprocess.run(["bash", "benchmarks/gpu_cuda_tests.sh"], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "OUT": str(tmp_path), "DRY_RUN": "1", **env}, timeout=300)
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
        "sys.meta_path.insert(0, NoWarp())\n")
    lines = _dry_run(tmp_path, ONLY_IMPORTABLE="1", PYTHONPATH=str(tmp_path))
    run = [line.removeprefix("would run ") for line in lines if line.startswith("would run ")]
    not_run = [line for line in lines if line.startswith("NOT RUN ")]
    assert sorted(run + [line.split()[2].rstrip(":") for line in not_run]) == sorted(every)
    assert "tests/test_graphed_ppo_update.py::test_captured_update_trains_like_rsl_rls_update_on_cuda" in run
    assert "tests/test_graphed_call.py::test_captured_policy_step_follows_the_training_on_cuda" in run
    assert "tests/test_graphed_ppo_update.py::test_captured_update_replays_the_uncaptured_update_on_cuda" in run
    assert not_run and all("(No module named 'warp')" in line and "test_estimator_overlap.py" in line
                           for line in not_run)


GATE = ["tests/test_graphed_call.py::test_captured_policy_step_follows_the_training_on_cuda",
        "tests/test_graphed_ppo_update.py::test_captured_update_trains_like_rsl_rls_update_on_cuda"]


def test_tests_runs_the_named_tests_in_their_order_and_refuses_any_other(tmp_path):
    assert _dry_run(tmp_path, TESTS="\n".join(GATE)) == [f"would run {t}" for t in GATE]
    assert _dry_run(tmp_path, TESTS=" ".join(reversed(GATE))) == [f"would run {t}" for t in reversed(GATE)]
    for bad, named in ((dict(TESTS=f"{GATE[0]} tests/test_graphed_call.py::test_no_such_test_on_cuda"),
                        "TESTS names tests/test_graphed_call.py::test_no_such_test_on_cuda"),
                       (dict(BUDGET="5m"), "BUDGET=5m is not a whole number")):
        run = subprocess.run(["bash", "benchmarks/gpu_cuda_tests.sh"], cwd=ROOT, capture_output=True, text=True,
                             env={**os.environ, "OUT": str(tmp_path), "DRY_RUN": "1", **bad}, timeout=120)
        assert run.returncode == 2 and named in run.stderr and "would run" not in run.stdout


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the gate on a machine without CUDA")
def test_fix_then_train_does_not_train_unless_the_fix_tests_pass(tmp_path):
    """Without CUDA the fix's tests cannot pass, so the one-call script must stop before training (exit 1).

    TOTAL=0 is spent before the gate: the tests get BUDGET=0 (not a negative one they would refuse as malformed)."""
    run = subprocess.run(["bash", "benchmarks/gpu_fix_then_train.sh"], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "OUT": str(tmp_path), "MINUTES": "1", "TOTAL": "0"}, timeout=300)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "the fix's CUDA tests did not pass" in run.stdout and "no training" in run.stdout
    assert "training done" not in run.stdout and not (tmp_path / "kivi.pt").exists()
    assert "torch sees no CUDA device" in run.stderr and "not a whole number" not in run.stderr
    bad = subprocess.run(["bash", "benchmarks/gpu_fix_then_train.sh"], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "OUT": str(tmp_path), "MINUTES": "7.5"}, timeout=60)
    assert bad.returncode == 2 and "MINUTES must be whole numbers" in bad.stderr
