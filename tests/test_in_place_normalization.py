"""The tensors that captured CUDA graphs read keep their storage through training: ``InPlaceEmpiricalNormalization``
gives rsl-rl's statistics in the same tensors, and a KiViPPO run (every variant, with and without the overlapped
estimator update, a checkpoint save and load) moves no parameter or buffer of the actor, the critic or the acting
estimator to a new tensor. A graph reads by address, so on a CPU this is what can be checked of it; ``GraphReads``
checks it before every static-buffer call (policy step, PPO step, estimator step) and names what was rebound."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import pytest
import torch
from rsl_rl.modules import EmpiricalNormalization

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_vec_env import SyntheticVecEnv  # noqa: E402

from learning import make_runner  # noqa: E402
from learning.acceleration.graph_reads import GraphReads  # noqa: E402
from learning.acceleration.in_place_normalization import InPlaceEmpiricalNormalization, keep_normalizers_in_place  # noqa: E402
from learning.variants import variant_names  # noqa: E402

torch.set_num_threads(2)


def test_in_place_statistics_are_rsl_rls():
    torch.manual_seed(0)
    plain, in_place = EmpiricalNormalization(5), EmpiricalNormalization(5)
    assert keep_normalizers_in_place(torch.nn.Sequential(in_place, torch.nn.Linear(5, 2))) == 1
    assert type(in_place) is InPlaceEmpiricalNormalization
    storage = {k: v.data_ptr() for k, v in in_place.state_dict().items()}
    for i in range(4):
        x = torch.randn(64, 5) * (i + 1) + i
        with torch.inference_mode():  # as in rsl-rl's rollout
            plain.update(x)
            in_place.update(x)
        for k, v in plain.state_dict().items():
            assert torch.equal(in_place.state_dict()[k], v), k
    assert {k: v.data_ptr() for k, v in in_place.state_dict().items()} == storage
    assert not torch.equal(in_place._std, torch.ones(1, 5))  # the statistics did move
    y = torch.randn(3, 5)
    assert torch.equal(in_place(y), plain(y))
    fresh = EmpiricalNormalization(5)
    fresh.load_state_dict(in_place.state_dict())  # the same keys both ways
    assert torch.equal(fresh(y), in_place(y))
    assert keep_normalizers_in_place(in_place) == 0  # already swapped


def _normalizer_stds(alg) -> list[torch.Tensor]:
    return [
        m._std.clone()
        for m in list(alg._raw_actor.modules()) + list(alg._raw_critic.modules())
        if isinstance(m, EmpiricalNormalization)
    ]


@pytest.mark.parametrize("variant", variant_names())
@pytest.mark.parametrize("overlap", [False, True], ids=["sequential", "overlapped"])
def test_training_keeps_every_graph_read_tensor_in_place(variant, overlap, tmp_path):
    torch.manual_seed(0)
    env = SyntheticVecEnv(
        num_envs=8, depth_hw=(48, 64) if variant in ("kivi", "blind") else (24, 32), max_episode_length=16, seed=0
    )
    runner = make_runner(
        env, variant, log_dir=None, device="cpu", estimator_train={"num_learning_epochs": 1, "overlap": overlap}
    )
    alg = runner.alg
    reads = GraphReads(actor=alg._raw_actor, critic=alg._raw_critic)  # (the acting estimator is the actor's)
    reads.check("the test")  # records every parameter's and buffer's storage
    stds = _normalizer_stds(alg)
    assert len(stds) >= 3  # the actor's and critic's observations, the estimator's history (blind has one too)
    runner.learn(num_learning_iterations=2)
    path = tmp_path / "model.pt"
    runner.save(str(path))
    runner.load(str(path))
    runner.learn(num_learning_iterations=1)
    if alg.overlap is not None:
        alg.overlap.finish()
    moved = reads.moved()
    assert not moved, f"tensors rebound to new storage (a captured graph would read stale memory): {moved}"
    assert all(not torch.equal(a, b) for a, b in zip(stds, _normalizer_stds(alg)))  # they were updated


def test_graph_reads_name_what_was_rebound():
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), EmpiricalNormalization(4))
    reads = GraphReads(model=net)
    assert reads.moved() == []
    reads.check("the test graph")  # records
    with torch.no_grad():
        net[0].weight.mul_(2.0)  # in place: fine
    reads.check("the test graph")
    net[1]._std = torch.ones(1, 4)  # what rsl-rl's normaliser did
    net[0].bias.data = torch.zeros(4)
    assert reads.moved() == ["model.0.bias", "model.1._std"]
    with pytest.raises(
        RuntimeError,
        match=r"the test graph: 2 tensor\(s\) it reads were rebound to new storage since "
        r"its capture \(model\.0\.bias, model\.1\._std\)",
    ):
        reads.check("the test graph")
    reads.clear()  # a new capture records the new bindings
    reads.check("the test graph")
    assert reads.moved() == []


def test_graph_reads_name_a_rebound_optimizer_tensor():
    """Adam's moments, step counters and a tensor learning rate are used by address by a captured ``step()`` too."""
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=torch.tensor(1e-3))
    net(torch.randn(4, 3)).sum().backward()
    opt.step()  # Adam makes its state at the first step
    reads = GraphReads({"adam": opt}, model=net)
    reads.check("the test graph")  # records
    opt.step()  # in place: fine
    reads.check("the test graph")
    weight, bias = net.weight, net.bias
    opt.state[bias]["step"] = opt.state[bias]["step"].clone()  # what a checkpoint save did before a202fe6
    opt.param_groups[0]["lr"] = torch.tensor(2e-3)
    assert reads.moved() == ["adam.param_groups[0].lr", "adam.state[1].step"]
    with pytest.raises(
        RuntimeError,
        match=r"2 tensor\(s\) it reads were rebound.*adam\.param_groups\[0\]\.lr, "
        r"adam\.state\[1\]\.step\)",
    ):
        reads.check("the test graph")
    reads.clear()
    reads.check("the test graph")
    opt.load_state_dict(copy.deepcopy(opt.state_dict()))  # new state dicts holding new tensors: all are seen to move
    assert {"adam.state[0].exp_avg", "adam.state[0].exp_avg_sq", "adam.state[1].step"} <= set(reads.moved())
    assert not any(name.startswith("model.") for name in reads.moved())
    assert opt.state[weight]  # (the state is still there, in new tensors)


