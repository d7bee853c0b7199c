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

``add_obstacles`` then bakes the obstacle overlay (tall boxes / cylinders to walk around, low slabs to step onto)
into the tile where the robot walks: a ring around the spawn point, or the band along the centre line on the
directional types (see its docstring).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .config import DIRECTIONAL_TYPES, TerrainCfg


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
    params = dict(
        direction=direction,
        step_height=sh,
        step_width=sw * hs,
        num_steps=k_max,
        platform_size=(n - 2 * k_max * sw) * hs,
    )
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
        h[a0 : a0 + sx, b0 : b0 + sy] = ph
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
    return h, dict(
        gap_width=gw * hs,
        land_width=lw * hs,
        gap_depth=depth,
        num_gaps=2 * len(starts),
        gap_starts=[s * hs for s in starts],
    )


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
            h[a0 : a0 + wt, corridor] = wh
        faces.append(s * hs)
        k += 1
    return h, dict(
        wall_height=wh,
        wall_thickness=wt * hs,
        wall_spacing=spacing * hs,
        corridor_width=2 * hw * hs,
        side_wall_height=swh,
        num_cross_walls=2 * len(faces),
        cross_wall_faces=faces,
    )


def _footprint(x: np.ndarray, kind: str, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
    """``(n, n) bool``: the tile samples ``(x[a], x[b])`` inside a box (``sx`` by ``sy``) or a cylinder
    (diameter ``sx``) centred at tile-local ``(cx, cy)``."""
    if kind == "box":
        return (np.abs(x - cx) <= sx / 2)[:, None] & (np.abs(x - cy) <= sy / 2)[None, :]
    return (x[:, None] - cx) ** 2 + (x[None, :] - cy) ** 2 <= (sx / 2) ** 2


def footprint_clear_distance(a: dict, b: dict) -> float:
    """Clear distance (m) between the footprints of obstacles ``a`` and ``b`` (dicts with ``kind``, ``x``,
    ``y``, ``size_x``, ``size_y``; boxes axis-aligned, cylinders of diameter ``size_x``); 0 where they touch."""
    dx, dy = abs(a["x"] - b["x"]), abs(a["y"] - b["y"])
    if a["kind"] == "box" and b["kind"] == "box":
        return math.hypot(
            max(0.0, dx - (a["size_x"] + b["size_x"]) / 2), max(0.0, dy - (a["size_y"] + b["size_y"]) / 2)
        )
    if a["kind"] == "cylinder" and b["kind"] == "cylinder":
        return max(0.0, math.hypot(dx, dy) - (a["size_x"] + b["size_x"]) / 2)
    box, cyl = (a, b) if a["kind"] == "box" else (b, a)
    return max(0.0, math.hypot(max(0.0, dx - box["size_x"] / 2), max(0.0, dy - box["size_y"] / 2)) - cyl["size_x"] / 2)


def edge_rise(top: np.ndarray, ground: np.ndarray, fp: np.ndarray) -> float:
    """Largest rise (m) from a sample outside the footprint ``fp`` (its ``ground``) up to a neighbour inside it
    along x or y (its ``top``); 0 where there is none. ``fp`` must not touch the array's border."""
    rise = 0.0
    for axis in (0, 1):
        lo = [slice(None), slice(None)]
        hi = [slice(None), slice(None)]
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        a, b = fp[tuple(lo)], fp[tuple(hi)]
        for inside, outside, sel in ((tuple(hi), tuple(lo), b & ~a), (tuple(lo), tuple(hi), a & ~b)):
            if sel.any():
                rise = max(rise, float((top[inside][sel] - ground[outside][sel]).max()))
    return rise


def add_obstacles(h, n, hs, vs, d, cfg: TerrainCfg, rng, tile_type: str, tile_params: dict):
    """Bake up to ``obstacles.count`` boxes / cylinders into ``h`` (in place) where the robot walks.

    Placement (every number from the ``obstacles`` table at difficulty ``d``; centres are offsets from the tile
    centre, the spawn point):

    - Non-directional types (stairs, platforms, rough, slope; the robot walks out in any direction): centres in
      the ring ``inner_radius <= r <= outer_radius`` around the centre, uniform in ``r`` and in the angle.
    - Directional types (``DIRECTIONAL_TYPES``: gaps, walls; the robot walks along x): centres at
      ``inner_radius <= |x| <= outer_radius``, the first obstacle ahead (+x) and the second behind (-x) crossing
      the centre line (``y = 0``), the others on either side within ``lane_width / 2`` of it (gaps) or inside
      the corridor (walls). Gaps obstacles stand on land (``margin`` from a trench). Walls obstacles lie on
      the corridor floor; a tall one leaves ``passage_width`` free beside it (its width is capped to the
      corridor minus that), and where the corridor cannot (its floor, the clear width less one cell, narrower
      than ``size_min + passage_width``: d > 0.82 with the defaults) every obstacle there is low.
    - Everywhere: ``outer_radius`` shrinks to keep the footprint ``margin`` inside the tile (so small tiles
      get fewer or none), footprints keep ``margin`` from the spawn square and ``min_gap`` clear from each
      other. An obstacle that does not fit is redrawn (100 tries per obstacle in all), so a crowded tile may
      get fewer than ``count``.

    Kinds: with probability ``low_share`` an obstacle is *low*, a slab following the ground (every footprint
    sample raised by the same ``low_height_min..max``, so each edge is a step of about that height, also on
    slopes and rough ground), redrawn where its edge would lie on a riser top, a block or a cross wall (a rise
    from a sample beside it to its top above ``low_edge_step``); else *tall*, a flat top
    ``tall_height_min..max`` above the footprint's highest ground (to be walked around). Footprints are the
    samples within the box / cylinder.

    Returns:
        ``(obstacles, mask)``: a list of dicts (``kind`` box / cylinder, ``tall`` bool, tile-local centre ``x``,
        ``y`` in metres, ``size_x``, ``size_y`` (cylinder: both the diameter), ``top`` (highest surface point),
        ``height`` (tall: top above the footprint's highest ground; low: slab thickness)) and the ``(n, n)
        bool`` footprint samples of all of them.
    """

    def p(name):
        return cfg.param("obstacles", name, d)

    mask = np.zeros((n, n), dtype=bool)
    count = int(round(p("count")))
    if count == 0:
        return [], mask
    smin, smax = p("size_min"), p("size_max")
    low_share, margin, min_gap = p("low_share"), p("margin"), p("min_gap")
    inner, outer = p("inner_radius"), p("outer_radius")
    clear = cfg.param("spawn", "clear_size", d) / 2.0
    half = n * hs / 2.0  # tile-local coordinate of the centre
    x = np.arange(n) * hs
    ground = h.copy()  # obstacles stand on the ground, not on each other
    directional = tile_type in DIRECTIONAL_TYPES
    keep_out = np.zeros((n, n), dtype=bool)
    if tile_type == "gaps":
        keep_out = _dilate(ground < -vs / 2, int(math.ceil(margin / hs - 1e-9)))
    if tile_type == "walls":
        hw = int(round(tile_params["corridor_width"] / 2 / hs))
        b_lo, b_hi = n // 2 - hw, n // 2 + hw - 1  # floor columns of the corridor (cross walls included)
        floor = (b_hi - b_lo) * hs  # span of the floor samples (the clear width at half wall height less a cell)
        passage = p("passage_width")
    out: list[dict] = []
    tries = slot_tries = 0
    while len(out) < count and tries < 100 * count:
        tries += 1
        slot_tries += 1
        slot = len(out)
        if slot_tries == 1:  # the kind is drawn once per obstacle, so redraws of its spot keep the share
            slot_tall = bool(rng.random() >= low_share)
        on_line = directional and slot < 2 and slot_tries <= 50
        tall = slot_tall and not (on_line and slot_tries > 25)  # an on-line spot may only fit a low one
        kind = "box" if rng.random() < 0.5 else "cylinder"
        y_max = smax
        if tile_type == "walls":
            if tall and floor - passage < smin:
                tall = False
            y_max = min(smax, floor - passage if tall else floor)
        if kind == "box":
            sx, sy = rng.uniform(smin, smax), rng.uniform(smin, max(smin, y_max))
        else:
            sx = sy = rng.uniform(smin, max(smin, y_max))
        r_hi = min(outer, half - margin - hs - max(sx, sy) / 2)
        if r_hi < inner:
            continue
        if directional:
            sign = 1.0 if slot == 0 else -1.0 if slot == 1 else (1.0 if rng.random() < 0.5 else -1.0)
            ox = sign * rng.uniform(inner, r_hi)
            if on_line:  # the footprint covers the centre line's samples
                oy = rng.uniform(-1.0, 1.0) * max(0.0, sy / 2 - hs)
            elif tile_type == "walls":  # inside the corridor; a tall one leaves the passage on a random side
                lo, hi = (b_lo - n / 2) * hs + sy / 2, (b_hi - n / 2) * hs - sy / 2
                if tall:
                    lo, hi = (lo + passage, hi) if rng.random() < 0.5 else (lo, hi - passage)
                oy = rng.uniform(lo, max(lo, hi))
            else:
                lane = p("lane_width") / 2.0
                oy = rng.uniform(-lane, lane)
        else:
            rad, ang = rng.uniform(inner, r_hi), rng.uniform(-math.pi, math.pi)
            ox, oy = rad * math.cos(ang), rad * math.sin(ang)
        # The footprint's bounding box, widened by the margin, stays off the spawn square.
        if abs(ox) < clear + margin + sx / 2 and abs(oy) < clear + margin + sy / 2:
            continue
        new = dict(kind=kind, tall=tall, x=float(half + ox), y=float(half + oy), size_x=float(sx), size_y=float(sy))
        if any(footprint_clear_distance(new, o) < min_gap for o in out):
            continue
        fp = _footprint(x, kind, new["x"], new["y"], sx, sy)
        if not fp.any() or (fp & keep_out).any():
            continue
        if tile_type == "walls":
            cols = np.flatnonzero(fp.any(axis=0))
            if cols[0] < b_lo or cols[-1] > b_hi:
                continue
            if tall and max(cols[0] - b_lo, b_hi - cols[-1]) * hs < passage - 1e-9:
                continue
        if tall:
            base = float(ground[fp].max())
            top = _q(base + rng.uniform(p("tall_height_min"), p("tall_height_max")), vs)
            h[fp] = top
            height = top - base
        else:
            height = _q(rng.uniform(p("low_height_min"), p("low_height_max")), vs)
            slab = np.where(fp, ground + height, ground)
            if edge_rise(slab, ground, fp) > p("low_edge_step") + 1e-9:  # its edge lies on a riser top
                continue
            h[fp] = slab[fp]
            top = float(h[fp].max())
        mask |= fp
        new.update(top=float(top), height=float(height))
        out.append(new)
        slot_tries = 0
    return out, mask


TILE_FUNCTIONS: dict[str, Callable] = {
    "stairs": stairs_tile,
    "platforms": platforms_tile,
    "rough": rough_tile,
    "slope": slope_tile,
    "gaps": gaps_tile,
    "walls": walls_tile,
}
