"""Every range of the paper's randomization table is honoured, in the samples and in the simulator."""

import numpy as np
import pytest
import torch

from sim.lite3 import lite3_description
from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg, SimCfg
from sim.newton_env.randomization import DomainRandomizer

N = 12


@pytest.fixture(scope="module")
def env() -> KiViEnv:
    return KiViEnv(EnvCfg(sim=SimCfg(num_envs=N, seed=7), randomization=RandomizationCfg()))


def test_samples_cover_the_table():
    cfg = RandomizationCfg()
    g = torch.Generator().manual_seed(0)
    r = DomainRandomizer(cfg, 4096, physics_dt=0.005, decimation=4, device="cpu", generator=g)
    r.sample(torch.ones(4096, dtype=torch.bool))
    p = r.params
    for values, (lo, hi) in (
        (p.payload, cfg.payload_kg),
        (p.com_shift, cfg.com_shift_m),
        (p.kp_factor, cfg.kp_factor),
        (p.kd_factor, cfg.kd_factor),
        (p.static_friction, cfg.static_friction),
        (p.dynamic_friction, cfg.dynamic_friction),
    ):
        assert values.min() >= lo and values.max() <= hi
        span = hi - lo
        assert values.min() < lo + 0.05 * span and values.max() > hi - 0.05 * span, "the whole range is used"
    assert set(p.delay_substeps.unique().tolist()) == {0, 1, 2, 3, 4}  # [0, 20] ms at 5 ms substeps
    f = r.init_joint_factor(torch.ones(4096, dtype=torch.bool))
    assert f.min() >= 0.5 and f.max() <= 1.5


def test_masked_sampling_leaves_other_envs(env):
    r = env.randomizer
    before = r.params.payload.clone()
    mask = torch.zeros(N, dtype=torch.bool)
    mask[[2, 5]] = True
    r.sample(mask)
    assert torch.equal(r.params.payload[~mask], before[~mask])
    assert not torch.equal(r.params.payload[mask], before[mask])


def test_env_applies_the_samples_to_pd_model_and_solver(env):
    env.reset_all()
    p, L = env.randomizer.params, env.layout
    assert torch.allclose(env.kp, 30.0 * p.kp_factor) and torch.allclose(env.kd, 1.0 * p.kd_factor)
    lo, hi = env.rand_cfg.kp_factor
    assert torch.all((env.kp >= 30.0 * lo - 1e-4) & (env.kp <= 30.0 * hi + 1e-4))
    assert torch.equal(env.delay_substeps, p.delay_substeps)
    base_mass = env._body_mass[:, L.base_body]
    assert torch.allclose(base_mass, env._nominal_base_mass + p.payload)
    assert torch.all((base_mass - 5.6056 >= -1.0 - 1e-4) & (base_mass - 5.6056 <= 3.0 + 1e-4))
    shift = env._body_com[:, L.base_body] - env._nominal_base_com
    assert torch.allclose(shift, p.com_shift) and shift.abs().max() <= 0.05 + 1e-6
    mu = env._robot_shape_mu
    assert torch.allclose(mu, p.dynamic_friction[:, None].expand_as(mu))
    # The solver sees the new masses (pushed by notify_model_changed at reset_all).
    mj_mass = env.solver.mjw_model.body_mass.numpy()  # (worlds, mujoco bodies) incl. the world body
    totals = np.sort(mj_mass.sum(axis=1))
    expected = np.sort((env._body_mass.sum(dim=1)).numpy())
    assert np.allclose(totals, expected, atol=1e-4)


def test_initial_joint_positions_follow_the_factor(env):
    env.reset_all()
    q, q0 = env.joint_pos, env.default_joint_pos
    nonzero = q0 != 0
    ratio = q[:, nonzero] / q0[nonzero]
    # [0.5, 1.5] x default, clamped to the joint limits (1.5 x 1.6 rad knee = 2.4 < 2.792, so no clamp here).
    assert torch.all((ratio >= 0.5 - 1e-5) & (ratio <= 1.5 + 1e-5))
    assert ratio.std() > 0.1, "joint factors are random per env and joint"
    assert torch.all(q[:, ~nonzero] == 0.0)


