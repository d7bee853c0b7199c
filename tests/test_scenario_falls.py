"""benchmarks/scenario_falls.py: per-trial fall records and the heading trajectory of one scenario test."""

import json

from tests.conftest import load_script


def test_fall_records_and_trajectory(kivi_ckpt, tmp_path, capsys):
    falls = load_script("scenario_falls", "benchmarks")
    out = tmp_path / "falls.json"
    argv = ["--checkpoint", str(kivi_ckpt), "--scenario", "blocked_camera", "--num-envs", "2", "--seconds", "1.0"]
    assert falls.main([*argv, "--out", str(out)]) == 0
    assert "blocked_camera vx 1.0:" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["meta"]["num_envs"] == 2 and 0 <= data["falls"] <= 2
    assert set(data["per_trial"]) == {"fell_step", "x", "y", "z", "roll", "pitch", "yaw"}
    fell = [s is not None for s in data["per_trial"]["fell_step"]]
    assert sum(fell) == data["falls"] and all((y is not None) == f for y, f in zip(data["per_trial"]["y"], fell))
    assert [t["step"] for t in data["trajectory"]] == [0, 25] and all(len(t["yaw"]) == 2 for t in data["trajectory"])


def test_wrong_variant_is_one_line(kivi_ckpt, tmp_path, capsys):
    falls = load_script("scenario_falls", "benchmarks")
    argv = ["--checkpoint", str(kivi_ckpt), "--variant", "gru", "--num-envs", "2", "--seconds", "0.1"]
    assert falls.main([*argv, "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gru" in err
