"""``SyncFreeGaussianDistribution``: rsl-rl's Gaussian action distribution, drawn as ``mean + std * N(0, 1)``
(torch.normal's host read of ``std`` avoided), is the actor's distribution and samples the same law."""

from __future__ import annotations

import pytest
import torch
from rsl_rl.modules.distribution import GaussianDistribution

from learning.action_distribution import SyncFreeGaussianDistribution
from learning.runner_cfg import make_train_cfg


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
