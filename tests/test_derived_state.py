"""The env's derived state in one Warp launch (``sim/newton_env/derived_state.py``) against the torch formulas,
with the health check zeroing a NaN world and a diverged one and leaving the others untouched."""

import torch

from sim.newton_env.quaternion import quat_rotate_inverse, roll_pitch_yaw
from tests.test_env_core import make_env


def test_derived_state_matches_torch_and_zeroes_unhealthy_worlds():
    env = make_env(num_envs=6)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        env.step(torch.randn(6, 12, generator=gen) * 0.5)
    t = env.cfg.termination
    env._qd[1, 8] = 2.0 * t.max_joint_speed  # a diverged joint
    env._qd[2, 0] = 1.5 * t.max_base_speed  # a diverged base
    env._q[3, 10] = float("nan")
    env._qd[4, 7] = 0.9 * t.max_joint_speed  # fast but within the bound
    q, qd = env._q.clone(), env._qd.clone()
    healthy = env._refresh_derived(check_health=True)
    assert healthy.tolist() == [True, False, False, False, True, True]
    ok = healthy[:, None]
    assert torch.equal(env._q, torch.where(ok, q, 0.0)) and torch.equal(env._qd, torch.where(ok, qd, 0.0))
    quat = env._q[:, 3:7]
    expected = {
        "base_lin_vel": quat_rotate_inverse(quat, env._qd[:, 0:3]),
        "base_ang_vel": quat_rotate_inverse(quat, env._qd[:, 3:6]),
        "projected_gravity": quat_rotate_inverse(quat, torch.tensor([0.0, 0.0, -1.0]).expand(6, 3)),
        "base_rpy": torch.stack(roll_pitch_yaw(quat), dim=1),
        "foot_pos": env._body_q[:, list(env.layout.foot_bodies), 0:3],
        "foot_forces": env._contact_force[:, list(env.layout.foot_bodies)],
    }
    for name, value in expected.items():
        assert torch.allclose(getattr(env, name), value, atol=1e-5, rtol=1e-5), name
    assert env.projected_gravity[0, 2] < -0.5 and env.foot_forces[0].abs().sum() > 0  # a standing robot, loaded feet
    # Without the check (the reset path) nothing is zeroed.
    env._qd[4, 7] = 3.0 * t.max_joint_speed
    env._refresh_derived()
    assert env._qd[4, 7] == 3.0 * t.max_joint_speed


def test_roll_pitch_yaw_does_not_change_when_the_quaternion_is_scaled():
    gen = torch.Generator().manual_seed(3)
    q = torch.nn.functional.normalize(torch.randn(64, 4, generator=gen), dim=1)
    unit = torch.stack(roll_pitch_yaw(q), dim=1)
    for scale in (2.0, 0.5, 1.05):
        torch.testing.assert_close(torch.stack(roll_pitch_yaw(scale * q), dim=1), unit, atol=2e-6, rtol=0)
