"""``EstimatorTrainCfg.precision = "bfloat16"``: the update's forward pass under bfloat16 autocast gives the float32
loss and gradients to bfloat16 accuracy, keeps parameters, gradients and the loss float32, and trains."""

from __future__ import annotations

import copy

import pytest
import torch

from learning.estimator import EstimatorTrainCfg
from learning.estimator.trainer import EstimatorTrainer
from tests.conftest import load_script

synthetic_rollout = load_script("estimator_update", "benchmarks").synthetic_rollout

torch.set_num_threads(2)


def _loss_and_grads(trainer: EstimatorTrainer, batch: dict) -> tuple[torch.Tensor, list[torch.Tensor]]:
    trainer.estimator.zero_grad()
    torch.manual_seed(0)  # the decoder's reparameterised sample
    total, _ = trainer.loss_on(batch)
    total.backward()
    return total.detach(), [p.grad.clone() for p in trainer.estimator.parameters()]


def test_bf16_autocast_matches_float32_to_bf16_accuracy():
    est, rollout = synthetic_rollout(8, 12, 5, "cpu")
    fp32 = EstimatorTrainer(est, EstimatorTrainCfg(num_mini_batches=1))
    bf16 = EstimatorTrainer(copy.deepcopy(est), EstimatorTrainCfg(num_mini_batches=1, precision="bfloat16"))
    batch = rollout.mini_batch(torch.arange(8))
    loss_f, grads_f = _loss_and_grads(fp32, batch)
    loss_b, grads_b = _loss_and_grads(bf16, batch)
    assert loss_b.dtype == torch.float32
    assert loss_b != loss_f, "the autocast pass ran in float32: no bfloat16 rounding at all"
    assert abs(float(loss_b - loss_f)) <= 2e-2 * abs(float(loss_f))
    flat_f = torch.cat([g.flatten() for g in grads_f])
    flat_b = torch.cat([g.flatten() for g in grads_b])
    assert all(g.dtype == torch.float32 for g in grads_b)
    assert torch.nn.functional.cosine_similarity(flat_f, flat_b, dim=0) > 0.99
    assert (flat_b - flat_f).norm() <= 0.1 * flat_f.norm()


def test_bf16_update_trains_and_keeps_float32_parameters():
    est, rollout = synthetic_rollout(8, 12, 5, "cpu")
    trainer = EstimatorTrainer(est, EstimatorTrainCfg(num_learning_epochs=1, num_mini_batches=1,
                                                      learning_rate=3e-3, precision="bfloat16"))
    first = trainer.update(rollout)["total"]
    for _ in range(8):
        last = trainer.update(rollout)["total"]
    assert all(p.dtype == torch.float32 for p in est.parameters())
    assert all(torch.isfinite(p).all() for p in est.parameters())
    assert last < first, f"the loss did not go down under bfloat16 autocast: {first} -> {last}"


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="precision must be one of"):
        EstimatorTrainCfg(precision="float16")
