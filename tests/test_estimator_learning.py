"""The estimator learns: on recorded synthetic rollouts its velocity error falls by >= 50 %."""

from __future__ import annotations

import torch
from synthetic_vec_env import SyntheticVecEnv, velocity_target_check

from learning.estimator import (
    Estimator,
    EstimatorDims,
    EstimatorRollout,
    EstimatorTrainCfg,
    EstimatorTrainer,
    estimator_loss,
)
from learning.variants import get_variant, obs_groups_for

torch.set_num_threads(2)


def _record(env: SyntheticVecEnv, est: Estimator, groups: dict, steps: int, depth_dtype: str) -> EstimatorRollout:
    rollout = EstimatorRollout(env.num_envs, steps, est.dims, groups, est.state_shape, depth_dtype)
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(steps):
            assert velocity_target_check(obs) < 1e-5  # e_t is a deterministic function of the history
            rollout.record_obs(t, obs, est.initial_state(env.num_envs))
            obs, _, dones, _ = env.step(torch.randn(env.num_envs, 12))
            rollout.record_next(t, obs, dones)
    return rollout


def _velocity_mse(est: Estimator, rollout: EstimatorRollout) -> float:
    est.eval()
    with torch.no_grad():
        batch = rollout.mini_batch(torch.arange(rollout.num_envs))
        out, _ = est.forward_sequence(batch["history"], batch["depth"], batch["initial_state"], batch["dones"])
        _, terms = estimator_loss(out, batch, EstimatorTrainCfg().loss)
    est.train()
    return float(terms["velocity_mse"])


def test_velocity_error_falls_by_half():
    torch.manual_seed(0)
    env = SyntheticVecEnv(num_envs=16, depth_hw=(24, 32), max_episode_length=30, seed=1)
    cfg = get_variant("kivi")
    groups = {k: v[0] for k, v in obs_groups_for("kivi").items() if k.startswith("estimator_")}
    est = Estimator(cfg, EstimatorDims.from_obs(env.get_observations(), obs_groups_for("kivi"), cfg))
    train = [_record(env, est, groups, 12, "uint8") for _ in range(3)]
    held_out = _record(env, est, groups, 12, "uint8")
    est.train()
    for r in train:
        est.update_normalization(r.history)

    trainer = EstimatorTrainer(est, EstimatorTrainCfg(learning_rate=1e-3, num_learning_epochs=1, num_mini_batches=2))
    before = _velocity_mse(est, held_out)
    for i in range(100):  # 200 gradient steps
        trainer.update(train[i % len(train)])
    after = _velocity_mse(est, held_out)
    assert after <= 0.5 * before, f"velocity MSE {before:.4f} -> {after:.4f}"


def test_depth_storage_dtypes_roundtrip():
    env = SyntheticVecEnv(num_envs=4, depth_hw=(12, 16))
    cfg = get_variant("kivi")
    est = Estimator(cfg, EstimatorDims.from_obs(env.get_observations(), obs_groups_for("kivi"), cfg))
    groups = {k: v[0] for k, v in obs_groups_for("kivi").items() if k.startswith("estimator_")}
    depth = env.get_observations()["depth"]
    for dtype, tol, expected in (
        ("float16", 1e-3, torch.float16),
        ("uint8", 0.5 / 255 + 1e-6, torch.uint8),
        ("float32", 0.0, torch.float32),
    ):
        r = EstimatorRollout(4, 2, est.dims, groups, est.state_shape, dtype)
        r.record_obs(0, env.get_observations(), est.initial_state(4))
        assert r.depth.dtype == expected
        got = r.mini_batch(torch.arange(4))["depth"][0]
        assert got.dtype == torch.float32 and (got - depth).abs().max() <= tol
