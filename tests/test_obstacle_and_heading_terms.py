"""The two reward terms this project adds to the paper's table. ``obstacle_approach``: the tall-obstacle distance
field's distances and directions on hand-made masks, the closing speed for walking into, past and away from an
obstacle, the tall footprints of a generated terrain, the env's term and logs at its own state. ``heading_hold``:
the yaw error from each held draw."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from sim.newton_env import EnvCfg, KiViEnv, SimCfg, TerrainSceneCfg
from sim.newton_env.config import CommandsCfg
from sim.newton_env.obstacle_field import TallObstacleField, distance_and_direction
from sim.newton_env.randomization import RandomizationCfg
from sim.newton_env.rewards import REWARD_WEIGHTS, RewardsCfg
from terrains import TerrainCfg, generate_terrain

H = 0.05  # m between samples


def block_terrain(n: int = 61, half: int = 2):
    """A hand-made terrain stand-in: an n x n grid with one tall (2 half + 1)-sample square at its centre."""
    mask = np.zeros((n, n), dtype=bool)
    c = n // 2
    mask[c - half : c + half + 1, c - half : c + half + 1] = True
    return SimpleNamespace(horizontal_scale=H, origin=(0.0, 0.0), tall_obstacle_mask=lambda: mask), c


def test_distance_and_direction_on_a_square():
    t, c = block_terrain()
    f = distance_and_direction(t.tall_obstacle_mask(), H, max_distance=1.0)
    edge = c + 2  # last footprint sample along +x
    assert f[c, c, 0] == 0.0 and f[edge, c, 0] == 0.0
    assert f[edge + 10, c, 0] == pytest.approx(10 * H, abs=1e-5)  # straight out from a face
    assert f[edge + 6, edge + 8, 0] == pytest.approx(np.hypot(6, 8) * H, abs=1e-4)  # off a corner: Euclidean
    assert np.allclose(f[edge + 10, c, 1:], (1.0, 0.0), atol=1e-5)  # away from the face, along +x
    assert np.allclose(f[c, c - 2 - 10, 1:], (0.0, -1.0), atol=1e-5)  # the -y face: along -y
    assert np.allclose(f[edge + 6, edge + 8, 1:], (0.6, 0.8), atol=0.05)  # off the corner: radially
    assert f[0, 0, 0] == 1.0 and np.allclose(f[0, 0, 1:], 0.0)  # capped far away: no direction
    empty = distance_and_direction(np.zeros((5, 5), dtype=bool), H, max_distance=2.0)
    assert np.all(empty[..., 0] == 2.0) and np.all(empty[..., 1:] == 0.0)


def test_approach_costs_walking_into_an_obstacle_only():
    t, c = block_terrain()
    field = TallObstacleField(t, radius=1.0, device="cpu")
    face = (c + 2) * H  # x of the +x face
    at = torch.tensor([[face + 0.5, c * H]] * 4)  # 0.5 m out from the face
    vel = torch.tensor([[-1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [-0.6, 0.8]])  # into, past, away, obliquely into
    approach, distance = field.approach(at, vel)
    assert torch.allclose(distance, torch.full((4,), 0.5), atol=1e-5)
    # max(0, -v . g) x (1 - d / radius): 1 x 0.5, 0, 0, 0.6 x 0.5
    assert torch.allclose(approach, torch.tensor([0.5, 0.0, 0.0, 0.3]), atol=1e-4)
    far, d_far = field.approach(torch.tensor([[face + 1.2, c * H]]), torch.tensor([[-1.0, 0.0]]))
    assert far.item() == 0.0 and d_far.item() == pytest.approx(1.1)  # beyond the radius (capped at radius + 2 H)
    with pytest.raises(ValueError, match="radius"):
        TallObstacleField(t, radius=0.0, device="cpu")


def small_obstacle_terrain(seed: int = 0) -> TerrainCfg:
    return TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0, border_size=1.0, seed=seed)


def test_tall_footprints_of_a_generated_terrain():
    """Every tall obstacle's centre sample is in ``tall_obstacle_mask``, no low one's is, and the mask lies within
    ``obstacle_mask``."""
    terrain = generate_terrain(small_obstacle_terrain())
    tall = terrain.tall_obstacle_mask()
    assert tall.any() and not (tall & ~terrain.obstacle_mask).any()
    obstacles = [o for row in terrain.tile_params for p in row for o in p.get("obstacles", ())]
    assert {o["tall"] for o in obstacles} == {True, False}, "the check needs both kinds on this terrain"
    for o in obstacles:
        i = int(round((o["world_x"] - terrain.origin[0]) / terrain.horizontal_scale))
        j = int(round((o["world_y"] - terrain.origin[1]) / terrain.horizontal_scale))
        assert tall[i, j] == o["tall"], o
    assert (
        not generate_terrain(TerrainCfg(num_rows=2, num_cols=6, tile_size=4.0, obstacle_types=()))
        .tall_obstacle_mask()
        .any()
    )


def make_env(rewards: RewardsCfg | None = None, commands: CommandsCfg | None = None, aim_share: float = 1.0):
    """8 envs on the small obstacle terrain (nominal randomization); ``aim_share`` 1: every episode that can spawns
    facing a tall obstacle."""
    return KiViEnv(
        EnvCfg(
            sim=SimCfg(num_envs=8, seed=0),
            terrain=TerrainSceneCfg(kind="generated", generator=small_obstacle_terrain(), aim_share=aim_share),
            randomization=RandomizationCfg.nominal(),
            rewards=rewards,
            commands=commands if commands is not None else CommandsCfg(),
        )
    )


def step_term(env: KiViEnv, name: str, actions: torch.Tensor):
    """One env step: ``(increment of term name's episode sums (N,), live (N,) bool: not ended, extras)``."""
    before = env.reward_manager.episode_sums[name].clone()
    _, _, done, extras = env.step(actions)
    return env.reward_manager.episode_sums[name] - before, ~done, extras


def test_env_term_and_logs_at_its_own_state():
    """The env's distance is the distance from its base to the nearest tall footprint sample, and its
    ``obstacle_approach`` sum grows by weight x dt x the field's value at its own base position and world velocity;
    the tall-obstacle shares are logged. With the paper's table the term is gone and the shares stay."""
    env = make_env()
    env.reset_all()
    tall = env.terrain.tall_obstacle_mask()
    ii, jj = np.nonzero(tall)
    samples = np.stack([env.terrain.origin[0] + H * ii, env.terrain.origin[1] + H * jj], axis=1)
    weight = REWARD_WEIGHTS["obstacle_approach"] * env.dt
    actions = 0.3 * torch.randn(env.num_envs, 12, generator=torch.Generator().manual_seed(1))
    seen = 0.0
    for _ in range(20):
        got, live, extras = step_term(env, "obstacle_approach", actions)
        expected, _ = env._tall_field.approach(env.base_pos[:, :2], env._qd[:, 0:2])
        assert torch.allclose(got[live], weight * expected[live], atol=1e-6)
        seen += float(expected[live].sum())
    assert seen > 0, "no base closed in on a tall obstacle: the check above compared zeros"
    xy = env.base_pos[:, :2].numpy()
    brute = np.min(np.linalg.norm(xy[:, None, :] - samples[None], axis=2), axis=1)
    cap = env.rewards_cfg.obstacle_radius + 2 * H
    assert np.allclose(env.tall_obstacle_distance.numpy(), np.minimum(brute, cap), atol=0.75 * H)
    assert {"Obstacles/tall_met_share", "Obstacles/tall_collided_share"} <= set(extras["log"])
    assert "Episode_Reward/obstacle_approach" in extras["log"]
    paper = make_env(RewardsCfg.paper())
    paper.reset_all()
    _, _, _, extras = paper.step(actions)
    assert "Episode_Reward/obstacle_approach" not in extras["log"] and "Obstacles/tall_met_share" in extras["log"]


def test_heading_hold_measures_the_yaw_error_from_each_draw():
    """Unsteered draws with a zero yaw rate hold the yaw they were drawn at: ``heading_hold`` grows by weight x dt x
    |wrap(yaw - that yaw)| every step; heading-steered draws hold nothing."""

    def env_with(heading_share: float) -> KiViEnv:
        commands = CommandsCfg(heading_share=heading_share, forward_share=1.0, standing_share=0.0)
        return make_env(commands=commands, aim_share=TerrainSceneCfg().aim_share)

    env = env_with(0.0)
    env.reset_all()
    assert env.heading_held.all() and torch.allclose(env.held_heading, env.base_rpy[:, 2])
    drawn = env.held_heading.clone()
    weight = REWARD_WEIGHTS["heading_hold"] * env.dt
    actions = 0.5 * torch.randn(env.num_envs, 12, generator=torch.Generator().manual_seed(2))
    seen = 0.0
    for _ in range(15):
        got, live, _ = step_term(env, "heading_hold", actions)
        err = torch.remainder(env.base_rpy[:, 2] - drawn + np.pi, 2 * np.pi) - np.pi
        assert torch.allclose(got[live], weight * err[live].abs(), atol=1e-6)
        assert torch.equal(env.held_heading[live], drawn[live])  # no new draw within the 10 s
        seen += float(err[live].abs().sum())
    assert seen > 0, "no base turned: the check above compared zeros"
    steered = env_with(1.0)
    steered.reset_all()
    assert not steered.heading_held.any()
    steered.step(actions)
    assert torch.all(steered.reward_manager.episode_sums["heading_hold"] == 0.0)
