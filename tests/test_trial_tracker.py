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


def test_the_goal_latches_before_a_fall_and_never_after():
    env = _ScriptedEnv(3)
    tr = TrialTracker(env)
    # trial 0 reaches x >= 2 at step 20 and falls at step 50; trial 1 falls at step 10 and is at x >= 2 after
    # (an auto-reset pose is not its own); trial 2 never gets there
    for k in range(60):
        tr.before_step()
        env.base_pos[:, 0] = torch.tensor([0.1, 0.15, 0.01]) * (k + 1)
        dones = torch.tensor([k == 50, k == 10, False])
        tr.after_step(dones, {"time_outs": torch.zeros(3, dtype=torch.bool)})
        tr.mark_goal(env.base_pos[:, 0] >= 2.0)
    assert tr.goal_step.tolist() == [19, -1, -1]
    assert tr.reached_goal.tolist() == [True, False, False]
    assert tr.fallen.tolist() == [True, True, False]


def test_at_goal_of_each_test():
    from evaluation.scenarios import ScenarioCfg, at_goal, build_scenario

    cfg = ScenarioCfg(seconds=20.0, vx=1.0)
    start = torch.zeros(2, 3)
    none = torch.zeros(2, dtype=torch.bool)
    plat = build_scenario("high_platform", cfg)
    gx, gz = plat.info["goal_x"], plat.info["goal_z"]
    pos = torch.tensor([[gx + 0.01, 0.0, gz + 0.01], [gx + 0.01, 0.0, gz - 0.05]])  # on top; past the edge, low
    assert at_goal(plat, pos, start, none).tolist() == [True, False]
    obs = build_scenario("obstacle", cfg)
    pos = torch.tensor([[obs.info["goal_x"] + 0.1, 1.0, 0.3]] * 2)
    assert at_goal(obs, pos, start, torch.tensor([False, True])).tolist() == [True, False]  # a collision: never
    blk = build_scenario("blocked_camera", cfg)
    start = torch.tensor([[0.0, 0.0, 0.3], [1.0, 0.0, 0.3]])
    pos = torch.tensor([[blk.info["min_progress"], 0.0, 0.3]] * 2)
    assert at_goal(blk, pos, start, none).tolist() == [True, False]  # progress is from each trial's own spawn
