"""The env on the generated terrain: robots rest on every terrain type; curriculum levels are logged."""

import numpy as np
import pytest
import torch

from learning.episode_logger import check_log_ranges
from sim import lite3
from sim.newton_env import EnvCfg, KiViEnv, RandomizationCfg, SimCfg, TerrainSceneCfg
from sim.newton_env.sensors import SensorsCfg
from terrains import TERRAIN_TYPES, TerrainCfg, generate_terrain


@pytest.fixture(scope="module")
def terrain_env() -> KiViEnv:
    gen = TerrainCfg(num_rows=2, num_cols=len(TERRAIN_TYPES), tile_size=4.0, border_size=1.0, seed=1)
    terrain = generate_terrain(gen)
    cfg = EnvCfg(
        sim=SimCfg(num_envs=len(TERRAIN_TYPES)),
        terrain=TerrainSceneCfg(kind="generated", generator=gen, max_init_level=1),
        randomization=RandomizationCfg.nominal(),
        sensors=SensorsCfg.clean(),
    )
    return KiViEnv(cfg, terrain=terrain)


def test_robot_rests_on_every_terrain_type(terrain_env):
    env = terrain_env
    types = [env.terrain.tile_type_names[c] for c in env.curriculum.cols.tolist()]
    assert sorted(types) == sorted(TERRAIN_TYPES), "one env per terrain type"
    spawn = env.spawn_pos.clone()
    ground = env.terrain.height_at(spawn[:, 0].numpy(), spawn[:, 1].numpy())
    assert np.allclose(spawn[:, 2].numpy(), ground, atol=1e-4), "spawn z is the surface height"
    for _ in range(75):  # 1.5 s, zero actions
        _, _, done, _ = env.step(torch.zeros(env.num_envs, 12))
        assert not done.any(), f"a robot fell on {[t for t, d in zip(types, done.tolist()) if d]}"
    feet = env.foot_pos.numpy()
    surface = env.terrain.height_at(feet[..., 0], feet[..., 1])
    clearance = feet[..., 2] - surface - lite3.FOOT_RADIUS
    for k, name in enumerate(types):
        assert np.all(np.abs(clearance[k]) < 0.01), f"{name}: feet neither sink nor float, got {clearance[k]}"
        base_above = env.base_pos[k, 2].item() - env.terrain.height_at(
            env.base_pos[k, 0].item(), env.base_pos[k, 1].item()
        )
        assert 0.15 < base_above < 0.35, f"{name}: base height above ground {base_above}"


