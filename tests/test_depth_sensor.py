"""DepthSensor: 10 Hz schedule, 2-frame buffer (older first), latency, per-env reset, shake, validation."""

import numpy as np
import pytest
import torch

from sim.raycast_depth import (
    DepthCamera,
    DepthCameraCfg,
    DepthDisturbanceCfg,
    DepthSensor,
    DepthSensorCfg,
    LatencyCfg,
    RaycastScene,
    ShakeCfg,
    preprocess_depth_torch,
)

HS = 0.05
N = 3
CAM = DepthCameraCfg(width=16, height=12)


@pytest.fixture(scope="module")
def scene():
    return RaycastScene.from_heightfield(np.zeros((121, 121), np.float32), HS, (-3.0, -3.0), "cpu")


def pose_at(s: int, env_offset: float = 0.0):
    """Base height changes every policy step, so every step renders a distinct image."""
    pos = torch.zeros(N, 3)
    pos[:, 2] = 0.25 + 0.01 * s + env_offset + 0.02 * torch.arange(N)
    quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]] * N)
    return pos, quat


@pytest.fixture(scope="module")
def reference(scene):
    cam = DepthCamera(CAM, scene, N, "cpu")

    def img(s, env_offset=0.0):
        return preprocess_depth_torch(cam.render(*pose_at(s, env_offset)), CAM.near, CAM.far).clone()

    return img


