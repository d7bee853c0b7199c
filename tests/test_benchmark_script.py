"""scripts/benchmark.py at a tiny size: the JSON line carries every key the issues ask for."""

import json
from pathlib import Path

import pytest

from tests.conftest import load_script

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "kivi.pt"


def test_benchmark_json_keys(tmp_path, capsys):
    bench = load_script("benchmark")
    out = tmp_path / "bench.json"
    rc = bench.main(
        [
            "--device",
            "cpu",
            "--num-envs",
            "4",
            "--steps",
            "5",
            "--warmup",
            "2",
            "--terrain",
            "default",
            "--terrain-rows",
            "2",
            "--terrain-cols",
            "6",
            "--sensors",
            "on",
            "--profile",
            "--physics-breakdown",
            "--train-iterations",
            "1",
            "--solver-iterations",
            "8",
            "--collision",
            "newton",
            "--collision-interval",
            "2",
            "--contact-reduction",
            "off",
            "--leg-collider",
            "pipeline",
            "--estimator-overlap",
            "--per-step-nan-check",
            "--ppo-cuda-graph",
            "--act-cuda-graph",
            "--policy-checkpoint",
            str(CHECKPOINT),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(line)
    assert result == json.loads(out.read_text())
    assert result["argv"][:3] == ["scripts/benchmark.py", "--device", "cpu"] and result["argv"][-1] == str(out)
    assert result["commit"] and result["date"].startswith("20")
    for key in (
        "device",
        "num_envs",
        "env_steps_per_s",
        "physics_steps_per_s",
        "physics_only_env_steps_per_s",
        "peak_memory_mb",
        "terrain",
        "terrain_generation_s",
        "terrain_triangles",
        "depth_rays_per_s",
        "scan_rays_per_s",
        "depth_resolution",
        "rollout_env_steps_per_s",
        "train_env_steps_per_s",
        "step_profile_ms",
        "iteration_parts_s",
    ):
        assert key in result, key
    assert result["num_envs"] == 4 and result["depth_resolution"] == "64x48"
    assert (result["solver_iterations"], result["ls_iterations"]) == (8, 10) and result["collision"] == "newton"
    assert result["collision_interval"] == 2 and result["contact_reduction"] is False
    assert result["leg_collider"] == "pipeline"  # the feet and shanks through Newton's GJK: triangle pairs below
    # The feet's contact gap follows the interval (10 mm per substep between passes, with the terrain's), the
    # capacity the gaps.
    assert result["contact_gap"] == 0.005 and abs(result["foot_contact_gap"] - 0.015) < 1e-12
    assert result["nconmax"] == 256
    assert result["env_steps_per_s"] > 0 and result["depth_rays_per_s"] > 0 and result["train_env_steps_per_s"] > 0
    parts = result["step_profile_ms"]
    assert (
        parts["physics"] > 0
        and abs(sum(v for k, v in parts.items() if k != "total" and "/" not in k) - parts["total"]) < 1e-2
    )
    # Interval 2 at decimation 4: two collision passes per policy step, each part timed on its own (never compared
    # with the whole: on a 2-core machine shared by test workers a preempted part can outlast it).
    breakdown = result["physics_breakdown"]
    assert breakdown["collision_ms"] > 0 and breakdown["physics_ms"] > 0 and "kernels" not in breakdown  # CUDA only
    assert 0 < breakdown["triangle_pairs_max"] <= breakdown["triangle_pair_capacity"]
    assert breakdown["triangle_pairs_per_world"] > 0 and breakdown["triangle_pairs_overflow"] is False
    split = result["iteration_parts_s"]
    assert split["estimator_update_s"] > 0 and split["ppo_update_s"] > 0 and split["collection_s"] > 0
    assert result["estimator_overlap"] is True and split["estimator_tail_s"] > 0  # the last update, waited for
    # The steady rate leaves out that wait, which a run pays once. Rates are rounded to 0.1 steps/s, times to 0.1 ms:
    # the bounds carry that rounding (a slow machine's tail can be most of the span, which magnifies it).
    iteration_steps = result["train_iterations"] * 24 * result["num_envs"]
    timed, tail = result["train_timed_s"], split["estimator_tail_s"]
    half_unit, rate_half_unit = 0.5e-4, 0.05  # a time's rounding (s), a rate's (env-steps/s)
    assert (
        iteration_steps / (timed + half_unit) - rate_half_unit
        <= result["train_env_steps_per_s"]
        <= iteration_steps / (timed - half_unit) + rate_half_unit
    )
    assert 0 < tail < timed
    assert (
        iteration_steps / (timed - tail + 2 * half_unit) - rate_half_unit
        <= result["train_steady_env_steps_per_s"]
        <= iteration_steps / (timed - tail - 2 * half_unit) + rate_half_unit
    )
    assert result["estimator_overlap_priority"] is False  # plain overlap: the rollout stays on the default streams
    assert result["per_step_nan_check"] is True
    assert result["ppo_cuda_graph"] is True and result["act_cuda_graph"] is True  # static buffers, eager on a CPU
    # The CPU default preset (eager) with the three knobs given as flags, recorded with their sources.
    acc = result["acceleration"]
    assert acc["preset"] == "eager" and acc["sources"]["preset"].startswith("the CPU default")
    assert (acc["estimator_overlap"], acc["ppo_cuda_graph"], acc["act_cuda_graph"]) == ("plain", True, True)
    assert acc["estimator_cuda_graph"] is False and acc["sources"]["estimator_cuda_graph"] == "preset"
    assert acc["sources"]["act_cuda_graph"] == "flag"
    assert (result["estimator_epochs"], result["estimator_mini_batches"]) == (1, 4)  # EstimatorTrainCfg's schedule
    # Stepping with the committed policy's actions, and the physics split at that state.
    assert result["policy_iteration"] > 0 and result["policy_env_steps_per_s"] > 0
    walking = result["policy_physics_breakdown"]
    assert walking["collision_ms"] > 0 and walking["physics_ms"] > 0


def test_missing_policy_checkpoint_is_named(tmp_path, capsys):
    bench = load_script("benchmark")
    with pytest.raises(SystemExit):
        bench.main(["--device", "cpu", "--policy-checkpoint", str(tmp_path / "none.pt")])
    err = capsys.readouterr().err
    assert "--policy-checkpoint" in err and "none.pt does not exist" in err


def test_negative_warmup_is_named(capsys):
    bench = load_script("benchmark")
    with pytest.raises(SystemExit):
        bench.main(["--device", "cpu", "--warmup", "-1"])
    assert "--warmup must be >= 0 (got -1)" in capsys.readouterr().err


def test_solver_iteration_caps_benchmark(tmp_path, capsys):
    """benchmarks/solver_iterations.py: the default caps reproduce the converged reference; lower caps drift."""
    mod = load_script("solver_iterations", "benchmarks")
    out = tmp_path / "caps.jsonl"
    assert mod.main(["--device", "cpu", "--num-envs", "2", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == 2 * len(mod.CAPS)
    for row in rows:
        assert row["physics_only_env_steps_per_s"] > 0
        if (row["solver_iterations"], row["ls_iterations"]) == (10, 10):
            assert row["base_pos_err_max_m"] < 1e-5, row
        if row["solver_iterations"] == 2:
            assert row["base_pos_err_max_m"] > 1e-5, "an iteration cap this low should not converge"


def test_env_count_scaling_table(tmp_path, capsys, monkeypatch):
    """scripts/benchmark_scaling.py --env-counts at smoke size (one count, CPU): one benchmark.py run per count (here
    in this process, to spare a Python start-up: the driver's subprocess call runs benchmark.main), its training
    throughput and memory in a row, the command line, commit, device and date in the JSON."""
    import subprocess

    scaling = load_script("benchmark_scaling")
    bench = load_script("benchmark")
    calls, real_run = [], subprocess.run

    def run_here(cmd, **kwargs):
        if cmd[1:2] != ["scripts/benchmark.py"]:  # e.g. platform's own calls
            return real_run(cmd, **kwargs)
        assert kwargs["timeout"] > 0
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, bench.main(cmd[2:]), "", "")

    monkeypatch.setattr(scaling.subprocess, "run", run_here)
    out = tmp_path / "scaling.json"
    argv = ["--device", "cpu", "--env-counts", "2", "--iterations", "1", "--steps", "2", "--warmup", "0"]
    argv += ["--terrain", "flat", "--sensors", "off", "--variant", "blind", "--out", str(out)]
    assert scaling.main(argv) == 0
    stdout = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert result == json.loads(stdout.strip().splitlines()[-1])
    assert result["benchmark"] == "training_env_scaling" and result["argv"] == ["scripts/benchmark_scaling.py", *argv]
    assert result["commit"] and result["date"].startswith("20") and result["device"].startswith("CPU")
    (row,) = result["rows"]
    assert row["num_envs"] == 2 and row["train_env_steps_per_s"] > 0 and row["peak_memory_mb"] > 0
    assert row["acceleration"]["preset"] == "eager" and row["train_iterations"] == 1
    assert row["command"][:5] == ["scripts/benchmark.py", "--device", "cpu", "--num-envs", "2"]
    assert "| 2 | " in stdout and "training env-steps/s" in stdout  # the Markdown table
    assert len(calls) == 1 and calls[0][-2] == "--out"
    with pytest.raises(SystemExit, match="--env-counts must be > 0"):
        scaling.main(["--device", "cpu", "--env-counts", "0"])
