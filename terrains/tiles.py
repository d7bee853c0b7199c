"""Sub-terrain tiles, one function per type, plus the obstacle overlay.

Every tile function has the signature ``fn(n, hs, vs, d, cfg, rng, variant) -> (heights, params)``:

- ``n``: samples per tile side; local sample ``(a, b)`` lies at tile-local ``x = a * hs``, ``y = b * hs``
  (metres), ``a, b in [0, n)``. The tile spans ``[0, n * hs)``; its far edge is the next tile's first sample.
  The tile centre (spawn point) is at local ``(n / 2, n / 2)`` cells.
- ``hs`` horizontal scale (m), ``vs`` height quantum (m), ``d`` difficulty in [0, 1].
- ``variant``: index of this column among the columns of its type (stairs/slope alternate up / down).
- Returns ``heights np.float64 (n, n)`` in metres (multiples of ``vs``) and ``params``: the *realised*
  parameters (quantised to what the grid can represent), JSON-friendly.

Edges are sharp: a riser, wall or gap edge changes height between two neighbouring samples. The spawn square
(``spawn.clear_size``) around the centre is flat. Tiles end at height 0 on their outer ring unless a feature
(gap trench, corridor wall) is meant to run through the tile.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from .config import TerrainCfg


def quantize(h: float | np.ndarray, vs: float) -> float | np.ndarray:
    """Round heights to multiples of the height quantum ``vs``."""
    return np.round(np.asarray(h, dtype=np.float64) / vs) * vs + 0.0  # + 0.0 turns -0.0 into 0.0


def _q(h: float, vs: float) -> float:
    return float(round(h / vs) * vs)


def _cells(length_m: float, hs: float, minimum: int = 1) -> int:
    return max(minimum, int(round(length_m / hs)))


def _offsets(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets from the tile centre in cells, ``da (n, 1)`` along x and ``db (1, n)`` along y."""
    c = np.arange(n, dtype=np.float64) - n / 2.0
    return c[:, None], c[None, :]


def _edge_distance(n: int) -> np.ndarray:
    """Chebyshev distance to the tile edge in cells, ``(n, n)``: 0 on the outer ring, ``n/2`` at the centre."""
    da, db = _offsets(n)
    return n / 2.0 - np.maximum(np.abs(da), np.abs(db))


def _direction(variant: int) -> tuple[str, float]:
    """``"up"``: walking out from the spawn climbs (centre is a pit); ``"down"``: the centre is the top."""
    return ("up", -1.0) if variant % 2 == 0 else ("down", 1.0)


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    """Binary dilation of a 2-D mask by a (2k+1)^2 square (Chebyshev distance <= k cells)."""
    out = mask.copy()
    for axis in (0, 1):
        src = out.copy()
        for s in range(1, k + 1):
            fwd = np.zeros_like(src)
            bwd = np.zeros_like(src)
            if axis == 0:
                fwd[s:], bwd[:-s] = src[:-s], src[s:]
            else:
                fwd[:, s:], bwd[:, :-s] = src[:, :-s], src[:, s:]
            out |= fwd | bwd
    return out


def stairs_tile(n, hs, vs, d, cfg: TerrainCfg, rng, variant):
    """Pyramid stairs: square rings of ``step_width`` treads, ``step_height`` risers, flat centre platform."""
    direction, sign = _direction(variant)
    sh = _q(cfg.param("stairs", "step_height", d), vs)
    sw = _cells(cfg.param("stairs", "step_width", d), hs)
    plat = max(cfg.param("stairs", "platform_size", d), cfg.param("spawn", "clear_size", d))
    k_max = max(0, int(math.floor((n / 2.0 - plat / 2.0 / hs) / sw)))
    k = np.minimum(np.floor(_edge_distance(n) / sw), k_max)
    h = sign * k * sh
    params = dict(direction=direction, step_height=sh, step_width=sw * hs, num_steps=k_max,
                  platform_size=(n - 2 * k_max * sw) * hs)
    return h, params


