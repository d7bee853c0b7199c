"""``benchmarks/gpu_fast_train_bench.sh``: the short GPU call for issue 6's training target builds the benchmark
commands of the fastest settings, refuses malformed settings, and refuses to run where torch sees no CUDA device."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def run_script(tmp_path, **env) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "benchmarks/gpu_fast_train_bench.sh"], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "OUT": str(tmp_path), **env}, timeout=120)


def test_dry_run_lists_the_fastest_settings_with_and_without_the_act_graph(tmp_path):
    run = run_script(tmp_path, DRY_RUN="1")
    assert run.returncode == 0, run.stderr
    commands = run.stdout.strip().splitlines()
    assert len(commands) == 2
    for command in commands:
        for flag in ("--num-envs 4096", "--terrain default", "--sensors on", "--train-iterations 30",
                     "--estimator-epochs 1", "--estimator-mini-batches 4", "--estimator-overlap priority",
                     "--estimator-cuda-graph", "--ppo-cuda-graph", f"--out {tmp_path}/bench_train_"):
            assert flag in command, (flag, command)
    assert "--act-cuda-graph" in commands[0] and "--act-cuda-graph" not in commands[1]
    assert commands[0].endswith("bench_train_priority_graph_ppo_act_e1x4.json")


def test_dry_run_takes_other_modes_and_iterations(tmp_path):
    run = run_script(tmp_path, DRY_RUN="1", FAST_MODES="priority@4", TRAIN_ITERATIONS="12")
    assert run.returncode == 0, run.stderr
    (command,) = run.stdout.strip().splitlines()
    assert "--train-iterations 12" in command and "--collision-interval 4" in command
    assert "--estimator-epochs 5 --estimator-mini-batches 1" in command and "--ppo-cuda-graph" not in command


@pytest.mark.parametrize("env, message", [({"FAST_MODES": "1x4:bogus"}, "unknown mode 'bogus'"),
                                          ({"TRAIN_ITERATIONS": "ten"}, "TRAIN_ITERATIONS 'ten'"),
                                          ({"DEADLINE": "-5"}, "DEADLINE '-5'")])
def test_malformed_settings_are_named(tmp_path, env, message):
    run = run_script(tmp_path, DRY_RUN="1", **env)
    assert run.returncode == 1 and message in run.stderr and run.stdout == ""


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without CUDA")
def test_the_script_refuses_without_cuda(tmp_path):
    run = run_script(tmp_path)
    assert run.returncode == 2 and "no CUDA device" in run.stderr
    assert not (tmp_path / "fast_bench.log").exists()
