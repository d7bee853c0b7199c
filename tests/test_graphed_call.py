"""``GraphedCall`` and KiViPPO ``cuda_graph_act``: a pure function of tensors through static buffers (one captured
CUDA graph per input shape on a GPU) gives the plain call's outputs, follows in-place weight copies, and a training
run with the graphed policy step is the run without it."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_vec_env import SyntheticVecEnv  # noqa: E402

from learning import make_runner  # noqa: E402
from learning.acceleration.graphed_call import GraphedCall  # noqa: E402
from learning.estimator.estimator import Estimator  # noqa: E402
from learning.variants import get_variant  # noqa: E402
from tests.conftest import load_script  # noqa: E402

torch.set_num_threads(2)
DIMS = load_script("estimator_update", "benchmarks").DIMS


def _estimator(device: str) -> Estimator:
    torch.manual_seed(0)
    return Estimator(get_variant("kivi"), DIMS).to(device).train()  # train(): as the rollout's acting estimator


def _inputs(n: int, device: str, seed: int):
    g = torch.Generator(device=device).manual_seed(seed)
    return (
        torch.randn(n, DIMS.history_len, DIMS.obs_dim, generator=g, device=device),
        torch.rand(n, *DIMS.depth_shape, generator=g, device=device),
    )


def _estimator_steps_match(device: str, tol: float) -> GraphedCall:
    """Six estimator steps (history, depth, memory state) through the call against ``Estimator.step``."""
    est = _estimator(device)
    call = GraphedCall(est.step, "the estimator step", warmup_steps=2)
    state_ref = state = est.initial_state(6)
    for t in range(6):
        history, depth = _inputs(6, device, t)
        with torch.no_grad():
            ref, state_ref = est.step(history, depth, state_ref)
            got, state = call(history, depth, state)
        torch.testing.assert_close(got, ref, rtol=tol, atol=tol)
        torch.testing.assert_close(state, state_ref, rtol=tol, atol=tol)
        assert call.static_shapes == (0 if t < 2 else 1)  # eager warm-up calls, then the static buffers
    return call


def test_static_call_gives_the_plain_call():
    call = _estimator_steps_match("cpu", 0.0)
    assert call.captures == 0  # CPU: nothing captured, the same buffers run eagerly
    est = call.fn.__self__
    history, depth = _inputs(6, "cpu", 99)
    state = est.initial_state(6)
    with torch.no_grad():
        features, _ = call(history, depth, state)
        again, _ = call(history, depth, state)
        assert features.data_ptr() != again.data_ptr()  # fresh outputs, not the static buffers
        for p in est.parameters():  # an in-place weight copy (the overlapped update's) is followed
            p.mul_(0.5)
        ref, _ = est.step(history, depth, state)
        got, _ = call(history, depth, state)
    torch.testing.assert_close(got, ref, rtol=0.0, atol=0.0)
    assert not torch.allclose(got, features)
    # Another batch size: its own warm-up and buffers; may_capture=False keeps a signature eager.
    h4, d4 = _inputs(4, "cpu", 5)
    s4 = est.initial_state(4)
    with torch.no_grad():
        for _ in range(4):
            call(h4, d4, s4, may_capture=False)
        assert call.static_shapes == 1 and call.will_capture(h4, d4, s4)
        call(h4, d4, s4)
    assert call.static_shapes == 2 and not call.will_capture(h4, d4, s4)


def _runner(graphed: bool, device: str = "cpu", **estimator_train):
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0, device=device)
    return make_runner(
        env,
        "kivi",
        log_dir=None,
        device=device,
        algorithm_overrides={"cuda_graph_act": graphed},
        estimator_train={"num_learning_epochs": 1, **estimator_train},
    )


def _train(runner) -> list[torch.Tensor]:
    torch.manual_seed(1)
    runner.learn(num_learning_iterations=2)
    if runner.alg.overlap is not None:
        runner.alg.overlap.finish()
    return [p.detach().clone() for p in list(runner.alg._raw_actor.parameters()) + list(runner.alg.critic.parameters())]


def test_training_with_the_static_policy_step_is_training_without_it():
    """Same actions (the same draws in the same order on a CPU), transitions, updates: the same parameters."""
    plain, graphed = _runner(False), _runner(True)
    assert plain.alg.graphed_act is None and graphed.alg.graphed_act is not None
    for a, b in zip(_train(plain), _train(graphed)):
        assert torch.equal(a, b)
    assert graphed.alg.graphed_act.static_shapes == 1
    assert graphed.alg._act_keys is not None and "depth" in graphed.alg._act_keys


def _policy_step_follows_the_training(device: str, tol: float) -> None:
    """Two training iterations past the capture move the weights and all three normalisers (actor, critic, the
    estimator's history): the static-buffer policy step's deterministic outputs stay the eager step's."""
    runner = _runner(True, device=device)
    _train(runner)
    alg = runner.alg
    obs = runner.env.get_observations().to(device)
    state = alg._raw_actor.state_for(obs.batch_size[0])
    groups = [obs[k] for k in alg._act_keys]
    with torch.inference_mode():
        ref = alg._policy_step(state, *groups)
        got = alg.graphed_act(state, *groups)
    names = ("actions", "values", "log_prob", "features", "state", "mean", "std")
    for i in (1, 3, 4, 5, 6):  # all but the random draw and its log-probability
        torch.testing.assert_close(got[i], ref[i], rtol=tol, atol=tol, msg=lambda m, i=i: f"{names[i]}: {m}")
    assert alg.graphed_act.captures == (1 if device == "cuda" else 0)


def test_static_policy_step_follows_the_training():
    _policy_step_follows_the_training("cpu", 0.0)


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


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing a CUDA graph needs CUDA")
def test_captured_call_gives_the_plain_call_on_cuda():
    call = _estimator_steps_match("cuda", 1e-5)  # the same kernels, replayed
    assert call.captures == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing a CUDA graph needs CUDA")
def test_captured_policy_step_follows_the_training_on_cuda():
    """The replayed graph reads the normalisers' statistics where they are updated (before the fix in
    learning/acceleration/in_place_normalization.py it read the freed first ``_std``)."""
    _policy_step_follows_the_training("cuda", 1e-3)  # (kernel choices; a stale normaliser is off by O(1))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing a CUDA graph needs CUDA")
def test_captured_policy_step_beside_the_overlapped_graphed_updates_on_cuda():
    """The policy step's capture waits for no background update, its replays hold the capture lock."""
    pytest.importorskip("warp", reason="the overlapped estimator update's priority stream is made through Warp")
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0, device="cuda")
    runner = make_runner(
        env,
        "kivi",
        log_dir=None,
        device="cuda",
        algorithm_overrides={"cuda_graph_act": True, "cuda_graph_update": True},
        estimator_train={
            "num_learning_epochs": 1,
            "num_mini_batches": 4,
            "overlap": True,
            "overlap_priority": True,
            "cuda_graph": True,
        },
    )
    _train(runner)
    assert runner.alg.graphed_act.captures == 1 and runner.alg.graphed_update.captures == 1
    for p in runner.alg._raw_actor.parameters():
        assert torch.isfinite(p).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing a CUDA graph needs CUDA")
def test_a_failed_capture_names_what_was_captured_on_cuda():
    """A function that cannot be captured (a host read of a device value) fails with the name given, the
    capture's own error chained."""
    call = GraphedCall(lambda x: (x * float(x.sum()),), "the test function (train without --its-flag)", warmup_steps=0)
    with pytest.raises(
        RuntimeError,
        match=r"capturing the test function \(train without --its-flag\) as a CUDA "
        r"graph failed",
    ) as info:
        call(torch.ones(4, device="cuda"))
    assert info.value.__cause__ is not None
    assert call.captures == 0