def platforms_tile(n, hs, vs, d, cfg: TerrainCfg, rng, variant):
    """Raised rectangular blocks, all exactly ``platform_height`` high; two sit in the lane ahead/behind."""
    ph = _q(cfg.param("platforms", "platform_height", d), vs)
    num = int(round(cfg.param("platforms", "num_blocks", d)))
    smin, smax = cfg.param("platforms", "block_size_min", d), cfg.param("platforms", "block_size_max", d)
    clear = cfg.param("spawn", "clear_size", d) / 2.0 / hs  # half side, cells
    margin = _cells(0.2, hs)
    h = np.zeros((n, n))
    blocks = []
    tries = 0
    while len(blocks) < num and tries < 50 * num:
        tries += 1
        sx, sy = (_cells(s, hs, 2) for s in rng.uniform(smin, smax, size=2))
        if len(blocks) < 2:  # one block ahead (+x) and one behind (-x) in the lane
            sign = 1 if len(blocks) == 0 else -1
            gap = _cells(rng.uniform(0.2, 1.0), hs)
            a0 = int(n / 2 + clear + gap) if sign > 0 else int(n / 2 - clear - gap - sx)
            b0 = int(round(n / 2 - sy / 2))
        else:
            a0 = int(rng.integers(margin, n - margin - sx + 1))
            b0 = int(rng.integers(margin, n - margin - sy + 1))
        a0 = min(max(a0, margin), n - margin - sx)
        b0 = min(max(b0, margin), n - margin - sy)
        # Reject blocks touching the spawn square.
        if a0 <= n / 2 + clear and a0 + sx > n / 2 - clear and b0 <= n / 2 + clear and b0 + sy > n / 2 - clear:
            continue
        h[a0:a0 + sx, b0:b0 + sy] = ph
        blocks.append([a0 * hs, b0 * hs, sx * hs, sy * hs])
    params = dict(platform_height=ph, num_blocks=len(blocks), blocks_xywh=blocks)
    return h, params


def rough_tile(n, hs, vs, d, cfg: TerrainCfg, rng, variant):
    """Uniform noise in [-amplitude, amplitude] on a coarse grid, bilinear in between; flat spawn pad and
    tile edge, ramped to full noise over ``blend`` metres."""
    amp = _q(cfg.param("rough", "amplitude", d), vs)
    cell = cfg.param("rough", "noise_cell", d)
    blend = max(cfg.param("rough", "blend", d), hs) / hs
    m = int(math.ceil(n * hs / cell)) + 1
    coarse = rng.uniform(-amp, amp, size=(m, m))
    u = np.arange(n) * hs / cell  # fine sample position on the coarse grid
    i0 = np.minimum(np.floor(u).astype(np.int64), m - 2)
    f = u - i0
    rows = coarse[i0] * (1 - f)[:, None] + coarse[i0 + 1] * f[:, None]  # (n, m) interpolated along x
    fine = rows[:, i0] * (1 - f)[None, :] + rows[:, i0 + 1] * f[None, :]  # (n, n)
    da, db = _offsets(n)
    pad = cfg.param("spawn", "clear_size", d) / 2.0 / hs
    w_pad = np.clip((np.maximum(np.abs(da), np.abs(db)) - pad) / blend, 0.0, 1.0)
    w_edge = np.clip(_edge_distance(n) / blend, 0.0, 1.0)
    h = quantize(fine * w_pad * w_edge, vs)
    return h, dict(amplitude=amp, noise_cell=cell)


def slope_tile(n, hs, vs, d, cfg: TerrainCfg, rng, variant):
    """Pyramid slope of ``slope_deg`` from the tile edge (height 0) to a flat centre platform."""
    direction, sign = _direction(variant)
    deg = cfg.param("slope", "slope_deg", d)
    plat = max(cfg.param("slope", "platform_size", d), cfg.param("spawn", "clear_size", d))
    e_cap = max(0.0, n / 2.0 - plat / 2.0 / hs)
    h = quantize(sign * math.tan(math.radians(deg)) * np.minimum(_edge_distance(n), e_cap) * hs, vs)
    return h, dict(direction=direction, slope_deg=deg, platform_size=(n - 2 * e_cap) * hs)


