"""Ray-cast scene: the terrain heightfield on the device (for the fast marcher and the height scans), a coarse
max-height level (empty-space skipping), and a lazily built ``wp.Mesh`` BVH of the same surface.

Grid convention: see ``terrains/heightfield_mesh.py`` (``heights[i, j]`` at ``x = origin[0] + i * hs``,
``y = origin[1] + j * hs``; cell diagonal from ``(i, j)`` to ``(i+1, j+1)``).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from terrains.heightfield_mesh import heightfield_surface_height, heightfield_to_mesh


def _validate_heights(heights, name: str = "heights") -> np.ndarray:
    try:
        h = np.asarray(heights, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array") from None
    if h.ndim != 2:
        raise ValueError(f"{name} must be 2-D (nx, ny), got shape {h.shape}")
    if h.shape[0] < 2 or h.shape[1] < 2:
        raise ValueError(f"{name} needs at least 2x2 samples, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError(f"{name} contain NaN or inf")
    return np.ascontiguousarray(h)


def block_max_heights(heights: np.ndarray, block: int) -> np.ndarray:
    """Max height of each ``block x block`` cell block, including the shared border vertices.

    Block ``(bi, bj)`` covers cells ``[bi*B, (bi+1)*B) x [bj*B, (bj+1)*B)`` i.e. vertices up to ``(bi+1)*B``.

    Returns:
        ``np.float32 (ceil((nx-1)/B), ceil((ny-1)/B))`` metres.
    """
    nx, ny = heights.shape
    nbx, nby = -(-(nx - 1) // block), -(-(ny - 1) // block)
    px, py = nbx * block + 1, nby * block + 1
    pad = np.full((px, py), -np.inf, dtype=np.float32)
    pad[:nx, :ny] = heights
    # cell max over its 4 vertices, then block max over cells
    cell = np.maximum(np.maximum(pad[:-1, :-1], pad[1:, :-1]), np.maximum(pad[:-1, 1:], pad[1:, 1:]))
    out = cell.reshape(nbx, block, nby, block).max(axis=(1, 3))
    return np.ascontiguousarray(out.astype(np.float32))


class RaycastScene:
    """Terrain geometry for ray casting, on one Warp device.

    Attributes:
        heights: ``wp.array2d(float32) (nx, ny)`` metres.
        block_max: ``wp.array2d(float32) (nbx, nby)`` max height per ``block_size`` cell block, metres.
        horizontal_scale: grid spacing (m); origin: world ``(x0, y0)`` of ``heights[0, 0]``.
        mesh: ``wp.Mesh`` of ``heightfield_to_mesh(heights)`` (built on first access, refit on ``update_heights``).
    """

    def __init__(
        self,
        heights: np.ndarray,
        horizontal_scale: float,
        origin: tuple[float, float] = (0.0, 0.0),
        device: str = "cpu",
        block_size: int = 8,
    ):
        h = _validate_heights(heights)
        try:
            hs = float(horizontal_scale)
        except (TypeError, ValueError):
            raise ValueError(f"horizontal_scale must be a number, got {horizontal_scale!r}") from None
        if not math.isfinite(hs) or hs <= 0.0:
            raise ValueError(f"horizontal_scale must be finite and > 0, got {horizontal_scale!r}")
        try:
            ox, oy = (float(v) for v in origin)
        except (TypeError, ValueError):
            raise ValueError(f"origin must be (x0, y0), got {origin!r}") from None
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ValueError(f"origin must be finite, got {origin!r}")
        if isinstance(block_size, bool) or not isinstance(block_size, (int, np.integer)) or block_size < 1:
            raise ValueError(f"block_size must be a positive int, got {block_size!r}")
        try:
            self.wp_device = wp.get_device(device)
        except Exception as exc:  # noqa: BLE001 - Warp raises several types
            raise ValueError(f"device {device!r} is not a Warp device: {exc}") from None
        self.device = str(device)
        self.horizontal_scale = hs
        self.origin = (ox, oy)
        self.origin_wp = wp.vec2(ox, oy)
        self.block_size = int(block_size)
        self.nx, self.ny = h.shape
        self._heights_np = h
        self.heights = wp.array(h, dtype=wp.float32, device=self.wp_device)
        self.block_max = wp.array(block_max_heights(h, self.block_size), dtype=wp.float32, device=self.wp_device)
        self._mesh: wp.Mesh | None = None
        self._mesh_points: wp.array | None = None
        self._mesh_indices: wp.array | None = None

    # --- constructors -------------------------------------------------------------------------------------------
    @classmethod
    def from_heightfield(
        cls, heights: np.ndarray, horizontal_scale: float, origin=(0.0, 0.0), device: str = "cpu", block_size: int = 8
    ) -> RaycastScene:
        """Scene from a raw heightfield ``(nx, ny)`` metres (obstacles baked in)."""
        return cls(heights, horizontal_scale, origin, device, block_size)

    @classmethod
    def from_terrain(cls, terrain, device: str = "cpu", block_size: int = 8) -> RaycastScene:
        """Scene from a ``terrains.Terrain`` (reads ``heights``, ``horizontal_scale``, ``origin``)."""
        for attr in ("heights", "horizontal_scale", "origin"):
            if not hasattr(terrain, attr):
                raise ValueError(f"terrain has no attribute {attr!r}")
        origin = tuple(terrain.origin)[:2]
        return cls(terrain.heights, terrain.horizontal_scale, origin, device, block_size)

    # --- geometry -----------------------------------------------------------------------------------------------
    @property
    def heights_np(self) -> np.ndarray:
        """Host copy of the heightfield ``(nx, ny)`` metres (not for step paths)."""
        return self._heights_np

    @property
    def size(self) -> tuple[float, float]:
        """``(Lx, Ly)`` metres covered by the grid."""
        return ((self.nx - 1) * self.horizontal_scale, (self.ny - 1) * self.horizontal_scale)

    @property
    def num_triangles(self) -> int:
        """Triangles of the watertight mesh (top surface + side walls + bottom fan)."""
        top = 2 * (self.nx - 1) * (self.ny - 1)
        loop = 2 * (self.nx - 1) + 2 * (self.ny - 1)
        return top + 2 * loop + loop

    def height_at(self, x, y) -> np.ndarray:
        """Host-side surface height at world ``(x, y)`` (numpy, vectorised, clamped to the grid)."""
        return heightfield_surface_height(self._heights_np, self.horizontal_scale, self.origin, x, y)

    @property
    def mesh(self) -> wp.Mesh:
        """``wp.Mesh`` BVH of the watertight heightfield mesh (built once, on first access)."""
        if self._mesh is None:
            verts, tris = heightfield_to_mesh(self._heights_np, self.horizontal_scale, self.origin)
            self._mesh_points = wp.array(verts, dtype=wp.vec3, device=self.wp_device)
            self._mesh_indices = wp.array(tris.reshape(-1), dtype=wp.int32, device=self.wp_device)
            self._mesh = wp.Mesh(points=self._mesh_points, indices=self._mesh_indices)
        return self._mesh

    def update_heights(self, heights: np.ndarray) -> None:
        """Replace the heightfield values (same shape); updates the mip level and refits the BVH if built."""
        h = _validate_heights(heights)
        if h.shape != (self.nx, self.ny):
            raise ValueError(f"heights shape {h.shape} differs from the scene's {(self.nx, self.ny)}")
        self._heights_np = h
        self.heights.assign(h)
        self.block_max.assign(block_max_heights(h, self.block_size))
        if self._mesh is not None:
            verts, _ = heightfield_to_mesh(h, self.horizontal_scale, self.origin)
            self._mesh_points.assign(verts)
            self._mesh.refit()


def check_sensor_args(cfg, cfg_type: type, scene: RaycastScene, num_envs: int, device: str | None) -> str:
    """Validate the common constructor arguments of a ray-cast sensor; returns the device string."""
    if not isinstance(cfg, cfg_type):
        raise ValueError(f"cfg must be a {cfg_type.__name__}, got {type(cfg).__name__}")
    if not isinstance(scene, RaycastScene):
        raise ValueError(f"scene must be a RaycastScene, got {type(scene).__name__}")
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs <= 0:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    device = scene.device if device is None else str(device)
    if wp.get_device(device) != scene.wp_device:
        raise ValueError(f"device {device!r} differs from the scene's device {scene.device!r}")
    return device
