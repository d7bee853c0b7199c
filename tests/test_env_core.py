"""The Newton env on CPU Warp: standing, PD law, joint order, resets, graph capture, bad input."""

import math

import pytest
import torch

from sim import lite3
from sim.newton_env import (
    EnvCfg,
    KiViEnv,
    RandomizationCfg,
    RobotCfg,
    SimCfg,
    TerminationCfg,
)

STEPS_PER_S = 50


def make_env(num_envs=4, seed=0, randomization=None, robot=None, termination=None, **sim_kwargs) -> KiViEnv:
    cfg = EnvCfg(
        sim=SimCfg(num_envs=num_envs, seed=seed, **sim_kwargs),
        randomization=randomization if randomization is not None else RandomizationCfg.nominal(),
        robot=robot if robot is not None else RobotCfg(),
        termination=termination if termination is not None else TerminationCfg(),
    )
    return KiViEnv(cfg)


@pytest.fixture(scope="module")
def env4() -> KiViEnv:
    return make_env(num_envs=4)


def run(env: KiViEnv, steps: int, actions: torch.Tensor | None = None):
    a = torch.zeros(env.num_envs, 12) if actions is None else actions
    out = None
    for _ in range(steps):
        out = env.step(a)
    return out


def test_zero_action_stands_in_every_world(env4):
    env4.reset_all()
    # Settle 2 s: with the paper's soft gains the stance sags ~7 cm and the hind legs splay slowly before resting.
    run(env4, 2 * STEPS_PER_S)
    z0 = env4.base_pos[:, 2].clone()
    q0 = env4.joint_pos.clone()
    z_min, z_max = z0.clone(), z0.clone()
    for _ in range(2 * STEPS_PER_S):  # 2 s of sim time
        _, _, done, _ = env4.step(torch.zeros(4, 12))
        assert not done.any(), "a standing robot must not terminate"
        z_min = torch.minimum(z_min, env4.base_pos[:, 2])
        z_max = torch.maximum(z_max, env4.base_pos[:, 2])
    assert torch.all(z_max - z0 < 0.02) and torch.all(z0 - z_min < 0.02)
    assert torch.all(z0 > 0.2), f"base should stand well above the ground, got {z0}"
    assert torch.all((env4.joint_pos - q0).abs() < 0.05), "joints drift while standing"
    # Kp = 30 N m/rad holds the pose only up to the static deflection tau / Kp under 12 kg (~0.3 rad at the
    # hind knees); a tighter bound on the distance to the default pose would test a stiffer robot than the paper's.
    assert torch.all((env4.joint_pos - env4.default_joint_pos).abs() < 0.35)


def test_zero_gains_collapse():
    env = make_env(
        num_envs=2,
        robot=RobotCfg(kp=0.0, kd=0.0),
        termination=TerminationCfg(
            terminate_on_base_contact=False, terminate_on_thigh_contact=False, max_roll=math.pi, max_pitch=math.pi
        ),
    )
    z_start = env.base_pos[:, 2].clone()
    run(env, STEPS_PER_S)
    assert torch.all(env.base_pos[:, 2] < z_start - 0.1), f"without PD the robot must fall, z={env.base_pos[:, 2]}"


def test_one_joint_action_moves_only_that_joint_in_every_world():
    env = make_env(num_envs=13)  # world j < 12 commands joint j, world 12 is the zero-action reference
    actions = torch.zeros(13, 12)
    actions[torch.arange(12), torch.arange(12)] = 1.0  # +0.25 rad target offset
    run(env, 25, actions)
    delta = (env.joint_pos[:12] - env.joint_pos[12:13]).abs()
    assert torch.equal(delta.argmax(dim=1), torch.arange(12)), f"joint order broken: {delta.argmax(dim=1)}"
    commanded = delta[torch.arange(12), torch.arange(12)]
    assert torch.all(commanded > 0.1)


def test_reset_of_some_worlds_leaves_others_bitwise_untouched():
    rand = RandomizationCfg()  # full randomization: a reset rewrites mass, friction, gains of the reset worlds
    a = make_env(num_envs=4, seed=3, randomization=rand)
    b = make_env(num_envs=4, seed=3, randomization=rand)
    g = torch.Generator().manual_seed(0)
    acts = [0.5 * torch.randn(4, 12, generator=g) for _ in range(30)]
    for t in range(10):
        a.step(acts[t])
        b.step(acts[t])
    b.reset_envs([1, 3])
    assert torch.all(b.episode_length_buf[[1, 3]] == 0) and torch.all(b.episode_length_buf[[0, 2]] == 10)
    for t in range(10, 30):
        a.step(acts[t])
        b.step(acts[t])
    keep = [0, 2]
    assert torch.equal(a._q[keep], b._q[keep])
    assert torch.equal(a._qd[keep], b._qd[keep])
    assert torch.equal(a.torques[keep], b.torques[keep])
    assert not torch.equal(a._q[[1, 3]], b._q[[1, 3]])


