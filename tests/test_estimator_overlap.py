"""``EstimatorTrainCfg.overlap``: the background update trains the learner exactly as the synchronous update trains
the estimator, the acting estimator lags one update behind, a failure surfaces in the main thread, and a training
run with it saves and resumes."""

from __future__ import annotations

import copy

import pytest
import torch
import warp as wp

from learning.acceleration.overlap import OverlappedEstimatorUpdate, use_priority_stream
from learning.estimator import EstimatorTrainCfg
from learning.estimator.trainer import EstimatorTrainer
from tests.conftest import load_script

synthetic_rollout = load_script("estimator_update", "benchmarks").synthetic_rollout

torch.set_num_threads(2)


@wp.kernel
def _double_kernel(x: wp.array(dtype=float)):
    i = wp.tid()
    x[i] = 2.0 * x[i]


def _fill(rollout, seed: int) -> None:
    """Distinct data per rollout (the second buffer starts as zeros)."""
    g = torch.Generator().manual_seed(seed)
    for t in (rollout.history, rollout.explicit, rollout.next_obs, rollout.height_scan, rollout.foot_scan):
        t.copy_(torch.randn(t.shape, generator=g))
    rollout.depth.copy_(torch.rand(rollout.depth.shape, generator=g).to(rollout.depth.dtype))


def _params(module) -> list[torch.Tensor]:
    return [v.detach().clone() for v in module.state_dict().values()]


def _equal(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b))


def test_overlapped_update_matches_the_synchronous_one_and_lags_one_update():
    cfg = EstimatorTrainCfg(num_learning_epochs=2, num_mini_batches=2)
    est, rollout = synthetic_rollout(4, 10, 5, "cpu")
    reference = copy.deepcopy(est)
    ref_trainer = EstimatorTrainer(reference, cfg)
    overlap = OverlappedEstimatorUpdate(est, rollout, cfg)
    assert overlap.rollout is rollout and overlap.rollouts[1] is not rollout
    assert overlap.rollouts[1].depth.shape == rollout.depth.shape and overlap.rollouts[1].depth.dtype == torch.float16
    initial = _params(est)

    data = [rollout, overlap.rollouts[1]]
    for i, seed in enumerate((1, 2, 3)):
        # The rollout writes into the buffer overlap.rollout points at (alternating).
        assert overlap.rollout is data[i % 2]
        _fill(overlap.rollout, seed)
        torch.manual_seed(100 + i)  # randperm and the reparameterised sample draw from the global generator
        ref_losses = ref_trainer.update(overlap.rollout)
        reference.update_normalization(overlap.rollout.history)
        before = _params(est)
        torch.manual_seed(100 + i)
        overlap.start()  # finishes the previous update first (the acting estimator takes its weights)
        assert overlap.running
        overlap._thread.join()  # the update has run, but the acting estimator keeps its weights until finish()
        assert _equal(_params(est), before)
        overlap.finish()
        losses = overlap.take_losses()
        assert overlap.take_losses() is None
        assert losses.keys() == ref_losses.keys()
        assert all(abs(losses[k] - ref_losses[k]) <= 1e-6 * abs(ref_losses[k]) + 1e-9 for k in losses)
        after = _params(est)
        assert not _equal(after, before)
        for name, a, r in zip(est.state_dict(), after, _params(reference)):
            assert torch.allclose(a, r, rtol=1e-5, atol=1e-6), name  # parameters and the history normaliser
    assert not _equal(_params(est), initial)


def test_background_failure_is_raised_in_the_main_thread():
    est, rollout = synthetic_rollout(4, 10, 5, "cpu")
    overlap = OverlappedEstimatorUpdate(est, rollout, EstimatorTrainCfg(num_mini_batches=1))
    rollout.depth = rollout.depth[:, :, :1]  # one depth channel: the CNN's first convolution rejects it
    overlap.start()
    with pytest.raises(RuntimeError, match="background estimator update failed") as info:
        overlap.finish()
    assert isinstance(info.value.__cause__, RuntimeError)
    assert not overlap.running


