"""Triangle mesh of a heightfield: the same piecewise-linear surface, closed into a watertight solid.

Grid convention (shared by the whole project): ``heights[i, j]`` is the surface height at
``x = origin[0] + i * horizontal_scale``, ``y = origin[1] + j * horizontal_scale``. Each grid cell
``(i, j)-(i+1, j+1)`` is split along the diagonal from ``(i, j)`` to ``(i+1, j+1)`` into the two triangles
``[(i, j), (i+1, j), (i+1, j+1)]`` and ``[(i, j), (i+1, j+1), (i, j+1)]`` (counter-clockwise seen from +Z).
"""

from __future__ import annotations

import numpy as np


def heightfield_top_triangles(nx: int, ny: int) -> np.ndarray:
    """Triangles of the top surface over a ``(nx, ny)`` vertex grid (vertex id ``i * ny + j``).

    Returns:
        ``np.int32 (2 (nx-1) (ny-1), 3)`` vertex indices, counter-clockwise seen from +Z.
    """
    if nx < 2 or ny < 2:
        raise ValueError(f"heightfield needs at least 2x2 samples, got {nx}x{ny}")
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    v00 = (i * ny + j).ravel()
    v10 = ((i + 1) * ny + j).ravel()
    v11 = ((i + 1) * ny + j + 1).ravel()
    v01 = (i * ny + j + 1).ravel()
    t1 = np.stack([v00, v10, v11], axis=1)
    t2 = np.stack([v00, v11, v01], axis=1)
    return np.concatenate([t1, t2], axis=0).astype(np.int32)


def heightfield_triangle_count(nx: int, ny: int) -> int:
    """Triangles of ``heightfield_to_mesh`` for an ``(nx, ny)`` grid: top, four side walls, bottom fan."""
    boundary = 2 * (nx - 1) + 2 * (ny - 1)
    return 2 * (nx - 1) * (ny - 1) + 2 * boundary + boundary


def heightfield_to_mesh(
    heights: np.ndarray,
    horizontal_scale: float,
    origin: tuple[float, float] = (0.0, 0.0),
    bottom: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Watertight triangle mesh of a heightfield.

    The top surface is the heightfield itself; four side walls and a flat bottom at ``bottom``
    (default: 1 m below the lowest sample) close it, so every edge is shared by exactly two triangles.

    Args:
        heights: ``(nx, ny)`` surface heights in metres.
        horizontal_scale: grid spacing in metres.
        origin: world ``(x, y)`` of ``heights[0, 0]``.
        bottom: z of the closing bottom face in metres.

    Returns:
        ``vertices np.float32 (V, 3)`` in metres and ``triangles np.int32 (T, 3)``.
    """
    h = np.asarray(heights, dtype=np.float32)
    if h.ndim != 2:
        raise ValueError(f"heights must be 2-D (nx, ny), got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("heights contain NaN or inf")
    if horizontal_scale <= 0:
        raise ValueError(f"horizontal_scale must be > 0, got {horizontal_scale}")
    nx, ny = h.shape
    zb = float(h.min()) - 1.0 if bottom is None else float(bottom)
    if zb >= float(h.min()):
        raise ValueError(f"bottom={zb} must lie below the lowest height {float(h.min())}")

    xs = origin[0] + np.arange(nx, dtype=np.float64) * horizontal_scale
    ys = origin[1] + np.arange(ny, dtype=np.float64) * horizontal_scale
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([gx.ravel(), gy.ravel(), h.ravel()], axis=1)
    n_top = nx * ny

    # Boundary loop of top-vertex ids, counter-clockwise seen from +Z: along j=0 (i up), i=nx-1 (j up),
    # j=ny-1 (i down), i=0 (j down).
    ids = np.arange(n_top).reshape(nx, ny)
    loop = np.concatenate([ids[:-1, 0], ids[-1, :-1], ids[:0:-1, -1], ids[0, :0:-1]])
    bottom_v = top[loop].copy()
    bottom_v[:, 2] = zb
    b_ids = n_top + np.arange(len(loop))

    # Side walls: for each boundary edge (a -> b) on top, quad a, b, b', a' facing outwards.
    a, b = loop, np.roll(loop, -1)
    ab, bb = b_ids, np.roll(b_ids, -1)
    sides = np.concatenate([np.stack([a, ab, bb], 1), np.stack([a, bb, b], 1)], axis=0)

    # Bottom: fan around the centre vertex, facing -Z (clockwise seen from +Z).
    centre_id = n_top + len(loop)
    centre = np.array([[xs.mean(), ys.mean(), zb]])
    bottom_t = np.stack([np.full(len(loop), centre_id), bb, ab], axis=1)

    vertices = np.concatenate([top, bottom_v, centre], axis=0).astype(np.float32)
    triangles = np.concatenate([heightfield_top_triangles(nx, ny), sides, bottom_t], axis=0).astype(np.int32)
    return vertices, triangles


def heightfield_surface_height(
    heights: np.ndarray, horizontal_scale: float, origin: tuple[float, float], x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """Height of the piecewise-linear heightfield surface at world points (vectorised).

    Points outside the grid are clamped to its border. Uses the cell diagonal documented above.

    Args:
        x, y: world coordinates in metres, any matching shapes.

    Returns:
        heights in metres, the shape of ``x``.
    """
    h = np.asarray(heights, dtype=np.float64)
    nx, ny = h.shape
    u = np.clip((np.asarray(x, dtype=np.float64) - origin[0]) / horizontal_scale, 0.0, nx - 1 - 1e-9)
    v = np.clip((np.asarray(y, dtype=np.float64) - origin[1]) / horizontal_scale, 0.0, ny - 1 - 1e-9)
    i = np.floor(u).astype(np.int64)
    j = np.floor(v).astype(np.int64)
    fu, fv = u - i, v - j
    h00, h10, h11, h01 = h[i, j], h[i + 1, j], h[i + 1, j + 1], h[i, j + 1]
    lower = fu >= fv  # triangle (00, 10, 11)
    z_lower = h00 + fu * (h10 - h00) + fv * (h11 - h10)
    z_upper = h00 + fv * (h01 - h00) + fu * (h11 - h01)
    return np.where(lower, z_lower, z_upper)


def heightfield_surface_mesh(
    heights: np.ndarray,
    horizontal_scale: float,
    origin: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Open top-surface mesh of a heightfield (no sides, no bottom), same triangulation as above.

    Used for pieces of a larger field: a sub-grid ``heights[i0:i1 + 1, j0:j1 + 1]`` with
    ``origin + (i0, j0) * horizontal_scale`` gives the piece, and pieces sharing their boundary samples
    tile the surface exactly.

    Returns:
        ``vertices np.float32 (nx ny, 3)`` in metres and ``triangles np.int32 (2 (nx-1) (ny-1), 3)``.
    """
    h = np.asarray(heights, dtype=np.float32)
    if h.ndim != 2:
        raise ValueError(f"heights must be 2-D (nx, ny), got shape {h.shape}")
    if horizontal_scale <= 0:
        raise ValueError(f"horizontal_scale must be > 0, got {horizontal_scale}")
    nx, ny = h.shape
    xs = origin[0] + np.arange(nx, dtype=np.float64) * horizontal_scale
    ys = origin[1] + np.arange(ny, dtype=np.float64) * horizontal_scale
    vertices = np.empty((nx * ny, 3), dtype=np.float32)
    vertices[:, 0] = np.repeat(xs, ny)
    vertices[:, 1] = np.tile(ys, nx)
    vertices[:, 2] = h.ravel()
    return vertices, heightfield_top_triangles(nx, ny)
