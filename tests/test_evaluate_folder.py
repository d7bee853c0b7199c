"""Evaluation building blocks without a trained policy: the Wilson interval against published values, checkpoint
folder discovery and the wrong-variant refusal (synthetic checkpoint files, no env), the depth conditions of the
power figure (through the sensor's own disturbance kernels), the power statistics, the result cells behind
--resume, the progress bar, and the table / figure writers. One test rolls a real policy twice on one shared env."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

import sim  # noqa: E402,F401
from evaluation.cells import CellStore, json_safe  # noqa: E402
from evaluation.depth_conditions import CONDITION_NAMES, condition_cfg  # noqa: E402
from evaluation.policy_io import EvalInputError, discover, select_checkpoints  # noqa: E402
from evaluation.power import summarize_power  # noqa: E402
from evaluation.progress import ProgressBar  # noqa: E402
from evaluation.stats import wilson_interval  # noqa: E402
from learning.checkpoint import load_checkpoint, save_atomic  # noqa: E402
from tests.conftest import load_script  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KIVI_CKPT = ROOT / "checkpoints" / "kivi.pt"


# --- Wilson score interval ----------------------------------------------------------------------------------------
# Newcombe (1998), "Two-sided confidence intervals for the single proportion", Statistics in Medicine 17, 857-872,
# Table II, method 3 (score interval without continuity correction), to 4 decimals.
NEWCOMBE_1998 = [((81, 263), (0.2553, 0.3662)), ((15, 148), (0.0624, 0.1605)), ((0, 20), (0.0, 0.1611)),
                 ((1, 29), (0.0061, 0.1718))]  # fmt: skip


@pytest.mark.parametrize(("counts", "expected"), NEWCOMBE_1998)
def test_wilson_matches_newcombe(counts, expected):
    low, high = wilson_interval(*counts)
    assert (round(low, 4), round(high, 4)) == expected


def test_wilson_ends_and_symmetry():
    assert wilson_interval(5, 5) == (pytest.approx(0.5655, abs=1e-4), 1.0)  # the paper's 5/5 cells
    assert wilson_interval(0, 5) == (0.0, pytest.approx(0.4345, abs=1e-4))
    low, high = wilson_interval(146, 200)
    assert (round(low, 4), round(high, 4)) == (0.6646, 0.7868)
    for k, n in ((3, 7), (50, 200), (1, 2)):
        a, b = wilson_interval(k, n)
        c, d = wilson_interval(n - k, n)
        assert a == pytest.approx(1 - d) and b == pytest.approx(1 - c)
        assert a < k / n < b
    for bad in ((1, 0), (-1, 5), (6, 5), (1.5, 5), (True, 5)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)


def test_wilson_against_scipy():
    stats = pytest.importorskip("scipy.stats", reason="scipy is not installed: the cross-check is skipped")
    for k, n in ((0, 1), (7, 9), (37, 200), (199, 200), (4096, 8191)):
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == (pytest.approx(ci.low, abs=1e-12), pytest.approx(ci.high, abs=1e-12))


# --- checkpoint folders -------------------------------------------------------------------------------------------
def _ckpt(path: Path, variant: str, iteration: int | None) -> Path:
    """A file with the metadata the folder search reads (as KiViRunner.save writes it)."""
    data = {"kivi": {"format": 1, "variant": variant}, "w": torch.zeros(3)}
    if iteration is not None:
        data["iter"] = iteration
    path.parent.mkdir(parents=True, exist_ok=True)
    save_atomic(data, str(path))
    return path


@pytest.fixture
def folder(tmp_path) -> Path:
    d = tmp_path / "ckpts"
    _ckpt(d / "kivi.pt", "kivi", 2600)  # named by its variant, as under checkpoints/
    _ckpt(d / "gru.pt", "gru", 3000)
    _ckpt(d / "runs" / "gru" / "model_1499.pt", "gru", 1500)  # an older gru run below
    _ckpt(d / "runs" / "blind" / "model_7.pt", "blind", None)  # no stored iteration: the file name's (7)
    _ckpt(d / "misnamed_kivi.pt", "no_kin", 10)  # the metadata decides, not the name
    (d / "runs" / "gru" / "model_1600.pt.tmp.4242").write_bytes(b"an interrupted save")
    (d / "notes.txt").write_text("not a checkpoint")
    return d


def test_folder_discovery_takes_the_highest_iteration_per_variant(folder):
    sel = select_checkpoints(None, ["kivi", "no_kin", "no_memory", "gru", "blind"], [folder])
    assert sel["kivi"].path == folder / "kivi.pt" and sel["kivi"].iteration == 2600
    assert sel["no_kin"].path == folder / "misnamed_kivi.pt"
    assert sel["no_memory"] is None
    assert sel["gru"].path == folder / "gru.pt" and sel["gru"].iteration == 3000
    assert [o.path for o in sel["gru"].others] == [folder / "runs" / "gru" / "model_1499.pt"]
    text = sel["gru"].describe()
    assert "the highest iteration of 2 gru checkpoints" in text and "model_1499.pt (1500)" in text
    assert sel["blind"].iteration == 7
    assert discover(folder) == {
        "kivi": folder / "kivi.pt",
        "no_kin": folder / "misnamed_kivi.pt",
        "gru": folder / "gru.pt",
        "blind": folder / "runs" / "blind" / "model_7.pt",
    }
    # one pool over folders; the same file reached twice is one candidate, not a tie
    twice = select_checkpoints([str(folder / "runs")], ["gru"], [folder, folder / "runs"])
    assert twice["gru"].path == folder / "gru.pt" and len(twice["gru"].others) == 1
    # variant=path wins over the folder
    chosen = select_checkpoints([f"gru={folder / 'runs' / 'gru' / 'model_1499.pt'}"], ["gru"], [folder])
    assert chosen["gru"].iteration == 1500 and chosen["gru"].source == "variant=path"


def test_folder_ties_and_foreign_files_are_refused(folder):
    _ckpt(folder / "copy" / "kivi_again.pt", "kivi", 2600)
    with pytest.raises(EvalInputError, match=r"2 checkpoints of variant 'kivi' at the same highest iteration 2600"):
        select_checkpoints(None, ["kivi"], [folder])
    assert select_checkpoints(None, ["gru"], [folder])["gru"].iteration == 3000, "a tie only matters if asked for"
    assert select_checkpoints([f"kivi={folder / 'kivi.pt'}"], ["kivi"], [folder])["kivi"].path == folder / "kivi.pt"
    torch.save({"weights": torch.zeros(2)}, folder / "exported_policy.pt")
    with pytest.raises(EvalInputError, match=r"exported_policy.pt has no 'kivi' metadata.*must be a KiVi checkpoint"):
        select_checkpoints(None, ["gru"], [folder])


def test_wrong_variant_is_refused(folder):
    with pytest.raises(EvalInputError, match=r"kivi.pt is a checkpoint of variant 'kivi', not 'blind'$"):
        select_checkpoints([f"blind={folder / 'kivi.pt'}"], ["blind"])
    with pytest.raises(EvalInputError, match=r"variant 'gru' is given twice"):
        select_checkpoints([f"gru={folder / 'gru.pt'}", str(folder / "runs" / "gru" / "model_1499.pt")], ["gru"])


def test_cli_refusals_build_nothing(folder, tmp_path, capsys, monkeypatch):
    evaluate = load_script("evaluate")
    import evaluation.power
    import evaluation.scenarios

    def built(*a, **k):
        raise AssertionError("an env was built before the refusal")

    monkeypatch.setattr(evaluation.power, "power_terrain", built)
    monkeypatch.setattr(evaluation.scenarios, "build_scenario", built)
    base = ["--device", "cpu", "--num-envs", "1", "--seconds", "0.1", "--out", str(tmp_path / "o")]
    rc = evaluate.main(["scenarios", "--checkpoint", f"gru={folder / 'kivi.pt'}"] + base)
    err = capsys.readouterr().err
    assert rc == 2 and err == f"evaluate.py: error: --checkpoint gru={folder / 'kivi.pt'}: {folder / 'kivi.pt'} is a " \
        "checkpoint of variant 'kivi', not 'gru'\n"  # fmt: skip
    _ckpt(folder / "b" / "x.pt", "kivi", 2600)
    assert evaluate.main(["power", "--checkpoints", str(folder)] + base) == 2
    assert "at the same highest iteration 2600" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# --- depth conditions ---------------------------------------------------------------------------------------------
EXPECTED_CONDITIONS = ("clean", "noise", "shake", "occlusion", "latency", "tall_grass", "full_block", "combined")
COMPONENTS = ("noise", "shake", "occlusion", "dropout", "full_block", "latency", "tall_grass")


def _active(cfg) -> set[str]:
    return {name for name in COMPONENTS if getattr(cfg, name).prob > 0}


def test_power_conditions_list():
    assert CONDITION_NAMES == EXPECTED_CONDITIONS
    assert _active(condition_cfg("clean")) == set()
    for name in ("noise", "shake", "occlusion", "latency", "tall_grass", "full_block"):
        assert _active(condition_cfg(name)) == {name}, name
    assert _active(condition_cfg("combined")) == set(COMPONENTS)
    assert condition_cfg("noise").noise.std == 0.06 and condition_cfg("shake").shake.max_deg == 8.0
    assert condition_cfg("latency").latency.max_extra_steps == 3
    assert condition_cfg("full_block").full_block.prob == 1.0 and condition_cfg("tall_grass").tall_grass.prob == 1.0
    with pytest.raises(KeyError, match="unknown depth condition 'fog'"):
        condition_cfg("fog")


def test_image_conditions_change_depth_as_described():
    """The image-space conditions through ``apply_disturbances`` (the sensor's kernels) on a flat 1.5 m image."""
    from sim.raycast_depth.disturbances import apply_disturbances

    near, far = 0.1, 2.0
    g = torch.Generator().manual_seed(0)

    def render(name):
        return apply_disturbances(torch.full((64, 12, 16), 1.5), condition_cfg(name), g, near, far, near)

    assert torch.equal(render("clean"), torch.full((64, 12, 16), 1.5))
    for name in ("shake", "latency"):  # pose / delivery disturbances: not image-space
        assert torch.equal(render(name), torch.full((64, 12, 16), 1.5)), name
    noisy = render("noise")
    assert abs(float((noisy - 1.5).std()) - 0.06) < 0.005
    occluded = (render("occlusion") == 0.0).flatten(1).any(1).float().mean()
    assert 0.45 < float(occluded) < 0.75, "6 patches on 60 % of the frames"
    grass = render("tall_grass")
    assert bool(((grass >= 0.1) & (grass <= 0.5)).flatten(1).any(1).all()), "grass blades on every frame"
    assert torch.equal(render("full_block"), torch.full((64, 12, 16), near))


# --- power statistics, cells, progress, writers ---------------------------------------------------------------
def test_summarize_power_known_values():
    steps, n = 6, 3
    P = np.array([[10.0, 20.0, 5.0]] * steps)
    P[:, 1] = [20, 30, 20, 30, 20, 30]  # env 1 alternates: variance 25 W^2 over time
    V = np.full((steps, n), 2.0)
    alive = np.ones((steps, n), dtype=bool)
    alive[3:, 2] = False  # env 2 falls after step 2
    out = summarize_power(P, V, alive, warm=1)
    m = alive[1:]
    assert out["samples"] == int(m.sum()) == 5 + 5 + 2
    assert out["power_mean_w"] == pytest.approx(P[1:][m].mean())
    assert out["power_peak_w"] == 30.0 and out["power_var_mean"] == 2.0
    assert out["power_time_var_w2"] == pytest.approx((0.0 + np.var([30, 20, 30, 20, 30]) + 0.0) / 3)
    assert out["power_env_std_w"] == pytest.approx(np.std([10.0, 26.0, 5.0]))
    assert out["power_w"][4] == pytest.approx((10.0 + 20.0) / 2) and len(out["power_w"]) == steps  # env 2 is out
    none = summarize_power(P, V, np.zeros_like(alive), warm=0)
    assert none["samples"] == 0 and math.isnan(none["power_mean_w"]) and math.isnan(none["power_w"][0])


def test_cells_round_trip(tmp_path):
    store = CellStore(tmp_path, resume=True)
    key = dict(job="power__clean__kivi", seed=0, num_envs=256)
    store.save("power__clean__kivi", key, dict(power_mean_w=float("nan"), falls=1))
    assert store.load("power__clean__kivi", key) == dict(power_mean_w=None, falls=1)
    assert store.load("power__clean__kivi", dict(key, seed=1)) is None, "another setting: run again"
    assert CellStore(tmp_path, resume=False).load("power__clean__kivi", key) is None
    (tmp_path / "cells" / "power__clean__kivi.json").write_text("{truncated")
    assert store.load("power__clean__kivi", key) is None
    assert json_safe({"a": [float("inf"), 1.0]}) == {"a": [None, 1.0]}


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_bar_lines():
    clock, stream = _Clock(), io.StringIO()
    bar = ProgressBar("power", num_jobs=3, steps_per_job=10, stream=stream, clock=clock)
    bar.skip_job("clean x kivi", "from an earlier run (--resume)")
    bar.start_job("noise x kivi")
    for _ in range(5):
        clock.t += 10.0
        bar.step()
    assert bar.fraction == pytest.approx(1.5 / 3)
    assert "50% job 2/3 noise x kivi step 5/10, 50s elapsed, ~2m30s left" in bar.line()  # 100 s per job run here
    clock.t += 50.0
    bar.step(5)
    bar.end_job("P mean 80 W")
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines[0] == "[power] job 1/3 clean x kivi: from an earlier run (--resume)"
    assert any("job 2/3 noise x kivi step" in line for line in lines[1:-2]), "a log line every 30 s"
    assert lines[-2] == "[power] job 2/3 noise x kivi: P mean 80 W"
    assert lines[-1] == "[power] 2/3 jobs in 1m40s"
    tty = io.StringIO()
    tty.isatty = lambda: True
    live = ProgressBar("scenarios", 2, 10, stream=tty, clock=clock)
    live.start_job("obstacle x gru")
    live.step(10)
    live.end_job("3/20")
    drawn = tty.getvalue()
    assert drawn.startswith("\r\033[K[scenarios] [") and "\r\033[K[scenarios] job 1/2 obstacle x gru: 3/20\n" in drawn
    assert drawn.endswith("\r\033[K[scenarios] [############............]  50% job 1/2, 0s elapsed, ~0s left")
    assert drawn.count("step ") == 1, "steps within 0.25 s are not redrawn"
    quiet = io.StringIO()
    off = ProgressBar("power", 1, 10, stream=quiet, enabled=False)
    off.start_job("x")
    off.step(10)
    off.end_job("done")
    off.close()
    assert quiet.getvalue() == ""


def _cell(scenario, variant, k, n):
    lo, hi = wilson_interval(k, n)
    return dict(scenario=scenario, variant=variant, status="ok", checkpoint=f"c/{variant}.pt", iteration=3000,
                successes=k, trials=n, rate=k / n, ci95_low=lo, ci95_high=hi, falls=n - k, collisions=None,
                mean_distance_m=1.0)  # fmt: skip


def test_table_writers(tmp_path):
    from evaluation.scenario_report import write_scenario_outputs

    results = [_cell("high_platform", "kivi", 146, 200), _cell("high_platform", "gru", 0, 200),
               _cell("blocked_camera", "kivi", 200, 200), _cell("blocked_camera", "gru", 5, 5),
               dict(scenario="high_platform", variant="blind", status="not trained", checkpoint=None),
               dict(scenario="blocked_camera", variant="blind", status="not trained", checkpoint=None)]  # fmt: skip
    meta = dict(argv=["scripts/evaluate.py", "scenarios"], commit="abc1234", device="cuda", device_name="NVIDIA H100",
                date="2027-01-02T03:04:05+00:00", seconds=20.0, vx=1.0)  # fmt: skip
    names = ["high_platform", "blocked_camera"]
    paths = write_scenario_outputs(results, ["kivi", "gru", "blind"], names, dict.fromkeys(names, "x"), tmp_path, meta)
    md = paths["md"].read_text().splitlines()
    assert md[:4] == [
        "| Test | kivi | gru | blind |",
        "|---|---|---|---|",
        "| High platform | 146/200 (66-79 %) | 0/200 (0-2 %) | not trained |",
        "| Blocked camera | 200/200 (98-100 %) | 5/5 (57-100 %) | not trained |",
    ]
    assert "2027-01-02T03:04:05+00:00, commit abc1234, NVIDIA H100 (cuda)" in paths["md"].read_text()
    rows = list(csv.DictReader(open(paths["csv"])))
    assert len(rows) == 6 and rows[0]["title"] == "High platform" and rows[0]["successes"] == "146"
    assert float(rows[0]["ci95_low"]) == pytest.approx(0.6646, abs=1e-4) and rows[2]["status"] == "not trained"
    data = json.load(open(paths["json"]))
    assert data["meta"]["commit"] == "abc1234" and "Wilson" in data["interval"] and data["table"].startswith("| Test")


def test_power_writers(tmp_path):
    from evaluation.power_report import write_power_outputs

    def row(condition, variant, p, applies=True):
        return dict(condition=condition, variant=variant, status="ok", condition_applies=applies, checkpoint="c",
                    iteration=1, num_envs=256, seconds=10.0, warmup_s=1.0, falls=3, fall_share=3 / 256,
                    mean_distance_m=7.0, power_mean_w=p, power_env_std_w=5.0, power_peak_w=2 * p, power_p95_w=1.5 * p,
                    power_time_var_w2=p, power_var_mean=p / 10, power_var_peak=p, power_var_p95=p / 2, samples=1,
                    series=dict(time_s=[0.02], power_w=[p], power_var=[float("nan")]))  # fmt: skip

    rows = [row("clean", "kivi", 80.0), row("clean", "blind", 70.0, False), row("full_block", "kivi", 90.0),
            row("full_block", "blind", 70.0, False), dict(condition="clean", variant="gru", status="not trained"),
            dict(condition="full_block", variant="gru", status="not trained")]  # fmt: skip
    meta = dict(argv=["x"], commit="abc", device="cpu", device_name="CPU", date="2027-01-01", vx=0.8, num_envs=256)
    paths = write_power_outputs(rows, ["clean", "full_block"], ["kivi", "gru", "blind"], tmp_path, meta)
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = list(csv.DictReader(open(paths["csv"])))
    assert [(r["condition"], r["variant"]) for r in table][:2] == [("clean", "kivi"), ("clean", "blind")]
    assert table[1]["condition_applies"] == "False" and table[4]["status"] == "not trained"
    data = json.load(open(paths["json"]))
    assert data["results"][0]["series"]["power_var"] == [None], "strict JSON: NaN is written as null"
    assert data["conditions"]["full_block"] == "camera fully blocked"


# --- one env shared by the variants of a test ---------------------------------------------------------------------
def test_shared_env_reruns_are_identical_to_a_fresh_env():
    """Two runs on one env (as every variant of a condition runs) and one on a fresh env see the same trials: the
    same randomization, spawns, depth corruption draws and 10 Hz render phase (16 steps: not a multiple of 5)."""
    ckpt = KIVI_CKPT
    if not ckpt.is_file():
        pytest.skip("checkpoints/kivi.pt is absent")
    from evaluation.power import PowerCfg, power_env, power_job, power_terrain

    cfg = PowerCfg(num_envs=2, seconds=0.32, warmup_s=0.0)
    terrain = power_terrain(cfg.seed)
    env = power_env(cfg, terrain, condition_cfg("combined"), vision=True)
    first = power_job(env, "kivi", ckpt, cfg, "combined")
    again = power_job(env, "kivi", ckpt, cfg, "combined")
    fresh = power_job(power_env(cfg, terrain, condition_cfg("combined"), vision=True), "kivi", ckpt, cfg, "combined")
    assert first["steps"] == 16
    assert first["series"] == again["series"] == fresh["series"]
    assert first["mean_distance_m"] == again["mean_distance_m"] == fresh["mean_distance_m"] > 0.05


def test_grass_hook_restarts_its_draws():
    from types import SimpleNamespace

    from evaluation.eval_env import RegionTallGrass
    from sim.raycast_depth import DepthCameraCfg

    cam = DepthCameraCfg()
    env = SimpleNamespace(
        base_pos=torch.tensor([[1.0, 0.0, 0.3], [9.0, 0.0, 0.3]]),
        cfg=SimpleNamespace(sensors=SimpleNamespace(depth=SimpleNamespace(camera=cam))),
    )
    hook = RegionTallGrass((0.5, 5.0), seed=3)
    depth = torch.full((2, cam.height, cam.width), 1.5)
    first = [hook(env, depth.clone()) for _ in range(2)]
    hook.reseed()
    again = [hook(env, depth.clone()) for _ in range(2)]
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not torch.equal(first[0], first[1]), "each render draws new blades"
    assert not torch.equal(first[0][0], depth[0]) and torch.equal(first[0][1], depth[1]), "grass only inside x range"


def test_policies_load_without_the_training_machinery(monkeypatch):
    """load_policy drops the CUDA graphs and the overlapped estimator update from the stored config (acting needs
    none of them); the actions are the same as with the stored config."""
    if not KIVI_CKPT.is_file():
        pytest.skip("checkpoints/kivi.pt is absent")
    import evaluation.policy_io as policy_io
    from evaluation.eval_env import make_eval_env

    stored = load_checkpoint(KIVI_CKPT)["kivi"]["config"]
    lean = policy_io.inference_cfg(stored)
    assert stored["algorithm"]["estimator_cfg"]["overlap"] is True, "kivi.pt was trained with the overlap"
    assert (
        lean["algorithm"]["estimator_cfg"]["overlap"] is False
        and lean["algorithm"]["estimator_cfg"]["cuda_graph"] is False
    )
    for key in ("cuda_graph_update", "cuda_graph_act"):
        assert lean["algorithm"].get(key, False) is False
        if key in stored["algorithm"]:
            lean["algorithm"][key] = stored["algorithm"][key]
    lean["algorithm"]["estimator_cfg"].update(stored["algorithm"]["estimator_cfg"])
    assert lean == stored, "nothing but the speed knobs changes"
    env = make_eval_env("kivi", None, 2, 1.0)
    obs = env.reset()[0]
    a = policy_io.load_policy(env, "kivi", KIVI_CKPT)
    assert a.runner.alg.overlap is None and a.runner.alg.graphed_act is None
    monkeypatch.setattr(policy_io, "inference_cfg", lambda cfg: cfg)
    b = policy_io.load_policy(env, "kivi", KIVI_CKPT)
    assert b.runner.alg.overlap is not None
    with torch.no_grad():
        for _ in range(4):  # the estimator's memory carries over the steps
            act = a(obs)
            assert torch.equal(act, b(obs))
            obs = env.step(act)[0]
