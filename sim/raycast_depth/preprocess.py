"""Depth preprocessing to the network input: clipped, normalised depth in [0, 1] (0 = near, 1 = far).

Training path (torch, on device) here; the deployment path (OpenCV, host, RealSense D435i ``uint16`` millimetres:
``fill_holes``, ``preprocess_depth_cv``, ``depth_to_mm``) is ``robot_runtime.depth``, re-exported here.
"""

from __future__ import annotations

import torch

from robot_runtime.depth import (  # the deployment path lives with the robot runtime (numpy + OpenCV, no torch)
    HOLE_FILLS,
    INTERPOLATIONS,
    check_clip_range,
    depth_to_mm,
    fill_holes,
    preprocess_depth_cv,
)

__all__ = [
    "HOLE_FILLS",
    "INTERPOLATIONS",
    "depth_to_mm",
    "fill_holes",
    "preprocess_depth_cv",
    "preprocess_depth_torch",
]


def preprocess_depth_torch(
    depth_m: torch.Tensor, near: float = 0.1, far: float = 2.0, out: torch.Tensor | None = None
) -> torch.Tensor:
    """``(N, H, W)`` metres -> ``(N, H, W)`` in [0, 1]: ``(clip(d, near, far) - near) / (far - near)``.

    Zeros (holes, blocked camera, below-near in ``near_mode="zero"``) clip to near -> 0. ``out`` may alias
    ``depth_m`` (in place) or be a preallocated tensor of the same shape.
    """
    if not isinstance(depth_m, torch.Tensor) or depth_m.dim() != 3:
        raise ValueError(f"depth_m must be a (N, H, W) tensor, got {getattr(depth_m, 'shape', type(depth_m))}")
    check_clip_range(near, far)
    if out is None:
        out = torch.empty_like(depth_m)
    torch.clamp(depth_m, near, far, out=out)
    return out.sub_(near).div_(far - near).clamp_(0.0, 1.0)
