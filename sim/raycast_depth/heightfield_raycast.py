"""Fast depth ray marcher specialised to the 2.5-D heightfield (one kernel launch per render).

Per ray: clip to the grid's xy box and ``[0, far]``, then a two-level 2-D DDA (Amanatides-Woo) along the
ray's xy projection: blocks of ``B x B`` cells whose max height lies below the ray segment are skipped whole
(``RaycastScene.block_max``); inside a block, cells are walked in order and the two triangles of each cell the
ray can reach (cell max test) are intersected (Moller-Trumbore) with the documented diagonal ``(i, j)-(i+1, j+1)``.
Early exit at the far clip.

Watertight. A ray through a cell edge, a vertex or a cell diagonal used to slip through in float32 (about 3 rays in
a million on ordinary terrain; 1-12 % of rays aimed exactly at those features), returning the floor behind or far:
the barycentric test's fixed 1e-6 tolerance was below its own rounding (~1e-5 for an origin 40 cells away, more
for a ray grazing the triangle's plane), so both triangles at an edge could reject the hit; each cell saw the ray
in its own, differently rounded local frame ``o - (origin + i * hs)`` (rounding of the world coordinate: 8e-6 m
at 150 m); the cell boundary t were accumulated, so the walk and the block level disagreed; a vertex crossing
could step around the cell holding the hit; block walks restarted from ``floor`` and clamping. Now:

- the march and ``cell_hit`` share one float for the ray's grid coordinate ``(o - origin) * (1 / hs)``; a cell
  sees the ray relative to its integer corner, in cell units, so neighbouring cells see the same ray up to a
  rounding of the size of the distance to the cell, not of the world coordinate;
- ``ray_triangle_q`` accepts a hit up to a bound on that rounding outside the triangle (``BARY_REL`` times the
  distance over sin(angle to the plane), capped at ``BARY_CAP``), so one of the triangles around an edge or vertex
  always takes it (a hole needs every triangle there grazing the ray, where the cap binds). A hit outside its
  triangle only stands in for one on a neighbour: its t is the better conditioned of its plane hit and the ray's
  closest approach to the edge, and a hit inside a triangle within its t window wins over it (``_better``). So the
  tolerance costs no accuracy on hits; it lets a ray that clears a silhouette (a ridge, a peak vertex, the grid
  border) by about the rounding bound report it (the tests see points within 1.1e-5 m of the surface);
- cell and block boundary t are computed from the index (``_boundary_t``, the same expression at both levels); a
  walked block hands its cell to the next block; the walk starts from a point a hair behind the grid entry;
- a step whose two boundary t agree to ``NEAR_VERTEX`` (a vertex crossing) also tests the diagonal neighbour it
  steps around;
- the walk keeps the best hit and stops once it enters cells past it (instead of at the first cell with a hit),
  so a hit accepted just past a cell's exit cannot hide a nearer one in the next cell.

Cost. A cell step that rejects the cell by its max height (the common path) adds a multiply, two compares and a few
selects for the vertex-crossing test, and computes the next boundary t as ``(index - origin) * (1 / d)`` (int add,
convert, subtract, multiply) instead of one add; no extra memory reads (the neighbour's four heights are read only
at a vertex crossing, ~1e-4 of the steps). A cell that passes the max test adds a division and 9 multiplies (cell
units); only a hit within ``BARY_CAP`` of an edge pays the bound (~25 flops) and, outside, the edge approach (~25).
Per block: one boundary t recomputed (two after a walked block) instead of an add, and no divisions (the old
code had four per walked block). Per ray: two int divisions. Measured on the CPU (Warp, one thread,
camera rays over rough terrain and stairs, ~7 cell steps and ~5 blocks per ray): 12-30 % more time per ray; not
measured on a GPU.

Differentiable: the march only returns the hit cell (integers, custom no-op adjoint); the hit distance is
recomputed in straight-line code, so ``wp.Tape`` gives exact gradients of depth w.r.t. base pose and heights.
"""

from __future__ import annotations

import warp as wp

from .camera_model import camera_ray, clip_depth

