"""KiViPPO ``cuda_graph_act``: the acting estimator's step through static buffers (one captured CUDA graph per input
shape on a GPU) gives ``Estimator.step``'s features and state, follows in-place weight copies, and a training run
with it is the run without it."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_vec_env import SyntheticVecEnv  # noqa: E402

from learning import make_runner  # noqa: E402
from learning.variants import get_variant  # noqa: E402
from tests.conftest import load_script  # noqa: E402
from learning.estimator.estimator import Estimator  # noqa: E402
from learning.estimator.graphed_act import GraphedEstimatorStep  # noqa: E402

torch.set_num_threads(2)


DIMS = load_script("estimator_update", "benchmarks").DIMS


def _estimator(device: str) -> Estimator:
    torch.manual_seed(0)
    return Estimator(get_variant("kivi"), DIMS).to(device).train()  # train(): as the rollout's acting estimator


def _inputs(n: int, device: str, seed: int):
    g = torch.Generator(device=device).manual_seed(seed)
    return (torch.randn(n, DIMS.history_len, DIMS.obs_dim, generator=g, device=device),
            torch.rand(n, *DIMS.depth_shape, generator=g, device=device))


def _steps_match(device: str, tol: float) -> GraphedEstimatorStep:
    est = _estimator(device)
    g = GraphedEstimatorStep(est, warmup_steps=2)
    state_ref = state = est.initial_state(6)
    for t in range(6):
        history, depth = _inputs(6, device, t)
        with torch.no_grad():
            ref, state_ref = est.step(history, depth, state_ref)
            got, state = g.run(history, depth, state)
        torch.testing.assert_close(got, ref, rtol=tol, atol=tol)
        torch.testing.assert_close(state, state_ref, rtol=tol, atol=tol)
        assert g.static_shapes == (0 if t < 2 else 1)  # eager warm-up steps, then the static buffers
    return g


def test_static_step_gives_the_estimators_step():
    g = _steps_match("cpu", 0.0)
    assert g.captures == 0  # CPU: nothing captured, the same buffers run eagerly
    est = g.estimator
    history, depth = _inputs(6, "cpu", 99)
    state = est.initial_state(6)
    features, new_state = g.run(history, depth, state)
    again, _ = g.run(history, depth, state)
    assert features.data_ptr() != again.data_ptr()  # fresh outputs, not the static buffers
    with torch.no_grad():  # an in-place weight copy (the overlapped update's) is followed
        for p in est.parameters():
            p.mul_(0.5)
        ref, _ = est.step(history, depth, state)
        got, _ = g.run(history, depth, state)
    torch.testing.assert_close(got, ref, rtol=0.0, atol=0.0)
    assert not torch.allclose(got, features)
    # another batch size: its own warm-up and buffers; may_capture=False keeps a shape eager
    h4, d4 = _inputs(4, "cpu", 5)
    for _ in range(4):
        g.run(h4, d4, est.initial_state(4), may_capture=False)
    assert g.static_shapes == 1 and g.will_capture(h4, d4, est.initial_state(4))
    g.run(h4, d4, est.initial_state(4))
    assert g.static_shapes == 2 and not g.will_capture(h4, d4, est.initial_state(4))


def _runner(graphed: bool, device: str = "cpu", **estimator_train):
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0, device=device)
    return make_runner(env, "kivi", log_dir=None, device=device, algorithm_overrides={"cuda_graph_act": graphed},
                       estimator_train={"num_learning_epochs": 1, **estimator_train})


def _train(runner) -> list[torch.Tensor]:
    torch.manual_seed(1)
    runner.learn(num_learning_iterations=2)
    if runner.alg.overlap is not None:
        runner.alg.overlap.finish()
    return [p.detach().clone() for p in runner.alg._raw_actor.parameters()]


def test_training_with_the_static_acting_step_is_training_without_it():
    plain, graphed = _runner(False), _runner(True)
    assert plain.alg.graphed_act is None and graphed.alg.graphed_act is not None
    for a, b in zip(_train(plain), _train(graphed)):
        assert torch.equal(a, b)
    assert graphed.alg.graphed_act.static_shapes == 1


def test_cuda_graph_act_flag():
    import argparse

    from learning.runner_cfg import add_estimator_train_args, make_train_cfg, ppo_update_overrides

    parser = argparse.ArgumentParser()
    add_estimator_train_args(parser)
    on = ppo_update_overrides(parser.parse_args(["--act-cuda-graph"]))
    assert on == {"cuda_graph_act": True}
    assert make_train_cfg("kivi", algorithm_overrides=on)["algorithm"]["cuda_graph_act"] is True
    with pytest.raises(ValueError, match="cuda_graph_act must be a bool"):
        _runner("yes")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing the acting step needs CUDA")
def test_captured_step_gives_the_estimators_step_on_cuda():
    g = _steps_match("cuda", 1e-5)  # the same kernels replayed
    assert g.captures == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing the acting step needs CUDA")
def test_captured_acting_step_beside_the_overlapped_graphed_updates_on_cuda():
    runner = _runner(True, device="cuda", num_mini_batches=4, overlap=True, overlap_priority=True, cuda_graph=True)
    _train(runner)
    assert runner.alg.graphed_act.captures == 1
