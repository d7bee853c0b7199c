"""The commands and the curriculum together are fair: a robot that follows its commands exactly is promoted far more
often than demoted on every terrain type, and one that stands still is demoted.

The robot is scripted (its base moves and turns exactly as commanded, no physics): the test drives the env's own
command kernel (``EpisodeStart.resample_commands``: draws, heading steering, the commanded displacement) on the
default ``CommandsCfg`` and the curriculum's own rule (``TerrainCurriculum.update_masked``) for whole episodes.
"""

from __future__ import annotations

import math

import torch
import warp as wp

from sim import lite3
from sim.newton_env.config import CommandsCfg, TerminationCfg
from sim.newton_env.episode_start import EpisodeStart
from terrains import TERRAIN_TYPES, TerrainCfg, TerrainCurriculum, generate_terrain

N = 240  # 40 envs per terrain type
DT = 0.02
TILE = 8.0  # the default tile: promotion needs 4 m from the spawn point


def _episode_start(commands_cfg: CommandsCfg, directional: torch.Tensor, seed: int) -> tuple[EpisodeStart, dict]:
    wp.init()
    c = commands_cfg
    bufs = dict(
        episode_length=torch.zeros(N, dtype=torch.long),
        spawn_pos=torch.zeros(N, 3),
        commands=torch.zeros(N, 3),
        rpy=torch.zeros(N, 3),
        reset_mask=torch.ones(N, dtype=torch.bool),
        heading=torch.zeros(N),
        commanded_disp=torch.zeros(N, 2),
    )
    start = EpisodeStart(
        generator=torch.Generator().manual_seed(seed),
        directional=directional,
        default_q=torch.tensor(lite3.lite3_description().default_joint_pos),
        lower=torch.full((12,), -3.0),
        upper=torch.full((12,), 3.0),
        joint_q=wp.zeros(N * 19, dtype=float, device="cpu"),
        joint_qd=wp.zeros(N * 18, dtype=float, device="cpu"),
        zeroed=torch.zeros(1, N, 12),
        contact_force=wp.zeros(N, dtype=wp.vec3, device="cpu"),
        bodies_per_world=1,
        spread=0.0,
        yaw_range=(-math.pi, math.pi),
        directional_yaw_range=(-0.3, 0.3),
        lift=0.05,
        thigh=lite3.THIGH_LENGTH,
        shank=lite3.SHANK_LENGTH,
        command_low=(c.lin_vel_x[0], c.lin_vel_y[0], c.ang_vel_yaw[0]),
        command_high=(c.lin_vel_x[1], c.lin_vel_y[1], c.ang_vel_yaw[1]),
        small_threshold=c.small_command_threshold,
        forward_vx=c.forward_lin_vel_x,
        heading_gain=c.heading_gain,
        dt=DT,
        heading_range=c.heading_range,
        forward_share=c.forward_share,
        standing_share=c.standing_share,
        heading_command=c.heading_command,
        heading_share=c.heading_share,
        **bufs,
    )
    return start, bufs


def _run_episodes(commands_cfg: CommandsCfg, follows: bool, episodes: int = 2, seed: int = 0):
    """Promotions and demotions per terrain type of scripted robots over ``episodes`` 20 s episodes."""
    terrain = generate_terrain(
        TerrainCfg(num_rows=3, num_cols=len(TERRAIN_TYPES), tile_size=TILE, border_size=1.0, obstacle_types=(), seed=1)
    )
    cur = TerrainCurriculum(terrain, num_envs=N, device="cpu", seed=seed, max_init_level=1)
    cur.levels.fill_(1)
    directional = torch.isin(cur.env_type_ids, torch.tensor([TERRAIN_TYPES.index(t) for t in ("gaps", "walls")]))
    start, b = _episode_start(commands_cfg, directional, seed)
    steps = int(math.ceil(TerminationCfg().episode_length_s / DT))
    resample = int(round(commands_cfg.resample_time_s / DT))
    up = torch.zeros(len(TERRAIN_TYPES))
    down = torch.zeros(len(TERRAIN_TYPES))
    gen = torch.Generator().manual_seed(seed + 1)
    for _ in range(episodes):
        pos = torch.zeros(N, 2)
        b["rpy"][:, 2] = torch.where(directional, 0.0, (torch.rand(N, generator=gen) * 2 - 1) * math.pi)
        b["reset_mask"].fill_(True)
        start.resample_commands(torch.ones(N, dtype=torch.bool))
        b["reset_mask"].fill_(False)
        for k in range(1, steps + 1):
            if follows:  # the base moves and turns exactly as commanded during this step
                yaw = b["rpy"][:, 2]
                vx, vy, wz = b["commands"].unbind(1)
                pos += DT * torch.stack(
                    [vx * torch.cos(yaw) - vy * torch.sin(yaw), vx * torch.sin(yaw) + vy * torch.cos(yaw)], 1
                )
                b["rpy"][:, 2] = torch.atan2(torch.sin(yaw + DT * wz), torch.cos(yaw + DT * wz))
            start.resample_commands(torch.full((N,), k % resample == 0), integrate=True)
        before = cur.levels.clone()
        cur.update_masked(torch.ones(N, dtype=torch.bool), pos.norm(dim=1), b["commanded_disp"].norm(dim=1))
        moved = cur.levels - before
        up += torch.zeros(len(TERRAIN_TYPES)).index_add_(0, cur.env_type_ids, (moved > 0).float())
        down += torch.zeros(len(TERRAIN_TYPES)).index_add_(0, cur.env_type_ids, (moved < 0).float())
        cur.levels.fill_(1)
    return up, down, episodes * N / len(TERRAIN_TYPES)


