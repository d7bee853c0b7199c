"""Heightfield depth marcher is watertight: rays aimed exactly at cell edges, vertices and cell diagonals never slip
through the surface.

Rays target points on the features of the two-triangles-per-cell surface (edges along x and y, vertices, the
``(i, j)-(i+1, j+1)`` diagonals), from origins above the terrain: xy direction along an axis or at 45 degrees (the
ray runs along grid lines / diagonals), random azimuths, near-vertical, and camera-like origins, on a grid near the
world origin and one far from it; plus camera rays a few degrees above grazing at 4-7.5 m. The reference is a
brute-force float64 ray-triangle intersection over every top triangle of the same mesh, on the float32 rays the
kernel gets (``march_heightfield`` + ``cell_hit`` through a small probe kernel). On every ray that enters the
surface cleanly the kernel must hit, within 1e-4 m of the reference; a nearer kernel hit is allowed only as a graze
of a silhouette the float64 ray just clears (see ``compare``). The code before the fix misses or misplaces
634 + 6160 + 99 of the 52641 + 51716 + 2355 such rays of the three tests.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from sim.raycast_depth import RaycastScene
from sim.raycast_depth import heightfield_raycast as hr
from terrains.heightfield_mesh import heightfield_surface_height, heightfield_top_triangles

DEV = "cpu"
HS = 0.05
T_END = 6.0
TOL = 1.0e-4


@wp.kernel
def probe_kernel(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    ray_o: wp.array(dtype=wp.vec3),
    ray_d: wp.array(dtype=wp.vec3),
    t_end: float,
    out: wp.array(dtype=float),
):
    tid = wp.tid()
    o = ray_o[tid]
    d = ray_d[tid]
    ci, cj = hr.march_heightfield(heights, block_max, block, hs, origin, o, d, t_end)
    t = float(-1.0)
    if ci >= 0:
        t = hr.cell_hit(heights, ci, cj, hs, origin, o, d)
    out[tid] = t


def terrain_heights(n: int, seed: int) -> np.ndarray:
    """Rough ground (0-8 cm), a 15 cm step, a 30 cm box, a 25 cm pit and a tilted patch."""
    rng = np.random.default_rng(seed)
    h = rng.uniform(0.0, 0.08, (n, n))
    h[n // 2 :, :] += 0.15
    h[4:9, 5:12] += 0.30
    h[n - 10 : n - 6, 3:8] -= 0.25
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    tilt = (ii > n - 12) & (jj > n - 12)
    h[tilt] += 0.02 * (ii[tilt] - (n - 12))
    return h.astype(np.float32)


def make_rays(h: np.ndarray, origin, n_rays: int, seed: int):
    """Float32 world rays (o, d) aimed at edge / vertex / diagonal points of the grid."""
    rng = np.random.default_rng(seed)
    nx, ny = h.shape
    h64 = h.astype(np.float64)
    hs = float(np.float32(HS))
    ox, oy = (float(np.float32(v)) for v in origin)
    feat = rng.integers(0, 4, n_rays)  # 0: x edge, 1: y edge, 2: vertex, 3: diagonal
    f = rng.uniform(0.0, 1.0, n_rays)
    f[rng.random(n_rays) < 0.1] = 0.5
    i = rng.integers(0, nx - 1, n_rays)
    j = rng.integers(0, ny - 1, n_rays)
    # y edges and vertices may sit on the last row / column too
    i = np.where((feat == 1) | (feat == 2), rng.integers(0, nx, n_rays), i)
    j = np.where((feat == 0) | (feat == 2), rng.integers(0, ny, n_rays), j)
    pu = np.where((feat == 0) | (feat == 3), i + f, i).astype(np.float64)
    pv = np.where((feat == 1) | (feat == 3), j + f, j).astype(np.float64)
    i1 = np.minimum(i + 1, nx - 1)
    j1 = np.minimum(j + 1, ny - 1)
    pz = np.select(
        [feat == 0, feat == 1, feat == 2],
        [(1 - f) * h64[i, j] + f * h64[i1, j], (1 - f) * h64[i, j] + f * h64[i, j1], h64[i, j]],
        (1 - f) * h64[i, j] + f * h64[i1, j1],
    )
    # directions: 0 axis-aligned xy, 1 at 45 degrees, 2 random azimuth, 3 near vertical, 4 camera-like
    kind = rng.integers(0, 5, n_rays)
    az = rng.uniform(0.0, 2 * np.pi, n_rays)
    az = np.where(kind == 0, 0.5 * np.pi * rng.integers(0, 4, n_rays), az)
    az = np.where(kind == 1, 0.25 * np.pi + 0.5 * np.pi * rng.integers(0, 4, n_rays), az)
    el = np.radians(rng.uniform(3.0, 88.0, n_rays))  # below the horizon
    el = np.where(kind == 3, np.radians(rng.uniform(80.0, 90.0, n_rays)), el)
    el = np.where((kind == 3) & (rng.random(n_rays) < 0.2), 0.5 * np.pi, el)
    cos_el = np.cos(el)
    # exact zeros / equal components for the axis-aligned and 45-degree rays
    cx = np.where(kind == 0, np.round(np.cos(az)), np.cos(az))
    cy = np.where(kind == 0, np.round(np.sin(az)), np.sin(az))
    s45 = np.sqrt(0.5)
    cx = np.where(kind == 1, np.sign(np.cos(az)) * s45, cx)
    cy = np.where(kind == 1, np.sign(np.sin(az)) * s45, cy)
    d = np.stack([cos_el * cx, cos_el * cy, -np.sin(el)], 1)
    d[np.abs(d) < 1e-15] = 0.0
    length = rng.uniform(0.15, 2.5, n_rays)
    pw = np.stack([ox + pu * hs, oy + pv * hs, pz], 1)
    o = pw - length[:, None] * d
    # camera-like: a camera 0.25-0.6 m over the ground 0.3-2.5 m away, looking at the target
    cam = kind == 4
    r = rng.uniform(0.3, 2.5, n_rays)
    cam_xy = pw[:, :2] + r[:, None] * np.stack([np.cos(az), np.sin(az)], 1)
    cam_z = heightfield_surface_height(h, hs, (ox, oy), cam_xy[:, 0], cam_xy[:, 1]) + rng.uniform(0.25, 0.6, n_rays)
    o = np.where(cam[:, None], np.concatenate([cam_xy, cam_z[:, None]], 1), o)
    dc = pw - o
    d = np.where(cam[:, None], dc / np.linalg.norm(dc, axis=1, keepdims=True), d)
    o32 = o.astype(np.float32)
    d32 = d.astype(np.float32)
    # keep rays that enter the grid above the terrain (origin over the grid, or crossing its border above it)
    o64, d64 = o32.astype(np.float64), d32.astype(np.float64)
    t_in = np.zeros(n_rays)
    for ax, (lo, hi) in enumerate(((ox, ox + (nx - 1) * hs), (oy, oy + (ny - 1) * hs))):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (lo - o64[:, ax]) / d64[:, ax], (hi - o64[:, ax]) / d64[:, ax]
        t_in = np.maximum(t_in, np.where(d64[:, ax] != 0, np.minimum(ta, tb), 0.0))
    p_in = o64 + t_in[:, None] * d64
    ground = heightfield_surface_height(h, hs, (ox, oy), p_in[:, 0], p_in[:, 1])
    keep = p_in[:, 2] > ground + 0.02
    return o32[keep], d32[keep], feat[keep], kind[keep]


def reference_t(h: np.ndarray, origin, o32: np.ndarray, d32: np.ndarray, t_end: float, chunk: int = 1024):
    """Nearest t in [0, t_end] of each ray against all top triangles, float64 Moller-Trumbore (inf: no hit)."""
    nx, ny = h.shape
    hs = float(np.float32(HS))
    ox, oy = (float(np.float32(v)) for v in origin)
    # work relative to the grid origin (exact in float64 for float32 inputs)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    verts = np.stack([ii.ravel() * hs, jj.ravel() * hs, h.astype(np.float64).ravel()], 1)
    tri = heightfield_top_triangles(nx, ny)
    a, b, c = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
    e1, e2 = b - a, c - a
    nrm = np.cross(e1, e2)
    e2xa = np.cross(e2, a)
    axe1 = np.cross(a, e1)
    k = np.einsum("ij,ij->i", e2, axe1)
    o = o32.astype(np.float64) - np.array([ox, oy, 0.0])
    d = d32.astype(np.float64)
    out = np.full(len(o), np.inf)
    eps = 1e-9
    # one (3, 3T) right-hand side: (o x d) @ [e2 | -e1] and d @ [-(e2 x a) | -(a x e1) | -n]
    rhs_oxd = np.concatenate([e2, -e1], 0).T
    rhs_d = -np.concatenate([e2xa, axe1, nrm], 0).T
    nt = len(tri)
    with np.errstate(divide="ignore", invalid="ignore"):
        for s in range(0, len(o), chunk):
            oc, dc = o[s : s + chunk], d[s : s + chunk]
            m = dc @ rhs_d
            m[:, : 2 * nt] += np.cross(oc, dc) @ rhs_oxd
            u, v, det = m[:, :nt], m[:, nt : 2 * nt], m[:, 2 * nt :]  # (o-a).(d x e2), d.((o-a) x e1), e1.(d x e2)
            tn = oc @ nrm.T
            tn -= k  # e2 . ((o - a) x e1)
            inv = np.reciprocal(det, out=det)
            u *= inv
            v *= inv
            tn *= inv
            ok = u >= -eps
            ok &= v >= -eps
            u += v
            ok &= u <= 1 + eps
            ok &= tn >= 0
            ok &= tn <= t_end
            tn[~ok] = np.inf
            out[s : s + chunk] = tn.min(axis=1)
    return out


def ray_clearance(h, origin, o32, d32, t):
    """Height of the ray above the surface at ray parameter t (nan off the grid or where t is not finite)."""
    nx, ny = h.shape
    hs = float(np.float32(HS))
    ox, oy = (float(np.float32(v)) for v in origin)
    fin = np.isfinite(t)
    p = o32.astype(np.float64) + np.where(fin, t, 0.0)[:, None] * d32.astype(np.float64)
    u, v = (p[:, 0] - ox) / hs, (p[:, 1] - oy) / hs
    inside = fin & (u >= 0) & (u <= nx - 1) & (v >= 0) & (v <= ny - 1)
    z = heightfield_surface_height(h, hs, (ox, oy), p[:, 0], p[:, 1])
    return np.where(inside, p[:, 2] - z, np.nan)


def surface_distance(h, origin, p, chunk=256):
    """Euclidean distance (m) of world points p (N, 3) to the nearest top triangle (brute force, float64)."""
    nx, ny = h.shape
    hs = float(np.float32(HS))
    ox, oy = (float(np.float32(v)) for v in origin)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    verts = np.stack([ii.ravel() * hs, jj.ravel() * hs, h.astype(np.float64).ravel()], 1)
    tri = heightfield_top_triangles(nx, ny)
    a, b, c = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    q = np.asarray(p, np.float64) - np.array([ox, oy, 0.0])
    out = np.full(len(q), np.inf)

    def seg(x, s0, s1):  # distance of points x (R, 1, 3) to segments s0 -> s1 (T, 3)
        e = s1 - s0
        u = np.clip(np.einsum("rtk,tk->rt", x - s0, e) / np.einsum("tk,tk->t", e, e), 0.0, 1.0)
        return np.linalg.norm(x - s0 - u[..., None] * e, axis=2)

    for k in range(0, len(q), chunk):
        x = q[k : k + chunk, None, :]
        dp = np.einsum("rtk,tk->rt", x - a, n)
        f = x - dp[..., None] * n  # foot on the plane: inside the triangle iff the three edge tests agree
        s1 = np.einsum("rtk,tk->rt", np.cross(b - a, f - a), n)
        s2 = np.einsum("rtk,tk->rt", np.cross(c - b, f - b), n)
        s3 = np.einsum("rtk,tk->rt", np.cross(a - c, f - c), n)
        inside = (s1 >= 0) & (s2 >= 0) & (s3 >= 0)
        dist = np.minimum(np.minimum(seg(x, a, b), seg(x, b, c)), seg(x, c, a))
        out[k : k + chunk] = np.where(inside, np.abs(dp), dist).min(axis=1)
    return out


def run_kernel(scene: RaycastScene, o32, d32, t_end=T_END, kernel=probe_kernel):
    o = wp.array(o32, dtype=wp.vec3, device=DEV)
    d = wp.array(d32, dtype=wp.vec3, device=DEV)
    out = wp.zeros(len(o32), dtype=float, device=DEV)
    args = [scene.heights, scene.block_max, scene.block_size, scene.horizontal_scale, scene.origin_wp, o, d, t_end]
    wp.launch(kernel, dim=len(o32), inputs=args, outputs=[out], device=DEV)
    return out.numpy().astype(np.float64)


def compare(h, origin, o32, d32, t_ref, t_k):
    """Misses / wrong distances of the kernel on the well-conditioned reference hits.

    A ray is well-conditioned if it is clearly above the surface 1 mm before the reference hit and clearly inside
    1 mm after it, over the grid (by 0.05 mm: it enters the solid there at a few degrees at least, not a tangent
    touch whose hit distance float32 cannot pin down to 1e-4 m; a hit right where the ray leaves the grid is the
    surface's silhouette). A kernel hit nearer than the reference by more than TOL (or where the reference has
    none) is a "graze", not an error, if its point lies within 1e-6 m of the surface, or within 2e-5 m if it is
    more than 2 mm before the reference hit: a silhouette (a peak vertex, a ridge, a pit rim, the grid border) that
    the float64 ray just clears and the kernel's rounding-bounded edge tolerance takes (a ray grazing a plane has
    its hit ill-placed along the ray, not off the surface). Any other nearer hit is a phantom or a distance error.
    """
    hit = np.isfinite(t_ref)
    delta = 1e-3
    before = ray_clearance(h, origin, o32, d32, np.where(hit, np.maximum(t_ref - delta, 0.0), np.nan))
    after = ray_clearance(h, origin, o32, d32, np.where(hit, t_ref + delta, np.nan))
    clean = hit & (before > 5e-5) & (after < -5e-5)
    k_hit = t_k >= 0
    nearer = k_hit & (~hit | (t_k < t_ref - TOL))
    graze = np.zeros_like(nearer)
    g = np.nonzero(nearer)[0]
    gap = surface_distance(h, origin, o32[g].astype(np.float64) + t_k[g, None] * d32[g].astype(np.float64))
    graze[g] = (gap <= 1e-6) | (((~hit[g]) | (t_k[g] < t_ref[g] - 2 * delta)) & (gap <= 2e-5))
    miss = clean & (~k_hit | (t_k > t_ref + TOL))
    err = np.where(clean & k_hit & ~graze, np.abs(t_k - t_ref), 0.0)
    wrong = clean & k_hit & ~graze & (err >= TOL)
    phantom = ~hit & k_hit & ~graze  # kernel hits where the reference sees nothing
    return {
        "rays": len(t_ref),
        "clean_hits": int(clean.sum()),
        "misses": int(miss.sum()),
        "wrong": int(wrong.sum()),
        "max_err": float(err.max(initial=0.0)),
        "phantom": int(phantom.sum()),
        "grazes": int(graze.sum()),
        "max_graze_gap": float(gap[graze[g]].max(initial=0.0)),
        "miss_idx": np.nonzero(miss | wrong | phantom)[0],
    }


CASES = [
    # (grid vertices, grid origin, block size, seed): a near-origin grid and one far from the world origin
    (32, (-0.8, -0.8), 8, 0),
    (29, (93.27, 141.61), 5, 1),
]


@pytest.fixture(scope="module", params=CASES, ids=["near_origin", "far_origin"])
def case(request):
    n, origin, block, seed = request.param
    h = terrain_heights(n, seed)
    scene = RaycastScene.from_heightfield(h, HS, origin, DEV, block_size=block)
    o32, d32, feat, kind = make_rays(h, origin, 62_000, seed + 10)
    t_ref = reference_t(h, origin, o32, d32, T_END)
    return h, origin, scene, o32, d32, t_ref, feat, kind


def test_rays_at_edges_vertices_diagonals_never_miss(case):
    h, origin, scene, o32, d32, t_ref, feat, kind = case
    t_k = run_kernel(scene, o32, d32)
    res = compare(h, origin, o32, d32, t_ref, t_k)
    assert res["rays"] >= 50_000 and res["clean_hits"] >= 40_000, res
    idx = res.pop("miss_idx")
    detail = [(int(feat[m]), int(kind[m]), float(t_ref[m]), float(t_k[m])) for m in idx[:10]]
    assert res["misses"] == 0 and res["wrong"] == 0, (res, detail)
    assert res["max_err"] < TOL, res
    assert res["phantom"] == 0, res


def long_range_rays(h, origin, n_rays, seed):
    """Camera rays (0.3-0.5 m up) to edge / vertex / diagonal points 4-7.5 m away: 2-7 degrees above grazing."""
    rng = np.random.default_rng(seed)
    nx, ny = h.shape
    hs = float(np.float32(HS))
    ox, oy = (float(np.float32(v)) for v in origin)
    h64 = h.astype(np.float64)
    feat = rng.integers(0, 4, n_rays)
    f = rng.uniform(0.0, 1.0, n_rays)
    i = rng.integers(nx - 61, nx - 2, n_rays)
    j = rng.integers(2, ny - 3, n_rays)
    pu = np.where((feat == 0) | (feat == 3), i + f, i)
    pv = np.where((feat == 1) | (feat == 3), j + f, j)
    pz = np.select(
        [feat == 0, feat == 1, feat == 2],
        [(1 - f) * h64[i, j] + f * h64[i + 1, j], (1 - f) * h64[i, j] + f * h64[i, j + 1], h64[i, j]],
        (1 - f) * h64[i, j] + f * h64[i + 1, j + 1],
    )
    target = np.stack([ox + pu * hs, oy + pv * hs, pz], 1)
    dist = rng.uniform(4.0, 7.5, n_rays)
    az = rng.uniform(-0.6, 0.6, n_rays)
    cam = target - np.stack([dist * np.cos(az), dist * np.sin(az), np.zeros(n_rays)], 1)
    cam[:, 2] = rng.uniform(0.3, 0.5, n_rays)
    d = target - cam
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return cam.astype(np.float32), d.astype(np.float32)


def test_long_range_grazing_rays_never_miss():
    """Ground seen at depth-camera range: rough 0-2 cm ground, 8 m x 3 m, rays a few degrees above grazing."""
    origin = (37.3, -12.9)
    h = np.random.default_rng(5).uniform(0.0, 0.02, (161, 61)).astype(np.float32)
    scene = RaycastScene.from_heightfield(h, HS, origin, DEV)
    o32, d32 = long_range_rays(h, origin, 3000, 6)
    t_ref = reference_t(h, origin, o32, d32, 10.0, chunk=32)
    t_k = run_kernel(scene, o32, d32, t_end=10.0)
    res = compare(h, origin, o32, d32, t_ref, t_k)
    res.pop("miss_idx")
    assert res["clean_hits"] >= 2000, res
    assert res["misses"] == 0 and res["wrong"] == 0 and res["phantom"] == 0, res
    assert res["max_err"] < TOL, res
