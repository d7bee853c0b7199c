"""The generated terrain: one heightfield (single source of geometry) plus per-tile metadata."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import TERRAIN_TYPES, TerrainCfg
from .heightfield_mesh import heightfield_surface_height, heightfield_surface_mesh, heightfield_to_mesh


@dataclass
class Terrain:
    """A grid of tiles baked into one heightfield.

    ``heights[i, j]`` is the surface height (m) at world ``x = origin[0] + i * horizontal_scale``,
    ``y = origin[1] + j * horizontal_scale``. Tile ``(r, c)`` covers world ``x in [r * tile_size, (r + 1) *
    tile_size]``, ``y in [c * tile_size, (c + 1) * tile_size]``; the flat border lies outside, so
    ``origin = (-border, -border)``. Rows are difficulty levels (along x), columns are types (along y); the goal
    direction of every tile is +x. Cells are split along the ``(i, j) -> (i+1, j+1)`` diagonal
    (see ``heightfield_mesh``).

    Attributes:
        heights: ``np.float32 (nx, ny)``, multiples of ``vertical_scale``.
        horizontal_scale, vertical_scale: m.
        origin: world ``(x0, y0)`` of ``heights[0, 0]``.
        tile_size: m. num_rows, num_cols: tile grid. border_cells: samples of border on each side.
        tile_origins: ``np.float32 (num_rows, num_cols, 3)`` spawn point (tile centre, z on the surface).
        tile_type_names: ``list[str]`` per column. tile_type_ids: ``np.int64 (num_cols,)`` into TERRAIN_TYPES.
        tile_difficulty: ``np.float32 (num_rows,)``.
        tile_params: ``tile_params[r][c]`` dict of the realised parameters of that tile, plus ``obstacles``: one
            dict per obstacle (``kind`` box / cylinder, ``tall`` bool, tile-local centre ``x``, ``y`` and world
            centre ``world_x``, ``world_y`` in m, ``size_x``, ``size_y``, ``top``, ``height``; see
            ``terrains.tiles.add_obstacles``).
        cfg: the generating config.
        obstacle_mask: ``np.bool_ (nx, ny)``, indexed like ``heights``: True on the samples of an obstacle's
            footprint (tall or low). Defaults to all False (terrains built by hand, e.g. the evaluation scenes).
    """

    heights: np.ndarray
    horizontal_scale: float
    vertical_scale: float
    origin: tuple[float, float]
    tile_size: float
    num_rows: int
    num_cols: int
    border_cells: int
    tile_origins: np.ndarray
    tile_type_names: list[str]
    tile_type_ids: np.ndarray
    tile_difficulty: np.ndarray
    tile_params: list[list[dict]]
    cfg: TerrainCfg = field(repr=False)
    obstacle_mask: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.obstacle_mask is None:
            self.obstacle_mask = np.zeros(self.heights.shape, dtype=bool)
        self.obstacle_mask = np.asarray(self.obstacle_mask, dtype=bool)
        if self.obstacle_mask.shape != self.heights.shape:
            raise ValueError(
                f"Terrain.obstacle_mask has shape {self.obstacle_mask.shape}, heights {self.heights.shape}"
            )

    @property
    def size(self) -> tuple[float, float]:
        """``(Lx, Ly)`` metres covered by the grid (first to last sample)."""
        nx, ny = self.heights.shape
        return ((nx - 1) * self.horizontal_scale, (ny - 1) * self.horizontal_scale)

    @property
    def tile_cells(self) -> int:
        return int(round(self.tile_size / self.horizontal_scale))

    def height_at(self, x, y) -> np.ndarray:
        """Height (m) of the piecewise-linear surface at world points ``x, y`` (any matching shapes; clamped)."""
        return heightfield_surface_height(self.heights, self.horizontal_scale, self.origin, x, y)

    def triangle_mesh(self, bottom: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Watertight mesh: ``vertices np.float32 (V, 3)``, ``triangles np.int32 (T, 3)``; top = heightfield.

        Not cached (the default 10 x 20 field is ~12 M triangles, ~220 MB).
        """
        return heightfield_to_mesh(self.heights, self.horizontal_scale, self.origin, bottom)

    def tile_index_range(self, row: int, col: int) -> tuple[int, int, int, int]:
        """Sample range ``(i0, i1, j0, j1)`` (inclusive, sharing the boundary samples) of tile ``(row, col)``."""
        if not (0 <= row < self.num_rows and 0 <= col < self.num_cols):
            raise ValueError(f"tile (row={row}, col={col}) outside {self.num_rows} x {self.num_cols}")
        n, b = self.tile_cells, self.border_cells
        return b + row * n, b + (row + 1) * n, b + col * n, b + (col + 1) * n

    def surface_pieces(self) -> list[tuple[str, tuple[int, int, int, int]]]:
        """Named sample ranges ``(i0, i1, j0, j1)`` (inclusive) that tile the whole surface exactly once.

        One piece per tile plus up to four border strips (``border_x0``, ``border_x1`` spanning the full
        width in y, ``border_y0``, ``border_y1`` between them). Neighbouring pieces share boundary samples.
        """
        nx, ny = self.heights.shape
        n, b = self.tile_cells, self.border_cells
        xi0, xi1 = b, b + self.num_rows * n
        yj0, yj1 = b, b + self.num_cols * n
        pieces = []
        for r in range(self.num_rows):
            for c in range(self.num_cols):
                pieces.append((self.tile_name(r, c), self.tile_index_range(r, c)))
        if b > 0:
            pieces += [
                ("border_x0", (0, xi0, 0, ny - 1)),
                ("border_x1", (xi1, nx - 1, 0, ny - 1)),
                ("border_y0", (xi0, xi1, 0, yj0)),
                ("border_y1", (xi0, xi1, yj1, ny - 1)),
            ]
        return [(name, rng) for name, rng in pieces if rng[1] > rng[0] and rng[3] > rng[2]]

    def piece_mesh(self, index_range: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Open surface mesh of the samples ``i0..i1, j0..j1`` (inclusive), world coordinates."""
        i0, i1, j0, j1 = index_range
        hs = self.horizontal_scale
        return heightfield_surface_mesh(
            self.heights[i0 : i1 + 1, j0 : j1 + 1], hs, (self.origin[0] + i0 * hs, self.origin[1] + j0 * hs)
        )

    def tile_name(self, row: int, col: int) -> str:
        """e.g. ``tile_r03_c05_stairs_L3``."""
        return f"tile_r{row:02d}_c{col:02d}_{self.tile_type_names[col]}_L{row}"

    def tile_heights(self, row: int, col: int) -> np.ndarray:
        """``(n, n)`` view of the tile's own samples (without the shared far boundary)."""
        i0, i1, j0, j1 = self.tile_index_range(row, col)
        return self.heights[i0:i1, j0:j1]

    def tile_obstacle_mask(self, row: int, col: int) -> np.ndarray:
        """``(n, n)`` view of ``obstacle_mask`` on the tile's own samples (like ``tile_heights``)."""
        i0, i1, j0, j1 = self.tile_index_range(row, col)
        return self.obstacle_mask[i0:i1, j0:j1]

    def aim_points(self) -> np.ndarray:
        """``np.float32 (num_rows, num_cols, 2)``: world ``(x, y)`` (m) of each tile's tall obstacle nearest its spawn
        point (``tile_origins``), NaN on tiles without a tall obstacle (the target of aimed spawns,
        ``TerrainSceneCfg.aim_share``)."""
        out = np.full((self.num_rows, self.num_cols, 2), np.nan, dtype=np.float32)
        for r in range(self.num_rows):
            for c in range(self.num_cols):
                tall = [o for o in self.tile_params[r][c].get("obstacles", ()) if o.get("tall")]
                if tall:
                    ox, oy = self.tile_origins[r, c, :2]
                    o = min(tall, key=lambda o: (o["world_x"] - ox) ** 2 + (o["world_y"] - oy) ** 2)
                    out[r, c] = (o["world_x"], o["world_y"])
        return out

    def tall_obstacle_mask(self) -> np.ndarray:
        """``np.bool_ (nx, ny)``, indexed like ``heights``: the samples of ``obstacle_mask`` inside a *tall*
        obstacle's footprint (box: ``|dx| <= size_x / 2`` and ``|dy| <= size_y / 2``; cylinder: within half its
        diameter of the centre), the obstacles to walk around. All False without tall obstacles."""
        nx, ny = self.heights.shape
        hs = self.horizontal_scale
        out = np.zeros((nx, ny), dtype=bool)
        for row in self.tile_params:
            for params in row:
                for o in params.get("obstacles", ()):
                    if not o.get("tall"):
                        continue
                    rx, ry = 0.5 * o["size_x"], 0.5 * o["size_y"]
                    i0 = max(0, int(np.floor((o["world_x"] - rx - self.origin[0]) / hs)))
                    i1 = min(nx, int(np.ceil((o["world_x"] + rx - self.origin[0]) / hs)) + 1)
                    j0 = max(0, int(np.floor((o["world_y"] - ry - self.origin[1]) / hs)))
                    j1 = min(ny, int(np.ceil((o["world_y"] + ry - self.origin[1]) / hs)) + 1)
                    dx = self.origin[0] + hs * np.arange(i0, i1)[:, None] - o["world_x"]
                    dy = self.origin[1] + hs * np.arange(j0, j1)[None, :] - o["world_y"]
                    eps = 1e-6  # a sample on the footprint's edge is inside, as in the generator
                    if o["kind"] == "cylinder":
                        inside = dx**2 + dy**2 <= (rx + eps) ** 2
                    else:
                        inside = (np.abs(dx) <= rx + eps) & (np.abs(dy) <= ry + eps)
                    out[i0:i1, j0:j1] |= inside
        return out & self.obstacle_mask

    @staticmethod
    def type_id(name: str) -> int:
        return TERRAIN_TYPES.index(name)
