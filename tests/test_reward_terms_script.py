"""benchmarks/reward_terms.py: per-second means of every weighted reward term for a policy in the training env."""

import json

from sim.newton_env.rewards import REWARD_WEIGHTS
from tests.conftest import load_script


def test_every_term_is_scored_and_tracking_is_the_reference(kivi_ckpt, tmp_path, capsys):
    terms = load_script("reward_terms", "benchmarks")
    out = tmp_path / "terms.json"
    argv = ["--checkpoint", str(kivi_ckpt), "--terrain", "small", "--level", "1", "--num-envs", "2", "--steps", "20"]
    assert terms.main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert set(data["per_second"]) == {n for n, w in REWARD_WEIGHTS.items() if w != 0.0}
    assert all(n in printed for n in data["per_second"])
    tracking = data["per_second"]["tracking_lin_vel"] + data["per_second"]["tracking_ang_vel"]
    assert (
        tracking > 0
        and abs(data["share_of_tracking"]["tracking_lin_vel"] * tracking - data["per_second"]["tracking_lin_vel"])
        < 1e-6
    )
    assert all(v <= 0 for n, v in data["per_second"].items() if REWARD_WEIGHTS[n] < 0)  # penalties stay penalties
    assert 0 < data["meta"]["live_env_steps"] <= 2 * 20 and data["meta"]["level"] == 1
    assert data["meta"]["argv"][0] == "benchmarks/reward_terms.py"


def test_bad_level_and_wrong_variant_are_one_line(kivi_ckpt, tmp_path, capsys):
    terms = load_script("reward_terms", "benchmarks")
    base = ["--checkpoint", str(kivi_ckpt), "--terrain", "small", "--num-envs", "2", "--steps", "1"]
    assert terms.main([*base, "--level", "7", "--out", str(tmp_path / "a.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--level must be in 0..1" in err
    assert terms.main([*base, "--level", "0", "--variant", "gru", "--out", str(tmp_path / "b.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gru" in err
