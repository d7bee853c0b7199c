"""Depth camera: analytic flat ground and box, backend agreement, wp.Tape gradient, input validation."""

import math

import numpy as np
import pytest
import torch
import warp as wp

from sim.raycast_depth import DepthCamera, DepthCameraCfg, RaycastScene

DEV = "cpu"
HS = 0.05


def flat_scene(z=0.0, nx=201, ny=201):
    """10 m x 10 m flat ground centred on the origin (wider than any 3 m ray reaches)."""
    return RaycastScene.from_heightfield(np.full((nx, ny), z, np.float32), HS, (-5.0, -5.0), DEV)


def poses(n, x=0.0, y=0.0, z=0.3, yaw=0.0):
    pos = torch.tensor([[x, y, z]] * n, dtype=torch.float32)
    quat = torch.tensor([[0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)]] * n, dtype=torch.float32)
    return pos, quat


def analytic_flat(cfg: DepthCameraCfg, cam_h: float) -> np.ndarray:
    """z-depth of every pixel for a camera at height cam_h over z=0, pitched down by cfg.pitch_deg, no roll."""
    a = math.radians(cfg.pitch_deg)
    dirs = cfg.pixel_directions()  # (H, W, 3), forward 1
    b = dirs[..., 2]
    down = math.sin(a) - b * math.cos(a)  # -(world z component of the ray)
    with np.errstate(divide="ignore"):
        t = np.where(down > 0, cam_h / down, np.inf)
    return np.where(t < cfg.far, np.where(t < cfg.near, cfg.near_value, t), cfg.far), down


@pytest.mark.parametrize("backend", ["heightfield", "mesh"])
@pytest.mark.parametrize("pitch", [30.0, 10.0])
def test_flat_ground_matches_analytic(backend, pitch):
    cfg = DepthCameraCfg(backend=backend, pitch_deg=pitch, far=3.0)
    scene = flat_scene()
    cam = DepthCamera(cfg, scene, 4, DEV)
    base_z = np.array([0.3, 0.25, 0.4, 0.35])
    pos, quat = poses(4, yaw=0.7)
    pos[:, 2] = torch.tensor(base_z, dtype=torch.float32)
    depth = cam.render(pos, quat).numpy()
    assert depth.shape == (4, 48, 64)
    for e in range(4):
        expected, down = analytic_flat(cfg, base_z[e] + cfg.pos_offset[2])
        np.testing.assert_allclose(depth[e], expected, atol=1e-4, rtol=0)
        # rays at or above the horizon return far
        assert np.all(depth[e][down <= 0] == cfg.far)
    if pitch == 10.0:  # horizon inside the image
        assert (down <= 0).any() and (down > 0).any()


@pytest.mark.parametrize("backend", ["heightfield", "mesh"])
def test_box_appears_at_right_pixels_and_depth(backend):
    # 0.5 m tall box, x in [1.0, 1.3], y in [-0.3, 0.3] baked into flat ground; its front face is the one-cell
    # ramp x in [0.95, 1.0] of the piecewise-linear surface.
    h = np.zeros((161, 161), np.float32)
    x = -4.0 + HS * np.arange(161)
    y = -4.0 + HS * np.arange(161)
    box = (x[:, None] >= 1.0 - 1e-6) & (x[:, None] <= 1.3 + 1e-6) & (np.abs(y[None, :]) <= 0.3 + 1e-6)
    h[box] = 0.5
    scene = RaycastScene.from_heightfield(h, HS, (-4.0, -4.0), DEV)
    cfg = DepthCameraCfg(backend=backend, pitch_deg=0.0, far=3.0)
    cam = DepthCamera(cfg, scene, 2, DEV)
    pos, quat = poses(2, z=0.26)  # camera at (0.29, 0, 0.30)
    depth = cam.render(pos, quat).numpy()[0]
    d = cfg.pixel_directions()
    a, b = d[..., 1], d[..., 2]
    t_face = (0.30 + 10.0 * (0.95 - 0.29)) / (10.0 - b)  # ray meets z = 10 (x - 0.95)
    z_face, y_face = 0.30 + b * t_face, a * t_face
    on_face = (z_face < 0.5 - 0.02) & (z_face > 0.02) & (np.abs(y_face) < 0.3 - 0.02)
    miss = np.abs(y_face) > 0.3 + 0.06  # passes beside the box
    assert on_face.sum() > 100
    np.testing.assert_allclose(depth[on_face], t_face[on_face], atol=1e-4, rtol=0)
    ground_t = np.where(b < 0, 0.30 / np.maximum(-b, 1e-9), np.inf)
    expected_miss = np.where(ground_t < cfg.far, ground_t, cfg.far)
    np.testing.assert_allclose(depth[miss], expected_miss[miss], atol=1e-4, rtol=0)
    # the box occupies the central columns: the centre pixel sees it at 0.69 m
    assert abs(depth[24, 32] - (0.98 - 0.29)) < 1e-3


