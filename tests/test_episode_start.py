"""The episode-start kernels (sim/newton_env/episode_start.py) against the torch formulas they replace."""

from __future__ import annotations

import math

import pytest
import torch
import warp as wp

from sim import lite3
from sim.newton_env.episode_start import EpisodeStart

N, BODIES = 64, 13
DEFAULT_Q = torch.tensor(lite3.lite3_description().default_joint_pos)
LOWER = torch.full((12,), -1.0)
UPPER = torch.full((12,), 2.0)


def make(directional=None, spread=0.3, seed=0, **overrides):
    wp.init()
    g = torch.Generator().manual_seed(seed)
    bufs = dict(
        joint_q=wp.zeros(N * 19, dtype=float, device="cpu"),
        joint_qd=wp.full(N * 18, 7.0, dtype=float, device="cpu"),
        zeroed=torch.full((5, N, 12), 3.0),
        contact_force=wp.full(N * BODIES, wp.vec3(1.0, 2.0, 3.0), dtype=wp.vec3, device="cpu"),
        episode_length=torch.full((N,), 11, dtype=torch.long),
        spawn_pos=torch.zeros(N, 3),
        commands=torch.full((N, 3), 5.0),
        rpy=torch.zeros(N, 3),
        reset_mask=torch.zeros(N, dtype=torch.bool),
        heading=torch.full((N,), 9.0),
        commanded_disp=torch.zeros(N, 2),
    )
    kw = dict(
        generator=g,
        directional=directional,
        default_q=DEFAULT_Q,
        lower=LOWER,
        upper=UPPER,
        bodies_per_world=BODIES,
        spread=spread,
        yaw_range=(-1.0, 2.0),
        directional_yaw_range=(-0.3, 0.3),
        lift=0.05,
        thigh=lite3.THIGH_LENGTH,
        shank=lite3.SHANK_LENGTH,
        command_low=(-1.0, -0.5, -0.8),
        command_high=(1.5, 0.5, 0.8),
        small_threshold=0.2,
        forward_vx=(0.3, 1.0),
        heading_gain=0.5,
        dt=0.02,
    )
    kw.update(bufs)
    kw.update(overrides)
    return EpisodeStart(**kw), bufs


def test_reset_pose_matches_the_torch_formulas_and_touches_only_the_mask():
    start, b = make()
    mask = torch.arange(N) % 3 == 0
    spawn = torch.randn(N, 3)
    factor = 0.5 + torch.rand(N, 12)
    start.reset_pose(mask, spawn, factor)
    q = wp.to_torch(b["joint_q"]).view(N, 19)
    qd = wp.to_torch(b["joint_qd"]).view(N, 18)
    force = wp.to_torch(b["contact_force"]).view(N, BODIES, 3)
    m = mask
    joints = torch.clamp(DEFAULT_Q * factor, LOWER, UPPER)
    torch.testing.assert_close(q[m, 7:], joints[m])
    legs = joints.view(N, 4, 3)
    drop = lite3.leg_drop(legs[:, :, 1], legs[:, :, 2]).amax(dim=1)
    offset = b["spawn_pos"] - spawn
    assert offset[m, :2].abs().max() <= 0.3 and offset[m, :2].abs().max() > 0.1 and offset[m, 2].abs().max() == 0
    torch.testing.assert_close(q[m, :2], b["spawn_pos"][m, :2])
    torch.testing.assert_close(q[m, 2], spawn[m, 2] + drop[m] + 0.05)
    yaw = 2.0 * torch.atan2(q[m, 5], q[m, 6])
    assert yaw.min() >= -1.0 and yaw.max() <= 2.0 and yaw.std() > 0.5
    assert (q[m, 3:5] == 0).all() and torch.allclose(q[m, 3:7].norm(dim=1), torch.ones(int(m.sum())))
    assert (qd[m] == 0).all() and (b["zeroed"][:, m] == 0).all() and (force[m] == 0).all()
    assert (b["episode_length"][m] == 0).all()
    # Envs outside the mask are untouched; the reset mask is copied.
    assert (q[~m] == 0).all() and (qd[~m] == 7).all() and (b["zeroed"][:, ~m] == 3).all()
    assert (force[~m] == torch.tensor([1.0, 2.0, 3.0])).all() and (b["episode_length"][~m] == 11).all()
    assert (b["spawn_pos"][~m] == 0).all()
    assert torch.equal(b["reset_mask"], mask)


