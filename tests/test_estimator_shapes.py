"""Shapes of the estimator, actor and critic for every variant."""

from __future__ import annotations

import pytest
import torch
from synthetic_vec_env import SyntheticVecEnv

from learning import make_runner, variant_names
from learning.estimator import Estimator, EstimatorCfg, EstimatorDims
from learning.variants import get_variant, obs_groups_for

torch.set_num_threads(2)
P, K = 33, 5
ACTOR_IN = {"kivi": 96, "no_kin": 96, "no_memory": 96, "gru": 96, "blind": 45 + 3 + 16}
STATE = {"kivi": (3, 32), "no_kin": (3, 32), "no_memory": None, "gru": (64,), "blind": None}


def test_variant_registry():
    assert set(variant_names()) == {"kivi", "no_kin", "no_memory", "gru", "blind"}
    with pytest.raises(KeyError, match="unknown variant 'nope'"):
        get_variant("nope")
    with pytest.raises(KeyError, match="bogus"):
        get_variant("kivi", {"bogus": 1})
    with pytest.raises(ValueError, match="memory"):
        EstimatorCfg(memory="lstm")


@pytest.mark.parametrize("variant", ["kivi", "no_kin", "no_memory", "gru", "blind"])
def test_model_shapes(variant):
    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), height_scan_dim=P, foot_scan_points=K)
    runner = make_runner(env, variant, log_dir=None)
    actor, critic = runner.alg.actor, runner.alg.critic
    assert actor.mlp[0].in_features == ACTOR_IN[variant]
    assert critic.mlp[0].in_features == 3 + 45 + 8 + P
    est = actor.estimator
    assert est.feature_dim == ACTOR_IN[variant] - 45
    assert est.state_shape == STATE[variant]

    obs = env.get_observations()
    actions = actor(obs)
    assert actions.shape == (8, 12)
    T, B = 3, 8
    hist = obs["proprio_history"].unsqueeze(0).expand(T, -1, -1, -1)
    depth = obs["depth"].unsqueeze(0).expand(T, -1, -1, -1, -1) if variant != "blind" else None
    est.train()
    out, state = est.forward_sequence(hist, depth, est.initial_state(B), decode=True)
    e_dim, z_dim = (3, 16) if variant == "blind" else (11, 20)
    assert out["e_hat"].shape == (T, B, e_dim)
    assert out["z_mu"].shape == out["z_logvar"].shape == (T, B, z_dim)
    assert out["o_next_hat"].shape == (T, B, 45)
    if variant == "blind":
        assert "z_s" not in out and "s_hat" not in out
    else:
        assert out["z_s"].shape == (T, B, 12) and out["z_f"].shape == (T, B, 8)
        assert out["s_hat"].shape == (T, B, P) and out["f_hat"].shape == (T, B, 4 * K)
    assert est.features(out).shape == (T, B, est.feature_dim)
    if STATE[variant] is None:
        assert state is None
    else:
        assert state.shape == (B, *STATE[variant])
    # The mean (not the sample) is fed to the actor: features are deterministic in train mode.
    f1, _ = est.step(obs["proprio_history"], obs["depth"] if depth is not None else None, est.initial_state(B))
    f2, _ = est.step(obs["proprio_history"], obs["depth"] if depth is not None else None, est.initial_state(B))
    assert torch.equal(f1, f2)


@pytest.mark.parametrize("hw", [(48, 64), (58, 87), (12, 16)])
def test_depth_resolutions(hw):
    cfg = get_variant("kivi")
    dims = EstimatorDims(
        obs_dim=45, history_len=10, explicit_group_dim=11, depth_shape=(2, *hw), height_scan_dim=P, foot_scan_dim=4 * K
    )
    est = Estimator(cfg, dims)
    tokens = est.visuospatial.depth_encoder(torch.rand(3, 2, *hw))
    assert tokens.shape == (3, 16, 32)
    out, state = est.forward_sequence(torch.randn(2, 3, 10, 45), torch.rand(2, 3, 2, *hw), est.initial_state(3))
    assert out["s_hat"].shape == (2, 3, P) and state.shape == (3, 3, 32)


def test_missing_estimator_set_is_named():
    env = SyntheticVecEnv(num_envs=2, depth_hw=(12, 16))
    groups = obs_groups_for("kivi")
    del groups["estimator_depth"]
    with pytest.raises(KeyError, match="estimator_depth"):
        EstimatorDims.from_obs(env.get_observations(), groups, get_variant("kivi"))


@pytest.mark.parametrize("heads", [1, 2])
def test_pre_norm_layer_matches_torch_layer(heads):
    """The lean layer forward of the memory transformer equals nn.TransformerEncoderLayer (values and grads)."""
    from learning.estimator.memory_transformer import pre_norm_layer

    torch.manual_seed(0)
    layer = torch.nn.TransformerEncoderLayer(
        32, heads, dim_feedforward=128, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
    ).double()
    x = torch.randn(5, 20, 32, dtype=torch.float64, requires_grad=True)
    ours = pre_norm_layer(layer, x)
    ours.square().sum().backward()
    grads = [x.grad.clone()] + [p.grad.clone() for p in layer.parameters()]
    x.grad = None
    layer.zero_grad()
    ref = layer(x)
    ref.square().sum().backward()
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12)
    for g, r in zip(grads, [x.grad] + [p.grad for p in layer.parameters()]):
        torch.testing.assert_close(g, r, rtol=1e-9, atol=1e-11)
