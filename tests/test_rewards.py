"""Each reward term on hand-made states equals its formula; the manager applies weights x dt."""

import math

import pytest
import torch

from sim.newton_env.rewards import (
    PAPER_REWARD_WEIGHTS,
    REWARD_FUNCTIONS,
    REWARD_WEIGHTS,
    RewardManager,
    RewardsCfg,
    RewardState,
)


def hand_state() -> RewardState:
    """Two envs with round numbers, so every expected value below is computed by hand."""
    z = torch.zeros(2, 12)
    joint_vel = z.clone()
    joint_vel[0, 0], joint_vel[0, 1] = 2.0, -1.0
    torque = z.clone()
    torque[0, 0], torque[0, 1], torque[0, 2] = 3.0, 4.0, 5.0
    acc = z.clone()
    acc[1, 5] = 10.0
    action = z.clone()
    action[0, 0] = 1.0
    prev = z.clone()
    prev[0, 0] = 0.5
    prev2 = z.clone()
    prev2[0, 0] = -0.5
    contact = torch.zeros(2, 13, dtype=torch.bool)
    contact[1, [0, 4, 7]] = True
    return RewardState(
        lin_vel_b=torch.tensor([[1.0, 0.0, 0.5], [0.0, 0.0, 0.0]]),
        ang_vel_b=torch.tensor([[0.3, 0.4, 1.0], [0.0, 0.0, 0.0]]),
        command=torch.tensor([[0.5, 0.5, 0.0], [0.0, 0.0, 0.0]]),
        joint_vel=joint_vel,
        joint_acc=acc,
        torque=torque,
        action=action,
        prev_action=prev,
        prev_prev_action=prev2,
        body_in_contact=contact,
        tracking_sigma=0.25,
    )


def test_every_term_matches_its_formula():
    s = hand_state()
    expected = {
        # exp(-|(1, 0) - (0.5, 0.5)|^2 / 0.25) = exp(-0.5 / 0.25)
        "tracking_lin_vel": [math.exp(-2.0), 1.0],
        "tracking_ang_vel": [math.exp(-1.0 / 0.25), 1.0],
        "lin_vel_z": [0.25, 0.0],
        "ang_vel_xy": [0.09 + 0.16, 0.0],
        "joint_acc": [0.0, 100.0],
        "joint_power": [3.0 * 2.0 + 4.0 * 1.0, 0.0],
        "joint_torque": [9.0 + 16.0 + 25.0, 0.0],
        # |tau qd| = (6, 4, 0 x 10): mean 10/12, var = mean(x^2) - mean^2
        "power_distribution": [(36.0 + 16.0) / 12.0 - (10.0 / 12.0) ** 2, 0.0],
        "collision": [0.0, 3.0],
        "obstacle_approach": [0.0, 0.0],  # None in the state: no tall obstacle
        "heading_hold": [0.0, 0.0],  # None in the state: no held heading
        "action_rate": [0.25, 0.0],
        "smoothness": [(1.0 - 1.0 - 0.5) ** 2, 0.0],
    }
    assert set(expected) == set(REWARD_FUNCTIONS)
    for name, values in expected.items():
        got = REWARD_FUNCTIONS[name](s)
        assert torch.allclose(got, torch.tensor(values), rtol=1e-5, atol=1e-7), name


def test_manager_weights_by_dt_and_logs_episode_sums():
    dt = 0.02
    mgr = RewardManager(RewardsCfg(), num_envs=2, dt=dt, device="cpu")
    s = hand_state()
    s.obstacle_approach = torch.tensor([0.4, 0.0])  # m/s towards a tall obstacle x proximity
    s.heading_error = torch.tensor([0.0, 0.25])  # rad off the held heading
    total = mgr.compute(s)
    manual = sum(REWARD_WEIGHTS[n] * dt * REWARD_FUNCTIONS[n](s) for n in REWARD_WEIGHTS)
    assert torch.allclose(total, manual)
    mgr.compute(s)
    done = torch.tensor([True, False])
    log = mgr.pop_episode_means(done, episode_length_s=20.0)
    expected = 2 * PAPER_REWARD_WEIGHTS["joint_torque"] * dt * 50.0 / 20.0
    assert log["Episode_Reward/joint_torque"].item() == pytest.approx(expected, rel=1e-5)
    approach = 2 * REWARD_WEIGHTS["obstacle_approach"] * dt * 0.4 / 20.0
    assert log["Episode_Reward/obstacle_approach"].item() == pytest.approx(approach, rel=1e-5) and approach < 0
    assert mgr.episode_sums["joint_torque"][0] == 0.0 and mgr.episode_sums["joint_torque"][1] == 0.0
    assert mgr.episode_sums["joint_acc"][1] != 0.0, "an env not done keeps its sums"


def test_paper_preset_is_the_table_alone():
    """``RewardsCfg.paper()`` drops the project's own terms; the defaults are the table plus them."""
    assert RewardsCfg.paper().weights == PAPER_REWARD_WEIGHTS
    assert RewardsCfg().weights == REWARD_WEIGHTS
    assert set(REWARD_WEIGHTS) - set(PAPER_REWARD_WEIGHTS) == {"obstacle_approach", "heading_hold"}
    assert "obstacle_approach" not in RewardManager(RewardsCfg.paper(), 2, 0.02, "cpu").terms
    with pytest.raises(ValueError, match="obstacle_radius"):
        RewardsCfg(obstacle_radius=0.0)


def test_paper_weights_table():
    assert PAPER_REWARD_WEIGHTS == {
        "tracking_lin_vel": 3.0,
        "tracking_ang_vel": 1.5,
        "lin_vel_z": -0.1,
        "ang_vel_xy": -0.05,
        "joint_acc": -2.5e-7,
        "joint_power": -2e-5,
        "joint_torque": -1e-5,
        "power_distribution": -2e-7,
        "collision": -1.0,
        "action_rate": -0.01,
        "smoothness": -0.01,
    }


def test_unknown_reward_term_is_named():
    with pytest.raises(ValueError, match="feet_air_time"):
        RewardsCfg(weights={"feet_air_time": 1.0})
