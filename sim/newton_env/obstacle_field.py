"""Distance to the nearest tall obstacle on the terrain grid, and the speed at which a base closes in on one.

A tall obstacle (``Terrain.tall_obstacle_mask``) is one to walk around. Built once per env from the terrain: for
every heightfield sample the Euclidean distance ``d`` (m) to the nearest tall footprint sample and the unit
direction ``g`` in which ``d`` grows (away from it), as one ``(nx, ny, 3)`` tensor ``[d, g_x, g_y]``. Per step one
gather at the base's sample gives both, with no host sync (CUDA-graph safe).

``approach(base_xy, vel_xy)`` is the reward term ``obstacle_approach`` (``sim.newton_env.rewards``):
``max(0, -v . g) * max(0, 1 - d / radius)``, in m/s: the base's speed towards the nearest tall obstacle, weighted by
how close it is (1 on the footprint, 0 from ``radius`` on). Walking past one (``v`` across ``g``), away from one, or
anywhere farther than ``radius`` costs nothing; walking into one costs every step of the approach, not only the
step of the contact.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch


def distance_and_direction(mask: np.ndarray, spacing: float, max_distance: float) -> np.ndarray:
    """``np.float32 (nx, ny, 3)``: per sample the distance (m, capped at ``max_distance``) to the nearest True
    sample of ``mask (nx, ny) bool`` (0 on them) and the unit vector ``(g_x, g_y)`` along which it grows (the
    normalised central-difference gradient; 0 where it is flat: on a footprint, beyond the cap)."""
    mask = np.asarray(mask, dtype=bool)
    out = np.zeros((*mask.shape, 3), dtype=np.float32)
    if not mask.any():
        out[..., 0] = max_distance
        return out
    # cv2: the distance of every non-zero pixel to the nearest zero pixel, in pixels (exact Euclidean).
    d = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)
    d = np.minimum(d * spacing, max_distance)
    gx, gy = np.gradient(d, spacing)
    norm = np.hypot(gx, gy)
    unit = np.where(norm > 1e-6, 1.0 / np.maximum(norm, 1e-6), 0.0)
    out[..., 0], out[..., 1], out[..., 2] = d, gx * unit, gy * unit
    return out


class TallObstacleField:
    """The tall-obstacle distance field of one terrain on the env's device.

    ``field``: ``(nx, ny, 3)`` float32 ``[d (m), g_x, g_y]`` (``distance_and_direction``); ``origin``: world
    ``(x, y)`` m of sample ``[0, 0]``; ``spacing``: m between samples; ``radius``: m, where the approach weight
    reaches 0.
    """

    def __init__(self, terrain, radius: float, device: torch.device | str, mask: np.ndarray | None = None):
        """``mask``: the terrain's ``tall_obstacle_mask()`` where the caller has it already (else computed here)."""
        if not radius > 0:
            raise ValueError(f"TallObstacleField: radius must be > 0 m, got {radius}")
        self.radius = float(radius)
        self.spacing = float(terrain.horizontal_scale)
        self.origin = (float(terrain.origin[0]), float(terrain.origin[1]))
        # Two samples beyond the radius keep the gradient exact up to it.
        mask = terrain.tall_obstacle_mask() if mask is None else mask
        field = distance_and_direction(mask, self.spacing, self.radius + 2 * self.spacing)
        self.field = torch.as_tensor(field, device=device)

    @staticmethod
    def of(terrain, radius: float, device) -> TallObstacleField | None:
        """The field, or None where the terrain has no tall obstacle (the evaluation scenes, flat ground)."""
        if terrain is None or not hasattr(terrain, "tall_obstacle_mask"):
            return None
        mask = terrain.tall_obstacle_mask()
        return TallObstacleField(terrain, radius, device, mask) if mask.any() else None

    def lookup(self, xy: torch.Tensor) -> torch.Tensor:
        """``(N, 3)`` ``[d, g_x, g_y]`` at the samples nearest the world points ``xy (N, 2)`` m (clamped to grid)."""
        nx, ny = self.field.shape[:2]
        i = ((xy[:, 0] - self.origin[0]) / self.spacing).round().long().clamp(0, nx - 1)
        j = ((xy[:, 1] - self.origin[1]) / self.spacing).round().long().clamp(0, ny - 1)
        return self.field[i, j]

    def approach(self, xy: torch.Tensor, vel_xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(approach (N,) m/s, distance (N,) m)`` for bases at ``xy (N, 2)`` m moving at ``vel_xy (N, 2)`` m/s
        (world frame): the module's ``max(0, -v . g) * max(0, 1 - d / radius)`` and ``d``."""
        f = self.lookup(xy)
        d = f[:, 0]
        closing = torch.clamp(-(vel_xy[:, 0] * f[:, 1] + vel_xy[:, 1] * f[:, 2]), min=0.0)
        return closing * torch.clamp(1.0 - d / self.radius, min=0.0), d