BIG = wp.constant(1.0e30)
# Triangle edge tolerance in barycentric (= cell) units: a floor plus a float32 rounding bound that grows with the
# ray origin's distance from the cell and with 1 / sin(angle between ray and triangle plane); capped (a silhouette
# the ray clears by less than the tolerance is reported: the cap bounds that to 2e-4 cells).
BARY_EPS = wp.constant(1.0e-6)
BARY_REL = wp.constant(2.5e-7)
BARY_CAP = wp.constant(2.0e-4)
# A hit that may lie w (barycentric) outside its triangle may sit w / sin(angle between ray and plane) cells along the
# ray from the hit it stands for: within SAME_HIT times that of another hit it is the same hit.
SAME_HIT = wp.constant(4.0)
# A ray within this sine of a triangle's plane (nearly) lies in it: its plane hit is placed by rounding.
SIN_FLAT = wp.constant(5.0e-3)
# A cell step counts as a vertex crossing when the other axis' boundary t is within this factor of the step's t.
NEAR_VERTEX = wp.constant(1.0 + 2.0e-6)
# The walk starts from a point this far (cells) behind the grid entry, so an entry on a boundary starts a cell early.
ENTRY_BACKOFF = wp.constant(1.0e-4)
# The grid box the ray is clipped to is this much (cells) wider than the grid.
GRID_EPS = wp.constant(1.0e-4)
CELL_SLACK = wp.constant(5.0e-5)  # metres, cell max-height test
BLOCK_SLACK = wp.constant(1.0e-4)  # metres, block max-height test


@wp.func
def _max3(v: wp.vec3) -> float:
    return wp.max(wp.max(wp.abs(v[0]), wp.abs(v[1])), wp.abs(v[2]))


