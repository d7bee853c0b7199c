"""The memory path carries gradient through time; PPO's loss never reaches the estimator."""

from __future__ import annotations

import copy

import torch
from rsl_rl.algorithms import PPO
from synthetic_vec_env import SyntheticVecEnv

from learning import make_runner
from learning.estimator import Estimator, EstimatorDims
from learning.variants import get_variant

torch.set_num_threads(2)
DIMS = EstimatorDims(
    obs_dim=45, history_len=10, explicit_group_dim=11, depth_shape=(2, 12, 16), height_scan_dim=33, foot_scan_dim=20
)


def _depth_grad_from_later_loss(variant: str, dones: torch.Tensor | None = None) -> torch.Tensor:
    """Grad of a loss on step 1's outputs w.r.t. the depth of step 0 (the only path is the recurrent state)."""
    torch.manual_seed(0)
    est = Estimator(get_variant(variant), DIMS).train()
    T, B = 3, 4
    hist = torch.randn(T, B, 10, 45)
    depth = torch.rand(T, B, 2, 12, 16, requires_grad=True)
    out, _ = est.forward_sequence(hist, depth, est.initial_state(B), dones, decode=True)
    loss = out["s_hat"][1].square().sum() + out["f_hat"][1].square().sum() + out["z_s"][1].sum()
    loss.backward()
    return depth.grad[0]  # type: ignore[index]


def test_memory_carries_gradient_through_time():
    g = _depth_grad_from_later_loss("kivi")
    assert g.abs().sum() > 0
    assert _depth_grad_from_later_loss("gru").abs().sum() > 0
    # Controls: no recurrent state -> no path; a done at step 0 resets the memory -> path cut.
    assert _depth_grad_from_later_loss("no_memory").abs().sum() == 0
    assert _depth_grad_from_later_loss("kivi", dones=torch.tensor([[1, 1, 1, 1], [0] * 4, [0] * 4])).abs().sum() == 0
    # A partial reset cuts the path only for the envs that were done.
    g = _depth_grad_from_later_loss("kivi", dones=torch.tensor([[1, 0, 1, 0], [0] * 4, [0] * 4]))
    per_env = g.abs().flatten(1).sum(1)
    assert per_env[0] == 0 and per_env[2] == 0 and per_env[1] > 0 and per_env[3] > 0


def _collect(runner, env):
    """One rollout exactly like OnPolicyRunner.learn does."""
    alg = runner.alg
    obs = env.get_observations()
    alg.train_mode()
    with torch.inference_mode():
        for _ in range(runner.cfg["num_steps_per_env"]):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)


def test_tbptt_update_reaches_memory_and_ppo_does_not_reach_estimator():
    env = SyntheticVecEnv(num_envs=8, depth_hw=(24, 32), max_episode_length=10)
    runner = make_runner(env, "kivi", log_dir=None, num_steps_per_env=12)
    alg = runner.alg
    est = alg.actor.estimator
    est_ids = {id(p) for p in est.parameters()}
    ppo_ids = {id(p) for group in alg.optimizer.param_groups for p in group["params"]}
    assert est_ids.isdisjoint(ppo_ids)
    assert {id(p) for g in alg.est_trainer.optimizer.param_groups for p in g["params"]} == est_ids

    _collect(runner, env)
    assert alg.est_rollout.dones.any(), "the test rollout should contain episode ends"

    # PPO's update alone: estimator untouched, no gradient reaches it; the policy does change.
    est_before = copy.deepcopy(est.state_dict())
    mlp_before = copy.deepcopy(alg.actor.mlp.state_dict())
    PPO.update(alg)
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in est.parameters())
    assert all(torch.equal(v, est_before[k]) for k, v in est.state_dict().items())
    assert any(not torch.equal(v, mlp_before[k]) for k, v in alg.actor.mlp.state_dict().items())

    # The estimator's TBPTT loss reaches the learned initial memory and, through time, the memory written by
    # the transformer (the memory-token position embeddings only act through the carried memory).
    batch = alg.est_rollout.mini_batch(torch.arange(8))
    total, _ = alg.est_trainer.loss_on(batch)
    total.backward()
    tr = est.visuospatial.transformer
    assert tr.initial_memory.grad is not None and tr.initial_memory.grad.abs().sum() > 0
    assert tr.pos_embedding.grad[:, 17:].abs().sum() > 0  # type: ignore[index]
    est.zero_grad(set_to_none=True)

    # The estimator update changes only the estimator.
    mlp_before = copy.deepcopy(alg.actor.mlp.state_dict())
    losses = alg.update_estimator()
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
    assert any(not torch.equal(v, est_before[k]) for k, v in est.state_dict().items())
    assert all(torch.equal(v, mlp_before[k]) for k, v in alg.actor.mlp.state_dict().items())
    assert all(p.grad is None for p in est.parameters())


def test_actor_features_are_detached():
    env = SyntheticVecEnv(num_envs=4, depth_hw=(12, 16))
    runner = make_runner(env, "kivi", log_dir=None)
    actor = runner.alg.actor
    obs = env.get_observations()
    actor(obs, stochastic_output=True)
    actor.get_output_log_prob(torch.zeros(4, 12)).sum().backward()
    assert all(p.grad is None for p in actor.estimator.parameters())
    assert actor.mlp[0].weight.grad.abs().sum() > 0
    # The recurrent state advances per step and resets on done to the learned initial memory.
    s1 = actor.estimator_state.clone()
    actor(obs)
    assert not torch.equal(actor.estimator_state, s1)
    actor.reset(torch.tensor([1.0, 0.0, 0.0, 0.0]))
    init = actor.estimator.visuospatial.transformer.initial_memory[0]
    assert torch.equal(actor.estimator_state[0], init.detach())
    assert not torch.equal(actor.estimator_state[1], init.detach())
