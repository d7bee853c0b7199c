"""scripts/evaluate.py end to end on an untrained 1-iteration checkpoint (CPU, 2 envs, short rollouts): the power
figure's and the scenario table's outputs, --resume, and bad input refused before any env is built."""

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

TITLES = ("High platform", "Obstacle avoidance", "Tall grass", "Blocked camera")


@pytest.fixture(scope="module")
def evaluate():
    return load_script("evaluate")


def _provenance_ok(meta: dict, argv: list[str]) -> None:
    assert meta["argv"] == ["scripts/evaluate.py", *argv]
    assert isinstance(meta["commit"], str) and meta["commit"]
    assert meta["device"] == "cpu" and meta["device_name"].startswith("CPU")
    assert meta["date"][:2] == "20" and "T" in meta["date"]


def test_power_outputs(evaluate, kivi_ckpt, tmp_path, capsys):
    out = tmp_path / "power"
    argv = [
        "power",
        "--checkpoint",
        f"kivi={kivi_ckpt}",
        "--variants",
        "kivi,gru",
        "--conditions",
        "clean,full_block",
        "--num-envs",
        "2",
        "--seconds",
        "0.4",
        "--warmup",
        "0.1",
        "--device",
        "cpu",
        "--out",
        str(out),
    ]
    assert evaluate.main(argv) == 0
    err = capsys.readouterr().err
    assert "[power] job 2/2 full_block x kivi: P mean" in err, "the progress lines name each finished job"
    png = out / "power.png"
    assert png.is_file() and png.stat().st_size > 1000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {(r["condition"], r["variant"]): r for r in csv.DictReader(open(out / "power_summary.csv"))}
    assert set(rows) == {(c, v) for c in ("clean", "full_block") for v in ("kivi", "gru")}
    for c in ("clean", "full_block"):
        assert rows[(c, "gru")]["status"] == "not trained"
        k = rows[(c, "kivi")]
        assert k["status"] == "ok" and k["condition_applies"] == "True" and k["num_envs"] == "2"
        for key in ("power_mean_w", "power_peak_w", "power_p95_w", "power_var_mean", "power_time_var_w2"):
            assert math.isfinite(float(k[key])) and float(k[key]) >= 0, key
        assert float(k["power_peak_w"]) >= float(k["power_p95_w"]) >= 0
        assert 0 <= int(k["falls"]) <= 2 and float(k["fall_share"]) == int(k["falls"]) / 2
    data = json.load(open(out / "power.json"))
    _provenance_ok(data["meta"], argv)
    assert data["meta"]["conditions"] == ["clean", "full_block"] and set(data["conditions"]) == {"clean", "full_block"}
    res = {(r["condition"], r["variant"]): r for r in data["results"]}
    series = res[("clean", "kivi")]["series"]
    assert len(series["time_s"]) == 20 == len(series["power_w"]) == len(series["power_var"])
    assert res[("clean", "kivi")]["samples"] <= 2 * 15, "samples after the 0.1 s warm-up only"
    assert len(list((out / "cells").glob("power__*.json"))) == 2