def test_torques_follow_the_pd_law_and_limits():
    env = make_env(num_envs=6, seed=1, randomization=RandomizationCfg(), decimation=1)
    g = torch.Generator().manual_seed(1)
    prev = torch.zeros(6, 12)
    for _ in range(5):
        q, qd = env.joint_pos.clone(), env.joint_vel.clone()
        actions = 6.0 * torch.randn(6, 12, generator=g)  # large: many torques saturate
        env.step(actions)
        # decimation 1: the single substep uses a_{t-1} wherever the env's delay is >= 1 substep
        applied = torch.where(env.delay_substeps[:, None] >= 1, prev, actions)
        target = env.default_joint_pos + env.cfg.robot.action_scale * applied
        expected = env.kp * (target - q) - env.kd * qd
        expected = torch.maximum(torch.minimum(expected, env.effort_limits), -env.effort_limits)
        assert torch.allclose(env.torques, expected, atol=1e-4, rtol=1e-5)
        assert torch.all(env.torques.abs() <= env.effort_limits + 1e-6)
        prev = actions
    assert (env.torques.abs() >= env.effort_limits - 1e-4).any(), "test should exercise the clip"


def test_graph_capture_matches_eager():
    graph = make_env(num_envs=3, seed=5, use_graph=True)
    eager = make_env(num_envs=3, seed=5, use_graph=False)
    assert graph.graph is not None and eager.graph is None
    g = torch.Generator().manual_seed(2)
    for _ in range(20):
        a = 0.5 * torch.randn(3, 12, generator=g)
        graph.step(a)
        eager.step(a)
    assert torch.allclose(graph._q, eager._q, atol=1e-5)
    assert torch.allclose(graph._qd, eager._qd, atol=1e-4)


def test_non_finite_state_is_reset_and_counted(env4):
    env4.reset_all()
    run(env4, 5)
    before = int(env4.nan_resets)
    env4._qd[2, 8] = float("nan")
    obs, rew, done, _ = env4.step(torch.zeros(4, 12))
    assert bool(done[2])
    assert int(env4.nan_resets) == before + 1
    for key, value in obs.items():
        assert torch.isfinite(value).all(), key
    assert torch.isfinite(rew).all()
    assert torch.isfinite(env4._q).all() and torch.isfinite(env4._qd).all()


def test_diverged_state_is_terminated_before_it_poisons_rewards(env4):
    env4.reset_all()
    run(env4, 3)
    env4._qd[1, 10] = 1.0e7  # a solver blow-up: finite but absurd
    obs, rew, done, extras = env4.step(torch.zeros(4, 12))
    assert bool(done[1]) and not done[[0, 2, 3]].any()
    assert torch.isfinite(rew).all() and rew.abs().max() < 1.0
    assert env4.joint_vel.abs().max() < 100.0
    assert int(extras["log"]["Episode_Termination/diverged"]) == 1


def test_solver_capacity_overflow_is_counted():
    # A collapsed robot (no PD) lies on the ground with many contacts: 16 constraint rows per world overflow.
    env = make_env(
        num_envs=2,
        njmax=16,
        nconmax=8,
        robot=RobotCfg(kp=0.0, kd=0.0),
        termination=TerminationCfg(
            terminate_on_base_contact=False, terminate_on_thigh_contact=False, max_roll=math.pi, max_pitch=math.pi
        ),
    )
    counts = [int(env.step(torch.zeros(2, 12))[3]["log"]["Solver/overflow_worlds"]) for _ in range(50)]
    assert max(counts) == 2
    healthy = make_env(num_envs=2)
    assert all(int(healthy.step(torch.zeros(2, 12))[3]["log"]["Solver/overflow_worlds"]) == 0 for _ in range(50))


def test_solver_iteration_caps_are_counted_apart_from_capacity_overflows():
    # One solver / line-search iteration does not converge under random actions (10 do, every step): the
    # iteration-cap bits of MuJoCo-Warp's overflow mask are set, which is not a capacity overflow (nothing dropped).
    env = make_env(num_envs=2, solver_iterations=1, ls_iterations=1)
    g = torch.Generator().manual_seed(0)
    logs = [env.step(2.0 * torch.randn(2, 12, generator=g))[3]["log"] for _ in range(30)]
    assert max(int(log["Solver/iteration_limit_worlds"]) for log in logs) == 2
    assert all(int(log["Solver/overflow_worlds"]) == 0 for log in logs)


