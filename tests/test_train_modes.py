"""benchmarks/train_modes.sh: the GPU session script's TRAIN_MODES entries -> scripts/benchmark.py arguments."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SYNC_EST = "--estimator-epochs 5 --estimator-mini-batches 1 --estimator-bf16"


def train_mode(spec: str) -> tuple[int, str, list[str], str]:
    script = (f"set -u; source benchmarks/train_modes.sh; SYNC_EST=({SYNC_EST}); "
              f"train_mode '{spec}' || exit $?; echo \"$TM_NAME\"; printf '%s\\n' \"${{TM_ARGS[@]}}\"")
    r = subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=30)
    lines = r.stdout.split()
    return r.returncode, (lines[0] if lines else ""), lines[1:], r.stderr


@pytest.mark.parametrize("spec,name,extra", [
    ("sync", "sync", []),
    ("nancheck", "nancheck", ["--per-step-nan-check"]),
    ("priority", "priority", ["--estimator-overlap", "priority"]),
    ("plain@4", "plain_k4", ["--estimator-overlap", "plain", "--collision-interval", "4"]),
    ("priority+graph", "priority_graph", ["--estimator-overlap", "priority", "--estimator-cuda-graph"]),
    ("priority+ppo", "priority_ppo", ["--estimator-overlap", "priority", "--ppo-cuda-graph"]),
    ("priority+graph+ppo", "priority_graph_ppo",
     ["--estimator-overlap", "priority", "--estimator-cuda-graph", "--ppo-cuda-graph"]),
    ("priority+ppo+graph", "priority_graph_ppo",
     ["--estimator-overlap", "priority", "--estimator-cuda-graph", "--ppo-cuda-graph"]),
    ("priority+act+graph+ppo", "priority_graph_ppo_act",
     ["--estimator-overlap", "priority", "--estimator-cuda-graph", "--ppo-cuda-graph", "--act-cuda-graph"]),
])
def test_modes_add_their_arguments_to_the_estimator_settings(spec, name, extra):
    rc, got_name, args, err = train_mode(spec)
    assert rc == 0, err
    assert got_name == name and args == SYNC_EST.split() + extra


def test_epochs_and_mini_batches_replace_the_estimator_settings():
    rc, name, args, err = train_mode("1x4:priority+graph@2")
    assert rc == 0, err
    assert name == "priority_graph_e1x4_k2"
    assert args == ["--estimator-epochs", "1", "--estimator-mini-batches", "4", "--estimator-bf16",
                    "--estimator-overlap", "priority", "--estimator-cuda-graph", "--collision-interval", "2"]


@pytest.mark.parametrize("spec,match", [
    ("priorty", "unknown mode 'priorty'"),
    ("1by4:priority", "not EPOCHSxMINI_BATCHES"),
    ("priority@x", "not a positive integer"),
    ("priority+ppo+ppo+ppo+graph", "unknown mode 'priority+ppo'"),
])
def test_malformed_specs_are_refused_with_a_message(spec, match):
    rc, _, _, err = train_mode(spec)
    assert rc == 1 and match in err
