"""The policy's Gaussian action distribution, sampled without a host synchronisation.

rsl-rl's ``GaussianDistribution.sample`` calls ``torch.distributions.Normal.sample``, i.e. ``torch.normal(mean,
std)``, whose argument check reads ``std.min() >= 0`` back to the host before it draws (``.item()`` in ATen's
``normal``, pytorch/pytorch#108968): one host synchronisation per policy step of the rollout (found on an H100 by
``tests/test_sync_free_rollout.py``, torch 2.11) and a call that cannot be captured in a CUDA graph
(``KiViPPO(cuda_graph_act=True)``'s capture failed on it). :class:`SyncFreeGaussianDistribution` draws the same
distribution as ``mean + std * N(0, 1)``; ``std`` is clamped to ``[1e-6, 1e6]`` by ``update`` already, so the check
is moot.
Parameters, log-probabilities, entropy and KL are rsl-rl's, so checkpoints load either way.

:meth:`SyncFreeGaussianDistribution.detach_graph` lets a training step drop the autograd graph that the distribution
would otherwise keep alive until the next forward pass (what a captured backward pass needs, see
``learning/acceleration/graphed_ppo_update.py``).
"""

from __future__ import annotations

import torch
from rsl_rl.modules.distribution import GaussianDistribution
from torch.distributions import Normal


class SyncFreeGaussianDistribution(GaussianDistribution):
    """``GaussianDistribution`` whose ``sample()`` is ``mean + std * randn_like(mean)``: ``(B, num_actions)``."""

    def sample(self) -> torch.Tensor:
        dist = self._distribution
        if dist is None:
            raise RuntimeError("SyncFreeGaussianDistribution.sample() before update(): no distribution yet")
        return torch.addcmul(dist.loc, dist.scale, torch.randn_like(dist.loc))

    def detach_graph(self) -> None:
        """Keep the current distribution's values, detached from the autograd graph of the forward pass that made
        them (no kernel: ``detach`` and the broadcast are views). Until then the distribution holds that graph and
        with it the parameters' gradient-accumulation nodes, which torch reuses, on the stream they were made on, in
        the next backward pass."""
        dist = self._distribution
        if dist is not None:
            self._distribution = Normal(dist.loc.detach(), dist.scale.detach(), validate_args=False)