def test_overlap_refuses_several_processes():
    est, rollout = synthetic_rollout(4, 10, 5, "cpu")
    with pytest.raises(ValueError, match="single process"):
        OverlappedEstimatorUpdate(est, rollout, EstimatorTrainCfg(), world_size=2)
    with pytest.raises(ValueError, match="overlap must be a bool"):
        EstimatorTrainCfg(overlap="yes")
    with pytest.raises(ValueError, match="overlap_priority must be a bool"):
        EstimatorTrainCfg(overlap=True, overlap_priority=1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="the rollout's high-priority stream needs CUDA")
def test_priority_stream_carries_torch_and_warp_work_on_cuda():

    device = torch.device("cuda")
    before = torch.cuda.current_stream(device)
    try:
        stream = use_priority_stream(device)
        assert torch.cuda.current_stream(device) == stream and stream.priority < before.priority
        assert wp.get_stream("cuda").cuda_stream == stream.cuda_stream
        x = torch.arange(1000, device=device, dtype=torch.float32)
        wp.launch(_double_kernel, dim=1000, inputs=[wp.from_torch(x)], device="cuda")  # ordered after arange
        assert torch.equal(x, 2 * torch.arange(1000, device=device, dtype=torch.float32))
    finally:
        torch.cuda.set_stream(before)
        wp.set_stream(wp.stream_from_torch(before), device="cuda")


def test_overlapped_estimator_update_runs_beside_ppos_update(monkeypatch):
    """With overlap the estimator's update of a rollout starts before PPO's update and runs beside it."""
    import sys
    from pathlib import Path

    from rsl_rl.algorithms import PPO

    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic_vec_env import SyntheticVecEnv

    from learning import make_runner

    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0)
    runner = make_runner(
        env, "kivi", log_dir=None, device="cpu", estimator_train={"num_learning_epochs": 1, "overlap": True}
    )
    seen = []
    ppo_update = PPO.update

    def recording_update(self):
        seen.append(self.overlap.running)  # the background update of this rollout is in flight
        return ppo_update(self)

    monkeypatch.setattr(PPO, "update", recording_update)
    runner.learn(num_learning_iterations=2)
    runner.alg.overlap.finish()
    assert seen == [True, True]


def _kivi_runner(estimator_train: dict, device: str = "cpu"):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from synthetic_vec_env import SyntheticVecEnv

    from learning import make_runner

    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0, device=device)
    return make_runner(env, "kivi", log_dir=None, device=device, estimator_train=estimator_train)


def test_action_sampling_waits_for_a_background_graph_capture():
    """A CUDA graph capture flags torch's default generator for the whole process: with overlap + cuda_graph the
    policy's action sampling (and PPO's update) hold the trainer's capture lock, so they wait while a capture runs."""
    import threading

    runner = _kivi_runner({"num_learning_epochs": 1, "overlap": True, "cuda_graph": True})
    alg = runner.alg
    assert alg._rng_guard is alg.est_trainer.capture_lock
    obs = runner.env.get_observations().to(runner.device)
    done = threading.Event()
    worker = threading.Thread(target=lambda: (alg.act(obs), done.set()), daemon=True)
    with alg.est_trainer.capture_lock:  # what GraphedGradStep._capture holds
        worker.start()
        assert not done.wait(0.5)  # blocked on the lock, not finished
    assert done.wait(30.0)
    worker.join()
    plain = _kivi_runner({"num_learning_epochs": 1, "overlap": True})
    with plain.alg.est_trainer.capture_lock:  # no graph: nothing is captured, sampling does not take the lock
        plain.alg.act(plain.env.get_observations().to(plain.device))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="a CUDA graph capture needs CUDA")
def test_overlapped_graph_capture_beside_action_sampling_on_cuda():
    """The 1 epoch x 4 mini-batch graphed update captures during its first update, beside the rollout and PPO's
    update (at 4096 envs on an H100 that race made PPO's torch.normal raise "Offset increment outside graph capture"
    before the capture lock; whether this small run hits the race depends on timing, that it trains must hold)."""
    runner = _kivi_runner(
        {
            "num_learning_epochs": 1,
            "num_mini_batches": 4,
            "overlap": True,
            "overlap_priority": True,
            "cuda_graph": True,
        },
        device="cuda",
    )
    runner.learn(num_learning_iterations=3)
    runner.alg.overlap.finish()
    assert runner.alg.est_trainer.graphed.captures >= 1
