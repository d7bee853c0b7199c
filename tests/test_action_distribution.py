"""``SyncFreeGaussianDistribution``: rsl-rl's Gaussian action distribution, drawn as ``mean + std * N(0, 1)``
(torch.normal's host read of ``std`` avoided), is the actor's distribution and samples the same law."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from rsl_rl.modules.distribution import GaussianDistribution

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_vec_env import SyntheticVecEnv  # noqa: E402

from learning import make_runner  # noqa: E402
from learning.action_distribution import SyncFreeGaussianDistribution  # noqa: E402
from learning.runner_cfg import make_train_cfg  # noqa: E402


def test_samples_have_the_distributions_mean_and_std():
    torch.manual_seed(0)
    dist = SyncFreeGaussianDistribution(3, init_std=0.5)
    dist.std_param.data = torch.tensor([0.1, 0.5, 2.0])
    mean = torch.tensor([[1.0, -2.0, 0.0]]).expand(200_000, 3)
    dist.update(mean)
    x = dist.sample()
    assert x.shape == (200_000, 3)
    torch.testing.assert_close(x.mean(0), mean[0], atol=0.02, rtol=0)
    torch.testing.assert_close(x.std(0), torch.tensor([0.1, 0.5, 2.0]), atol=0.0, rtol=0.01)


def test_log_prob_entropy_and_state_are_rsl_rls():
    torch.manual_seed(1)
    ours, theirs = SyncFreeGaussianDistribution(4, init_std=0.7), GaussianDistribution(4, init_std=0.7)
    assert ours.state_dict().keys() == theirs.state_dict().keys()
    theirs.load_state_dict(ours.state_dict())
    mean = torch.randn(8, 4)
    ours.update(mean)
    theirs.update(mean)
    a = ours.sample()
    torch.testing.assert_close(ours.log_prob(a), theirs.log_prob(a))
    torch.testing.assert_close(ours.entropy, theirs.entropy)


def test_sample_before_update_names_the_problem():
    with pytest.raises(RuntimeError, match="before update"):
        SyncFreeGaussianDistribution(2).sample()


def test_the_actor_uses_it():
    cfg = make_train_cfg("kivi")["actor"]["distribution_cfg"]
    assert cfg["class_name"] == "learning.action_distribution:SyncFreeGaussianDistribution"


@pytest.mark.parametrize("cuda_graph_act", [False, True])
def test_the_rollouts_action_sample_does_not_call_torch_normal(monkeypatch, cuda_graph_act):
    """torch.normal's argument check syncs with the host on CUDA (and cannot be captured): the policy step, plain or
    through the act graph's static buffers, must not call it."""
    env = SyntheticVecEnv(num_envs=8, max_episode_length=16)
    runner = make_runner(
        env,
        "kivi",
        log_dir=None,
        algorithm_overrides={"cuda_graph_act": cuda_graph_act},
        estimator_train={"num_learning_epochs": 1},
    )
    alg = runner.alg
    alg.train_mode()

    def no_normal(*args, **kwargs):
        raise AssertionError("torch.normal called in the policy step")

    monkeypatch.setattr(torch, "normal", no_normal)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(4):  # past the act graph's warm-up calls
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
    assert torch.isfinite(actions).all() and actions.std() > 0
