"""TrialTracker's drift bookkeeping: lateral excursion and unwrapped heading change per trial, frozen at a fall."""

import math

import torch

from evaluation.rollout import TrialTracker


class _ScriptedEnv:
    """Just the fields TrialTracker reads: base position (N, 3) and roll/pitch/yaw (N, 3)."""

    def __init__(self, n: int):
        self.num_envs, self.device = n, torch.device("cpu")
        self.base_pos = torch.zeros(n, 3)
        self.base_rpy = torch.zeros(n, 3)


def test_yaw_change_unwraps_and_lateral_excursion_freezes_at_a_fall():
    env = _ScriptedEnv(3)
    tr = TrialTracker(env)
    dt, rate = 0.02, torch.tensor([0.5, -0.5, 0.3])  # rad/s; 300 steps = 6 s: 3 rad, past +-pi for the first two
    fall_at = 100
    for k in range(300):
        tr.before_step()
        yaw = rate * dt * (k + 1)
        env.base_rpy[:, 2] = torch.atan2(torch.sin(yaw), torch.cos(yaw))  # wrapped, as the env reports it
        env.base_pos[:, 1] = torch.tensor([1.0, -2.0, 0.5]) * math.sin(0.01 * (k + 1))
        dones = torch.tensor([False, False, k == fall_at])
        tr.after_step(dones, {"time_outs": torch.zeros(3, dtype=torch.bool)})
    torch.testing.assert_close(tr.yaw_change[:2], rate[:2] * dt * 300, atol=1e-4, rtol=0)
    # the third trial fell at step 100: its heading change is the one before the fall step
    torch.testing.assert_close(tr.yaw_change[2], rate[2] * dt * fall_at, atol=1e-4, rtol=0)
    assert abs(float(tr.max_abs_dy[0]) - 1.0) < 1e-3 and abs(float(tr.max_abs_dy[1]) - 2.0) < 1e-3
    assert float(tr.max_abs_dy[2]) < 0.5 * math.sin(0.01 * (fall_at + 1)) + 1e-6
    torch.testing.assert_close(tr.seconds_alive(dt), torch.tensor([6.0, 6.0, (fall_at + 1) * dt]))
