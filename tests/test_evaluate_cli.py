"""scripts/evaluate.py: power and scenarios on an untrained 1-iteration checkpoint (CPU, small), bad inputs."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import pytest  # noqa: E402

import sim  # noqa: E402,F401
from tests.conftest import load_script  # noqa: E402


@pytest.fixture(scope="module")
def evaluate():
    return load_script("evaluate")


def test_power_outputs(evaluate, kivi_ckpt, tmp_path):
    out = tmp_path / "power"
    rc = evaluate.main(
        [
            "power",
            "--checkpoint",
            f"kivi={kivi_ckpt}",
            "--variants",
            "kivi,gru",
            "--num-envs",
            "2",
            "--seconds",
            "1",
            "--device",
            "cpu",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    png = out / "power.png"
    assert png.is_file() and png.stat().st_size > 1000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {r["variant"]: r for r in csv.DictReader(open(out / "power_summary.csv"))}
    assert rows["gru"]["status"] == "not trained"
    k = rows["kivi"]
    assert k["status"] == "ok"
    for key in ("power_mean_w", "power_peak_w", "power_p95_w", "power_var_mean", "power_var_peak", "power_var_p95"):
        assert math.isfinite(float(k[key])) and float(k[key]) >= 0, key
    assert float(k["power_peak_w"]) >= float(k["power_p95_w"])
    data = json.load(open(out / "power.json"))
    res = {r["variant"]: r for r in data["results"]}
    assert res["gru"]["status"] == "not trained"
    assert len(res["kivi"]["series"]["time_s"]) == 50 == len(res["kivi"]["series"]["power_w"])


def test_scenarios_outputs(evaluate, kivi_ckpt, tmp_path):
    out = tmp_path / "scn"
    rc = evaluate.main(
        [
            "scenarios",
            "--checkpoint",
            str(kivi_ckpt.parent.parent),
            "--variants",
            "kivi,blind",
            "--num-envs",
            "2",
            "--seconds",
            "0.4",
            "--device",
            "cpu",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    md = (out / "scenarios.md").read_text()
    assert "| Test | kivi | blind |" in md
    for title in ("High platform", "Obstacle avoidance", "Tall grass", "Blocked camera"):
        line = next(line for line in md.splitlines() if line.startswith(f"| {title} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2] == "not trained"
        s, t = cells[1].split("/")
        assert t == "2" and 0 <= int(s) <= 2
    assert "Success criteria" in md
    assert f"- kivi: `{kivi_ckpt}` (iteration" in md, "the table names the checkpoint it evaluated"
    data = json.load(open(out / "scenarios.json"))
    assert set(data) >= {"meta", "criteria", "table", "results"}
    assert set(data["criteria"]) == {"high_platform", "obstacle", "tall_grass", "blocked_camera"}
    ok = [r for r in data["results"] if r["status"] == "ok"]
    assert len(ok) == 4 and all(r["variant"] == "kivi" and r["trials"] == 2 for r in ok)
    assert all(len(r["per_trial"]["success"]) == 2 and r["successes"] == sum(r["per_trial"]["success"]) for r in ok)
    assert sum(r["status"] == "not trained" for r in data["results"]) == 4


def test_bad_inputs(evaluate, kivi_ckpt, tmp_path, capsys):
    out = str(tmp_path / "bad")
    base = ["--num-envs", "1", "--seconds", "0.1", "--device", "cpu", "--out", out]
    assert evaluate.main(["power", "--checkpoint", str(tmp_path / "missing.pt")] + base) == 2
    assert "does not exist" in capsys.readouterr().err
    assert evaluate.main(["power", "--checkpoint", f"kivi={kivi_ckpt}", "--variants", "kivi,nope"] + base) == 2
    assert "unknown variant 'nope'" in capsys.readouterr().err
    assert evaluate.main(["power", "--checkpoint", f"wat={kivi_ckpt}"] + base) == 2
    assert "unknown variant 'wat'" in capsys.readouterr().err
    assert evaluate.main(["power", "--checkpoint", f"gru={kivi_ckpt}"] + base) == 2
    assert "variant 'kivi', not 'gru'" in capsys.readouterr().err
    assert evaluate.main(["scenarios", "--checkpoint", f"kivi={kivi_ckpt}", "--scenarios", "moon"] + base) == 2
    assert "unknown scenario 'moon'" in capsys.readouterr().err
    assert not Path(out).exists()
