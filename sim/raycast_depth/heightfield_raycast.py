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
- a step whose two boundary t agree to ``NEAR_VERTEX`` (a vertex crossing) is preceded by a test of the diagonal
  neighbour it steps around;
- the walk keeps the best hit and stops once it enters cells past it (instead of at the first cell with a hit),
  so a hit accepted just past a cell's exit cannot hide a nearer one in the next cell.

Structure. The march is one loop whose body is one call (``_march_step``): per iteration either a block test
(``PHASE_BLOCK``: skip the block or start walking it) or one cell test and the step after it (``PHASE_CELL``; the
vertex-crossing neighbour is the next iteration's cell, ``PHASE_SIDE``), so the cell test is inlined once; the
functions the loop calls branch by returning, never by re-assigning a variable inside an ``if`` (Warp merges such
an assignment with a select that reads the variable where the branch did not run, and in a loop the compiler then
keeps each such temporary alive across iterations). The triangle tests take a short path unless a hit is within
``BARY_CAP`` of an edge (``_edge_q``: the tolerance and the stand-in logic).

Cost. Against the non-watertight march (39261ba), per cell step: the next boundary t is ``(index - origin) * (1 / d)``
(int add, convert, subtract, multiply) instead of one add, plus a multiply, two compares and a few selects for the
vertex-crossing test; no extra memory reads (a vertex crossing, ~1e-4 of the steps, costs one more iteration). A
cell that passes the max test adds 9 multiplies (cell units); only a hit within ``BARY_CAP`` of an edge pays the
bound (~25 flops) and, outside, the edge approach (~25). Per block: one boundary t recomputed instead of an add, no
divisions. Per ray: two int divisions; the kernel recomputes the hit triangle only (the old one a whole cell).
Registers of ``heightfield_depth_kernel`` (forward; sm_90, Warp 1.19's NVRTC 13.4, release, 256-thread blocks;
``benchmarks/warp_kernel_registers.py``, results in ``benchmarks/results/2026-12-22_cpu_nvrtc_sm90_heightfield_
registers.json``): 114 for 39261ba, 188 for 4ef358e (a second inlined cell test for the vertex crossing, and the
select-merged temporaries of two nested loops), 76 now, with no spill or stack (``DEPTH_KERNEL_REGISTER_BUDGET``); by
the 65536 registers of an SM that is room for 3 resident blocks of 256 threads against 2 (39261ba) and 1 (4ef358e).
CPU (Warp, one thread, the 64x48 camera at the benchmark's random poses on the ``default`` terrain, 1801 x 3401
heights, 196608 rays): 1.11-1.14 times the time per ray of 39261ba (216-415 ns, three runs on a shared machine),
against 1.26-1.30 for 4ef358e, with depths identical to 4ef358e's. Not measured on a GPU.

Differentiable: the march only returns the hit cell and triangle (integers, custom no-op adjoint); the kernel
recomputes that triangle's hit in straight-line code (``triangle_hit``: the same floats as the march's and
``cell_hit``'s test of it), so ``wp.Tape`` gives exact gradients of depth w.r.t. base pose and heights.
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
def _edge_approach(
    o: wp.vec3, d: wp.vec3, ea: wp.vec3, ee: wp.vec3, t: float, d_d: float, n_n: float, det: float, flat: bool
) -> float:
    """t of the ray's closest approach to the edge ``ea + s ee`` (s in [0, 1]) if the ray crosses the edge more steeply
    than the triangle's plane (or lies in the plane), else the plane hit t (``n_n`` = |e1 x e2|^2, ``d_d`` = |d|^2)."""
    e_e = wp.dot(ee, ee)
    e_d = wp.dot(ee, d)
    den = e_e * d_d - e_d * e_d  # |e|^2 |d|^2 sin^2(angle between ray and edge)
    if not (den > 0.0 and (flat or den * n_n > det * det * e_e)):
        return t
    w = ea - (o + t * d)  # from the plane hit, which is near: no cancellation
    sc = wp.clamp((e_d * wp.dot(d, w) - d_d * wp.dot(ee, w)) / den, 0.0, 1.0)
    return t + (e_d * sc + wp.dot(d, w)) / d_d


@wp.func
def _edge_q(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, det: float, bu: float, bv: float, t: float):
    """The rare path of ``ray_triangle_q``: ``(t, rank, win)`` of a plane hit t at barycentric (bu, bv) within
    ``BARY_CAP`` of an edge."""
    e1 = b - a
    e2 = c - a
    inv = 1.0 / det
    out = wp.max(wp.max(-bu, -bv), bu + bv - 1.0)
    # near an edge, the rounding decides: edge functions ~ |s| |d| |e1 x e2| against det = |d| |e1 x e2| sin(angle
    # between ray and plane)
    n = wp.cross(e1, e2)
    tol = wp.min(BARY_EPS + BARY_REL * (_max3(o - a) + 1.0) * _max3(d) * _max3(n) * wp.abs(inv), BARY_CAP)
    if out > tol:
        return -1.0, 0.0, 0.0
    n_n = wp.dot(n, n)
    d_d = wp.dot(d, d)
    flat = det * det < SIN_FLAT * SIN_FLAT * d_d * n_n  # the ray (nearly) lies in the plane
    if not (out > 0.0 or (flat and out + tol > 0.0)):
        return wp.where(t < 0.0, -1.0, t), 0.0, 0.0  # inside
    # outside, or maybe outside a plane the ray lies in: a stand-in for a hit on a neighbour; t from the better
    # conditioned of the plane hit and the ray's closest approach to the nearest edge (the plane hit of a ray grazing
    # the plane lies far out along the ray)
    on_ab = -bv >= out  # edge bv = 0: a -> b
    on_bc = not on_ab and -bu < out  # edge bu + bv = 1: b -> c; else edge bu = 0: a -> c
    ea = wp.where(on_bc, b, a)
    ee = wp.where(on_ab, e1, wp.where(on_bc, c - b, e2))
    t_s = _edge_approach(o, d, ea, ee, t, d_d, n_n, det, flat)
    if t_s < 0.0:
        return -1.0, 0.0, 0.0
    rank = out + tol
    return t_s, rank, SAME_HIT * rank * wp.sqrt(n_n) * wp.abs(inv)


@wp.func
def ray_triangle_q(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """``(t, rank, win)``: t >= 0 of ``o + t d`` hitting triangle abc (either side) or -1; Moller-Trumbore with a
    rounding-bounded edge tolerance (coordinates in cell units).

    The tolerance ``tol`` bounds the float32 rounding of the barycentric coordinates, so a ray through a shared edge
    or vertex is accepted by at least one of the triangles around it. A hit outside the triangle (or, near an edge,
    on a plane the ray nearly lies in: ``SIN_FLAT``) only stands in for a hit on a neighbour: ``rank`` = how
    far outside it may be (barycentric ``out + tol``; 0 for a hit inside) and ``win`` the t window in which another
    hit is the same one (``SAME_HIT``); see ``_better``. A hit farther than ``BARY_CAP`` from every edge (the common
    case) takes the short path; the tolerance, the stand-in logic and the edge approach are in ``_edge_q``.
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
    t = wp.dot(e2, q) * inv
    if bu < BARY_CAP or bv < BARY_CAP or bu + bv > 1.0 - BARY_CAP:  # within BARY_CAP of an edge
        return _edge_q(o, d, a, b, c, det, bu, bv, t)
    if t < 0.0:
        return -1.0, 0.0, 0.0
    return t, 0.0, 0.0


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
def _local_ray(i: int, j: int, inv_hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3):
    """The ray in cell (i, j)'s frame, cell units: origin relative to the cell's integer corner (from the grid
    coordinate ``(o - origin) * (1 / hs)``, the float the march steps on), direction ``d / hs``."""
    ol = wp.vec3((o[0] - origin[0]) * inv_hs - float(i), (o[1] - origin[1]) * inv_hs - float(j), o[2] * inv_hs)
    return ol, d * inv_hs


@wp.func
def _corner(heights: wp.array2d(dtype=float), i: int, j: int, di: int, dj: int, inv_hs: float) -> wp.vec3:
    """Vertex (i + di, j + dj) in cell (i, j)'s frame, cell units."""
    return wp.vec3(float(di), float(dj), heights[i + di, j + dj] * inv_hs)


@wp.func
def _cell_q(heights: wp.array2d(dtype=float), i: int, j: int, inv_hs: float, ol: wp.vec3, dl: wp.vec3):
    """``(t, rank, win, tri)`` of the ray (cell (i, j)'s frame, see ``_local_ray``) on the two triangles of the cell:
    tri 0 = (i, j)-(i+1, j)-(i+1, j+1), tri 1 = (i, j)-(i+1, j+1)-(i, j+1); t = -1: no hit; see ``_better``."""
    p00 = _corner(heights, i, j, 0, 0, inv_hs)
    p11 = _corner(heights, i, j, 1, 1, inv_hs)
    t1, rank1, win1 = ray_triangle_q(ol, dl, p00, _corner(heights, i, j, 1, 0, inv_hs), p11)
    t2, rank2, win2 = ray_triangle_q(ol, dl, p00, p11, _corner(heights, i, j, 0, 1, inv_hs))
    if t1 < 0.0 or _better(t2, rank2, win2, t1, rank1, win1) == 1:
        return t2, rank2, win2, 1
    return t1, rank1, win1, 0


@wp.func
def cell_hit_q(heights: wp.array2d(dtype=float), i: int, j: int, hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3):
    """``(t, rank, win)`` of the ray's hit on the two triangles of cell (i, j) (t = -1: none); see ``_better``.

    Works in cell-local cell units (``_local_ray``), so neighbouring cells see the same ray up to a rounding of the
    size of the distance to the cell, not of the world coordinate. The parameter t is unchanged (metres for a unit d).
    """
    inv_hs = 1.0 / hs
    ol, dl = _local_ray(i, j, inv_hs, origin, o, d)
    t, rank, win, tri = _cell_q(heights, i, j, inv_hs, ol, dl)
    return t, rank, win


@wp.func
def cell_hit(
    heights: wp.array2d(dtype=float), i: int, j: int, hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3
) -> float:
    """t >= 0 of the ray's hit on the two triangles of cell (i, j), or -1 (the hit the march ranked the cell by)."""
    t, rank, win = cell_hit_q(heights, i, j, hs, origin, o, d)
    return t


@wp.func
def triangle_hit(
    heights: wp.array2d(dtype=float), i: int, j: int, tri: int, hs: float, origin: wp.vec2, o: wp.vec3, d: wp.vec3
) -> float:
    """t of the ray's hit on triangle ``tri`` of cell (i, j) (see ``_cell_q``), or -1: the same floats as the
    march's (and ``cell_hit``'s) test of that triangle, one triangle instead of two."""
    inv_hs = 1.0 / hs
    ol, dl = _local_ray(i, j, inv_hs, origin, o, d)
    p00 = _corner(heights, i, j, 0, 0, inv_hs)
    p11 = _corner(heights, i, j, 1, 1, inv_hs)
    if tri == 0:
        t0, rank0, win0 = ray_triangle_q(ol, dl, p00, _corner(heights, i, j, 1, 0, inv_hs), p11)
        return t0
    t1, rank1, win1 = ray_triangle_q(ol, dl, p00, p11, _corner(heights, i, j, 0, 1, inv_hs))
    return t1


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
def _axis_step(dp: float):
    """Along one grid axis with the ray's rate ``dp`` (cells per unit t): the step direction (+1, -1, 0), the offset of
    the next boundary from the cell index (1 when moving up) and ``1 / dp`` (0 for an axis the ray does not move on)."""
    if dp > 0.0:
        return 1, 1, 1.0 / dp
    if dp < 0.0:
        return -1, 0, 1.0 / dp
    return 0, 0, 0.0


# March phases. The march is one loop whose body is one call (``_march_step``); the functions it calls re-assign no
# variable inside an ``if`` (they branch by returning): Warp merges such an assignment with a select that reads the
# variable even where the branch did not run, and inside a loop the compiler then keeps every such temporary alive
# from one iteration to the next (see the module docstring's "Cost").
PHASE_DONE = wp.constant(-1)
PHASE_BLOCK = wp.constant(0)  # at the entry of block (bi, bj): skip it or walk it
PHASE_CELL = wp.constant(1)  # test the walk's cell (ci, cj), then step
PHASE_SIDE = wp.constant(2)  # test the diagonal neighbour a vertex crossing of (ci, cj) steps around, then step


@wp.func
def _entry_cell(block: int, bi: int, bj: int, entry: int, su: int, sv: int, nx1: int, ny1: int, pu: float, pv: float):
    """Cell (i, j) where the ray enters block (bi, bj) at grid point (pu, pv) after skipped blocks: exact along the
    axis crossed (``entry`` 1: u, 2: v), floor along the other."""
    lo_i = bi * block
    hi_i = wp.min(lo_i + block, nx1)
    lo_j = bj * block
    hi_j = wp.min(lo_j + block, ny1)
    if entry == 1:
        return wp.where(su < 0, hi_i - 1, lo_i), wp.clamp(int(wp.floor(pv)), lo_j, hi_j - 1)
    return wp.clamp(int(wp.floor(pu)), lo_i, hi_i - 1), wp.where(sv < 0, hi_j - 1, lo_j)


@wp.func
def _block_step(
    block_max: wp.array2d(dtype=float),
    block: int,
    entry: int,
    ci: int,
    cj: int,
    bi: int,
    bj: int,
    tc: float,
    tu: float,
    tv: float,
    tbu: float,
    tbv: float,
    t1: float,
    su: int,
    sv: int,
    off_u: int,
    off_v: int,
    ou: float,
    ov: float,
    dl: wp.vec3,
    inv_du: float,
    inv_dv: float,
    nx1: int,
    ny1: int,
    o2: float,
    d2: float,
):
    """``PHASE_BLOCK``: walk block (bi, bj), crossed over [tc, tbx], if its max height reaches the ray (finding the
    entry cell after skipped blocks), else skip to the next block. Returns
    ``(phase, entry, ci, cj, bi, bj, tc, tu, tv, tbu, tbv)``."""
    tbx = wp.min(wp.min(tbu, tbv), t1)
    if wp.min(o2 + tc * d2, o2 + tbx * d2) <= block_max[bi, bj] + BLOCK_SLACK:
        if entry == 0:
            return PHASE_CELL, 0, ci, cj, bi, bj, tc, tu, tv, tbu, tbv
        ei, ej = _entry_cell(block, bi, bj, entry, su, sv, nx1, ny1, ou + tc * dl[0], ov + tc * dl[1])
        eu = _boundary_t(ei, off_u, ou, inv_du, su)
        ev = _boundary_t(ej, off_v, ov, inv_dv, sv)
        return PHASE_CELL, 0, ei, ej, bi, bj, tc, eu, ev, tbu, tbv
    if tbx >= t1:
        return PHASE_DONE, entry, ci, cj, bi, bj, tc, tu, tv, tbu, tbv
    # skip the block; the cell is found where a walk resumes
    if tbu < tbv:
        nbi = bi + su
        phase_u = wp.where(nbi < 0 or nbi >= block_max.shape[0], PHASE_DONE, PHASE_BLOCK)
        nbu = _boundary_t(nbi * block, off_u * block, ou, inv_du, su)
        return phase_u, 1, ci, cj, nbi, bj, tbx, tu, tv, nbu, tbv
    nbj = bj + sv
    phase_v = wp.where(nbj < 0 or nbj >= block_max.shape[1], PHASE_DONE, PHASE_BLOCK)
    nbv = _boundary_t(nbj * block, off_v * block, ov, inv_dv, sv)
    return phase_v, 2, ci, cj, bi, nbj, tbx, tu, tv, tbu, nbv


@wp.func
def _cell_test(
    heights: wp.array2d(dtype=float),
    ti: int,
    tj: int,
    z: float,
    t1: float,
    best: float,
    best_rank: float,
    best_win: float,
    hit_i: int,
    hit_j: int,
    hit_tri: int,
    ou: float,
    ov: float,
    oz: float,
    dl: wp.vec3,
    inv_hs: float,
):
    """Fold the hit of cell (ti, tj), which the ray reaches at height z at its lowest (metres), into the best so far.
    Returns ``(best, best_rank, best_win, hit_i, hit_j, hit_tri, t1)``."""
    if ti < 0 or ti >= heights.shape[0] - 1 or tj < 0 or tj >= heights.shape[1] - 1:
        return best, best_rank, best_win, hit_i, hit_j, hit_tri, t1
    if not (z <= _cell_max(heights, ti, tj) + CELL_SLACK):
        return best, best_rank, best_win, hit_i, hit_j, hit_tri, t1
    th, rh, wh, trih = _cell_q(heights, ti, tj, inv_hs, wp.vec3(ou - float(ti), ov - float(tj), oz), dl)
    if _better(th, rh, wh, best, best_rank, best_win) == 0:
        return best, best_rank, best_win, hit_i, hit_j, hit_tri, t1
    return th, rh, wh, ti, tj, trih, wp.min(t1, th + wh)  # no cell entered after this can beat it


@wp.func
def _cell_advance(
    phase: int,
    ci: int,
    cj: int,
    bi: int,
    bj: int,
    tc: float,
    tu: float,
    tv: float,
    tbu: float,
    tbv: float,
    t1: float,
    block: int,
    su: int,
    sv: int,
    off_u: int,
    off_v: int,
    ou: float,
    ov: float,
    inv_du: float,
    inv_dv: float,
    nx1: int,
    ny1: int,
):
    """After a cell test: at a vertex crossing, test the diagonal neighbour the step goes around first
    (``PHASE_SIDE``); else step to the next cell, which may enter the next block along the same axis (the same
    boundary t at both levels). Returns ``(phase, ci, cj, bi, bj, tc, tu, tv, tbu, tbv)``."""
    tx = wp.min(tu, tv)
    step_u = tu < tv
    near = wp.where(step_u, tv <= tu * NEAR_VERTEX, tu <= tv * NEAR_VERTEX)
    if phase == PHASE_CELL and near and tx < t1:
        return PHASE_SIDE, ci, cj, bi, bj, tc, tu, tv, tbu, tbv
    if tx >= t1:
        return PHASE_DONE, ci, cj, bi, bj, tc, tu, tv, tbu, tbv
    # each boundary t is computed from its index (no accumulated error), as the block's
    if step_u:
        nci = ci + su
        ntu = (float(nci + off_u) - ou) * inv_du
        if nci < 0 or nci >= nx1:
            return PHASE_DONE, nci, cj, bi, bj, tx, ntu, tv, tbu, tbv
        if nci < bi * block or nci >= bi * block + block:
            nbi = bi + su
            nbu = _boundary_t(nbi * block, off_u * block, ou, inv_du, su)
            return PHASE_BLOCK, nci, cj, nbi, bj, tx, ntu, tv, nbu, tbv
        return PHASE_CELL, nci, cj, bi, bj, tx, ntu, tv, tbu, tbv
    ncj = cj + sv
    ntv = (float(ncj + off_v) - ov) * inv_dv
    if ncj < 0 or ncj >= ny1:
        return PHASE_DONE, ci, ncj, bi, bj, tx, tu, ntv, tbu, tbv
    if ncj < bj * block or ncj >= bj * block + block:
        nbj = bj + sv
        nbv = _boundary_t(nbj * block, off_v * block, ov, inv_dv, sv)
        return PHASE_BLOCK, ci, ncj, bi, nbj, tx, tu, ntv, tbu, nbv
    return PHASE_CELL, ci, ncj, bi, bj, tx, tu, ntv, tbu, tbv


@wp.func
def _march_step(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    phase: int,
    entry: int,
    ci: int,
    cj: int,
    bi: int,
    bj: int,
    tc: float,
    tu: float,
    tv: float,
    tbu: float,
    tbv: float,
    t1: float,
    best: float,
    best_rank: float,
    best_win: float,
    hit_i: int,
    hit_j: int,
    hit_tri: int,
    su: int,
    sv: int,
    off_u: int,
    off_v: int,
    ou: float,
    ov: float,
    oz: float,
    dl: wp.vec3,
    inv_du: float,
    inv_dv: float,
    inv_hs: float,
    o2: float,
    d2: float,
):
    """One iteration of the march (see ``march_heightfield_tri``): a block test, or one cell test and the step after
    it. ``tc``: the t at which the ray entered the current cell (in ``PHASE_BLOCK``: block); ``entry``: 0 if
    (ci, cj, tu, tv) is the ray's cell there, else it is found when a walk resumes after skipped blocks (1: the block
    was entered across a u boundary, 2: across a v boundary)."""
    nx1 = heights.shape[0] - 1
    ny1 = heights.shape[1] - 1
    if phase == PHASE_BLOCK:
        b_phase, b_entry, b_ci, b_cj, b_bi, b_bj, b_tc, b_tu, b_tv, b_tbu, b_tbv = _block_step(
            block_max,
            block,
            entry,
            ci,
            cj,
            bi,
            bj,
            tc,
            tu,
            tv,
            tbu,
            tbv,
            t1,
            su,
            sv,
            off_u,
            off_v,
            ou,
            ov,
            dl,
            inv_du,
            inv_dv,
            nx1,
            ny1,
            o2,
            d2,
        )
        return (
            b_phase,
            b_entry,
            b_ci,
            b_cj,
            b_bi,
            b_bj,
            b_tc,
            b_tu,
            b_tv,
            b_tbu,
            b_tbv,
            t1,
            best,
            best_rank,
            best_win,
            hit_i,
            hit_j,
            hit_tri,
        )
    # PHASE_CELL: the walk's cell, crossed over [tc, min(tu, tv)]; PHASE_SIDE: its diagonal neighbour at the vertex
    tx = wp.min(tu, tv)
    step_u = tu < tv
    side = phase == PHASE_SIDE
    ti = wp.where(side and not step_u, ci + su, ci)
    tj = wp.where(side and step_u, cj + sv, cj)
    z = wp.where(side, o2 + tx * d2, wp.min(o2 + tc * d2, o2 + wp.min(tx, t1) * d2))
    n_best, n_rank, n_win, n_hi, n_hj, n_tri, n_t1 = _cell_test(
        heights, ti, tj, z, t1, best, best_rank, best_win, hit_i, hit_j, hit_tri, ou, ov, oz, dl, inv_hs
    )
    a_phase, a_ci, a_cj, a_bi, a_bj, a_tc, a_tu, a_tv, a_tbu, a_tbv = _cell_advance(
        phase,
        ci,
        cj,
        bi,
        bj,
        tc,
        tu,
        tv,
        tbu,
        tbv,
        n_t1,
        block,
        su,
        sv,
        off_u,
        off_v,
        ou,
        ov,
        inv_du,
        inv_dv,
        nx1,
        ny1,
    )
    return (
        a_phase,
        entry,
        a_ci,
        a_cj,
        a_bi,
        a_bj,
        a_tc,
        a_tu,
        a_tv,
        a_tbu,
        a_tbv,
        n_t1,
        n_best,
        n_rank,
        n_win,
        n_hi,
        n_hj,
        n_tri,
    )


@wp.func
def _clip_axis(op: float, inv_dp: float, step: int, n1: float, t0: float, t1: float):
    """Clip the ray's t interval [t0, t1] to the grid slab [-GRID_EPS, n1 + GRID_EPS] of one axis (grid
    coordinate ``op`` at t = 0, ``1 / rate`` inv_dp; ``step`` 0: the ray does not move along it)."""
    if step == 0:
        if op < -GRID_EPS or op > n1 + GRID_EPS:
            return t0, -1.0
        return t0, t1
    ta = (-GRID_EPS - op) * inv_dp
    tb = (n1 + GRID_EPS - op) * inv_dp
    return wp.max(t0, wp.min(ta, tb)), wp.min(t1, wp.max(ta, tb))


@wp.func
def march_heightfield_tri(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    o: wp.vec3,
    d: wp.vec3,
    t_end: float,
):
    """Cell (i, j) and triangle (see ``_cell_q``) of the nearest hit of ``o + t d``, t in [0, t_end], on the
    heightfield; (-1, -1, 0) if none."""
    nx = heights.shape[0]
    ny = heights.shape[1]
    inv_hs = 1.0 / hs
    ou = (o[0] - origin[0]) * inv_hs  # the same floats cell_hit works from
    ov = (o[1] - origin[1]) * inv_hs
    oz = o[2] * inv_hs
    dl = d * inv_hs
    su, off_u, inv_du = _axis_step(dl[0])
    sv, off_v, inv_dv = _axis_step(dl[1])
    # clip to the grid box [0, nx-1] x [0, ny-1] (cell units, widened by GRID_EPS) and [0, t_end]
    t0u, t1u = _clip_axis(ou, inv_du, su, float(nx - 1), 0.0, t_end)
    t0, t1 = _clip_axis(ov, inv_dv, sv, float(ny - 1), t0u, t1u)
    if t0 > t1:
        return -1, -1, 0

    # start cell: a hair behind the entry point, so an entry on a cell boundary starts in the cell before it
    ci = wp.clamp(int(wp.floor(ou + t0 * dl[0] - float(su) * ENTRY_BACKOFF)), 0, nx - 2)
    cj = wp.clamp(int(wp.floor(ov + t0 * dl[1] - float(sv) * ENTRY_BACKOFF)), 0, ny - 2)
    bi = ci // block
    bj = cj // block
    tu = _boundary_t(ci, off_u, ou, inv_du, su)
    tv = _boundary_t(cj, off_v, ov, inv_dv, sv)
    # block exits: the same expression as the exit boundary of its last cell, so both levels agree
    tbu = _boundary_t(bi * block, off_u * block, ou, inv_du, su)
    tbv = _boundary_t(bj * block, off_v * block, ov, inv_dv, sv)
    best = float(BIG)  # best hit so far (see _better), how far outside its triangle, its same-hit window
    best_rank = float(0.0)
    best_win = float(0.0)
    hit_i = int(-1)
    hit_j = int(-1)
    hit_tri = int(0)
    tc = t0
    o2 = o[2]
    d2 = d[2]
    phase = int(PHASE_BLOCK)
    entry = int(0)
    while phase != PHASE_DONE:
        phase, entry, ci, cj, bi, bj, tc, tu, tv, tbu, tbv, t1, best, best_rank, best_win, hit_i, hit_j, hit_tri = (
            _march_step(
                heights,
                block_max,
                block,
                phase,
                entry,
                ci,
                cj,
                bi,
                bj,
                tc,
                tu,
                tv,
                tbu,
                tbv,
                t1,
                best,
                best_rank,
                best_win,
                hit_i,
                hit_j,
                hit_tri,
                su,
                sv,
                off_u,
                off_v,
                ou,
                ov,
                oz,
                dl,
                inv_du,
                inv_dv,
                inv_hs,
                o2,
                d2,
            )
        )
    return hit_i, hit_j, hit_tri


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
    i, j, tri = march_heightfield_tri(heights, block_max, block, hs, origin, o, d, t_end)
    return i, j


@wp.func_grad(march_heightfield_tri)
def adj_march_heightfield_tri(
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
    adj_ret_2: int,
):
    # integer outputs: no gradient flows through the cell search
    pass


@wp.func
def _depth_t(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    o: wp.vec3,
    d: wp.vec3,
    far: float,
) -> float:
    """t of the ray's nearest hit within ``far``, or -1: the march finds the cell and triangle, and the hit is
    recomputed from them in straight-line code (differentiable: ``wp.Tape`` gradients w.r.t. pose and heights)."""
    ci, cj, tri = march_heightfield_tri(heights, block_max, block, hs, origin, o, d, far)
    if ci < 0:
        return -1.0
    return triangle_hit(heights, ci, cj, tri, hs, origin, o, d)


# Register budget of heightfield_depth_kernel's forward pass on sm_90 (tests/test_warp_kernel_registers.py): at most
# 80 registers a thread leave room for 3 resident blocks of 256 threads on an SM's 65536 (the kernel needs 76).
DEPTH_KERNEL_REGISTER_BUDGET = 80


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
    depth[e, v, u] = clip_depth(_depth_t(heights, block_max, block, hs, origin, o, d, far), near, far, near_value)
