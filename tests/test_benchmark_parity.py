"""scripts/benchmark_parity.py: the parity statistic on synthetic curves (a pass and a fail), the loss shift of an
overlapped arm, the verdict JSON and PNG, the schedule A/B at equal training time, bad input, the fresh-data
estimator loss, and a tiny CPU run of three arms (one resumed) and their comparison."""

from __future__ import annotations

import copy
import json
import math
import random
from pathlib import Path

import pytest
import torch

from learning.acceleration.config import PRESETS
from tests.conftest import load_script

parity = load_script("benchmark_parity")
N = 300


def _curve(seed: int, trend, noise: float, n: int = N, rho: float = 0.9) -> dict[int, float]:
    """``trend(i)`` plus AR(1) noise (stationary std ``noise``): a training curve of one seed."""
    rng = random.Random(seed)
    x, out = 0.0, {}
    for i in range(n):
        x = rho * x + noise * math.sqrt(1 - rho * rho) * rng.gauss(0.0, 1.0)
        out[i] = trend(i) + x
    return out


TRENDS = {
    "Train/mean_reward": (lambda i: -1.0 + 0.1 * i, 2.0),
    "Curriculum/terrain_level": (lambda i: 2.0 + 0.002 * i, 0.05),
    "Train/mean_episode_length": (lambda i: 50.0 + 2.0 * i, 20.0),
    "Loss/estimator_explicit": (lambda i: 0.3 * math.exp(-i / 80) + 0.02, 0.004),
    "Loss/estimator_total": (lambda i: 1.0 * math.exp(-i / 80) + 0.1, 0.01),
    "Perf/total_fps": (lambda i: 2.0e5, 1.0e3),
}


def _arm_curves(seed: int) -> dict[str, dict[int, float]]:
    return {tag: _curve(seed * 100 + j, trend, noise) for j, (tag, (trend, noise)) in enumerate(TRENDS.items())}


def _three_arms() -> dict[str, dict[str, dict[int, float]]]:
    return {"fast": _arm_curves(1), "eager": _arm_curves(2), "eager_seed2": _arm_curves(3)}


def test_window_means():
    curve = {0: 1.0, 1: 3.0, 2: 5.0, 4: 7.0}
    assert parity.window_means(curve, 6, 2) == [2.0, 5.0, 7.0]
    assert parity.window_means(curve, 7, 3) == [3.0, 7.0, None]


def test_same_learning_passes():
    """Three draws of one process (the fast arm like a third seed): every metric within k spreads."""
    result = parity.judge_parity(_three_arms(), N, 25, k=3.0, floor_rel=0.02)
    assert result["verdict"] == "pass", {t: m.get("ratio_to_spread") for t, m in result["metrics"].items()}
    assert set(result["metrics"]) == set(TRENDS) - {"Perf/total_fps"}  # reward, level, length, estimator losses
    for tag, m in result["metrics"].items():
        assert m["windows_compared"] == 12 and m["tolerance"] == pytest.approx(
            3.0 * m["spread_rms"] + 0.02 * m["scale_rms"]
        ), tag
        assert m["difference_rms"] > 0 and m["spread_rms"] > 0


def test_a_diverged_fast_path_fails():
    """The fast arm's reward drops by 15 after iteration 150 (e.g. a stale normaliser): that metric fails."""
    arms = _three_arms()
    arms["fast"]["Train/mean_reward"] = {
        i: v - (15.0 if i >= 150 else 0.0) for i, v in arms["fast"]["Train/mean_reward"].items()
    }
    result = parity.judge_parity(arms, N, 25, k=3.0, floor_rel=0.02)
    assert result["verdict"] == "fail" and result["failed"] == ["Train/mean_reward"]
    m = result["metrics"]["Train/mean_reward"]
    assert m["difference_rms"] > m["tolerance"] and result["differences"]["Train/mean_reward"] == m["difference_rms"]


