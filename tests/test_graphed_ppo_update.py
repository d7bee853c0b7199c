"""KiViPPO ``cuda_graph_update``: the static-buffer PPO update (captured on CUDA) trains exactly like rsl-rl's
``PPO.update`` (parameters, losses, the adaptive learning rate), checkpoints move between the two, and what it does
not support is refused by name."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_vec_env import SyntheticVecEnv  # noqa: E402

from learning import make_runner  # noqa: E402

torch.set_num_threads(2)


def _runner(graphed: bool, device: str = "cpu", **algorithm):
    torch.manual_seed(0)  # the same initial weights for both twins
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0, device=device)
    overrides = {"cuda_graph_update": graphed, **algorithm}
    return make_runner(
        env,
        "kivi",
        log_dir=None,
        device=device,
        algorithm_overrides=overrides,
        estimator_train={"num_learning_epochs": 1},
    )


def _rollout(runner) -> None:
    """One rollout into the storage and the returns, as rsl-rl's ``learn`` does before ``update``."""
    alg, env = runner.alg, runner.env
    obs = env.get_observations().to(runner.device)
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            obs, rewards, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)


def _copy_storage(src, dst) -> None:
    s, d = src.alg.storage, dst.alg.storage
    d.observations.update_(s.observations)
    for name in ("actions", "rewards", "dones", "values", "returns", "actions_log_prob"):
        getattr(d, name).copy_(getattr(s, name))
    d.distribution_params = tuple(p.clone() for p in s.distribution_params)
    d.advantages = s.advantages.clone()
    d.step = s.step


def _ppo_params(runner) -> list[torch.Tensor]:
    alg = runner.alg
    return [p.detach().clone() for p in list(alg._raw_actor.policy_parameters()) + list(alg._raw_critic.parameters())]


def _train_twins(eager, graphed, updates: int, rel: float) -> list[float]:
    """``updates`` PPO updates of both on the same rollouts and permutations; returns the eager learning rates."""
    rates = []
    for u in range(updates):
        _rollout(eager)
        _copy_storage(eager, graphed)
        torch.manual_seed(10 + u)
        ref = eager.alg._ppo_update()
        torch.manual_seed(10 + u)
        got = graphed.alg._ppo_update()
        assert got.keys() == ref.keys() == {"value", "surrogate", "entropy"}
        for k in ref:
            assert got[k] == pytest.approx(ref[k], rel=rel, abs=1e-7), f"{k} loss, update {u + 1} of {updates}"
        assert graphed.alg.learning_rate == pytest.approx(eager.alg.learning_rate, rel=rel), f"update {u + 1}"
        assert isinstance(graphed.alg.learning_rate, float)
        for a, b in zip(_ppo_params(eager), _ppo_params(graphed)):
            torch.testing.assert_close(
                b,
                a,
                rtol=rel,
                atol=rel,  # float32 vs float64 learning rate
                msg=lambda m, u=u: f"parameters after update {u + 1}: {m}",
            )
        assert graphed.alg.storage.step == 0  # cleared, as rsl-rl's update leaves it
        rates.append(eager.alg.learning_rate)
    return rates


@pytest.mark.parametrize("desired_kl, moves", [(0.01, None), (1e-6, "down"), (10.0, "up")])
def test_static_update_trains_like_rsl_rls_update(desired_kl, moves):
    eager, graphed = _runner(False, desired_kl=desired_kl), _runner(True, desired_kl=desired_kl)
    assert graphed.alg.graphed_update is not None and eager.alg.graphed_update is None
    assert graphed.alg.optimizer.param_groups[0]["lr"] is graphed.alg.graphed_update.lr  # Adam reads the tensor
    for a, b in zip(_ppo_params(eager), _ppo_params(graphed)):
        assert torch.equal(a, b)
    # The device learning rate is float32, rsl-rl's a Python float: Adam amplifies that rounding where gradients are
    # near zero (update direction m / sqrt(v)). After the first update's 20 steps at lr 1e-2 the twins' parameters
    # differ by 1.3e-5, after the second's by 1.2e-3 and its surrogate loss by 1.1e-3 relative (torch 2.13 on a
    # 2-core VM, 2026-12-17; earlier CI machines stayed under 1e-3: it depends on the CPU's kernels). Real faults
    # are far larger: a rebound normaliser (before 000249f) moved the captured update's value loss from 52 to 3033.
    rates = _train_twins(eager, graphed, updates=2, rel=5e-3 if moves == "up" else 1e-5)
    # The device-side schedule follows rsl-rl's: /1.5 per mini-batch down to 1e-5, x1.5 up to 1e-2.
    if moves == "down":
        assert rates[-1] == pytest.approx(1e-5)
    elif moves == "up":  # (the second update's KL, after steps of 1e-2, then exceeds even 20 and lowers it)
        assert rates[0] == pytest.approx(1e-2)
    assert graphed.alg.graphed_update.captures == 0  # CPU: nothing captured, the same buffers run eagerly


