"""The committed KiVi checkpoint: it loads into the current model, and it walks: on flat ground at command
vx = 1.0 m/s the base moves >= 1 m in 5 s of sim time (CPU, 4 envs, training domain randomization, clean depth)."""

from pathlib import Path

import pytest
import torch

from evaluation.eval_env import make_eval_env
from evaluation.policy_io import load_policy, read_meta

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "kivi.pt"


def _env_and_policy():
    env = make_eval_env("kivi", None, num_envs=4, seconds=5.0, command=(1.0, 0.0, 0.0), device="cpu", seed=3)
    return env, load_policy(env, "kivi", CHECKPOINT, "cpu")


def test_committed_checkpoint_matches_the_model():
    assert CHECKPOINT.is_file(), f"{CHECKPOINT} is missing: train on a GPU (python scripts/train.py --num-envs 4096)"
    assert CHECKPOINT.stat().st_size < 10 * 2**20, "checkpoints stay < 10 MB"
    assert read_meta(CHECKPOINT)["variant"] == "kivi"
    env, policy = _env_and_policy()  # refuses a checkpoint whose shapes no longer match the model
    assert policy.iteration >= 540
    for name, value in torch.load(CHECKPOINT, weights_only=False, map_location="cpu")["actor_state_dict"].items():
        assert torch.isfinite(value).all(), name


def test_committed_kivi_policy_walks_forward_on_flat_ground():
    if not CHECKPOINT.is_file():
        raise FileNotFoundError(CHECKPOINT)
    env, policy = _env_and_policy()
    env.reset()
    policy.reset(torch.ones(env.num_envs, dtype=torch.bool))
    obs = env.get_observations()
    start = env.base_pos.clone()
    fell = torch.zeros(env.num_envs, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(int(round(5.0 / env.dt))):
            obs, _, dones, extras = env.step(policy(obs))
            policy.reset(dones)
            fell |= dones & ~extras["time_outs"]
    forward = (env.base_pos[:, 0] - start[:, 0]).tolist()
    assert not fell.any(), f"robots fell: {fell.tolist()} (forward progress {forward} m)"
    assert min(forward) >= 1.0, f"forward progress in 5 s at vx = 1.0 m/s: {forward} m (needs >= 1 m each)"


def test_committed_checkpoint_resumes_training_on_cpu(tmp_path):
    """The GPU checkpoint (4096 envs, CUDA generator states) continues on CPU with 4 envs on the same terrain:
    the curriculum is redrawn from the saved levels, the iteration count goes on."""
    from tests.conftest import load_script

    train = load_script("train")
    with pytest.warns(UserWarning, match="state of 4096 envs loaded into 4"):
        assert (
            train.main(
                [
                    "--device",
                    "cpu",
                    "--num-envs",
                    "4",
                    "--terrain",
                    "default",
                    "--max-iterations",
                    "1",
                    "--resume",
                    str(CHECKPOINT),
                    "--log-dir",
                    str(tmp_path),
                ]
            )
            == 0
        )
    saved = [torch.load(p, weights_only=False) for p in (tmp_path / "kivi").glob("model_*.pt")]
    start = torch.load(CHECKPOINT, weights_only=False, map_location="cpu")["iter"]
    assert max(s["iter"] for s in saved) == start + 1
