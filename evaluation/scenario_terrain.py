"""Small custom heightfields for evaluation, wrapped as ``terrains.Terrain`` objects the env accepts.

Layout of every scenario field: the robot spawns at world ``(0, 0)`` facing +x on a flat 1 m pad; the field
spans ``x in [-x_back, length]``, ``y in [-half_width, half_width]``, ``horizontal_scale`` 0.05 m,
``vertical_scale`` 0.005 m. ``tile_origins`` has one entry (the spawn point), so with ``curriculum=False``
every env (= trial) spawns there, spread by ``spawn_spread``. Robots live in separate worlds, so trials share
the field without touching each other.
"""

from __future__ import annotations

import numpy as np

from terrains import TERRAIN_TYPES, Terrain, TerrainCfg

HS = 0.05
VS = 0.005


def rough_noise(
    shape: tuple[int, int], amplitude: float, rng: np.random.Generator, cell: float = 0.2, hs: float = HS
) -> np.ndarray:
    """Bilinear-interpolated uniform noise in ``[-amplitude, amplitude]`` on a ``cell``-m coarse grid (like the
    generator's 'rough' tile)."""
    nx, ny = shape
    k = max(1, int(round(cell / hs)))
    cx, cy = nx // k + 2, ny // k + 2
    coarse = rng.uniform(-amplitude, amplitude, size=(cx, cy))
    xi = np.arange(nx) / k
    yj = np.arange(ny) / k
    i0 = np.floor(xi).astype(int)
    j0 = np.floor(yj).astype(int)
    fx = (xi - i0)[:, None]
    fy = (yj - j0)[None, :]
    c00 = coarse[i0][:, j0]
    c10 = coarse[i0 + 1][:, j0]
    c01 = coarse[i0][:, j0 + 1]
    c11 = coarse[i0 + 1][:, j0 + 1]
    return (c00 * (1 - fx) * (1 - fy) + c10 * fx * (1 - fy) + c01 * (1 - fx) * fy + c11 * fx * fy).astype(np.float32)


class FieldBuilder:
    """Accumulates a heightfield over world x/y; ``finish()`` returns the ``Terrain``."""

    def __init__(self, length: float, half_width: float = 3.0, x_back: float = 2.0, hs: float = HS):
        self.hs = hs
        self.x0, self.y0 = -x_back, -half_width
        nx = int(round((length + x_back) / hs)) + 1
        ny = int(round(2 * half_width / hs)) + 1
        self.heights = np.zeros((nx, ny), dtype=np.float32)
        self.x = self.x0 + np.arange(nx) * hs
        self.y = self.y0 + np.arange(ny) * hs
        self.features: list[dict] = []

    def _box_mask(self, x_range, y_range) -> np.ndarray:
        mx = (self.x >= x_range[0]) & (self.x <= x_range[1])
        my = (self.y >= y_range[0]) & (self.y <= y_range[1])
        return mx[:, None] & my[None, :]

    def rough(self, x_range, amplitude: float, rng: np.random.Generator, blend: float = 0.5) -> None:
        """Rough ground over ``x_range`` (all y), ramped in over ``blend`` m at both ends."""
        noise = rough_noise(self.heights.shape, amplitude, rng, hs=self.hs)
        ramp = np.clip(np.minimum(self.x - x_range[0], x_range[1] - self.x) / max(blend, 1e-6), 0.0, 1.0)
        self.heights += noise * ramp[:, None]
        self.features.append(dict(kind="rough", x_range=list(x_range), amplitude=amplitude))

    def platform(self, x_start: float, height: float, x_end: float | None = None, y_range=None) -> None:
        """Raise ``x >= x_start`` (to ``x_end``, over ``y_range``; default: full width) to ``height`` m."""
        x_end = self.x[-1] + 1.0 if x_end is None else x_end
        y_range = (self.y[0] - 1.0, self.y[-1] + 1.0) if y_range is None else y_range
        m = self._box_mask((x_start, x_end), y_range)
        self.heights[m] = np.maximum(self.heights[m], height)
        self.features.append(dict(kind="platform", x_start=x_start, x_end=float(min(x_end, self.x[-1])), height=height))

    def box(self, centre_xy, size_xy, height: float) -> dict:
        """A box obstacle ``height`` m above the ground (footprint centre, full sizes)."""
        (cx, cy), (sx, sy) = centre_xy, size_xy
        xr, yr = (cx - sx / 2, cx + sx / 2), (cy - sy / 2, cy + sy / 2)
        m = self._box_mask(xr, yr)
        top = float(self.heights[m].max()) + height
        self.heights[m] = top
        feat = dict(kind="box", x_range=list(xr), y_range=list(yr), top=top)
        self.features.append(feat)
        return feat

    def flatten_pad(self, centre=(0.0, 0.0), size: float = 1.0) -> None:
        h = size / 2
        m = self._box_mask((centre[0] - h, centre[0] + h), (centre[1] - h, centre[1] + h))
        self.heights[m] = 0.0

    def finish(self, type_name: str, difficulty: float = 1.0, spawn=(0.0, 0.0)) -> Terrain:
        h = (np.round(self.heights / VS) * VS).astype(np.float32)
        i = int(round((spawn[0] - self.x0) / self.hs))
        j = int(round((spawn[1] - self.y0) / self.hs))
        origins = np.array([[[spawn[0], spawn[1], float(h[i, j])]]], dtype=np.float32)
        # TerrainCfg only carries metadata here (tile_size = field length, a multiple of the scale).
        cells = self.heights.shape[0] - 1
        cfg = TerrainCfg(
            num_rows=1,
            num_cols=1,
            tile_size=cells * self.hs,
            horizontal_scale=self.hs,
            vertical_scale=VS,
            border_size=0.0,
            types=(type_name,),
            obstacle_types=(),
        )
        return Terrain(
            heights=h,
            horizontal_scale=self.hs,
            vertical_scale=VS,
            origin=(self.x0, self.y0),
            tile_size=cells * self.hs,
            num_rows=1,
            num_cols=1,
            border_cells=0,
            tile_origins=origins,
            tile_type_names=[type_name],
            tile_type_ids=np.array([TERRAIN_TYPES.index(type_name)], dtype=np.int64),
            tile_difficulty=np.array([difficulty], dtype=np.float32),
            tile_params=[[dict(type=type_name, features=self.features)]],
            cfg=cfg,
        )
