"""The estimator update's options against the plain update: ``EstimatorTrainCfg.compile_scope`` (the
torch.compile-d transformer step, or the whole compiled segment, gives the eager loss and gradients) and
``EstimatorTrainCfg.precision =
"bfloat16"`` (autocast gives the float32 loss and gradients to bfloat16 accuracy, keeps parameters, gradients and
the loss float32, and trains)."""

from __future__ import annotations

import copy

import pytest
import torch
import torch._inductor.config  # noqa: F401  (makes torch._inductor.config an attribute before any test)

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


@pytest.mark.parametrize("scope", ["step", "sequence"])
def test_compiled_update_gives_the_eager_loss_and_gradients(scope):
    # Inductor draws the decoder's reparameterised sample with its own generator unless told to use eager's. The
    # config's own patch() (looked up at call time: torch.compile may install a new config module) restores it.
    with torch._inductor.config.patch(fallback_random=True):
        _compiled_update_gives_the_eager_loss_and_gradients(scope)


def _compiled_update_gives_the_eager_loss_and_gradients(scope):
    est, rollout = synthetic_rollout(4, 12, 5, "cpu")
    twin = copy.deepcopy(est)
    eager = EstimatorTrainer(est, EstimatorTrainCfg(num_mini_batches=1))
    compiled = EstimatorTrainer(twin, EstimatorTrainCfg(num_mini_batches=1, compile_scope=scope))
    assert eager.step_fn is None and eager.tokens_fn is None
    assert (compiled.step_fn is not None) == (scope == "step")
    assert (compiled.tokens_fn is not None) == (scope == "sequence")
    batch = rollout.mini_batch(torch.arange(4))
    batch["dones"][3, 1] = True  # a reset inside the segment: the compiled graph must carry it too
    batch["next_valid"] = ~batch["dones"]
    loss_e, grads_e = _loss_and_grads(eager, batch)
    loss_c, grads_c = _loss_and_grads(compiled, batch)
    assert abs(float(loss_c - loss_e)) <= 1e-5 * abs(float(loss_e))
    names = [n for n, _ in est.named_parameters()]
    assert any(g.abs().sum() > 0 for n, g in zip(names, grads_e) if "transformer" in n)
    for name, g_e, g_c in zip(names, grads_e, grads_c):
        assert (g_c - g_e).norm() <= 1e-4 * g_e.norm() + 1e-9, name
    losses = compiled.update(rollout)  # the full update runs through the compiled function
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())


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
    trainer = EstimatorTrainer(
        est, EstimatorTrainCfg(num_learning_epochs=1, num_mini_batches=1, learning_rate=3e-3, precision="bfloat16")
    )
    first = trainer.update(rollout)["total"]
    for _ in range(8):
        last = trainer.update(rollout)["total"]
    assert all(p.dtype == torch.float32 for p in est.parameters())
    assert all(torch.isfinite(p).all() for p in est.parameters())
    assert last < first, f"the loss did not go down under bfloat16 autocast: {first} -> {last}"


def test_unknown_precision_or_compile_scope_is_refused():
    with pytest.raises(ValueError, match="precision must be one of"):
        EstimatorTrainCfg(precision="float16")
    with pytest.raises(ValueError, match="compile_scope must be one of"):
        EstimatorTrainCfg(compile_scope="everything")
