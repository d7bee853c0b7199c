"""scripts/benchmark_scaling.py at CPU smoke size: torchrun with 1 and 2 processes (gloo), JSON result."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_benchmark_scaling_cpu_gloo(tmp_path):
    out = tmp_path / "scaling.json"
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "LOCAL_RANK", "WORLD_SIZE")}
    env.update(OMP_WAIT_POLICY="PASSIVE", PYTHONUNBUFFERED="1")
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "benchmark_scaling.py"),
            "--device",
            "cpu",
            "--gpus",
            "1",
            "2",
            "--num-envs",
            "4",
            "--iterations",
            "1",
            "--warmup",
            "0",
            "--timeout",
            "200",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == result
    assert result["device"] == "cpu" and result["num_envs_per_rank"] == 4
    runs = {r["world_size"]: r for r in result["runs"]}
    assert set(runs) == {1, 2}
    assert runs[1]["backend"] is None and runs[2]["backend"] == "gloo"
    for r in runs.values():
        assert r["env_steps_per_s"] > 0 and r["collection_s"] > 0 and r["learning_s"] > 0
    assert runs[1]["scaling_efficiency"] == 1.0
    assert abs(runs[2]["env_steps_per_s_per_gpu"] * 2 - runs[2]["env_steps_per_s"]) < 1e-6 * runs[2]["env_steps_per_s"]