def test_checkpoints_move_between_eager_and_graphed_updates(tmp_path):
    graphed, eager = _runner(True, desired_kl=1e-6), _runner(False)
    _rollout(graphed)
    graphed.alg._ppo_update()
    saved_lr = graphed.alg.learning_rate
    assert saved_lr < 1e-3
    path = tmp_path / "graphed.pt"
    graphed.save(str(path))
    state = torch.load(path, map_location="cpu", weights_only=False)["optimizer_state_dict"]
    assert all(isinstance(g["lr"], float) and g["capturable"] is False for g in state["param_groups"])
    eager.load(str(path))
    assert eager.alg.learning_rate == pytest.approx(saved_lr)
    assert isinstance(eager.alg.optimizer.param_groups[0]["lr"], float)
    _rollout(eager)
    eager.alg._ppo_update()  # the eager Adam steps from the loaded state

    path2 = tmp_path / "eager.pt"
    eager.save(str(path2))
    again = _runner(True)
    again.load(str(path2))
    gu = again.alg.graphed_update
    assert again.alg.optimizer.param_groups[0]["lr"] is gu.lr
    assert float(gu.lr) == pytest.approx(eager.alg.learning_rate) == pytest.approx(again.alg.learning_rate)
    assert all(torch.equal(a, b) for a, b in zip(_ppo_params(eager), _ppo_params(again)))


def test_saving_a_checkpoint_leaves_the_graphed_updates_optimizer_bound(tmp_path):
    """The checkpoint's portable optimizer state (CPU step counters) is a copy: saving does not rebind the live
    Adam's step counters, which a captured update goes on incrementing by address (before a202fe6, on an H100, the first
    save did, and each replay then added 1 at the old, freed addresses)."""
    runner = _runner(True)
    runner.learn(num_learning_iterations=1)  # past the warm-up: the bindings are recorded
    opt = runner.alg.graphed_update.optimizer
    live = {id(p): dict(opt.state[p]) for g in opt.param_groups for p in g["params"]}
    steps = {k: float(v["step"]) for k, v in live.items()}
    runner.save(str(tmp_path / "model.pt"))
    for g in opt.param_groups:
        for p in g["params"]:
            for key, t in live[id(p)].items():
                assert opt.state[p][key] is t, f"saving rebound the live Adam's {key}"
    saved = torch.load(tmp_path / "model.pt", map_location="cpu", weights_only=False)["optimizer_state_dict"]
    assert all(s["step"].device.type == "cpu" for s in saved["state"].values())
    runner.learn(num_learning_iterations=1)  # the static step checks its bindings before each of its 20 steps
    assert all(float(opt.state[p]["step"]) == steps[id(p)] + 20 for g in opt.param_groups for p in g["params"])


def test_no_autograd_graph_outlives_a_step():
    """A graph kept alive into the capture (rsl-rl's distribution holds the last forward pass) would make torch reuse
    the warm-up's gradient-accumulation nodes, on the warm-up's stream, inside the capture."""
    graphed, eager = _runner(True), _runner(False)
    for runner in (graphed, eager):
        _rollout(runner)
        runner.alg._ppo_update()
    dist = graphed.alg.actor.distribution
    assert dist.mean.grad_fn is None and dist.std.grad_fn is None and not dist.mean.requires_grad
    # what it replaces: rsl-rl's update leaves the last mini-batch's graph in the distribution
    assert eager.alg.actor.distribution.mean.grad_fn is not None
    # the values are kept: the entropy of the last mini-batch's distribution is still there to read
    assert torch.isfinite(dist.entropy).all()


def test_graphed_update_refuses_what_it_does_not_implement():
    with pytest.raises(ValueError, match="cuda_graph_update must be a bool"):
        _runner("yes")
    with pytest.raises(ValueError, match="optimizer 'sgd'"):
        _runner(True, optimizer="sgd")
    with pytest.raises(ValueError, match="use_mixed_precision"):
        _runner(True, use_mixed_precision=True)
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0)
    from learning.runner_cfg import make_train_cfg

    cfg = make_train_cfg("kivi", algorithm_overrides={"cuda_graph_update": True})
    cfg["actor"]["distribution_cfg"]["class_name"] = "GaussianDistribution"  # rsl-rl's: no detach_graph()
    with pytest.raises(ValueError, match=r"without detach_graph\(\)"):
        make_runner(env, "kivi", log_dir=None, train_cfg=cfg)


