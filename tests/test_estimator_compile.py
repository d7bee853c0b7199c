"""``EstimatorTrainCfg.compile_step``: the torch.compile-d transformer step gives the eager loss and gradients."""

from __future__ import annotations

import copy

import torch

from learning.estimator import EstimatorTrainCfg
from learning.estimator.trainer import EstimatorTrainer
from tests.conftest import load_script

synthetic_rollout = load_script("estimator_update", "benchmarks").synthetic_rollout

torch.set_num_threads(2)


def _loss_and_grads(trainer: EstimatorTrainer, batch: dict) -> tuple[float, list[torch.Tensor]]:
    trainer.estimator.zero_grad()
    torch.manual_seed(0)  # the decoder's reparameterised sample
    total, _ = trainer.loss_on(batch)
    total.backward()
    return float(total.detach()), [p.grad.clone() for p in trainer.estimator.parameters()]


def test_compiled_step_gives_the_eager_loss_and_gradients():
    est, rollout = synthetic_rollout(4, 12, 5, "cpu")
    twin = copy.deepcopy(est)
    eager = EstimatorTrainer(est, EstimatorTrainCfg(num_mini_batches=1))
    compiled = EstimatorTrainer(twin, EstimatorTrainCfg(num_mini_batches=1, compile_step=True))
    assert eager.step_fn is None and compiled.step_fn is not None
    batch = rollout.mini_batch(torch.arange(4))
    loss_e, grads_e = _loss_and_grads(eager, batch)
    loss_c, grads_c = _loss_and_grads(compiled, batch)
    assert abs(loss_c - loss_e) <= 1e-5 * abs(loss_e)
    names = [n for n, _ in est.named_parameters()]
    assert any(g.abs().sum() > 0 for n, g in zip(names, grads_e) if "transformer" in n)
    for name, g_e, g_c in zip(names, grads_e, grads_c):
        assert (g_c - g_e).norm() <= 1e-4 * g_e.norm() + 1e-9, name
    losses = compiled.update(rollout)  # the full update runs through the compiled step
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