def test_nominal_config_switches_everything_off():
    cfg = RandomizationCfg.nominal()
    r = DomainRandomizer(cfg, 8, physics_dt=0.005, decimation=4, device="cpu", generator=torch.Generator())
    r.sample(torch.ones(8, dtype=torch.bool))
    assert torch.all(r.params.kp_factor == 1.0) and torch.all(r.params.payload == 0.0)
    assert torch.all(r.init_joint_factor(torch.ones(8, dtype=torch.bool)) == 1.0)


def test_armature_factor_is_log_uniform_and_off_by_default():
    g = torch.Generator().manual_seed(1)
    r = DomainRandomizer(RandomizationCfg(), 64, physics_dt=0.005, decimation=4, device="cpu", generator=g)
    r.sample(torch.ones(64, dtype=torch.bool))
    assert not r.randomizes_armature and torch.all(r.params.log_armature_factor == 0.0)
    cfg = RandomizationCfg(armature_factor=(0.25, 4.0))
    r = DomainRandomizer(cfg, 8192, physics_dt=0.005, decimation=4, device="cpu", generator=g)
    r.sample(torch.ones(8192, dtype=torch.bool))
    factor = torch.exp(r.params.log_armature_factor)
    assert r.randomizes_armature and factor.min() >= 0.25 - 1e-6 and factor.max() <= 4.0 + 1e-5
    # Log-uniform on [1/4, 4]: half the draws below 1 (a uniform draw in the factor would put 20 % there).
    assert abs((factor < 1.0).float().mean().item() - 0.5) < 0.03
    # The delay column still rounds to whole substeps in [0, 4] beside the new column.
    assert set(r.params.delay_substeps.unique().tolist()) == {0, 1, 2, 3, 4}
    with pytest.raises(ValueError, match="armature_factor"):
        RandomizationCfg(armature_factor=(0.0, 2.0))


def test_env_pushes_each_worlds_armature_to_the_solver():
    n = 6
    env = KiViEnv(EnvCfg(sim=SimCfg(num_envs=n, seed=3), randomization=RandomizationCfg(armature_factor=(0.5, 2.0))))
    env.reset_all()
    nominal = lite3_description().armature  # robots/lite3.usd is built from it
    assert torch.allclose(env._nominal_joint_armature, torch.full((n, 12), nominal))
    expected = nominal * torch.exp(env.randomizer.params.log_armature_factor)  # (N,)
    assert torch.allclose(env._joint_armature, expected[:, None].expand(n, 12))
    # MuJoCo-Warp's per-world dof_armature (worlds, 18): the free joint's 6 dofs untouched, each leg dof the draw.
    mj = env.solver.mjw_model.dof_armature.numpy()
    assert mj.shape == (n, 18)
    np.testing.assert_allclose(np.sort(mj[:, 6:].mean(axis=1)), np.sort(expected.numpy()), rtol=1e-5)
    assert np.ptp(mj[:, 6:], axis=1).max() < 1e-7 and np.ptp(expected.numpy()) > 0.05 * nominal
    # A reset of some envs redraws only theirs, and the solver sees it after the push.
    before = env._joint_armature[:, 0].clone()
    mask = torch.zeros(n, dtype=torch.bool)
    mask[[1, 4]] = True
    env.reset_envs(mask)
    env._push_model_changes(force=True)
    after = env._joint_armature[:, 0]
    assert torch.equal(after[~mask], before[~mask]) and not torch.equal(after[mask], before[mask])
    mj = env.solver.mjw_model.dof_armature.numpy()
    np.testing.assert_allclose(np.sort(mj[:, 6]), np.sort(after.numpy()), rtol=1e-5)