def _rebind_a_normalizer_std(alg) -> None:
    norm = alg._raw_critic.obs_normalizer
    norm._std = norm._std.clone()


@pytest.mark.parametrize("graph", ["act", "update"])
def test_static_paths_refuse_a_rebound_tensor(graph):
    """Past the warm-up, the static-buffer policy step and PPO update check the bindings on a CPU too, so a rebinding
    fails a CPU test (it cannot corrupt a CPU run, but it would the captured graph)."""
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0)
    option = {"act": "cuda_graph_act", "update": "cuda_graph_update"}[graph]
    runner = make_runner(
        env,
        "kivi",
        log_dir=None,
        device="cpu",
        algorithm_overrides={option: True},
        estimator_train={"num_learning_epochs": 1},
    )
    runner.learn(num_learning_iterations=1)  # past every warm-up: the bindings are recorded
    _rebind_a_normalizer_std(runner.alg)
    what = {"act": r"the policy step \(KiViPPO cuda_graph_act", "update": r"PPO's mini-batch step"}[graph]
    with pytest.raises(RuntimeError, match=what + r".*rebound to new storage.*critic\.obs_normalizer\._std"):
        runner.learn(num_learning_iterations=1)


def test_static_estimator_step_refuses_a_rebound_tensor():
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0)
    runner = make_runner(
        env,
        "kivi",
        log_dir=None,
        device="cpu",
        estimator_train={"num_learning_epochs": 2, "num_mini_batches": 2, "cuda_graph": True},
    )
    runner.learn(num_learning_iterations=1)  # 4 gradient steps: past the warm-up of 3
    est = runner.alg.est_trainer.estimator
    est.history_normalizer._std = est.history_normalizer._std.clone()
    with pytest.raises(RuntimeError, match=r"the estimator's gradient step.*estimator\.history_normalizer\._std"):
        runner.learn(num_learning_iterations=1)