def test_scenarios_outputs_and_resume(evaluate, kivi_ckpt, tmp_path, capsys):
    out = tmp_path / "scn"
    argv = [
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
    assert evaluate.main(argv) == 0
    assert "job 4/4 blocked_camera x kivi" in capsys.readouterr().err
    md = (out / "scenarios.md").read_text()
    assert "| Test | kivi | blind |" in md
    for title in TITLES:
        line = next(line for line in md.splitlines() if line.startswith(f"| {title} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2] == "not trained"
        counts, interval = cells[1].split(" ", 1)
        s, t = counts.split("/")
        assert t == "2" and 0 <= int(s) <= 2
        expected = {"0": "(0-66 %)", "1": "(9-91 %)", "2": "(34-100 %)"}[s]  # Wilson 95 % of 0, 1, 2 of 2
        assert interval == expected, cells[1]
    assert "Wilson score interval" in md and "Goals (success criteria)" in md and "Completed: at the goal" in md
    assert f"- kivi: `{kivi_ckpt}` (iteration" in md, "the table names the checkpoint it evaluated"
    rows = list(csv.DictReader(open(out / "scenarios.csv")))
    assert [(r["test"], r["variant"]) for r in rows] == [
        (s, v) for s in ("high_platform", "obstacle", "tall_grass", "blocked_camera") for v in ("kivi", "blind")
    ]
    for r in rows:
        if r["variant"] == "blind":
            assert r["status"] == "not trained" and r["successes"] == ""
        else:
            assert r["trials"] == "2" and float(r["ci95_low"]) <= float(r["rate"]) <= float(r["ci95_high"])
    data = json.load(open(out / "scenarios.json"))
    _provenance_ok(data["meta"], argv)
    assert set(data) >= {"meta", "criteria", "interval", "table", "results"}
    assert set(data["criteria"]) == {"high_platform", "obstacle", "tall_grass", "blocked_camera"}
    ok = [r for r in data["results"] if r["status"] == "ok"]
    assert len(ok) == 4 and all(r["variant"] == "kivi" and r["trials"] == 2 for r in ok)
    assert all(len(r["per_trial"]["success"]) == 2 and r["successes"] == sum(r["per_trial"]["success"]) for r in ok)
    for r in ok:  # the drift bookkeeping: where a trial ended sideways, how far it strayed, how fast it turned
        pt = r["per_trial"]
        assert all(len(pt[k]) == 2 for k in ("final_y", "max_abs_dy", "yaw_rate_deg_s", "fell_step"))
        assert all(m >= 0 for m in pt["max_abs_dy"]) and 0 <= r["off_course"] <= r["falls"]
        assert abs(r["mean_yaw_rate_deg_s"]) <= r["mean_abs_yaw_rate_deg_s"] + 1e-9
        # completed (the former criterion) implies success; a success that fell later is counted apart
        assert all(s or not c for s, c in zip(pt["success"], pt["completed"])) and r["completed"] <= r["successes"]
        assert r["fell_after_goal"] == sum(s and f for s, f in zip(pt["success"], pt["fell"]))
        assert all((g >= 0) == s for g, s in zip(pt["goal_step"], pt["success"]))
    assert sum(r["status"] == "not trained" for r in data["results"]) == 4

    # --resume: the same command reuses every finished job (no rollout) and writes the same table
    assert evaluate.main(argv + ["--resume"]) == 0
    err = capsys.readouterr().err
    assert err.count("from an earlier run (--resume)") == 4 and "step " not in err
    assert json.load(open(out / "scenarios.json"))["results"] == data["results"]
    # another setting (seed) is another job: nothing reused
    assert evaluate.main(argv + ["--resume", "--scenarios", "blocked_camera", "--seed", "3"]) == 0
    assert "from an earlier run" not in capsys.readouterr().err


def test_bad_inputs(evaluate, kivi_ckpt, tmp_path, capsys):
    out = str(tmp_path / "bad")
    base = ["--num-envs", "1", "--seconds", "0.1", "--device", "cpu", "--out", out]
    cases = [
        (["power", "--checkpoint", str(tmp_path / "missing.pt")], "does not exist"),
        (["power", "--checkpoint", f"kivi={kivi_ckpt}", "--variants", "kivi,nope"], "unknown variant 'nope'"),
        (["power", "--checkpoint", f"wat={kivi_ckpt}"], "unknown variant 'wat'"),
        (["power", "--checkpoint", f"gru={kivi_ckpt}"], f"{kivi_ckpt} is a checkpoint of variant 'kivi', not 'gru'"),
        (["scenarios", "--checkpoint", f"no_kin={kivi_ckpt}"], "is a checkpoint of variant 'kivi', not 'no_kin'"),
        (["scenarios", "--checkpoint", f"kivi={kivi_ckpt}", "--scenarios", "moon"], "unknown scenario 'moon'"),
        (["power", "--checkpoint", f"kivi={kivi_ckpt}", "--conditions", "fog"], "unknown condition 'fog'"),
        (["power"], "no checkpoint given: pass --checkpoints DIR"),
        (["power", "--checkpoints", str(kivi_ckpt)], "is not a folder"),
        (["power", "--checkpoints", str(tmp_path / "nowhere")], "does not exist"),
        (["power", "--checkpoint", f"kivi={kivi_ckpt}", "--variants", "gru"], "no checkpoint of any requested variant"),
    ]
    for args, fragment in cases:
        assert evaluate.main(args + base) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("evaluate.py: error: ") and "Traceback" not in err, err
        assert fragment in err, (args, err)
    (tmp_path / "empty").mkdir()
    assert evaluate.main(["scenarios", "--checkpoints", str(tmp_path / "empty")] + base) == 2
    assert "no checkpoint (*.pt) under" in capsys.readouterr().err
    assert not Path(out).exists()