def test_missing_or_non_finite_metrics_fail_and_absent_core_metrics_are_skipped():
    arms = _three_arms()
    del arms["fast"]["Loss/estimator_explicit"]
    arms["eager_seed2"]["Loss/estimator_total"][40] = float("nan")
    for arm in arms.values():
        del arm["Curriculum/terrain_level"]  # flat ground: no curriculum
    result = parity.judge_parity(arms, N, 25, k=3.0, floor_rel=0.02)
    assert result["verdict"] == "fail" and sorted(result["failed"]) == [
        "Loss/estimator_explicit",
        "Loss/estimator_total",
    ]
    assert result["metrics"]["Loss/estimator_explicit"]["reason"] == "not logged by the fast arm(s)"
    assert "non-finite values in the eager_seed2 arm" in result["metrics"]["Loss/estimator_total"]["reason"]
    assert result["skipped"] == ["Curriculum/terrain_level"]
    with pytest.raises(parity.ParityInputError, match="at least 2 windows"):
        parity.judge_parity(arms, N, 200, k=3.0, floor_rel=0.02)


def test_an_overlapped_arms_losses_are_compared_at_their_update():
    """Under the overlap an update's losses are logged one iteration later; shifted back, a fast arm that learns
    exactly like the eager one matches it, while unshifted its steep early losses lag."""
    loss = {i: math.exp(-i / 10) for i in range(60)}
    arms = {
        "eager": {"Loss/estimator_total": loss},
        "eager_seed2": {"Loss/estimator_total": {i: v * (1 + 1e-4 * (-1) ** i) for i, v in loss.items()}},
        "fast": {"Loss/estimator_total": {i + 1: v for i, v in loss.items() if i + 1 < 60}},
    }
    lagging = parity.judge_parity(arms, 60, 5, k=3.0, floor_rel=0.0)["metrics"]["Loss/estimator_total"]
    assert not lagging["pass"]
    shifted = parity.judge_parity(arms, 60, 5, k=3.0, floor_rel=0.0, loss_shift={"fast": -1})
    assert shifted["metrics"]["Loss/estimator_total"]["pass"] and shifted["verdict"] == "pass"
    assert parity.shift_iterations({0: 1.0, 1: 2.0, 5: 3.0}, -1) == {0: 2.0, 4: 3.0}


def _fake_arm(work: Path, name: str, preset: str, seed: int, curves: dict, device: str = "NVIDIA H100 80GB HBM3",
              completed: int = N, schedule=(1, 4), **spec) -> None:  # fmt: skip
    folder = work / name
    folder.mkdir(parents=True)
    record = {
        "name": name,
        "spec": {"arm": preset, "seed": seed, "num_envs": 4096, "terrain": "default", "variant": "kivi",
                 "device": "cuda", "epochs": None, "mini_batches": None, "chunk": 50, "iterations": N,
                 "train_minutes": None, "fresh_loss": False, **spec},
        "calls": [{"argv": ["scripts/benchmark_parity.py", "arm"], "commit": "abc1234",
                   "date": "2026-12-22T00:00:00+00:00", "device": device, "from_iteration": 0,
                   "to_iteration": completed, "status": "train.py exit 0"}],
        "knobs": dict(PRESETS[preset]),
        "estimator_schedule": {"num_learning_epochs": schedule[0], "num_mini_batches": schedule[1]},
        "completed_iterations": completed,
        "finished": completed >= N,
    }  # fmt: skip
    (folder / "arm.json").write_text(json.dumps(record))
    parity.write_curves_csv(curves, folder / "curves.csv")


def _fake_parity_work(work: Path, arms: dict, **eager_spec) -> None:
    _fake_arm(work, "fast_s0", "fast", 0, arms["fast"])
    _fake_arm(work, "eager_s0", "eager", 0, arms["eager"], **eager_spec)
    _fake_arm(work, "eager_s1", "eager", 1, arms["eager_seed2"])