def rough_stairs_box_scene(seed=0):
    rng = np.random.default_rng(seed)
    nx, ny = 121, 81
    h = rng.uniform(0.0, 0.08, (nx, ny)).astype(np.float32)  # rough
    h[60:, :] += (0.12 * ((np.arange(nx - 60) * HS) // 0.3))[:, None].astype(np.float32)  # stairs up in +x
    h[30:40, 10:30] += 0.45  # box
    h[20:24, 40:70] -= 0.3  # gap
    return RaycastScene.from_heightfield(h, HS, (-2.0, -2.0), DEV, block_size=4)


def test_backends_agree_on_stairs_rough_box():
    scene = rough_stairs_box_scene()
    n = 8
    g = torch.Generator().manual_seed(0)
    pos = torch.stack(
        [torch.rand(n, generator=g) * 3.5 - 1.5, torch.rand(n, generator=g) * 2.0 - 1.0, torch.full((n,), 0.0)], 1
    )
    pos[:, 2] = torch.from_numpy(scene.height_at(pos[:, 0].numpy(), pos[:, 1].numpy()).astype(np.float32)) + 0.3
    # random yaw plus some roll / pitch of the base
    ang = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([0.4, 0.4, 6.28])
    half = 0.5 * ang
    cr, sr, cp, sp, cy, sy = (
        half[:, 0].cos(),
        half[:, 0].sin(),
        half[:, 1].cos(),
        half[:, 1].sin(),
        half[:, 2].cos(),
        half[:, 2].sin(),
    )
    quat = torch.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        1,
    )
    out = {}
    for backend in ("heightfield", "mesh"):
        cam = DepthCamera(DepthCameraCfg(backend=backend, far=3.0), scene, n, DEV)
        out[backend] = cam.render(pos, quat).clone()
    diff = (out["heightfield"] - out["mesh"]).abs()
    hits = out["mesh"] < 3.0
    assert hits.float().mean() > 0.5  # the scene is actually seen
    assert diff.max().item() < 1e-4, f"max diff {diff.max().item()} at {int((diff >= 1e-4).sum())} pixels"


def test_partial_render_writes_only_env_ids():
    scene = flat_scene()
    cam = DepthCamera(DepthCameraCfg(), scene, 3, DEV)
    pos, quat = poses(3)
    full = cam.render(pos, quat).clone()
    pos2 = pos.clone()
    pos2[:, 2] = 0.5
    part = cam.render(pos2, quat, env_ids=torch.tensor([1])).clone()
    assert torch.equal(part[0], full[0]) and torch.equal(part[2], full[2])
    assert not torch.equal(part[1], full[1])


def test_tape_gradient_of_mean_depth_wrt_camera_height():
    """d mean(depth) / d h on a flat plane, analytic: per hit pixel 1 / (sin a - b cos a), 0 at far."""
    cfg = DepthCameraCfg(pitch_deg=30.0, far=3.0)
    scene = flat_scene()
    n = 2
    cam = DepthCamera(cfg, scene, n, DEV)
    base_z = np.array([0.3, 0.45], np.float32)
    pos_np = np.zeros((n, 3), np.float32)
    pos_np[:, 2] = base_z
    quat_np = np.tile(np.array([0, 0, 0, 1], np.float32), (n, 1))

    def run(p_np, tape=None):
        pos = wp.array(p_np, dtype=wp.vec3, device=DEV, requires_grad=True)
        quat = wp.array(quat_np, dtype=wp.quat, device=DEV)
        depth = wp.zeros((n, cfg.height, cfg.width), dtype=float, device=DEV, requires_grad=True)
        if tape is None:
            cam.launch(pos, quat, depth)
        else:
            with tape:
                cam.launch(pos, quat, depth)
        return pos, depth

    tape = wp.Tape()
    pos, depth = run(pos_np, tape)
    numel = n * cfg.height * cfg.width
    tape.backward(grads={depth: wp.full(depth.shape, 1.0 / numel, dtype=float, device=DEV)})
    grad = pos.grad.numpy()
    a = math.radians(cfg.pitch_deg)
    b = cfg.pixel_directions()[..., 2]
    down = math.sin(a) - b * math.cos(a)
    for e in range(n):
        h = base_z[e] + cfg.pos_offset[2]
        hit = (down > 0) & (h / np.maximum(down, 1e-9) < cfg.far)
        analytic = np.where(hit, 1.0 / np.maximum(down, 1e-9), 0.0).sum() / numel
        assert analytic > 0
        np.testing.assert_allclose(grad[e, 2], analytic, rtol=1e-4)
        # finite difference (pixels stay away from the far clip for this small step)
        eps = 1e-3
        p_hi, p_lo = pos_np.copy(), pos_np.copy()
        p_hi[e, 2] += eps
        p_lo[e, 2] -= eps
        fd = (run(p_hi)[1].numpy().sum() - run(p_lo)[1].numpy().sum()) / (2 * eps) / numel
        np.testing.assert_allclose(fd, analytic, rtol=0.02)
    # x / y moves do not change depth on a flat plane
    np.testing.assert_allclose(grad[:, :2], 0.0, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"width": 0}, "width"),
        ({"height": -3}, "height"),
        ({"backend": "optix"}, "backend"),
        ({"near": 0.0}, "near"),
        ({"far": 0.05}, "far"),
        ({"hfov_deg": float("nan")}, "hfov_deg"),
        ({"pos_offset": (0.1, 0.2)}, "pos_offset"),
        ({"near_mode": "clip"}, "near_mode"),
    ],
)
def test_bad_camera_cfg_raises(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DepthCameraCfg(**kwargs)


def test_bad_scene_and_inputs_raise():
    with pytest.raises(ValueError, match="heights"):
        RaycastScene.from_heightfield(np.zeros((4,), np.float32), HS, (0, 0), DEV)
    bad = np.zeros((4, 4), np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="heights"):
        RaycastScene.from_heightfield(bad, HS, (0, 0), DEV)
    with pytest.raises(ValueError, match="horizontal_scale"):
        RaycastScene.from_heightfield(np.zeros((4, 4)), 0.0, (0, 0), DEV)
    with pytest.raises(ValueError, match="origin"):
        RaycastScene.from_heightfield(np.zeros((4, 4)), HS, (0, float("inf")), DEV)
    with pytest.raises(ValueError, match="terrain has no attribute 'heights'"):
        RaycastScene.from_terrain(object(), DEV)
    scene = flat_scene()
    with pytest.raises(ValueError, match="num_envs"):
        DepthCamera(DepthCameraCfg(), scene, 0, DEV)
    cam = DepthCamera(DepthCameraCfg(), scene, 2, DEV)
    pos, quat = poses(2)
    with pytest.raises(ValueError, match="base_pos"):
        cam.render(pos[:, :2], quat)
    with pytest.raises(ValueError, match="base_quat"):
        cam.render(pos, quat[:1])


def test_from_terrain_and_update_heights_refit():
    class T:  # duck-typed terrains.Terrain
        heights = np.zeros((41, 41), np.float32)
        horizontal_scale = HS
        origin = (-1.0, -1.0)

    scene = RaycastScene.from_terrain(T(), DEV)
    assert scene.size == (2.0, 2.0)
    pos, quat = poses(1)
    cams = [DepthCamera(DepthCameraCfg(backend=b), scene, 1, DEV) for b in ("heightfield", "mesh")]
    before = [c.render(pos, quat).clone() for c in cams]
    scene.update_heights(np.full((41, 41), 0.1, np.float32))  # ground 0.1 m higher -> rays shorter
    after = [c.render(pos, quat).clone() for c in cams]
    for b, a in zip(before, after):
        hit = b < 2.0
        assert (a[hit] < b[hit] - 1e-3).all()
    assert torch.allclose(after[0], after[1], atol=1e-4)