def gaps_tile(n, hs, vs, d, cfg: TerrainCfg, rng, variant):
    """Trenches across the walking direction (bands of constant x spanning the tile in y), symmetric about
    the centre platform, ``gap_depth`` deep. Width is measured at half depth (= bottom samples x ``hs``)."""
    gw = _cells(cfg.param("gaps", "gap_width", d), hs)
    lw = _cells(cfg.param("gaps", "land_width", d), hs)
    depth = _q(cfg.param("gaps", "gap_depth", d), vs)
    plat = max(cfg.param("gaps", "platform_size", d), cfg.param("spawn", "clear_size", d))
    p = int(round(plat / 2.0 / hs))
    da = np.arange(n) - n // 2  # integer offsets along x; the centre sample is 0
    dist = np.abs(da)
    period = gw + lw
    edge_keep = _cells(0.25, hs)  # last land strip before the tile edge
    starts = [p + k * period for k in range(n) if p + k * period + gw <= n // 2 - edge_keep]
    in_gap = np.zeros(n, dtype=bool)
    for s in starts:
        in_gap |= (dist >= s) & (dist < s + gw)
    h = np.where(in_gap[:, None], -depth, 0.0) * np.ones((1, n))
    return h, dict(gap_width=gw * hs, land_width=lw * hs, gap_depth=depth, num_gaps=2 * len(starts),
                   gap_starts=[s * hs for s in starts])


def walls_tile(n, hs, vs, d, cfg: TerrainCfg, rng, variant):
    """A corridor along x between tall side walls (narrow at high d) with cross walls of ``wall_height``
    to climb over; the corridor runs the full tile length."""
    wh = _q(cfg.param("walls", "wall_height", d), vs)
    wt = _cells(cfg.param("walls", "wall_thickness", d), hs)
    spacing = _cells(cfg.param("walls", "wall_spacing", d), hs)
    hw = _cells(cfg.param("walls", "corridor_width", d) / 2.0, hs)
    swh = _q(cfg.param("walls", "side_wall_height", d), vs)
    swt = _cells(cfg.param("walls", "side_wall_thickness", d), hs)
    clear = _cells(cfg.param("spawn", "clear_size", d) / 2.0, hs)
    c = n // 2
    h = np.zeros((n, n))
    a, b = np.arange(n)[:, None], np.arange(n)[None, :]
    # Corridor half width per row: hw (2 hw samples, clear width 2 hw hs at half wall height), widened to a
    # bay around the spawn so the spawn square stays clear.
    hw_a = np.where(np.abs(a - c) <= clear, max(hw, clear + 1), hw)
    corridor = (b >= c - hw_a) & (b < c + hw_a)
    walls = _dilate(corridor, swt) & ~corridor  # side walls (and bay caps), full tile length
    h[walls] = swh
    corridor = (np.arange(n) >= c - hw) & (np.arange(n) < c + hw)  # narrow profile, for the cross walls
    first = clear + _cells(0.3, hs)  # inner face of the first cross wall, cells from the centre
    edge_keep = _cells(0.5, hs)
    faces = []
    k = 0
    while first + k * spacing + wt <= c - edge_keep:
        s = first + k * spacing
        for a0 in (c + s, c - s - wt):
            h[a0:a0 + wt, corridor] = wh
        faces.append(s * hs)
        k += 1
    return h, dict(wall_height=wh, wall_thickness=wt * hs, wall_spacing=spacing * hs,
                   corridor_width=2 * hw * hs, side_wall_height=swh, num_cross_walls=2 * len(faces),
                   cross_wall_faces=faces)


def add_obstacles(h, n, hs, vs, d, cfg: TerrainCfg, rng):
    """Bake 0..count boxes/cylinders into ``h`` (in place), outside the spawn square and the x lane.

    Obstacle top = highest ground in its footprint + a height in [height_min, height_max].
    Returns the list of obstacle dicts (tile-local centre x, y in metres, size, top height).
    """
    count = int(round(cfg.param("obstacles", "count", d)))
    if count == 0:
        return []
    smin, smax = cfg.param("obstacles", "size_min", d), cfg.param("obstacles", "size_max", d)
    hmin, hmax = cfg.param("obstacles", "height_min", d), cfg.param("obstacles", "height_max", d)
    clear = cfg.param("spawn", "clear_size", d) / 2.0
    lane = cfg.param("spawn", "lane_width", d) / 2.0
    half = n * hs / 2.0
    margin = 0.1
    x = np.arange(n) * hs
    ground = h.copy()  # obstacles stand on the ground, not on each other
    out = []
    tries = 0
    while len(out) < count and tries < 100 * count:
        tries += 1
        kind = "box" if rng.random() < 0.5 else "cylinder"
        if kind == "box":
            sx, sy = rng.uniform(smin, smax, size=2)
        else:
            sx = sy = rng.uniform(smin, smax)
        cx = rng.uniform(sx / 2 + margin, n * hs - sx / 2 - margin)
        cy = rng.uniform(sy / 2 + margin, n * hs - sy / 2 - margin)
        # Footprint bounds relative to the centre, with a margin, must avoid the lane and the spawn square.
        ylo, yhi = cy - sy / 2 - margin - half, cy + sy / 2 + margin - half
        xlo, xhi = cx - sx / 2 - margin - half, cx + sx / 2 + margin - half
        if ylo < lane and yhi > -lane:
            continue
        if xlo < clear and xhi > -clear and ylo < clear and yhi > -clear:
            continue
        if kind == "box":
            fx = np.abs(x - cx) <= sx / 2
            fy = np.abs(x - cy) <= sy / 2
            mask = fx[:, None] & fy[None, :]
        else:
            mask = (x[:, None] - cx) ** 2 + (x[None, :] - cy) ** 2 <= (sx / 2) ** 2
        if not mask.any():
            continue
        top = _q(float(ground[mask].max()) + rng.uniform(hmin, hmax), vs)
        h[mask] = np.maximum(h[mask], top)
        out.append(dict(kind=kind, x=float(cx), y=float(cy), size_x=float(sx), size_y=float(sy), top=top))
    return out


TILE_FUNCTIONS: dict[str, Callable] = {
    "stairs": stairs_tile,
    "platforms": platforms_tile,
    "rough": rough_tile,
    "slope": slope_tile,
    "gaps": gaps_tile,
    "walls": walls_tile,
}