def test_compare_writes_the_verdict_json_png_and_curves(tmp_path, capsys):
    _fake_parity_work(tmp_path / "work", _three_arms())
    out = tmp_path / "res" / "2026-12-22_h100_parity.json"
    argv = ["compare", "--work-dir", str(tmp_path / "work"), "--out", str(out)]
    assert parity.main(argv) == 0
    result = json.loads(out.read_text())
    assert result["verdict"] == "pass" and result["benchmark"] == "learning_parity"
    assert result["argv"] == ["scripts/benchmark_parity.py", *argv]
    assert result["commit"] and result["date"].startswith("20") and result["device"] == "NVIDIA H100 80GB HBM3"
    assert (result["k"], result["window"], result["floor_rel"], result["iterations"]) == (3.0, 25, 0.02, N)
    assert result["num_envs"] == 4096 and "RMS" in result["statistic"]
    metrics = set(TRENDS) - {"Perf/total_fps"}
    assert set(result["tolerances"]) == set(result["differences"]) == set(result["metrics"]) == metrics
    for tag, m in result["metrics"].items():
        assert m["pass"] is True and m["difference_rms"] <= m["tolerance"] == result["tolerances"][tag], tag
        assert len(m["windows"]["fast"]) == 12
    # The fast arm overlapped: its estimator losses were compared one iteration earlier.
    assert result["estimator_loss_shift"] == {"fast": -1}
    assert set(result["arms"]) == {"fast", "eager", "eager_seed2"}
    assert result["arms"]["fast"]["knobs"] == PRESETS["fast"] and result["arms"]["eager_seed2"]["seed"] == 1
    assert result["arms"]["fast"]["median_env_steps_per_s"] == pytest.approx(2.0e5, rel=0.05)
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and result["png"] == png.name
    header = out.with_name(result["curves_csv"]).read_text().splitlines()[0]
    assert "fast:Train/mean_reward" in header and "eager_seed2:Loss/estimator_total" in header
    assert "verdict pass" in capsys.readouterr().out

    arms = _three_arms()
    arms["fast"]["Curriculum/terrain_level"] = {i: v + 1.0 for i, v in arms["fast"]["Curriculum/terrain_level"].items()}
    _fake_parity_work(tmp_path / "work2", arms)
    out2 = tmp_path / "res" / "fail.json"
    assert parity.main(["compare", "--work-dir", str(tmp_path / "work2"), "--out", str(out2)]) == 3
    failed = json.loads(out2.read_text())
    assert failed["verdict"] == "fail" and failed["failed"] == ["Curriculum/terrain_level"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"completed": 150}, "has 150 of 300 iterations"),
        ({"preset": "fast"}, "not the eager preset's"),
        ({"schedule": (5, 4)}, "different estimator schedules"),
        ({"num_envs": 1024}, "the arms differ in num_envs"),
    ],
)
def test_compare_refuses_arms_that_do_not_fit(tmp_path, capsys, change, message):
    arms = _three_arms()
    work = tmp_path / "work"
    _fake_arm(work, "fast_s0", "fast", 0, arms["fast"])
    kw = {k: v for k, v in change.items() if k in ("completed", "schedule")}
    spec = {k: v for k, v in change.items() if k == "num_envs"}
    _fake_arm(work, "eager_s0", change.get("preset", "eager"), 0, arms["eager"], **kw, **spec)
    _fake_arm(work, "eager_s1", "eager", 1, arms["eager_seed2"])
    assert parity.main(["compare", "--work-dir", str(work), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("benchmark_parity.py: ") and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x.json").exists()


def test_bad_input_is_one_line(tmp_path, capsys):
    assert parity.main(["compare", "--work-dir", str(tmp_path)]) == 2
    assert "no arm here" in capsys.readouterr().err
    _fake_parity_work(tmp_path / "w", _three_arms())
    (tmp_path / "w" / "fast_s0" / "curves.csv").write_text("iteration,Train/mean_reward\n0,abc\n")
    assert parity.main(["compare", "--work-dir", str(tmp_path / "w")]) == 2
    assert "line 2 is not a row of numbers" in capsys.readouterr().err
    _fake_parity_work(tmp_path / "w2", _three_arms())
    (tmp_path / "w2" / "eager_s0" / "arm.json").write_text("{not json")
    assert parity.main(["compare", "--work-dir", str(tmp_path / "w2")]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert parity.main(["arm", "--arm", "fast", "--chunk", "0"]) == 2
    assert "--chunk must be > 0, got 0" in capsys.readouterr().err
    assert parity.main(["arm", "--arm", "fast", "--until", "75", "--work-dir", str(tmp_path / "a")]) == 2
    assert "--until 75 must be a multiple of --chunk 50" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parity.main(["arm", "--arm", "turbo"])
    assert parity.device_slug("NVIDIA H100 80GB HBM3") == "h100" and parity.device_slug("NVIDIA H200") == "h200"
    assert parity.device_slug("CPU: AMD EPYC (2 cores)") == "cpu"


def _schedule_arm(seconds_per_iteration: float, iterations: int, fresh_total: float, seed: int) -> dict:
    rng = random.Random(seed)
    return {
        "Perf/collection_time": {i: 0.3 for i in range(iterations)},
        "Perf/learning_time": {i: seconds_per_iteration - 0.3 for i in range(iterations)},
        "Curriculum/terrain_level": {i: 2.0 + 0.01 * i + 0.01 * rng.random() for i in range(iterations)},
        "Train/mean_reward": {i: 0.1 * i for i in range(iterations)},
        "Loss/estimator_fresh_total": {i: fresh_total for i in range(iterations)},
        "Loss/estimator_total": {i: 0.5 for i in range(iterations)},
    }


def test_schedule_ab_compares_at_equal_training_time(tmp_path, capsys):
    """1 x 4 runs twice the iterations of 5 x 4 per second; with the same progress per iteration it reaches the
    higher terrain level at the shorter arm's total time. Within a tie the lower fresh loss wins."""
    work = tmp_path / "ab"
    _fake_arm(
        work, "fast_s0_e1m4", "fast", 0, _schedule_arm(0.5, 600, 0.4, 1), schedule=(1, 4), epochs=1, mini_batches=4
    )
    _fake_arm(
        work, "fast_s0_e5m4", "fast", 0, _schedule_arm(1.0, 250, 0.3, 2), schedule=(5, 4), epochs=5, mini_batches=4
    )
    out = tmp_path / "ab.json"
    argv = ["schedule", "--work-dir", str(work), "--out", str(out)]
    assert parity.main(argv) == 0
    result = json.loads(out.read_text())
    assert result["benchmark"] == "estimator_schedule_ab" and result["argv"] == ["scripts/benchmark_parity.py", *argv]
    assert result["t_star_s"] == pytest.approx(250.0) and result["window_s"] == pytest.approx(25.0)
    assert (
        result["arms"]["fast_s0_e1m4"]["iterations_at_t"] == 500
        and result["arms"]["fast_s0_e5m4"]["iterations_at_t"] == 250
    )
    level = {n: a["values"]["Curriculum/terrain_level"] for n, a in result["arms"].items()}
    assert level["fast_s0_e1m4"] > level["fast_s0_e5m4"] + 2.0
    assert result["ranking"] == ["fast_s0_e1m4", "fast_s0_e5m4"] and result["recommended"] == "fast_s0_e1m4"
    assert "Loss/estimator_fresh_total" in result["metrics"] and "Loss/estimator_total" not in result["metrics"]
    assert out.with_suffix(".png").is_file() and result["candidates"]["fast_s0_e5m4"]["estimator_schedule"] == {
        "num_learning_epochs": 5,
        "num_mini_batches": 4,
    }
    assert parity.main([*argv, "--tie", "5.0"]) == 0  # both within the tie: the lower fresh loss
    assert json.loads(out.read_text())["recommended"] == "fast_s0_e5m4"
    _fake_arm(
        work, "fast_s0_e1m2", "fast", 0, _schedule_arm(0.5, 600, 0.4, 3), device="NVIDIA H200", epochs=1, mini_batches=2
    )
    capsys.readouterr()
    assert parity.main(argv) == 2
    assert "ran on different devices" in capsys.readouterr().err


def test_fresh_loss_changes_nothing_the_update_computes():
    """The fresh-data loss is evaluated before the update, without gradients or random draws: the same seed gives
    the same estimator after the update, with the fresh terms added to the returned losses."""
    from learning.estimator import EstimatorTrainCfg
    from learning.estimator.trainer import EstimatorTrainer

    synthetic_rollout = load_script("estimator_update", "benchmarks").synthetic_rollout
    est, rollout = synthetic_rollout(4, 10, 5, "cpu")
    twin = copy.deepcopy(est)
    cfg = EstimatorTrainCfg(num_learning_epochs=1, num_mini_batches=2)
    torch.manual_seed(7)
    plain = EstimatorTrainer(est, cfg).update(rollout)
    torch.manual_seed(7)
    with parity.fresh_estimator_loss(num_envs=3):
        hooked = EstimatorTrainer(twin, cfg).update(rollout)
    assert EstimatorTrainer.update.__name__ == "update" and "fresh" not in EstimatorTrainer.update.__qualname__
    assert {k: v for k, v in hooked.items() if not k.startswith("fresh_")} == plain
    assert {f"fresh_{k}" for k in plain} == {k for k in hooked if k.startswith("fresh_")}
    assert twin.training
    for (name, a), b in zip(est.state_dict().items(), twin.state_dict().values()):
        assert torch.equal(a, b), name


def test_three_tiny_cpu_arms_resume_and_compare(tmp_path, capsys):
    """The real path at smoke size: blind variant, 4 envs, the small terrain, 3 iterations in chunks of 2. The fast
    arm (CPU: the static-buffer paths, nothing captured) runs in two calls, the second resuming at iteration 2."""
    work = tmp_path / "work"
    common = ["--num-envs", "4", "--terrain", "small", "--variant", "blind", "--device", "cpu", "--chunk", "2",
              "--work-dir", str(work)]  # fmt: skip
    fast = ["arm", "--arm", "fast", "--seed", "0", "--fresh-loss", *common]
    assert parity.main([*fast, "--iterations", "3", "--until", "2"]) == 0
    assert "stopped at --until 2" in capsys.readouterr().out
    assert parity.main([*fast, "--iterations", "3"]) == 0
    assert parity.main(["arm", "--arm", "eager", "--seed", "0", "--iterations", "3", *common]) == 0
    assert parity.main(["arm", "--arm", "eager", "--seed", "1", "--iterations", "3", *common]) == 0
    record = json.loads((work / "fast_s0" / "arm.json").read_text())
    assert record["knobs"] == PRESETS["fast"] and record["acceleration"]["preset"] == "fast"
    assert record["completed_iterations"] == 3 and record["finished"] is True
    assert [c["from_iteration"] for c in record["calls"]] == [0, 2] and "--resume" in record["calls"][1]["train_argv"]
    assert record["estimator_schedule"] == {"num_learning_epochs": 1, "num_mini_batches": 4}
    assert [p.name for p in (work / "fast_s0" / "log").glob("**/model_*.pt")] == ["model_2.pt"]
    curves = parity.read_curves_csv(work / "fast_s0" / "curves.csv")
    assert sorted(curves["Perf/total_fps"]) == [0, 1, 2]  # (mean reward: only once an episode has ended)
    # Overlapped: an update's losses (the fresh-data loss with them) are logged at the next iteration of the same
    # process: update 0's at iteration 1; the resumed call's first iteration (2) has none.
    assert sorted(curves["Loss/estimator_total"]) == sorted(curves["Loss/estimator_fresh_total"]) == [1]
    # A resumed call with other settings is refused, naming them.
    assert parity.main(["arm", "--arm", "eager", "--seed", "0", "--iterations", "3", *common[:-2], "--num-envs", "8",
                        "--work-dir", str(work)]) == 2  # fmt: skip
    assert "trained with other settings (num_envs)" in capsys.readouterr().err
    out = tmp_path / "parity.json"
    rc = parity.main(["compare", "--work-dir", str(work), "--window", "1", "--out", str(out)])
    result = json.loads(out.read_text())
    assert rc == (0 if result["verdict"] == "pass" else 3) and result["iterations"] == 3
    assert "Curriculum/terrain_level" in result["metrics"] and "Loss/estimator_explicit" in result["metrics"]
    assert result["device"].startswith("CPU") and result["arms"]["eager"]["knobs"] == PRESETS["eager"]
    # Only the fast arm was resumed (at 2): recorded, and named as a warning.
    assert result["resume_points"] == {"fast": [2], "eager": [], "eager_seed2": []}
    assert result["resume_points_match"] is False and "resumed at different iterations" in capsys.readouterr().out
