"""``EstimatorTrainCfg.cuda_graph``: the static-buffer gradient step (:class:`GraphedGradStep`) trains exactly as the
plain update (same losses, same parameters; on CPU it runs eagerly, on CUDA as a captured graph), grows its
distinct-frame capacity when a rollout brings more frames, and optimizer states load across both kinds of trainer."""

from __future__ import annotations

import copy

import pytest
import torch

from learning.acceleration.graphed_step import FRAME_CAPACITY_QUANTUM, frame_capacity_for
from learning.estimator import EstimatorTrainCfg
from learning.estimator.trainer import EstimatorTrainer
from tests.conftest import load_script

synthetic_rollout = load_script("estimator_update", "benchmarks").synthetic_rollout

torch.set_num_threads(2)


def _twins(n: int, steps: int, period: int, device: str, depth_dtype: str = "float16", **cfg):
    est, rollout = synthetic_rollout(n, steps, period, device)
    if depth_dtype != "float16":  # re-store the same frames as uint8
        uint8 = rollout.empty_like()
        uint8.depth_dtype = torch.uint8
        for name in ("history", "explicit", "next_obs", "dones", "height_scan", "foot_scan", "initial_state"):
            getattr(uint8, name).copy_(getattr(rollout, name))
        uint8.depth = (rollout.depth.float() * 255.0).round().to(torch.uint8)
        rollout = uint8
    rollout.dones[3, 1] = True  # a reset inside a segment
    plain = EstimatorTrainer(est, EstimatorTrainCfg(**cfg))
    graphed = EstimatorTrainer(copy.deepcopy(est), EstimatorTrainCfg(cuda_graph=True, **cfg))
    return plain, graphed, rollout


def _update(trainer: EstimatorTrainer, rollout, seed: int) -> dict[str, float]:
    torch.manual_seed(seed)  # the permutation and the decoder's reparameterised sample
    if rollout.history.is_cuda:
        torch.cuda.manual_seed(seed)
    return trainer.update(rollout)


def _assert_same_training(plain, graphed, rollout, updates: int, rel: float, atol: float = 2e-5) -> None:
    """Same losses within ``rel``; same parameters within ``rel`` and ``atol`` (Adam turns the rounding noise of a
    zero gradient, e.g. the attention's key bias, into steps of up to its learning rate: a few 1e-6 here)."""
    for u in range(updates):
        lp, lg = _update(plain, rollout, u), _update(graphed, rollout, u)
        assert lp.keys() == lg.keys()
        for k in lp:
            assert abs(lg[k] - lp[k]) <= rel * abs(lp[k]) + 1e-7, (u, k, lp[k], lg[k])
    for (name, a), b in zip(plain.estimator.state_dict().items(), graphed.estimator.state_dict().values()):
        assert torch.allclose(a, b, rtol=rel, atol=atol), name


@pytest.mark.parametrize("depth_dtype", ["float16", "uint8"])
def test_static_step_trains_like_the_plain_update(depth_dtype):
    plain, graphed, rollout = _twins(8, 12, 5, "cpu", depth_dtype, num_learning_epochs=2, num_mini_batches=2)
    before = [p.detach().clone() for p in graphed.estimator.parameters()]
    _assert_same_training(plain, graphed, rollout, updates=2, rel=1e-5)
    g = graphed.graphed
    assert g is not None and g.steps == 2 * 2 * 2 and g.captures == 0  # CPU: eager, nothing captured
    # 8 envs / 2 mini-batches x 12 steps with a new frame every 5 steps (t = 0, 5, 10): 12 distinct frames
    assert g.frame_capacity == frame_capacity_for(12, 12 * 4)
    assert any(not torch.equal(a, p) for a, p in zip(before, graphed.estimator.parameters())), "nothing trained"
    assert all(p.grad is None for p in graphed.estimator.parameters()), "a gradient stayed attached"


def test_frame_capacity_grows_for_a_rollout_with_more_distinct_frames():
    plain, graphed, rollout = _twins(32, 12, 6, "cpu", num_learning_epochs=1, num_mini_batches=1)
    _assert_same_training(plain, graphed, rollout, updates=1, rel=1e-5)
    first = graphed.graphed.frame_capacity
    assert first == FRAME_CAPACITY_QUANTUM  # 2 frames x 32 envs, rounded up
    rollout.depth.copy_(torch.rand(rollout.depth.shape).to(rollout.depth.dtype))  # a new frame at every step
    _assert_same_training(plain, graphed, rollout, updates=1, rel=1e-5)
    assert graphed.graphed.frame_capacity == 12 * 32 > first


def test_frame_capacity_rounding():
    assert frame_capacity_for(100, 10_000) == FRAME_CAPACITY_QUANTUM
    assert frame_capacity_for(FRAME_CAPACITY_QUANTUM, 10_000) == 2 * FRAME_CAPACITY_QUANTUM  # 10 % headroom
    assert frame_capacity_for(5000, 5000) == 5000  # never more than every step's frame


def test_optimizer_state_loads_across_eager_and_graphed_trainers():
    plain, graphed, rollout = _twins(4, 12, 5, "cpu", num_learning_epochs=1, num_mini_batches=1)
    _update(plain, rollout, 0)
    graphed.estimator.load_state_dict(plain.estimator.state_dict())
    # (deep copies, as from a checkpoint file: load_state_dict keeps the tensors it is given)
    graphed.load_optimizer_state(copy.deepcopy(plain.optimizer.state_dict()))
    assert graphed.graphed is None  # dropped: the next update stages (and on CUDA captures) anew
    assert all(not g["capturable"] for g in graphed.optimizer.param_groups)  # CPU: nothing to capture
    _assert_same_training(plain, graphed, rollout, updates=1, rel=1e-5)
    plain.load_optimizer_state(copy.deepcopy(graphed.optimizer.state_dict()))
    _assert_same_training(plain, graphed, rollout, updates=1, rel=1e-5)


def test_cuda_graph_config_errors():
    with pytest.raises(ValueError, match="cuda_graph and compile_scope"):
        EstimatorTrainCfg(cuda_graph=True, compile_scope="step")
    with pytest.raises(ValueError, match="cuda_graph must be a bool"):
        EstimatorTrainCfg(cuda_graph="yes")
    est, _ = synthetic_rollout(2, 6, 5, "cpu")
    with pytest.raises(ValueError, match="single process"):
        EstimatorTrainer(est, EstimatorTrainCfg(cuda_graph=True), world_size=2)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="captures a CUDA graph: needs a CUDA device")
def test_captured_step_trains_like_the_plain_update_on_cuda():
    plain, graphed, rollout = _twins(64, 12, 5, "cuda", num_learning_epochs=3, num_mini_batches=2)
    assert all(g["capturable"] for g in graphed.optimizer.param_groups)
    initial = {k: v.clone() for k, v in plain.estimator.state_dict().items()}
    # 3 eager warm-up steps, then the capture and 2 + 6 replays. A replayed graph draws the decoder's
    # reparameterised sample at other Philox offsets than the eager steps do (and TF32 / kernel choices differ), so
    # the parameters are compared with how far training moved them (H100, 2026-12-15: up to 5e-3 of an element).
    _assert_same_training(plain, graphed, rollout, updates=2, rel=2e-3, atol=float("inf"))
    for (name, a), b in zip(plain.estimator.state_dict().items(), graphed.estimator.state_dict().values()):
        moved = (a - initial[name]).float().norm()
        if moved > 0:
            assert (a - b).float().norm() <= 0.05 * moved, (name, float((a - b).float().norm() / moved))
    assert graphed.graphed.captures == 1 and graphed.graphed.steps == 12
