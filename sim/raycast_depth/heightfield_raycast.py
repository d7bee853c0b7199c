"""Fast depth ray marcher specialised to the 2.5-D heightfield (one kernel launch per render).

Per ray: clip to the grid's xy box and ``[0, far]``, then a two-level 2-D DDA (Amanatides-Woo) along the
ray's xy projection: blocks of ``B x B`` cells whose max height lies below the ray segment are skipped whole
(``RaycastScene.block_max``); inside a block, cells are walked in order and the two triangles of the first cell
the ray can reach (cell max test) are intersected exactly (Moller-Trumbore) with the documented diagonal
``(i, j)-(i+1, j+1)``. A hit inside a cell's triangles lies in that cell's xy footprint, so the first cell with
a hit holds the nearest hit. Early exit at the far clip.

Differentiable: the march only returns the hit cell (integers, custom no-op adjoint); the hit distance is
recomputed in straight-line code, so ``wp.Tape`` gives exact gradients of depth w.r.t. base pose and heights.
"""

from __future__ import annotations

import warp as wp

from .camera_model import camera_ray, clip_depth

BIG = wp.constant(1.0e30)
BARY_EPS = wp.constant(1.0e-6)


@wp.func
def ray_triangle(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> float:
    """Moller-Trumbore: ray parameter t of ``o + t d`` hitting triangle abc (either side), or -1."""
    e1 = b - a
    e2 = c - a
    p = wp.cross(d, e2)
    det = wp.dot(e1, p)
    if wp.abs(det) < 1.0e-14:
        return -1.0
    inv = 1.0 / det
    s = o - a
    bu = wp.dot(s, p) * inv
    if bu < -BARY_EPS or bu > 1.0 + BARY_EPS:
        return -1.0
    q = wp.cross(s, e1)
    bv = wp.dot(d, q) * inv
    if bv < -BARY_EPS or bu + bv > 1.0 + BARY_EPS:
        return -1.0
    return wp.dot(e2, q) * inv


@wp.func
def cell_hit(
    heights: wp.array2d(dtype=float), i: int, j: int, hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3
) -> float:
    """Nearest t >= 0 of the ray against the two triangles of cell (i, j), or -1 (local coordinates)."""
    ol = o - wp.vec3(origin[0] + float(i) * hs, origin[1] + float(j) * hs, 0.0)
    p00 = wp.vec3(0.0, 0.0, heights[i, j])
    p10 = wp.vec3(hs, 0.0, heights[i + 1, j])
    p11 = wp.vec3(hs, hs, heights[i + 1, j + 1])
    p01 = wp.vec3(0.0, hs, heights[i, j + 1])
    t1 = ray_triangle(ol, d, p00, p10, p11)
    t2 = ray_triangle(ol, d, p00, p11, p01)
    t = -1.0
    if t1 >= 0.0:
        t = t1
    if t2 >= 0.0 and (t < 0.0 or t2 < t):
        t = t2
    return t


@wp.func
def _dda_setup(origin_p: float, dp: float, cell: int, size: float):
    """Step, t of the next boundary and t between boundaries along one grid axis (cells of ``size``)."""
    if dp > 0.0:
        return 1, (float(cell + 1) * size - origin_p) / dp, size / dp
    if dp < 0.0:
        return -1, (float(cell) * size - origin_p) / dp, -size / dp
    return 0, BIG, BIG


@wp.func
def march_heightfield(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    o: wp.vec3,
    d: wp.vec3,
    t_end: float,
):
    """First cell (i, j) along ``o + t d``, t in [0, t_end], whose triangles the ray hits; (-1, -1) if none."""
    nx = heights.shape[0]
    ny = heights.shape[1]
    ou = (o[0] - origin[0]) / hs
    ov = (o[1] - origin[1]) / hs
    du = d[0] / hs
    dv = d[1] / hs
    # clip to the grid box [0, nx-1] x [0, ny-1] (cell units) and [0, t_end]
    t0 = float(0.0)
    t1 = t_end
    if du != 0.0:
        ta = (0.0 - ou) / du
        tb = (float(nx - 1) - ou) / du
        t0 = wp.max(t0, wp.min(ta, tb))
        t1 = wp.min(t1, wp.max(ta, tb))
    elif ou < 0.0 or ou > float(nx - 1):
        t1 = -1.0
    if dv != 0.0:
        ta = (0.0 - ov) / dv
        tb = (float(ny - 1) - ov) / dv
        t0 = wp.max(t0, wp.min(ta, tb))
        t1 = wp.min(t1, wp.max(ta, tb))
    elif ov < 0.0 or ov > float(ny - 1):
        t1 = -1.0
    hit_i = int(-1)
    hit_j = int(-1)
    if t0 > t1:
        return hit_i, hit_j

    nbx = block_max.shape[0]
    nby = block_max.shape[1]
    bsz = float(block)
    bi = wp.clamp(int(wp.floor((ou + t0 * du) / bsz)), 0, nbx - 1)
    bj = wp.clamp(int(wp.floor((ov + t0 * dv) / bsz)), 0, nby - 1)
    sbi, tmb_u, tdb_u = _dda_setup(ou, du, bi, bsz)
    sbj, tmb_v, tdb_v = _dda_setup(ov, dv, bj, bsz)
    t = t0
    done = int(0)
    while done == 0:
        tbx = wp.min(wp.min(tmb_u, tmb_v), t1)
        zmin = wp.min(o[2] + t * d[2], o[2] + tbx * d[2])
        if zmin <= block_max[bi, bj] + 1.0e-4:
            # cell DDA inside this block over [t, tbx]
            lo_i = bi * block
            hi_i = wp.min(lo_i + block, nx - 1)
            lo_j = bj * block
            hi_j = wp.min(lo_j + block, ny - 1)
            ci = wp.clamp(int(wp.floor(ou + t * du)), lo_i, hi_i - 1)
            cj = wp.clamp(int(wp.floor(ov + t * dv)), lo_j, hi_j - 1)
            sci, tmc_u, tdc_u = _dda_setup(ou, du, ci, 1.0)
            scj, tmc_v, tdc_v = _dda_setup(ov, dv, cj, 1.0)
            tc = t
            inner = int(1)
            while inner == 1:
                tcx = wp.min(wp.min(tmc_u, tmc_v), tbx)
                zc = wp.min(o[2] + tc * d[2], o[2] + tcx * d[2])
                cmax = wp.max(
                    wp.max(heights[ci, cj], heights[ci + 1, cj]), wp.max(heights[ci, cj + 1], heights[ci + 1, cj + 1])
                )
                if zc <= cmax + 1.0e-5:
                    if cell_hit(heights, ci, cj, hs, origin, o, d) >= 0.0:
                        hit_i = ci
                        hit_j = cj
                        inner = 0
                        done = 1
                if inner == 1:
                    if tcx >= tbx:
                        inner = 0
                    else:
                        tc = tcx
                        if tmc_u < tmc_v:
                            ci += sci
                            tmc_u += tdc_u
                        else:
                            cj += scj
                            tmc_v += tdc_v
                        if ci < lo_i or ci >= hi_i or cj < lo_j or cj >= hi_j:
                            inner = 0
        if done == 0:
            if tbx >= t1:
                done = 1
            else:
                t = tbx
                if tmb_u < tmb_v:
                    bi += sbi
                    tmb_u += tdb_u
                else:
                    bj += sbj
                    tmb_v += tdb_v
                if bi < 0 or bi >= nbx or bj < 0 or bj >= nby:
                    done = 1
    return hit_i, hit_j


@wp.func_grad(march_heightfield)
def adj_march_heightfield(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    o: wp.vec3,
    d: wp.vec3,
    t_end: float,
    adj_ret_0: int,
    adj_ret_1: int,
):
    # integer outputs: no gradient flows through the cell search
    pass


@wp.kernel
def heightfield_depth_kernel(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    env_ids: wp.array(dtype=wp.int32),
    base_pos: wp.array(dtype=wp.vec3),
    base_quat: wp.array(dtype=wp.quat),
    shake_quat: wp.array(dtype=wp.quat),
    mount_pos: wp.vec3,
    mount_quat: wp.quat,
    intr: wp.vec4,
    near: float,
    far: float,
    near_value: float,
    depth: wp.array3d(dtype=float),
):
    """depth[env, v, u]: z-depth (m) of pixel (u, v) of env ``env_ids[m]`` (skipped if < 0); launch dim (M, H, W)."""
    m, v, u = wp.tid()
    e = env_ids[m]
    if e < 0:  # masked-out env (see DepthSensor.reset_masked)
        return
    o, d = camera_ray(base_pos[e], base_quat[e], shake_quat[e], mount_pos, mount_quat, intr, u, v)
    ci, cj = march_heightfield(heights, block_max, block, hs, origin, o, d, far)
    t = float(-1.0)
    if ci >= 0:
        t = cell_hit(heights, ci, cj, hs, origin, o, d)
    depth[e, v, u] = clip_depth(t, near, far, near_value)
