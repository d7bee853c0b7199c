"""Height scans: exact step heights over stairs, drops over gaps, yaw alignment, clipping, validation."""

import math

import numpy as np
import pytest
import torch

from sim.raycast_depth import HeightScanCfg, HeightScanner, RaycastScene

DEV = "cpu"
HS = 0.05


def stairs_scene(step_h=0.12, tread=0.3):
    """Stairs rising in +x from x = 0: height = step_h * floor(x / tread) (x >= 0), flat (0) for x < 0."""
    nx, ny = 161, 81
    x = -4.0 + HS * np.arange(nx)
    steps = np.where(x >= -1e-6, np.floor((x + 1e-6) / tread), 0.0)
    h = np.repeat((step_h * steps)[:, None], ny, axis=1).astype(np.float32)
    return RaycastScene.from_heightfield(h, HS, (-4.0, -2.0), DEV), step_h, tread


def test_default_layout():
    cfg = HeightScanCfg()
    assert cfg.base_points().shape == (187, 2)
    fp = cfg.foot_points()
    assert fp.shape == (9, 2)
    np.testing.assert_allclose(np.linalg.norm(fp[1:], axis=1), 0.08, atol=1e-6)


def test_flat_ground_base_scan_is_minus_base_height():
    scene = RaycastScene.from_heightfield(np.zeros((61, 61), np.float32), HS, (-1.5, -1.5), DEV)
    sc = HeightScanner(HeightScanCfg(), scene, 3, DEV)
    pos = torch.tensor([[0.0, 0.0, 0.3], [0.2, -0.1, 0.45], [0.0, 0.0, 2.5]])
    quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 3)
    out = sc.base_scan(pos, quat)
    assert out.shape == (3, 187)
    torch.testing.assert_close(out[0], torch.full((187,), -0.3), atol=1e-6, rtol=0)
    torch.testing.assert_close(out[1], torch.full((187,), -0.45), atol=1e-6, rtol=0)
    torch.testing.assert_close(out[2], torch.full((187,), -1.0), atol=0, rtol=0)  # clipped to base_clip lo


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, 2.3])
def test_base_scan_over_stairs_returns_exact_step_heights(yaw):
    scene, step_h, tread = stairs_scene()
    cfg = HeightScanCfg()
    sc = HeightScanner(cfg, scene, 1, DEV)
    base = np.array([0.53, 0.07, 0.6], np.float32)
    pos = torch.tensor(base[None])
    quat = torch.tensor([[0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]])
    out = sc.base_scan(pos, quat)[0].numpy()
    off = cfg.base_points()
    c, s = math.cos(yaw), math.sin(yaw)
    wx = base[0] + c * off[:, 0] - s * off[:, 1]
    # away from the one-cell ramp just before each riser (x in (k tread - 5 cm, k tread)), the surface is the
    # step height
    k = np.floor((wx + 1e-6) / tread)
    frac = wx - k * tread
    interior = frac < tread - HS - 1e-3
    expected = step_h * np.where(wx >= 0, k, 0.0) - base[2]
    assert interior.sum() > 50
    np.testing.assert_allclose(out[interior], expected[interior], atol=1e-5, rtol=0)
    # everywhere (ramps included) it equals the piecewise-linear surface
    wy = base[1] + s * off[:, 0] + c * off[:, 1]
    np.testing.assert_allclose(out, scene.height_at(wx, wy) - base[2], atol=1e-5, rtol=0)
    assert len(np.unique(np.round(out[interior], 4))) >= 4  # several distinct steps are seen


def test_foot_scan_over_gap_shows_drop():
    nx, ny = 81, 81
    h = np.zeros((nx, ny), np.float32)
    h[43:50, :] = -0.4  # 0.4 m deep gap, samples x = -2 + i * 0.05 = 0.15 .. 0.45
    scene = RaycastScene.from_heightfield(h, HS, (-2.0, -2.0), DEV)
    cfg = HeightScanCfg(foot_radius=0.08, foot_ring_points=8)
    sc = HeightScanner(cfg, scene, 2, DEV)
    feet = torch.zeros(2, 4, 3)
    feet[:, :, 0] = torch.tensor([-0.5, -0.5, -0.8, -0.8])  # on solid ground
    feet[:, :, 2] = 0.02
    feet[0, 0] = torch.tensor([0.08, 0.3, 0.02])  # FL at the gap edge: the +x ring point (x=0.16) is over it
    feet[1, 1] = torch.tensor([0.30, -0.3, 0.02])  # FR right above the gap centre
    out = sc.foot_scan(feet).numpy()
    assert out.shape == (2, 4, 9)
    np.testing.assert_allclose(out[0, 1:], -0.02, atol=1e-6)  # other feet: flat, 2 cm above ground
    fl = out[0, 0]
    assert abs(fl[0] - (-0.02)) < 1e-6  # centre (x = 0.08) still on solid ground
    assert abs(fl[1] - (-0.42)) < 1e-6  # ring point +x (x = 0.16): 0.4 m drop
    assert abs(fl[5] - (-0.02)) < 1e-6  # ring point -x (x = 0.00): solid
    np.testing.assert_allclose(out[1, 1], -0.42, atol=1e-6)  # whole ring over the gap floor