def expected_capture(s, latency, period, start=0):
    """Policy step of the newest frame delivered at step s (None: still the reset frame)."""
    c = s - latency
    if c < start:
        return None
    return (c // period) * period


@pytest.mark.parametrize("latency", [0, 2, 7])
def test_schedule_buffer_and_latency(scene, reference, latency):
    period = 5
    sensor = DepthSensor(DepthSensorCfg(camera=CAM, update_period=period, latency=latency), scene, N, "cpu")
    sensor.reset(None, *pose_at(0, env_offset=0.5))  # reset image: a distinct pose
    reset_img = reference(0, 0.5)
    history = []
    for s in range(23):
        frames = sensor.step(*pose_at(s))
        assert frames.shape == (N, 2, 12, 16)
        newest = expected_capture(s, latency, period)
        older = None if newest is None else expected_capture(newest - period + latency, latency, period)
        exp_new = reset_img if newest is None else reference(newest)
        exp_old = reset_img if older is None or newest is None else reference(older)
        torch.testing.assert_close(frames[:, 1], exp_new, atol=1e-6, rtol=0)
        torch.testing.assert_close(frames[:, 0], exp_old, atol=1e-6, rtol=0)
        history.append(frames.clone())
    assert sensor.step_count == 23
    # frames change only on delivery steps
    for s in range(1, 23):
        changed = not torch.equal(history[s], history[s - 1])
        assert changed == ((s - latency) >= 0 and (s - latency) % period == 0)


def test_reset_refills_only_given_envs(scene, reference):
    sensor = DepthSensor(DepthSensorCfg(camera=CAM, update_period=5), scene, N, "cpu")
    sensor.reset(None, *pose_at(0))
    for s in range(8):
        sensor.step(*pose_at(s))
    before = sensor.frames.clone()
    new_pos, quat = pose_at(8, env_offset=0.3)
    sensor.reset(torch.tensor([1]), new_pos, quat)
    exp = reference(8, 0.3)[1]
    assert torch.equal(sensor.frames[0], before[0]) and torch.equal(sensor.frames[2], before[2])
    torch.testing.assert_close(sensor.frames[1, 0], exp, atol=1e-6, rtol=0)
    torch.testing.assert_close(sensor.frames[1, 1], exp, atol=1e-6, rtol=0)
    # next capture (step 10) is delivered normally for the reset env too
    for s in range(8, 11):
        sensor.step(*pose_at(s))
    torch.testing.assert_close(sensor.frames[:, 1], reference(10), atol=1e-6, rtol=0)
    torch.testing.assert_close(sensor.frames[1, 0], exp, atol=1e-6, rtol=0)
    torch.testing.assert_close(sensor.frames[0, 0], reference(5)[0], atol=1e-6, rtol=0)


def test_random_per_env_latency(scene, reference):
    period = 5
    dist = DepthDisturbanceCfg(latency=LatencyCfg(prob=1.0, max_extra_steps=4))
    sensor = DepthSensor(
        DepthSensorCfg(camera=CAM, update_period=period, latency=1, disturbances=dist, seed=3), scene, N, "cpu"
    )
    sensor.reset(None, *pose_at(0, env_offset=0.5))
    lat = sensor.latency.tolist()
    assert all(1 <= v <= 5 for v in lat)
    reset_img = reference(0, 0.5)
    for s in range(17):
        frames = sensor.step(*pose_at(s))
        for e in range(N):
            newest = expected_capture(s, lat[e], period)
            exp = reset_img[e] if newest is None else reference(newest)[e]
            torch.testing.assert_close(frames[e, 1], exp, atol=1e-6, rtol=0)


def test_shake_changes_image_and_frames_in_unit_range(scene):
    dist = DepthDisturbanceCfg(shake=ShakeCfg(prob=1.0, max_deg=2.0))
    calm = DepthSensor(DepthSensorCfg(camera=CAM), scene, N, "cpu")
    shaky = DepthSensor(DepthSensorCfg(camera=CAM, disturbances=dist), scene, N, "cpu")
    pos, quat = pose_at(0)
    a = calm.reset(None, pos, quat).clone()
    b = shaky.reset(None, pos, quat).clone()
    assert not torch.equal(a, b)
    # a 2 degree shake is a small change: over 30 seeds the mean change is 0.009-0.027 (the max, 0.1-0.3, sits at
    # the pixels near the horizon, where the ground's depth grows fastest with the ray angle)
    assert (a - b).abs().mean() < 0.05
    b = shaky.step(pos, quat)
    assert b.min() >= 0.0 and b.max() <= 1.0


def test_sensor_validation(scene):
    with pytest.raises(ValueError, match="update_period"):
        DepthSensorCfg(update_period=0)
    with pytest.raises(ValueError, match="latency"):
        DepthSensorCfg(latency=-1)
    with pytest.raises(ValueError, match="camera"):
        DepthSensorCfg(camera="d435")
    sensor = DepthSensor(DepthSensorCfg(camera=CAM), scene, N, "cpu")
    with pytest.raises(ValueError, match="base_pos"):
        sensor.reset(None, torch.zeros(N + 1, 3), torch.zeros(N, 4))
    with pytest.raises(ValueError, match="env_ids"):
        sensor.reset(torch.zeros(2, 2), *pose_at(0))


def _poses(n, heights):
    pos = torch.zeros(n, 3)
    pos[:, 2] = torch.as_tensor(heights, dtype=torch.float32)
    return pos, torch.tensor([[0.0, 0.0, 0.0, 1.0]] * n)


@pytest.mark.parametrize("capacity", [2, 8])
def test_masked_refill_compact_matches_full_and_counts_overflow(scene, capacity):
    """reset_masked(compact=True) refills the first `capacity` masked envs exactly like the full path, leaves
    the others (unmasked, and masked beyond the capacity) bitwise untouched, and counts the overflow."""
    n = 8
    cfg = DepthSensorCfg(camera=CAM, latency=3, reset_capacity=capacity)
    full, compact = (DepthSensor(cfg, scene, n, "cpu") for _ in range(2))
    old = _poses(n, 0.25 + 0.01 * torch.arange(n))
    for s in (full, compact):
        s.reset(None, *old)
        for _ in range(3):
            s.step(*old)
    before = compact.frames.clone(), compact.ring.clone()
    mask = torch.tensor([0, 1, 0, 1, 1, 0, 0, 1], dtype=torch.bool)  # envs 1, 3, 4, 7
    new = _poses(n, 0.45 + 0.01 * torch.arange(n))
    full.reset_masked(mask, *new)
    compact.reset_masked(mask, *new, compact=True)
    refilled = mask & (torch.cumsum(mask, 0) <= capacity)  # capacity 2: envs 1, 3
    assert int(compact.reset_overflow) == int(mask.sum()) - int(refilled.sum())
    assert torch.equal(compact.frames[refilled], full.frames[refilled])
    assert torch.equal(compact.ring[:, refilled], full.ring[:, refilled])
    assert torch.equal(compact.frames[~refilled], before[0][~refilled])
    assert torch.equal(compact.ring[:, ~refilled], before[1][:, ~refilled])
    assert not torch.equal(compact.frames[refilled], before[0][refilled]), "refilled envs see the new pose"


def test_reset_capacity_default_and_validation(scene):
    assert DepthSensor(DepthSensorCfg(camera=CAM), scene, 8, "cpu").reset_capacity == 8
    with pytest.raises(ValueError, match="reset_capacity"):
        DepthSensorCfg(reset_capacity=0)


@pytest.mark.parametrize("value", ["near", "far"])
def test_blind_episodes_block_every_frame_until_the_next_reset(scene, reference, value):
    from sim.raycast_depth.disturbances import FullBlockCfg

    n = 64
    cfg = DepthSensorCfg(
        camera=CAM,
        update_period=2,
        disturbances=DepthDisturbanceCfg(full_block=FullBlockCfg(episode_share=0.5, value=value)),
    )
    sensor = DepthSensor(cfg, scene, n, "cpu")
    pos = torch.zeros(n, 3)
    pos[:, 2] = 0.3
    quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]] * n)
    blocked = 0.0 if value == "near" else 1.0
    sensor.reset_masked(torch.ones(n, dtype=torch.bool), pos, quat)
    blind = sensor.blind.clone()
    assert 10 < int(blind.sum()) < 54  # about half of the episodes
    for s in range(7):
        pos[:, 2] = 0.3 + 0.01 * s
        frames = sensor.step(pos, quat)
        assert (frames[blind] == blocked).all()
        assert (frames[~blind] != blocked).any(dim=(1, 2, 3)).all()  # the others see the ground
    # a reset redraws the envs it restarts and leaves the others as they were
    restart = torch.arange(n) < n // 2
    sensor.reset_masked(restart, pos, quat, compact=True)
    assert torch.equal(sensor.blind[~restart], blind[~restart])
    assert not torch.equal(sensor.blind[restart], blind[restart])
    sensor.step(pos, quat)
    assert (sensor.frames[sensor.blind] == blocked).all()
    sensor.reset(torch.arange(n), pos, quat)
    assert (sensor.frames[sensor.blind] == blocked).all() and (sensor.frames[~sensor.blind] != blocked).any()


def test_blind_episodes_are_off_by_default_and_on_in_training():
    from sim.raycast_depth.disturbances import FullBlockCfg

    assert DepthDisturbanceCfg().full_block.episode_share == 0.0
    assert 0.0 < DepthDisturbanceCfg.train().full_block.episode_share < 0.2
    with pytest.raises(ValueError, match="episode_share"):
        FullBlockCfg(episode_share=1.5)