def test_observation_groups_and_time_outs():
    env = make_env(num_envs=2, termination=TerminationCfg(episode_length_s=0.2))
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 45)
    assert obs["proprio_history"].shape == (2, 10, 45)
    assert obs["critic"].shape == (2, 56)
    assert obs["est_explicit"].shape == (2, 11)
    assert torch.equal(obs["proprio_history"][:, -1], obs["policy"])
    dones = [env.step(torch.zeros(2, 12))[2] for _ in range(10)]
    _, _, done, extras = env.step(torch.zeros(2, 12))
    assert dones[9].all() and extras["time_outs"].dtype == torch.bool
    assert env.max_episode_length == 10


def test_foot_forces_are_in_body_weights_and_clipped(env4):
    """Critic input and estimator target carry foot forces / (m g), clipped to +-foot_force_clip: an impact of
    50 m g must not reach the estimator's loss as 50."""
    env4.reset_all()
    run(env4, 10)
    weight = lite3.lite3_description().total_mass * 9.81
    standing = env4.obs_builder.observations(step=True)["est_explicit"][:, 3:]
    fz = standing.view(-1, 4, 2)[..., 1]
    assert torch.allclose(fz.sum(dim=1), torch.ones(4), atol=0.1), "standing still: the four f_z add up to m g"
    env4.foot_forces[0, 0] = torch.tensor([0.0, 0.0, 50.0 * weight])
    obs = env4.obs_builder.observations(step=True)
    clip = env4.cfg.observations.foot_force_clip
    assert float(obs["est_explicit"][0, 3 + 1]) == pytest.approx(clip)
    assert float(obs["critic"][0, 48 + 1]) == pytest.approx(clip)
    with pytest.raises(ValueError, match="foot_force_clip"):
        from sim.newton_env.config import ObservationCfg

        ObservationCfg(foot_force_clip=0.0)


def test_spawn_heading_range():
    from sim.newton_env import TerrainSceneCfg
    from sim.newton_env.quaternion import roll_pitch_yaw

    cfg = EnvCfg(
        sim=SimCfg(num_envs=3),
        randomization=RandomizationCfg.nominal(),
        terrain=TerrainSceneCfg(spawn_yaw_range=(0.3, 0.3)),
    )
    env = KiViEnv(cfg)
    _, _, yaw = roll_pitch_yaw(env.base_quat)
    assert torch.allclose(yaw, torch.full((3,), 0.3), atol=1e-5)
    with pytest.raises(ValueError, match="spawn_yaw_range"):
        TerrainSceneCfg(spawn_yaw_range=(1.0, -1.0))


def test_reset_pose_puts_the_lowest_foot_on_the_ground():
    """Reset joint angles are the default x [0.5, 1.5]: the base height follows the sampled legs, so the lowest foot
    starts spawn_height_margin above the ground (never inside it: straight legs used to start 9 cm deep and the
    solver's push-out blew worlds up), and no world diverges while they settle."""
    env = make_env(num_envs=16, randomization=RandomizationCfg(init_joint_pos_factor=(0.5, 1.5)))
    margin = env.cfg.robot.spawn_height_margin
    for _ in range(3):
        env.reset_all()
        clearance = env.foot_pos[:, :, 2].amin(dim=1) - lite3.FOOT_RADIUS
        assert torch.allclose(clearance, torch.full_like(clearance, margin), atol=1e-3), clearance
        spread = env.base_pos[:, 2].max() - env.base_pos[:, 2].min()
        assert spread > 0.01, "base heights follow the sampled joint angles"
        _, _, _, extras = run(env, 25)
    assert int(env.nan_resets) == 0


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: SimCfg(num_envs=0), "num_envs"),
        (lambda: SimCfg(device="tpu"), "device"),
        (lambda: SimCfg(physics_dt=-1.0), "physics_dt"),
        (lambda: RobotCfg(usd_path="robots/missing.usd"), "usd_path"),
        (lambda: TerminationCfg(episode_length_s=0), "episode_length_s"),
        (lambda: RandomizationCfg(payload_kg=(3.0, -1.0)), "payload_kg"),
    ],
)
def test_bad_config_names_the_field(make, match):
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        make()


def test_bad_action_shape_is_refused(env4):
    with pytest.raises(ValueError, match="actions must have shape"):
        env4.step(torch.zeros(3, 12))


def test_robot_constants_match_the_env(env4):
    assert env4.layout.joint_names[1:4] == ("FL_HipX", "FL_HipY", "FL_Knee")
    assert len(env4.layout.foot_bodies) == 4
    assert torch.allclose(env4.effort_limits, torch.tensor([24.0, 24.0, 36.0] * 4))
    assert lite3.standing_base_height() == pytest.approx(0.308, abs=0.002)