def test_ppo_cuda_graph_flag_sets_the_algorithm_option():
    import argparse

    from learning.runner_cfg import add_estimator_train_args, make_train_cfg, ppo_update_overrides

    parser = argparse.ArgumentParser()
    add_estimator_train_args(parser)
    assert ppo_update_overrides(parser.parse_args([])) == {}
    on = ppo_update_overrides(parser.parse_args(["--ppo-cuda-graph"]))
    assert make_train_cfg("kivi", algorithm_overrides=on)["algorithm"]["cuda_graph_update"] is True
    assert make_train_cfg("kivi")["algorithm"]["cuda_graph_update"] is False


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing PPO's mini-batch step needs CUDA")
def test_captured_update_trains_like_rsl_rls_update_on_cuda():
    """One update (3 eager warm-up steps, the capture, 17 replays) against rsl-rl's. Its Adam is not capturable, so
    the twins' kernels differ. The second update amplifies that: the adaptive rate climbs from 1e-5 to 3.8e-4 and
    back as the KL crosses its thresholds, where a flipped comparison changes the rate by 1.5x (on an H100 at
    0a0264c the second update's surrogate loss differed by 6 %; on a CPU a 1e-4 relative noise in the gradients
    moves it by 9 % and the value loss by 0.2 %, while the first update's losses stay within 2e-7).
    ``test_captured_update_replays_the_uncaptured_update_on_cuda`` checks two updates of the same kernels."""
    eager, graphed = _runner(False, device="cuda"), _runner(True, device="cuda")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _train_twins(eager, graphed, updates=1, rel=2e-3)
    assert graphed.alg.graphed_update.captures == 1 and graphed.alg.graphed_update.steps == 20
    assert not [w for w in caught if "AccumulateGrad" in str(w.message)], "an autograd graph outlived a step"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing PPO's mini-batch step needs CUDA")
def test_captured_update_replays_the_uncaptured_update_on_cuda():
    """The replayed graph computes what the same static-buffer step with the same capturable Adam computes eagerly,
    over two updates (40 mini-batch steps, the adaptive rate moving): what the capture could get wrong (a tensor read
    at a stale address, a gradient not recorded) moves the twins far apart."""
    eager, graphed = _runner(True, device="cuda"), _runner(True, device="cuda")
    eager.alg.graphed_update.capture = False
    _train_twins(eager, graphed, updates=2, rel=1e-4)
    assert eager.alg.graphed_update.captures == 0
    assert graphed.alg.graphed_update.captures == 1 and graphed.alg.graphed_update.steps == 40


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing PPO's mini-batch step needs CUDA")
def test_captured_update_goes_on_after_a_checkpoint_save_on_cuda(tmp_path):
    """A save between two captured updates changes nothing: the graph's Adam keeps its step counters (before a202fe6
    saves rebound them to CPU copies; the replays then incremented freed memory and Adam read stale counts)."""
    eager, graphed = _runner(True, device="cuda"), _runner(True, device="cuda")
    eager.alg.graphed_update.capture = False
    _train_twins(eager, graphed, updates=1, rel=1e-4)
    for i, runner in enumerate((eager, graphed)):
        runner.save(str(tmp_path / f"model_{i}.pt"))
    _train_twins(eager, graphed, updates=1, rel=1e-4)  # (a rebound tensor would also fail the binding check)
    assert graphed.alg.graphed_update.captures == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="capturing PPO's mini-batch step needs CUDA")
def test_captured_update_beside_an_overlapped_graphed_estimator_on_cuda():
    """PPO's capture runs with no background estimator update beside it, the estimator's capture with no PPO
    update or action sample beside it (one torch default generator for the process)."""
    pytest.importorskip("warp", reason="the overlapped estimator update's priority stream is made through Warp")
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0, device="cuda")
    runner = make_runner(
        env,
        "kivi",
        log_dir=None,
        device="cuda",
        algorithm_overrides={"cuda_graph_update": True},
        estimator_train={
            "num_learning_epochs": 1,
            "num_mini_batches": 4,
            "overlap": True,
            "overlap_priority": True,
            "cuda_graph": True,
        },
    )
    runner.learn(num_learning_iterations=3)
    runner.alg.overlap.finish()
    assert runner.alg.graphed_update.captures == 1 and runner.alg.est_trainer.graphed.captures >= 1