def test_a_robot_that_follows_its_commands_is_promoted_on_every_terrain_type():
    up, down, per_type = _run_episodes(CommandsCfg(), follows=True)
    for k, name in enumerate(TERRAIN_TYPES):
        # the tracking is exact, so never demoted; promoted in most episodes (all but slow or standing commands)
        assert down[k] == 0, (name, down[k])
        assert up[k] >= 0.6 * per_type, (name, up[k], per_type)


def test_a_robot_that_stands_still_is_demoted():
    up, down, per_type = _run_episodes(CommandsCfg(), follows=False)
    assert up.sum() == 0
    for k, name in enumerate(TERRAIN_TYPES):
        # every episode but those whose commands asked for (almost) nothing
        assert down[k] >= 0.85 * per_type, (name, down[k], per_type)


def test_the_former_random_commands_were_unfair_to_a_perfect_tracker():
    # Uniform commands with a uniform yaw rate (the former defaults): the same perfect tracker is promoted in
    # far fewer episodes on the non-directional types (about 40 % against 87 %). This is why the defaults changed.
    old = CommandsCfg(heading_command=False, forward_share=0.0, standing_share=0.0)
    up_old, _, per_type = _run_episodes(old, follows=True)
    up_new, _, _ = _run_episodes(CommandsCfg(), follows=True)
    for name in ("stairs", "platforms", "rough", "slope"):
        k = TERRAIN_TYPES.index(name)
        assert up_old[k] <= 0.6 * per_type and up_new[k] >= up_old[k] + 0.2 * per_type, (name, up_old[k], up_new[k])


def test_a_share_of_draws_keeps_the_papers_constant_command():
    # heading_share of the draws are steered to a target heading; the others keep a constant yaw rate, zero on the
    # forward draws: the test command [vx, 0, 0] that the policy must track without steering (with every draw
    # steered, a policy learned a yaw bias that the steering hid)
    c = CommandsCfg()
    start, b = _episode_start(c, torch.zeros(N, dtype=torch.bool), seed=3)
    b["rpy"][:, 2] = torch.linspace(-3.0, 3.0, N)
    start.resample_commands(torch.ones(N, dtype=torch.bool))
    steered = start.steered.clone()
    share = steered.float().mean().item()
    assert abs(share - c.heading_share) < 0.12, share
    first = b["commands"].clone()
    forward = ~steered & (first[:, 0] >= c.forward_lin_vel_x[0]) & (first[:, 1] == 0.0)
    assert forward.sum() >= 0.25 * N
    assert torch.all(first[forward, 2] == 0.0)
    b["rpy"][:, 2] += 0.4  # the robots turned; steered yaw rates follow the heading error, the others do not
    start.resample_commands(torch.zeros(N, dtype=torch.bool), integrate=True)
    assert torch.equal(b["commands"][~steered], first[~steered])
    err = b["heading"] - b["rpy"][:, 2]
    expected = (c.heading_gain * torch.atan2(torch.sin(err), torch.cos(err))).clamp(*c.ang_vel_yaw)
    torch.testing.assert_close(b["commands"][steered, 2], expected[steered])
    assert not torch.equal(b["commands"][steered, 2], first[steered, 2])
    all_steered, b1 = _episode_start(CommandsCfg(heading_share=1.0), torch.zeros(N, dtype=torch.bool), seed=3)
    all_steered.resample_commands(torch.ones(N, dtype=torch.bool))
    assert bool(all_steered.steered.all())