def test_directional_envs_spawn_heading_along_x():
    directional = torch.arange(N) < N // 2
    start, b = make(directional=directional)
    start.reset_pose(torch.ones(N, dtype=torch.bool), torch.zeros(N, 3), torch.ones(N, 12))
    q = wp.to_torch(b["joint_q"]).view(N, 19)
    yaw = 2.0 * torch.atan2(q[:, 5], q[:, 6])
    assert yaw[directional].abs().max() <= 0.3 + 1e-6
    assert yaw[~directional].max() > 0.5


def test_draws_follow_the_torch_generator():
    def pose(seed):
        start, b = make(seed=seed)
        start.reset_pose(torch.ones(N, dtype=torch.bool), torch.zeros(N, 3), torch.ones(N, 12))
        start.resample_commands(torch.ones(N, dtype=torch.bool))
        return wp.to_torch(b["joint_q"]).clone(), b["commands"].clone()

    a, b, c = pose(1), pose(1), pose(2)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0]) and not torch.equal(a[1], c[1])


def test_commands_ranges_small_threshold_and_untouched_envs():
    start, b = make()
    mask = torch.arange(N) % 2 == 0
    start.resample_commands(mask)
    c = b["commands"]
    assert (c[~mask] == 5.0).all()
    cm = c[mask]
    lo, hi = torch.tensor([-1.0, -0.5, -0.8]), torch.tensor([1.5, 0.5, 0.8])
    assert (cm >= lo).all() and (cm <= hi).all()
    speed = cm[:, :2].norm(dim=1)
    assert ((speed == 0) | (speed >= 0.2)).all()
    many, mb = make(seed=3)
    for _ in range(20):  # some draws fall below the threshold and are zeroed
        many.resample_commands(torch.ones(N, dtype=torch.bool))
        if (mb["commands"][:, :2].norm(dim=1) == 0).any():
            break
    else:
        pytest.fail("no command below small_threshold was zeroed in 20 x 64 draws")


def test_directional_commands_are_forward_and_steer_the_heading():
    directional = torch.arange(N) < N // 2
    start, b = make(directional=directional)
    b["rpy"][:, 2] = torch.linspace(-math.pi, math.pi, N)
    mask = torch.arange(N) % 2 == 0
    start.resample_commands(mask)
    c = b["commands"]
    dm = directional & mask
    assert (c[dm, 0] >= 0.3).all() and (c[dm, 0] <= 1.0).all() and (c[dm, 1] == 0).all()
    assert (b["heading"][dm] == 0).all()
    # Steering is a property of a draw (heading_share = 1 here: every directional draw steers to +x); envs not
    # resampled keep their command, directional or not.
    wrap = lambda a: torch.atan2(torch.sin(a), torch.cos(a))  # noqa: E731
    expected = torch.clamp(0.5 * wrap(b["heading"] - b["rpy"][:, 2]), -0.8, 0.8)
    assert start.steered[dm].all() and not start.steered[~directional].any()
    torch.testing.assert_close(c[dm, 2], expected[dm])
    assert (c[~mask] == 5.0).all()


def _draw_many(start, b, rounds=40):
    out, headings = [], []
    for _ in range(rounds):
        start.resample_commands(torch.ones(N, dtype=torch.bool))
        out.append(b["commands"].clone())
        headings.append(b["heading"].clone())
    return torch.cat(out), torch.cat(headings)


def test_heading_commands_forward_and_standing_shares():
    start, b = make(heading_command=True, forward_share=0.6, standing_share=0.1, heading_range=(-math.pi, math.pi))
    b["rpy"][:, 2] = torch.linspace(-3.0, 3.0, N)
    cmd, heading = _draw_many(start, b)
    yaw = b["rpy"][:, 2].repeat(40)
    standing = cmd[:, :2].norm(dim=1) == 0
    forward = (cmd[:, 1] == 0) & (cmd[:, 0] >= 0.3) & (cmd[:, 0] <= 1.0)
    # standing_share of the draws (plus uniform ones below small_threshold), forward_share forward, the rest uniform
    assert 0.1 <= standing.float().mean() <= 0.2, standing.float().mean()
    assert 0.5 <= forward.float().mean() <= 0.75, forward.float().mean()
    assert (cmd[:, 0] < 0).float().mean() > 0.05  # the uniform share keeps backward commands
    # standing draws hold the current heading; the others are uniform over the circle
    held = standing & (heading == yaw)
    assert held.float().mean() >= 0.09
    assert heading[~standing].min() < -2.5 and heading[~standing].max() > 2.5
    # the yaw rate steers to the target heading (standing ones: error 0)
    wrap = torch.atan2(torch.sin(heading - yaw), torch.cos(heading - yaw))
    torch.testing.assert_close(cmd[:, 2], (0.5 * wrap).clamp(-0.8, 0.8))
    assert (cmd[held, 2].abs() < 1e-6).all()


