"""The depth kernel's path (``march_heightfield_tri`` + ``triangle_hit``: one triangle recomputed) gives the same
floats as ``march_heightfield`` + ``cell_hit`` (both triangles of the cell), on rays aimed at edges, vertices and
diagonals and on random rays; the depth kernel's wp.Tape gradient w.r.t. heights matches finite differences."""

from __future__ import annotations

import numpy as np
import warp as wp

from sim.raycast_depth import RaycastScene
from sim.raycast_depth import heightfield_raycast as hr
from tests.test_heightfield_watertight import HS, make_rays, terrain_heights

DEV = "cpu"


@wp.kernel
def both_paths_kernel(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    t_end: float,
    out: wp.array2d(dtype=float),
):
    k = wp.tid()
    o = ray_o[k]
    d = ray_d[k]
    ci, cj = hr.march_heightfield(heights, block_max, block, hs, origin, o, d, t_end)
    ti, tj, tri = hr.march_heightfield_tri(heights, block_max, block, hs, origin, o, d, t_end)
    t_cell = float(-1.0)
    if ci >= 0:
        t_cell = hr.cell_hit(heights, ci, cj, hs, origin, o, d)
    t_tri = float(-1.0)
    if ti >= 0:
        t_tri = hr.triangle_hit(heights, ti, tj, tri, hs, origin, o, d)
    out[k, 0] = float(ci - ti) + float(cj - tj) * 1000.0
    out[k, 1] = t_cell
    out[k, 2] = t_tri


def test_triangle_hit_is_the_cell_hit_of_the_march():
    origin = (93.27, 141.61)
    h = terrain_heights(29, 1)
    scene = RaycastScene.from_heightfield(h, HS, origin, DEV, block_size=5)
    o32, d32, _, _ = make_rays(h, origin, 6000, 21)
    rng = np.random.default_rng(3)
    # plus random camera-like rays from above the grid
    n = 2000
    ro = np.stack([origin[0] + rng.uniform(0, 1.4, n), origin[1] + rng.uniform(0, 1.4, n), rng.uniform(0.3, 0.8, n)], 1)
    rd = np.stack([rng.normal(size=n), rng.normal(size=n), -np.abs(rng.normal(size=n)) - 0.05], 1)
    rd /= np.linalg.norm(rd, axis=1, keepdims=True)
    o_all = np.concatenate([o32, ro.astype(np.float32)])
    d_all = np.concatenate([d32, rd.astype(np.float32)])
    out = wp.zeros((len(o_all), 3), dtype=float, device=DEV)
    args = [scene.heights, scene.block_max, scene.block_size, scene.horizontal_scale, scene.origin_wp]
    rays = [wp.array(o_all, dtype=wp.vec3, device=DEV), wp.array(d_all, dtype=wp.vec3, device=DEV), 6.0]
    wp.launch(both_paths_kernel, dim=len(o_all), inputs=[*args, *rays], outputs=[out], device=DEV)
    res = out.numpy()
    assert np.all(res[:, 0] == 0.0)  # the same cell
    hits = res[:, 1] >= 0
    assert hits.mean() > 0.75
    np.testing.assert_array_equal(res[:, 2], res[:, 1])  # the same floats, misses included


def test_depth_kernel_gradient_wrt_heights_matches_finite_differences():
    """A camera over a tilted rough patch: d(sum of depths) / d(heights) from wp.Tape against central differences
    of a few heights the camera sees."""
    from sim.raycast_depth import DepthCamera, DepthCameraCfg

    rng = np.random.default_rng(4)
    n = 41
    h = (0.01 * rng.uniform(0, 1, (n, n)) + 0.003 * np.arange(n)[:, None]).astype(np.float32)
    cfg = DepthCameraCfg(width=16, height=12, far=3.0)
    origin = (-1.0, -1.0)

    def render(heights_np, tape=None):
        scene = RaycastScene.from_heightfield(heights_np, HS, origin, DEV)
        hw = wp.array(heights_np, dtype=float, device=DEV, requires_grad=True)
        cam = DepthCamera(cfg, scene, 1, DEV)
        pos = wp.array(np.array([[-0.6, 0.0, 0.35]], np.float32), dtype=wp.vec3, device=DEV)
        quat = wp.array(np.array([[0.0, 0.0, 0.0, 1.0]], np.float32), dtype=wp.quat, device=DEV)
        depth = wp.zeros((1, cfg.height, cfg.width), dtype=float, device=DEV, requires_grad=True)
        inputs = [hw, scene.block_max, scene.block_size, scene.horizontal_scale, scene.origin_wp, cam._all_ids_wp]
        inputs += [pos, quat, cam._shake_wp, cam._mount_pos, cam._mount_quat, cam._intr, cfg.near, cfg.far]
        inputs += [cfg.near_value, depth]
        if tape is None:
            wp.launch(hr.heightfield_depth_kernel, dim=depth.shape, inputs=inputs, device=DEV)
        else:
            with tape:
                wp.launch(hr.heightfield_depth_kernel, dim=depth.shape, inputs=inputs, device=DEV)
        return hw, depth

    tape = wp.Tape()
    hw, depth = render(h, tape)
    d0 = depth.numpy()
    assert (d0 < cfg.far).mean() > 0.5
    tape.backward(grads={depth: wp.ones(depth.shape, dtype=float, device=DEV)})
    grad = hw.grad.numpy()
    seen = np.argwhere(np.abs(grad) > 1e-3)
    assert len(seen) >= 5
    eps = 2e-4
    for i, j in seen[rng.choice(len(seen), 5, replace=False)]:
        hp, hm = h.copy(), h.copy()
        hp[i, j] += eps
        hm[i, j] -= eps
        fd = (render(hp)[1].numpy().sum() - render(hm)[1].numpy().sum()) / (2 * eps)
        np.testing.assert_allclose(grad[i, j], fd, rtol=0.05, atol=2e-3)