@wp.func
def ray_triangle_q(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """``(t, rank, win)``: t >= 0 of ``o + t d`` hitting triangle abc (either side) or -1; Moller-Trumbore with a
    rounding-bounded edge tolerance (coordinates in cell units).

    The tolerance ``tol`` bounds the float32 rounding of the barycentric coordinates, so a ray through a shared edge
    or vertex is accepted by at least one of the triangles around it. A hit outside the triangle (or, near an edge,
    on a plane the ray nearly lies in: ``SIN_FLAT``) only stands in for a hit on a neighbour: ``rank`` = how
    far outside it may be (barycentric ``out + tol``; 0 for a hit inside) and ``win`` the t window in which another
    hit is the same one (``SAME_HIT``); see ``_better``.
    """
    e1 = b - a
    e2 = c - a
    p = wp.cross(d, e2)
    det = wp.dot(e1, p)
    if wp.abs(det) < 1.0e-14:
        return -1.0, 0.0, 0.0
    inv = 1.0 / det
    s = o - a
    bu = wp.dot(s, p) * inv
    if bu < -BARY_CAP or bu > 1.0 + BARY_CAP:
        return -1.0, 0.0, 0.0
    q = wp.cross(s, e1)
    bv = wp.dot(d, q) * inv
    if bv < -BARY_CAP or bu + bv > 1.0 + BARY_CAP:
        return -1.0, 0.0, 0.0
    out = wp.max(wp.max(-bu, -bv), bu + bv - 1.0)  # <= 0 inside
    t = wp.dot(e2, q) * inv
    rank = float(0.0)
    win = float(0.0)
    if out > -BARY_CAP:
        # near an edge, the rounding decides: edge functions ~ |s| |d| |e1 x e2| against det = |d| |e1 x e2| sin(angle
        # between ray and plane)
        n = wp.cross(e1, e2)
        tol = wp.min(BARY_EPS + BARY_REL * (_max3(s) + 1.0) * _max3(d) * _max3(n) * wp.abs(inv), BARY_CAP)
        if out > tol:
            return -1.0, 0.0, 0.0
        n_n = wp.dot(n, n)
        d_d = wp.dot(d, d)
        flat = det * det < SIN_FLAT * SIN_FLAT * d_d * n_n  # the ray (nearly) lies in the plane
        if out > 0.0 or (flat and out + tol > 0.0):
            # outside, or maybe outside a plane the ray lies in: a stand-in for a hit on a neighbour; t from the
            # better conditioned of the plane hit and the ray's closest approach to the nearest edge (the plane hit
            # of a ray grazing the plane lies far out along the ray)
            rank = out + tol
            win = SAME_HIT * rank * wp.sqrt(n_n) * wp.abs(inv)
            ea = a
            ee = e2  # edge bu = 0: a -> c
            if -bv >= out:  # edge bv = 0: a -> b
                ee = e1
            elif -bu < out:  # edge bu + bv = 1: b -> c
                ea = b
                ee = c - b
            e_e = wp.dot(ee, ee)
            e_d = wp.dot(ee, d)
            den = e_e * d_d - e_d * e_d  # |e|^2 |d|^2 sin^2(angle between ray and edge)
            # the closest approach when the ray crosses the edge more steeply than the plane (or lies in the plane)
            if den > 0.0 and (flat or den * n_n > det * det * e_e):
                w = ea - (o + t * d)  # from the plane hit, which is near: no cancellation
                sc = wp.clamp((e_d * wp.dot(d, w) - d_d * wp.dot(ee, w)) / den, 0.0, 1.0)
                t = t + (e_d * sc + wp.dot(d, w)) / d_d
    if t < 0.0:
        return -1.0, 0.0, 0.0
    return t, rank, win


@wp.func
def ray_triangle(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> float:
    """t >= 0 of ``o + t d`` hitting triangle abc (either side), or -1; see ``ray_triangle_q``."""
    t, rank, win = ray_triangle_q(o, d, a, b, c)
    return t


@wp.func
def _better(t: float, rank: float, win: float, t_best: float, rank_best: float, win_best: float) -> int:
    """1 if hit (t, rank, win) beats the best so far (t < 0: no hit; t_best = BIG: none yet): within either's
    window they are one hit and the lower rank (better placed t) wins, else the nearer."""
    if t < 0.0:
        return 0
    if wp.abs(t - t_best) <= wp.max(win, win_best):
        if rank < rank_best:
            return 1
        if rank > rank_best:
            return 0
    if t < t_best:
        return 1
    return 0


@wp.func
def cell_hit_q(heights: wp.array2d(dtype=float), i: int, j: int, hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3):
    """``(t, rank, win)`` of the ray's hit on the two triangles of cell (i, j) (t = -1: none); see ``_better``.

    Works in cell-local cell units: the ray origin's grid coordinate ``(o - origin) * (1 / hs)`` (the same float the
    march steps on) minus the integer cell index, so neighbouring cells see the same ray up to a rounding of the size
    of the distance to the cell, not of the world coordinate. The parameter t is unchanged (metres for a unit d).
    """
    inv_hs = 1.0 / hs
    ol = wp.vec3((o[0] - origin[0]) * inv_hs - float(i), (o[1] - origin[1]) * inv_hs - float(j), o[2] * inv_hs)
    dl = d * inv_hs
    p00 = wp.vec3(0.0, 0.0, heights[i, j] * inv_hs)
    p10 = wp.vec3(1.0, 0.0, heights[i + 1, j] * inv_hs)
    p11 = wp.vec3(1.0, 1.0, heights[i + 1, j + 1] * inv_hs)
    p01 = wp.vec3(0.0, 1.0, heights[i, j + 1] * inv_hs)
    t1, rank1, win1 = ray_triangle_q(ol, dl, p00, p10, p11)
    t2, rank2, win2 = ray_triangle_q(ol, dl, p00, p11, p01)
    if t1 < 0.0 or _better(t2, rank2, win2, t1, rank1, win1) == 1:
        return t2, rank2, win2
    return t1, rank1, win1


@wp.func
def cell_hit(
    heights: wp.array2d(dtype=float), i: int, j: int, hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3
) -> float:
    """t >= 0 of the ray's hit on the two triangles of cell (i, j), or -1 (the hit the march ranked the cell by)."""
    t, rank, win = cell_hit_q(heights, i, j, hs, origin, o, d)
    return t


@wp.func
def _cell_max(heights: wp.array2d(dtype=float), i: int, j: int) -> float:
    return wp.max(wp.max(heights[i, j], heights[i + 1, j]), wp.max(heights[i, j + 1], heights[i + 1, j + 1]))


@wp.func
def _boundary_t(cell: int, off: int, op: float, inv_dp: float, step: int) -> float:
    """t of the next cell boundary along one axis (cell units), computed from the index (no accumulation)."""
    if step == 0:
        return BIG
    return (float(cell + off) - op) * inv_dp


@wp.func
def _side_cell(
    heights: wp.array2d(dtype=float),
    si: int,
    sj: int,
    hs: float,
    origin: wp.vec2,
    o: wp.vec3,
    d: wp.vec3,
    z: float,
    best: float,
    best_rank: float,
    best_win: float,
    hit_i: int,
    hit_j: int,
):
    """Fold the hit of cell (si, sj), which the walk steps around at a vertex crossing (ray height z there), into
    the best hit so far."""
    if si >= 0 and si < heights.shape[0] - 1 and sj >= 0 and sj < heights.shape[1] - 1:
        if z <= _cell_max(heights, si, sj) + CELL_SLACK:
            th, rh, wh = cell_hit_q(heights, si, sj, hs, origin, o, d)
            if _better(th, rh, wh, best, best_rank, best_win) == 1:
                return th, rh, wh, si, sj
    return best, best_rank, best_win, hit_i, hit_j


@wp.func
def _axis_step(dp: float):
    """Along one grid axis with the ray's rate ``dp`` (cells per unit t): the step direction (+1, -1, 0), the offset of
    the next boundary from the cell index (1 when moving up) and ``1 / dp`` (0 for an axis the ray does not move on)."""
    if dp > 0.0:
        return 1, 1, 1.0 / dp
    if dp < 0.0:
        return -1, 0, 1.0 / dp
    return 0, 0, 0.0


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
    """Cell (i, j) of the nearest hit of ``o + t d``, t in [0, t_end], on the heightfield; (-1, -1) if none."""
    nx = heights.shape[0]
    ny = heights.shape[1]
    inv_hs = 1.0 / hs
    ou = (o[0] - origin[0]) * inv_hs  # the same floats cell_hit works from
    ov = (o[1] - origin[1]) * inv_hs
    du = d[0] * inv_hs
    dv = d[1] * inv_hs
    su, off_u, inv_du = _axis_step(du)
    sv, off_v, inv_dv = _axis_step(dv)
    # clip to the grid box [0, nx-1] x [0, ny-1] (cell units, widened by GRID_EPS) and [0, t_end]
    t0 = float(0.0)
    t1 = t_end
    lo_b = -GRID_EPS
    if su != 0:
        ta = (lo_b - ou) * inv_du
        tb = (float(nx - 1) + GRID_EPS - ou) * inv_du
        t0 = wp.max(t0, wp.min(ta, tb))
        t1 = wp.min(t1, wp.max(ta, tb))
    elif ou < lo_b or ou > float(nx - 1) + GRID_EPS:
        t1 = -1.0
    if sv != 0:
        ta = (lo_b - ov) * inv_dv
        tb = (float(ny - 1) + GRID_EPS - ov) * inv_dv
        t0 = wp.max(t0, wp.min(ta, tb))
        t1 = wp.min(t1, wp.max(ta, tb))
    elif ov < lo_b or ov > float(ny - 1) + GRID_EPS:
        t1 = -1.0
    hit_i = int(-1)
    hit_j = int(-1)
    if t0 > t1:
        return hit_i, hit_j

    # start cell: a hair behind the entry point, so an entry on a cell boundary starts in the cell before it
    ci = wp.clamp(int(wp.floor(ou + t0 * du - float(su) * ENTRY_BACKOFF)), 0, nx - 2)
    cj = wp.clamp(int(wp.floor(ov + t0 * dv - float(sv) * ENTRY_BACKOFF)), 0, ny - 2)
    bi = ci // block
    bj = cj // block
    nbx = block_max.shape[0]
    nby = block_max.shape[1]
    tu = _boundary_t(ci, off_u, ou, inv_du, su)
    tv = _boundary_t(cj, off_v, ov, inv_dv, sv)
    cells = int(1)  # ci, cj, tu, tv are the ray's cell on entering the current block (else set when walked)
    enter_u = int(0)  # the current block was entered across a u boundary
    # block exits: the same expression as the exit boundary of its last cell, so both levels agree
    tbu = _boundary_t(bi * block, off_u * block, ou, inv_du, su)
    tbv = _boundary_t(bj * block, off_v * block, ov, inv_dv, sv)
    best = float(BIG)  # best hit so far (see _better), how far outside its triangle, its same-hit window
    best_rank = float(0.0)
    best_win = float(0.0)
    t = t0
    done = int(0)
    while done == 0:
        tbx = wp.min(wp.min(tbu, tbv), t1)
        zmin = wp.min(o[2] + t * d[2], o[2] + tbx * d[2])
        walked = int(0)
        if zmin <= block_max[bi, bj] + BLOCK_SLACK:
            walked = 1
            lo_i = bi * block
            hi_i = wp.min(lo_i + block, nx - 1)
            lo_j = bj * block
            hi_j = wp.min(lo_j + block, ny - 1)
            if cells == 0:
                # after skipped blocks: the entry cell (exact along the axis crossed, floor along the other)
                if enter_u == 1:
                    ci = lo_i
                    if su < 0:
                        ci = hi_i - 1
                    cj = wp.clamp(int(wp.floor(ov + t * dv)), lo_j, hi_j - 1)
                else:
                    cj = lo_j
                    if sv < 0:
                        cj = hi_j - 1
                    ci = wp.clamp(int(wp.floor(ou + t * du)), lo_i, hi_i - 1)
                tu = _boundary_t(ci, off_u, ou, inv_du, su)
                tv = _boundary_t(cj, off_v, ov, inv_dv, sv)
            tc = t
            inner = int(1)
            while inner == 1:
                tcx = wp.min(wp.min(tu, tv), tbx)
                zc = wp.min(o[2] + tc * d[2], o[2] + tcx * d[2])
                if zc <= _cell_max(heights, ci, cj) + CELL_SLACK:
                    th, rh, wh = cell_hit_q(heights, ci, cj, hs, origin, o, d)
                    if _better(th, rh, wh, best, best_rank, best_win) == 1:
                        best = th
                        best_rank = rh
                        best_win = wh
                        hit_i = ci
                        hit_j = cj
                        # no cell entered after this can beat it
                        t1 = wp.min(t1, best + best_win)
                        tbx = wp.min(tbx, best + best_win)
                # leaving the cell through (near) a vertex, inside the block or into the next: also test the
                # diagonal neighbour the step goes around
                step_u = tu < tv
                si = ci
                sj = cj + sv
                t_x = tu
                near = tv <= tu * NEAR_VERTEX
                if not step_u:
                    si = ci + su
                    sj = cj
                    t_x = tv
                    near = tu <= tv * NEAR_VERTEX
                if near and t_x < t1:
                    best, best_rank, best_win, hit_i, hit_j = _side_cell(
                        heights, si, sj, hs, origin, o, d, o[2] + t_x * d[2], best, best_rank, best_win, hit_i, hit_j
                    )
                    t1 = wp.min(t1, best + best_win)
                    tbx = wp.min(tbx, best + best_win)
                if tcx >= tbx:
                    inner = 0
                else:
                    # next cell; each boundary t is computed from its index (no accumulated error), as the block's
                    if step_u:
                        ci += su
                        tc = tu
                        tu = (float(ci + off_u) - ou) * inv_du
                    else:
                        cj += sv
                        tc = tv
                        tv = (float(cj + off_v) - ov) * inv_dv
                    if ci < lo_i or ci >= hi_i or cj < lo_j or cj >= hi_j:
                        inner = 0
        if tbx >= t1:
            done = 1
        else:
            t = tbx
            if tbu < tbv:
                bi += su
                enter_u = 1
                tbu = _boundary_t(bi * block, off_u * block, ou, inv_du, su)
                if bi < 0 or bi >= nbx:
                    done = 1
            else:
                bj += sv
                enter_u = 0
                tbv = _boundary_t(bj * block, off_v * block, ov, inv_dv, sv)
                if bj < 0 or bj >= nby:
                    done = 1
            # a walk hands its cell over to the next block (no floor); after a skip it is set when needed
            cells = walked
            if walked == 1 and done == 0:
                if enter_u == 1:
                    ci = bi * block
                    if su < 0:
                        ci = wp.min(ci + block, nx - 1) - 1
                    cj = wp.clamp(cj, bj * block, wp.min(bj * block + block, ny - 1) - 1)
                else:
                    cj = bj * block
                    if sv < 0:
                        cj = wp.min(cj + block, ny - 1) - 1
                    ci = wp.clamp(ci, bi * block, wp.min(bi * block + block, nx - 1) - 1)
                tu = _boundary_t(ci, off_u, ou, inv_du, su)
                tv = _boundary_t(cj, off_v, ov, inv_dv, sv)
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