def test_sensors_see_the_terrain_and_curriculum_is_logged(terrain_env):
    env = terrain_env
    obs = env.get_observations()
    assert obs["depth"].shape == (env.num_envs, 2, 48, 64)
    assert torch.all((obs["depth"] >= 0) & (obs["depth"] <= 1))
    # Standing on flat spawn squares, the scan just below the base reads minus the base height.
    p = env.sensors.scanner.num_base_points
    centre = obs["est_height_scan"][:, p // 2]
    base_h = env.base_pos[:, 2] - torch.as_tensor(
        env.terrain.height_at(env.base_pos[:, 0].numpy(), env.base_pos[:, 1].numpy()), dtype=torch.float32
    )
    assert torch.allclose(centre, -base_h, atol=0.01)
    env.reset_buf[:] = False
    _, _, _, extras = env.step(torch.zeros(env.num_envs, 12))
    log = extras["log"]
    for name in TERRAIN_TYPES:
        assert f"Curriculum/terrain_level_{name}" in log
    assert "Curriculum/terrain_level" in log
    assert int(log["Sensors/depth_reset_overflow"]) == 0, "a few resets fit the depth refill capacity"
    ranges = env.log_value_ranges()  # what the logger checks every iteration
    obstacles = 2 if env.terrain.obstacle_mask.any() else 0  # Obstacles/met_share, Obstacles/collided_share
    obstacles += 2 if env.terrain.tall_obstacle_mask().any() else 0  # Obstacles/tall_met_share, ..._collided_share
    assert set(ranges) <= set(log) and len(ranges) == 6 + 1 + len(set(env.curriculum.type_names)) + 1 + obstacles
    assert ranges["Curriculum/terrain_level"] == (0.0, env.curriculum.num_rows - 1)
    assert ranges["Episode_Termination/diverged"] == (0.0, env.num_envs)
    check_log_ranges([log], ranges)


def test_curriculum_state_round_trips(terrain_env):
    env = terrain_env
    state = env.state_dict()
    levels = env.curriculum.levels.clone()
    env.curriculum.levels.zero_()
    env.load_state_dict(state)
    assert torch.equal(env.curriculum.levels, levels)


def test_directional_tiles_head_along_x_with_forward_commands(terrain_env):
    """On gaps and walls tiles (``TerrainSceneCfg.directional_types``) robots spawn heading +x within
    ``directional_yaw_range``, get forward commands without a lateral part, and a yaw-rate command that steers the
    heading back to +x at every step; the other tiles keep uniform headings and the full command ranges."""
    from sim.newton_env.quaternion import quat_from_yaw, roll_pitch_yaw

    env = terrain_env
    c, t = env.cfg.commands, env.cfg.terrain
    types = [env.terrain.tile_type_names[col] for col in env.curriculum.cols.tolist()]
    directional = torch.tensor([name in ("gaps", "walls") for name in types])
    assert t.directional_types == ("gaps", "walls") and int(directional.sum()) == 2
    other_yaw, other_cmd = [], []
    for _ in range(3):
        env.reset_all()
        _, _, yaw = roll_pitch_yaw(env.base_quat)
        cmd = env.commands
        assert (yaw[directional].abs() <= t.directional_yaw_range[1] + 1e-5).all(), yaw
        vx = cmd[directional, 0]
        forward = (vx >= c.forward_lin_vel_x[0]) & (vx <= c.forward_lin_vel_x[1])
        assert (forward | (vx == 0)).all(), vx  # forward, or one of the standing_share draws
        assert (cmd[directional, 1] == 0).all()
        # heading_share of the draws steer back to +x, the others keep the paper's constant yaw rate of zero
        steered = env.heading_steered[directional]
        steer = (-c.heading_gain * yaw[directional]).clamp(*c.ang_vel_yaw)
        assert torch.allclose(cmd[directional, 2], torch.where(steered, steer, torch.zeros_like(steer)), atol=1e-5)
        other_yaw.append(yaw[~directional])
        other_cmd.append(cmd[~directional])
    # A uniform (not forward, not standing, not aimed-spawn) draw comes in about a fifth of the resets of an env:
    # draw until one shows up (40 resets of the non-directional envs leave a miss at < 1e-10), whatever seed state
    # the tests before this one left behind.
    for _ in range(40):
        full = torch.cat(other_cmd)
        if ((full[:, 0] < 0) | (full[:, 1] != 0)).any():
            break
        env.reset_all()
        other_yaw.append(roll_pitch_yaw(env.base_quat)[2][~directional])
        other_cmd.append(env.commands[~directional])
    other_yaw, other_cmd = torch.cat(other_yaw), torch.cat(other_cmd)
    assert (other_yaw.abs() > 0.5).any(), "the other tiles keep a uniform heading"
    assert ((other_cmd[:, 0] < 0) | (other_cmd[:, 1] != 0)).any(), "the other tiles keep the full command ranges"
    # Turn the directional robots to a heading of 1 rad: the next step's yaw-rate command steers them back
    # (between command resamplings, which come every 10 s).
    # A steered draw's yaw-rate command follows the heading error at every step, an unsteered one keeps its own:
    # make the first directional robot's draw steered and the second's not (the kernel reads the flag each step).
    first, second = torch.nonzero(directional).flatten().tolist()
    env.heading_steered[first], env.heading_steered[second] = True, False
    before = env.commands[directional, 2].clone()
    env.base_quat[directional] = quat_from_yaw(torch.ones(int(directional.sum())))
    env.step(torch.zeros(env.num_envs, 12))
    _, _, yaw = roll_pitch_yaw(env.base_quat)
    assert (yaw[directional] - 1.0).abs().max() < 0.1, yaw
    expected = (-c.heading_gain * yaw).clamp(*c.ang_vel_yaw)
    assert torch.allclose(env.commands[first, 2], expected[first], atol=1e-5)
    assert env.commands[first, 2] < before[0] - 0.3, "turning left must command a turn to the right"
    assert env.commands[second, 2] == before[1], "an unsteered draw keeps its yaw rate"


def test_eval_env_on_curriculum_tiles_keeps_its_constant_command():
    """``make_eval_env(curriculum=True)`` (the training tiles, e.g. for benchmarks/collision_divergence.py) turns
    the directional tiles off: every trial, gaps and walls ones included, keeps the constant command."""
    from evaluation.eval_env import make_eval_env

    terrain = generate_terrain(
        TerrainCfg(num_rows=2, num_cols=len(TERRAIN_TYPES), tile_size=4.0, border_size=1.0, seed=1)
    )
    env = make_eval_env(
        "blind", terrain, num_envs=len(TERRAIN_TYPES), seconds=1.0, command=(0.6, 0.0, 0.0), curriculum=True
    )
    assert env._directional_envs() is None
    env.reset()
    assert not env.aimed_spawn.any(), "an evaluation trial never spawns aimed at an obstacle (it would draw a command)"
    for _ in range(3):
        env.step(torch.zeros(env.num_envs, 12))
        assert torch.equal(env.commands, torch.tensor([[0.6, 0.0, 0.0]]).expand(env.num_envs, 3))


def test_random_initial_episode_lengths_reach_the_episode_kernels(terrain_env):
    """rsl-rl's ``learn(init_at_random_ep_len=True)`` assigns a new ``episode_length_buf``: the env copies it into
    the buffer its kernels read, so the time-outs of the first episodes are spread over the episode length (they
    all landed on the same step when the assignment replaced the tensor)."""
    env = terrain_env
    env.reset_all()
    buf = env.episode_length_buf
    top = env.max_episode_length
    lengths = torch.tensor([top - 1, top - 1, top - 3, 5, 0, 100][: env.num_envs])
    env.episode_length_buf = lengths  # what rsl-rl does (torch.randint_like(..., high=max_episode_length))
    assert env.episode_length_buf is buf and torch.equal(buf, lengths)
    env.reset_buf[:] = False
    _, _, _, extras = env.step(torch.zeros(env.num_envs, 12))
    assert extras["time_outs"].tolist() == [True, True, False, False, False, False][: env.num_envs]
    assert env.episode_length_buf[:2].tolist() == [0, 0] and env.episode_length_buf[2] == top - 2
    env.reset_all()


def test_obstacle_encounters_and_collisions_are_logged(terrain_env):
    """An episode whose base came within ``OBSTACLE_NEAR_M`` of an obstacle counts as having met one, and as having
    collided when a non-foot body touched something there; the shares are logged for the finished episodes."""
    env = terrain_env
    t = env.terrain
    assert env._near_obstacle is not None, "the top level of the test terrain has obstacles"
    env.reset_all()
    i, j = np.argwhere(t.obstacle_mask)[0]
    near_xy = torch.tensor([t.origin[0] + i * t.horizontal_scale, t.origin[1] + j * t.horizontal_scale])
    far_xy = torch.tensor(t.origin, dtype=torch.float32) + 0.01  # the border corner: no obstacle there
    assert not env._near_obstacle[0, 0]
    # env 0 stands at an obstacle with its base body touching; env 1 at it without contact; the others far away
    env.base_pos[:, :2] = far_xy
    env.base_pos[:2, :2] = near_xy
    env._in_contact[:] = False
    env._in_contact[0, env._non_feet[0]] = True
    env._track_obstacles()
    assert env.met_obstacle[:2].all() and not env.met_obstacle[2:].any()
    assert env.hit_obstacle.tolist() == [True] + [False] * (env.num_envs - 1)
    env.reset_buf[:] = False
    env.reset_buf[:4] = True  # four episodes end: two met an obstacle, one collided
    from sim.newton_env.episode_end import COUNT_NAMES

    log = env._episode_log(torch.zeros(len(COUNT_NAMES), dtype=torch.int32))
    assert float(log["Obstacles/met_share"]) == 0.5 and float(log["Obstacles/collided_share"]) == 0.25
    env.reset_all()
    assert not env.met_obstacle.any() and not env.hit_obstacle.any()


def test_aimed_spawns_face_the_nearest_tall_obstacle(terrain_env):
    """``TerrainSceneCfg.aim_share`` of the episodes on non-directional tiles with a tall obstacle spawn facing the
    one nearest the spawn point with a forward first command; ``Terrain.aim_points`` marks those obstacles."""
    from sim.newton_env.quaternion import roll_pitch_yaw

    env = terrain_env
    t, c = env.cfg.terrain, env.cfg.commands
    aims = env.terrain.aim_points()
    for r in range(env.terrain.num_rows):
        for col in range(env.terrain.num_cols):
            tall = [o for o in env.terrain.tile_params[r][col]["obstacles"] if o["tall"]]
            assert np.isnan(aims[r, col]).all() == (not tall)
    assert 0.0 < t.aim_share < 1.0
    aimed_count = 0
    for _ in range(8):
        env.reset_all()
        aim = env.curriculum.spawn_aims()
        eligible = ~torch.isnan(aim[:, 0]) & ~env._directional_envs()
        aimed = env.aimed_spawn
        assert not (aimed & ~eligible).any()
        _, _, yaw = roll_pitch_yaw(env.base_quat)
        to_aim = torch.atan2(aim[:, 1] - env.spawn_pos[:, 1], aim[:, 0] - env.spawn_pos[:, 0])
        err = torch.atan2(torch.sin(yaw - to_aim), torch.cos(yaw - to_aim))
        assert (err[aimed].abs() <= t.aim_yaw_jitter + 1e-4).all(), err[aimed]
        vx = env.commands[aimed, 0]
        assert ((vx >= c.forward_lin_vel_x[0]) & (vx <= c.forward_lin_vel_x[1])).all()
        assert (env.commands[aimed, 1] == 0).all()  # steered or not, the target is the spawn heading: no turn
        assert (env.commands[aimed, 2].abs() <= 1e-5).all(), env.commands[aimed, 2]
        aimed_count += int(aimed.sum())
    assert aimed_count > 0, "no aimed spawn in 8 resets"