def test_foot_scan_yaw_alignment_and_validation():
    h = np.zeros((41, 41), np.float32)
    h[21:, :] = 0.1  # step up for x >= 0.05 (x = -1 + i * 0.05)
    scene = RaycastScene.from_heightfield(h, HS, (-1.0, -1.0), DEV)
    cfg = HeightScanCfg(foot_radius=0.2, foot_ring_points=4)
    sc = HeightScanner(cfg, scene, 1, DEV)
    feet = torch.zeros(1, 4, 3)
    feet[..., 0] = -0.5
    feet[0, 0, 0] = -0.05
    quat = torch.tensor([[0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]])  # yaw 90 deg
    world = sc.foot_scan(feet).clone()
    aligned = sc.foot_scan(feet, quat)
    assert world[0, 0, 1] == pytest.approx(0.1)  # ring point 0 is +x in the world frame: on the step
    assert aligned[0, 0, 1] == pytest.approx(0.0)  # rotated to +y: on the lower level
    assert aligned[0, 0, 4] == pytest.approx(0.1)  # ring point 3 (-y in base) -> +x in world
    with pytest.raises(ValueError, match="foot_pos"):
        sc.foot_scan(torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="base_resolution"):
        HeightScanCfg(base_resolution=0.0)
    with pytest.raises(ValueError, match="base_clip"):
        HeightScanCfg(base_clip=(1.0, -1.0))
    with pytest.raises(ValueError, match="foot_ring_points"):
        HeightScanCfg(foot_ring_points=-1)


def slope_scene(angle_deg=15.0):
    """A plane rising in +x at ``angle_deg``: a scan rotated by the wrong yaw reads other heights."""
    nx, ny = 121, 121
    x = -3.0 + HS * np.arange(nx)
    h = np.repeat((math.tan(math.radians(angle_deg)) * (x + 3.0))[:, None], ny, axis=1).astype(np.float32)
    return RaycastScene.from_heightfield(h, HS, (-3.0, -3.0), DEV)


@pytest.mark.parametrize("scale", [2.0, 0.5, 1.3])
def test_scans_do_not_change_when_the_base_quaternion_is_scaled(scale):
    # A quaternion whose norm drifted from 1 (integration error, a state read from a file) has the same rotation;
    # both scans must give what the unit quaternion gives (yaw 0.7 rad on a 15 degree slope).
    scene = slope_scene()
    sc = HeightScanner(HeightScanCfg(), scene, 2, DEV)
    yaw, roll = 0.7, 0.1
    unit = torch.tensor(
        [
            [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)],
            # yaw then a small roll: a tilted base (q = q_yaw * q_roll)
            [
                math.cos(yaw / 2) * math.sin(roll / 2),
                math.sin(yaw / 2) * math.sin(roll / 2),
                math.sin(yaw / 2) * math.cos(roll / 2),
                math.cos(yaw / 2) * math.cos(roll / 2),
            ],
        ]
    )
    pos = torch.tensor([[0.2, 0.1, 1.4], [-0.3, 0.4, 1.3]])
    feet = pos[:, None, :] + torch.tensor([[0.2, 0.1, -0.3], [0.2, -0.1, -0.3], [-0.2, 0.1, -0.3], [-0.2, -0.1, -0.3]])
    base_ref = sc.base_scan(pos, unit).clone()
    foot_ref = sc.foot_scan(feet, unit).clone()
    base_scaled = sc.base_scan(pos, scale * unit).clone()
    foot_scaled = sc.foot_scan(feet, scale * unit).clone()
    assert base_ref.abs().max() > 0.05  # the slope is seen (heights vary with the pattern's rotation)
    torch.testing.assert_close(base_scaled, base_ref, atol=1e-5, rtol=0)
    torch.testing.assert_close(foot_scaled, foot_ref, atol=1e-5, rtol=0)
