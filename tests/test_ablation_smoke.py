"""The four ablations train with the documented recipe and evaluate through the checkpoint folder (CPU, tiny).

``RECIPE`` and ``done_iters`` are read from docs/TRAINING.md, "Ablations", so the commands written there are the
ones tested: ``scripts/train.py --variant <v> $RECIPE`` runs 2 iterations on 4 envs for each of no_kin, no_memory,
gru and blind (one env build for the camera variants, one for blind), the stored training config equals the
committed kivi's in everything but what is allowed to differ, the doc's helper reads the completed iterations, and
``evaluate.py scenarios|power --checkpoints <run folder>`` finds every variant from its metadata and evaluates it.
"""

from __future__ import annotations

import csv
import os
import re
import shlex
import subprocess
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import pytest  # noqa: E402
import torch  # noqa: E402

import sim  # noqa: E402,F401
from learning.checkpoint import latest_checkpoint, load_checkpoint  # noqa: E402
from tests.conftest import load_script  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ABLATIONS = ("no_kin", "no_memory", "gru", "blind")
CPU_SIZE = ["--num-envs", "4", "--terrain", "small", "--device", "cpu", "--max-iterations", "2"]
KIVI = ROOT / "checkpoints" / "kivi.pt"


def _ablations_section() -> str:
    text = (ROOT / "docs" / "TRAINING.md").read_text()
    assert "\n## Ablations\n" in text, "docs/TRAINING.md has no Ablations section"
    section = text.split("\n## Ablations\n", 1)[1]
    return section.split("\n## ", 1)[0]


def recipe() -> list[str]:
    m = re.search(r'^RECIPE="([^"]+)"$', _ablations_section(), re.M)
    assert m, 'the Ablations section defines no RECIPE="..."'
    return shlex.split(m.group(1))


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """``<tmp>/ablations/<variant>/model_1.pt`` for every ablation, trained by scripts/train.py."""
    log = tmp_path_factory.mktemp("ablations")
    train = load_script("train")
    envs = {}
    build = train.make_env

    def shared_env(args, sim_seed=None):  # one build per sensor set; the runner of each variant is its own
        key = args.variant == "blind"
        if key not in envs:
            envs[key] = build(args, sim_seed)
        return envs[key]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train, "make_env", shared_env)
        for v in ABLATIONS:
            assert train.main(["--variant", v, *recipe(), *CPU_SIZE, "--log-dir", str(log)]) == 0, v
    assert len(envs) == 2
    return log


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# Allowed to differ from kivi's stored config: the variant itself (its estimator, obs groups, names), the
# performance knobs (a preset never changes the method), rsl-rl's save interval, the action distribution's
# sync-free twin (same Gaussian, sampled without a host read) and the random initial episode lengths of the
# current training design (the committed kivi predates them).
VARIANT_KEYS = ("kivi.", "obs_groups.", "actor.variant", "actor.estimator_cfg", "run_name")
SPEED_KEYS = ("acceleration.", "algorithm.cuda_graph_", "algorithm.estimator_cfg.cuda_graph",
              "algorithm.estimator_cfg.overlap")  # fmt: skip
DESIGN_KEYS = ("save_interval", "actor.distribution_cfg.class_name", "init_at_random_ep_len")


def test_recipe_matches_the_committed_kivi(run_folder):
    if not KIVI.is_file():
        pytest.skip("checkpoints/kivi.pt is absent: nothing to compare the recipe with")
    from learning.runner_cfg import make_train_cfg

    kivi = _flat(load_checkpoint(KIVI)["kivi"]["config"])
    # the schedule kivi's stored config records (iterations 2600-4400), pinned in RECIPE
    assert kivi["algorithm.estimator_cfg.num_learning_epochs"] == 1
    assert kivi["algorithm.estimator_cfg.num_mini_batches"] == 4
    for v in ABLATIONS:
        ckpt = load_checkpoint(latest_checkpoint(run_folder / v))
        assert ckpt["kivi"]["variant"] == v and ckpt["iter"] == 2
        got = _flat(ckpt["kivi"]["config"])
        differ = {k for k in set(got) | set(kivi) if got.get(k, "<absent>") != kivi.get(k, "<absent>")}
        allowed = VARIANT_KEYS + SPEED_KEYS + DESIGN_KEYS
        assert {k for k in differ if not k.startswith(allowed)} == set(), v
        expected = _flat(make_train_cfg(v))
        for k in got:
            if k.startswith(VARIANT_KEYS):
                assert got[k] == expected.get(k), (v, k)
        assert got["acceleration.preset"] == "fast"


def test_done_iters_helper(run_folder, tmp_path):
    """The doc's helper reads the completed iterations from the file names: it must agree with the stored count."""
    m = re.search(r"^done_iters\(\) \{.*?^\}", _ablations_section(), re.S | re.M)
    assert m, "the Ablations section defines no done_iters() function"
    (run_folder / "gru" / "model_7.pt.tmp.4242").write_bytes(b"an interrupted save")
    (tmp_path / "empty").mkdir()
    folders = [run_folder / v for v in ABLATIONS] + [tmp_path / "empty", tmp_path / "missing"]
    script = m.group(0) + "\n" + "\n".join(f"done_iters {shlex.quote(str(f))}" for f in folders)
    out = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60, check=True)
    stored = [str(load_checkpoint(latest_checkpoint(run_folder / v))["iter"]) for v in ABLATIONS]
    assert out.stdout.split() == stored + ["0", "0"] == ["2"] * 4 + ["0", "0"], out.stderr


def test_folder_evaluation_of_every_ablation(run_folder, tmp_path, capsys):
    evaluate = load_script("evaluate")
    base = ["--checkpoints", str(run_folder), "--num-envs", "2", "--seconds", "0.2", "--device", "cpu"]
    assert evaluate.main(["scenarios", *base, "--scenarios", "blocked_camera", "--out", str(tmp_path / "s")]) == 0
    printed = capsys.readouterr().out
    for v in ABLATIONS:
        assert re.search(rf"\[evaluate\] {v} +\S+/{v}/model_1\.pt \(iteration 2; folder ", printed), v
        assert f"the highest iteration of 2 {v} checkpoints, not taken: {run_folder / v / 'model_0.pt'} (1)" in printed
    rows = {r["variant"]: r for r in csv.DictReader(open(tmp_path / "s" / "scenarios.csv"))}
    assert rows["kivi"]["status"] == "not trained"
    for v in ABLATIONS:
        assert rows[v]["status"] == "ok" and rows[v]["trials"] == "2" and rows[v]["iteration"] == "2", v
    assert (
        evaluate.main(["power", *base, "--conditions", "full_block", "--warmup", "0", "--out", str(tmp_path / "p")])
        == 0
    )
    power = {r["variant"]: r for r in csv.DictReader(open(tmp_path / "p" / "power_summary.csv"))}
    for v in ABLATIONS:
        assert power[v]["status"] == "ok" and float(power[v]["power_mean_w"]) >= 0, v
    assert power["blind"]["condition_applies"] == "False" and power["gru"]["condition_applies"] == "True"
    assert torch.isfinite(torch.tensor(float(power["no_kin"]["power_mean_w"])))
