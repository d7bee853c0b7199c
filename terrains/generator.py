"""Terrain generation from a ``TerrainCfg`` (vectorised numpy per tile) and its benchmark."""

from __future__ import annotations

import time

import numpy as np

from .config import TERRAIN_TYPES, TerrainCfg
from .terrain import Terrain
from .tiles import TILE_FUNCTIONS, add_obstacles, quantize


def _clean(v):
    """JSON-friendly copy with floats rounded to 1e-9 (realised grid values, no 0.35000000000000003)."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return round(float(v), 9) + 0.0
    if isinstance(v, np.integer):
        return int(v)
    return v


def generate_terrain(cfg: TerrainCfg | None = None) -> Terrain:
    """Generate the tile grid described by ``cfg`` (seeded, deterministic).

    Each tile draws from its own ``np.random.Generator`` spawned from ``SeedSequence(cfg.seed)``, so a tile
    depends only on the seed, its position and its parameters.
    """
    cfg = TerrainCfg() if cfg is None else cfg
    if not isinstance(cfg, TerrainCfg):
        raise ValueError(f"cfg must be a TerrainCfg, got {type(cfg).__name__}")
    hs, vs = cfg.horizontal_scale, cfg.vertical_scale
    n, b = cfg.tile_cells, cfg.border_cells
    rows, cols = cfg.num_rows, cfg.num_cols
    nx, ny = rows * n + 2 * b + 1, cols * n + 2 * b + 1
    heights = np.zeros((nx, ny), dtype=np.float32)
    obstacle_mask = np.zeros((nx, ny), dtype=bool)
    col_types = cfg.column_types()
    if len(col_types) != cols:  # cannot happen with the allocator; guard the contract
        raise ValueError(f"column allocation gave {len(col_types)} columns, expected {cols}")
    variants = [col_types[:c].count(t) for c, t in enumerate(col_types)]
    difficulty = np.array([r / (rows - 1) if rows > 1 else 0.0 for r in range(rows)], dtype=np.float32)
    seeds = np.random.SeedSequence(cfg.seed).spawn(rows * cols)
    tile_params: list[list[dict]] = [[{} for _ in range(cols)] for _ in range(rows)]
    origins = np.zeros((rows, cols, 3), dtype=np.float32)
    obstacle_types = set(cfg.obstacle_types)
    for r in range(rows):
        d = float(difficulty[r])
        for c in range(cols):
            t = col_types[c]
            rng = np.random.default_rng(seeds[r * cols + c])
            h, params = TILE_FUNCTIONS[t](n, hs, vs, d, cfg, rng, variants[c])
            i0, j0 = b + r * n, b + c * n
            obstacles = []
            if t in obstacle_types:
                obstacles, mask = add_obstacles(h, n, hs, vs, d, cfg, rng, t, params)
                obstacle_mask[i0 : i0 + n, j0 : j0 + n] = mask
                for o in obstacles:  # world centre: the tile's local frame starts at (r, c) x tile_size
                    o["world_x"], o["world_y"] = r * n * hs + o["x"], c * n * hs + o["y"]
            heights[i0 : i0 + n, j0 : j0 + n] = quantize(h, vs)
            params = dict(type=t, level=r, difficulty=d, **params, obstacles=obstacles)
            tile_params[r][c] = _clean(params)
            origins[r, c] = (
                (r + 0.5) * cfg.tile_size,
                (c + 0.5) * cfg.tile_size,
                float(heights[i0 + n // 2, j0 + n // 2]),
            )
    return Terrain(
        heights=heights,
        horizontal_scale=hs,
        vertical_scale=vs,
        origin=(-b * hs, -b * hs),
        tile_size=n * hs,
        num_rows=rows,
        num_cols=cols,
        border_cells=b,
        tile_origins=origins,
        tile_type_names=col_types,
        tile_type_ids=np.array([TERRAIN_TYPES.index(t) for t in col_types], dtype=np.int64),
        tile_difficulty=difficulty,
        tile_params=tile_params,
        cfg=cfg,
        obstacle_mask=obstacle_mask,
    )


def benchmark_generation(cfg: TerrainCfg | None = None, mesh: bool = True) -> dict:
    """Time ``generate_terrain(cfg)`` (and ``triangle_mesh()`` when ``mesh``).

    Returns:
        ``dict(terrain_generation_s, terrain_mesh_s, terrain_triangles, terrain_samples)``; the mesh entries
        are the watertight mesh's build time (s) and triangle count (0 / NaN when ``mesh`` is False).
    """
    t0 = time.perf_counter()
    terrain = generate_terrain(cfg)
    t1 = time.perf_counter()
    out = dict(
        terrain_generation_s=t1 - t0,
        terrain_samples=int(terrain.heights.size),
        terrain_mesh_s=float("nan"),
        terrain_triangles=0,
    )
    if mesh:
        _, tris = terrain.triangle_mesh()
        out["terrain_mesh_s"] = time.perf_counter() - t1
        out["terrain_triangles"] = int(tris.shape[0])
    return out
