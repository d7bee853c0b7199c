"""scripts/train.py end to end on the real env (CPU, tiny): train, checkpoint, resume, refuse a mismatch."""

import pytest
import torch

from learning import CheckpointMismatchError
from tests.conftest import load_script

train = load_script("train")


def _args(tmp_path, *extra):
    return ["--device", "cpu", "--num-envs", "4", "--terrain", "small", "--log-dir", str(tmp_path), *extra]


def test_train_resume_and_refuse_other_variant(tmp_path, capsys):
    assert train.main(_args(tmp_path, "--max-iterations", "2", "--save-interval", "1")) == 0
    ckpts = sorted((tmp_path / "kivi").glob("model_*.pt"))
    assert ckpts, "a checkpoint is written"
    last = max(ckpts, key=lambda p: torch.load(p, weights_only=False)["iter"])
    saved = torch.load(last, weights_only=False)
    assert saved["iter"] == 2 and saved["kivi"]["variant"] == "kivi"
    assert "curriculum" in saved["env_state"], "curriculum state travels with the checkpoint"
    for name, value in saved["actor_state_dict"].items():
        assert torch.isfinite(value).all(), name

    assert train.main(_args(tmp_path / "resumed", "--max-iterations", "1", "--resume", str(last))) == 0
    out = capsys.readouterr().out
    assert "resumed" in out and "1 iterations" not in out
    resumed = sorted((tmp_path / "resumed" / "kivi").glob("model_*.pt"))
    assert max(torch.load(p, weights_only=False)["iter"] for p in resumed) == 3

    with pytest.raises(CheckpointMismatchError, match="variant 'kivi' != requested 'no_memory'"):
        train.main(_args(tmp_path / "bad", "--variant", "no_memory", "--max-iterations", "1", "--resume", str(last)))


def test_bad_arguments_are_named(tmp_path):
    with pytest.raises(SystemExit, match="--resume checkpoint .* does not exist"):
        train.main(_args(tmp_path, "--resume", str(tmp_path / "missing.pt")))
    with pytest.raises(SystemExit, match="--num-envs must be > 0"):
        train.main(["--device", "cpu", "--num-envs", "0"])