def test_commanded_displacement_integrates_the_commands_in_the_world_frame():
    start, b = make()
    b["rpy"][:, 2] = torch.linspace(-3.0, 3.0, N)
    b["commands"][:] = torch.tensor([0.8, -0.3, 0.0])
    none = torch.zeros(N, dtype=torch.bool)
    start.resample_commands(none)  # outside a policy step (integrate=False): nothing is added
    assert (b["commanded_disp"] == 0).all()
    for _ in range(5):
        start.resample_commands(none, integrate=True)  # no new command: only the integration runs
    yaw = b["rpy"][:, 2]
    world = torch.stack([0.8 * torch.cos(yaw) + 0.3 * torch.sin(yaw), 0.8 * torch.sin(yaw) - 0.3 * torch.cos(yaw)], 1)
    torch.testing.assert_close(b["commanded_disp"], 5 * 0.02 * world)
    # an env that just started an episode (its reset mask set) starts from zero
    b["reset_mask"][:3] = True
    start.resample_commands(none, integrate=True)
    assert (b["commanded_disp"][:3] == 0).all() and (b["commanded_disp"][3:] != 0).all()


def test_bad_buffer_shape_is_refused():
    with pytest.raises(ValueError, match="zeroed must be a contiguous"):
        make(zeroed=torch.zeros(5, N, 11))


def test_aimed_spawns_face_their_obstacle_and_start_with_a_forward_command():
    directional = torch.arange(N) < 8
    aimed = torch.zeros(N, dtype=torch.bool)
    jitter = math.radians(5.0)
    start, b = make(
        directional=directional,
        aim_share=0.5,
        aim_yaw_jitter=jitter,
        aimed=aimed,
        heading_command=True,
        heading_share=0.5,
        forward_share=0.0,
        standing_share=0.5,
    )
    spawn = torch.zeros(N, 3)
    aim = torch.stack([torch.cos(torch.linspace(0, 6, N)), torch.sin(torch.linspace(0, 6, N))], 1) * 2.0
    aim[16:24] = float("nan")  # tiles without a tall obstacle
    everyone = torch.ones(N, dtype=torch.bool)
    shares = []
    for _ in range(10):
        start.reset_pose(everyone, spawn, torch.ones(N, 12), aim)
        q = wp.to_torch(b["joint_q"]).view(N, 19)
        yaw = 2.0 * torch.atan2(q[:, 5], q[:, 6])
        b["rpy"][:, 2] = yaw
        start.resample_commands(everyone)
        assert not aimed[directional].any() and not aimed[16:24].any()
        p = b["spawn_pos"][:, :2]
        to_aim = torch.atan2(aim[:, 1] - p[:, 1], aim[:, 0] - p[:, 0])
        err = torch.atan2(torch.sin(yaw - to_aim), torch.cos(yaw - to_aim))
        assert (err[aimed].abs() <= jitter + 1e-5).all()
        assert (err[~aimed & ~directional].abs() > jitter).any()  # the others keep a uniform heading
        c = b["commands"]
        # the first command after an aimed spawn is forward (never standing, despite standing_share = 0.5),
        # its target the spawn heading
        assert (c[aimed, 0] >= 0.3).all() and (c[aimed, 1] == 0).all()
        torch.testing.assert_close(b["heading"][aimed], yaw[aimed])
        assert (c[aimed, 2].abs() < 1e-5).all()
        shares.append(aimed[24:].float().mean())
    assert 0.35 < float(torch.stack(shares).mean()) < 0.65
    # the next draw of the same episodes (no reset) follows the usual distribution: some stand
    b["reset_mask"][:] = False
    stood = 0
    for _ in range(5):
        start.resample_commands(everyone)
        stood += int((b["commands"][aimed, :2].norm(dim=1) == 0).sum())
    assert stood > 0
