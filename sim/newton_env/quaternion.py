"""Batched quaternion helpers in torch, Warp order (x, y, z, w). Shapes ``(..., 4)`` and ``(..., 3)``."""

from __future__ import annotations

import torch


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v`` by unit quaternions ``q`` (frame -> world)."""
    xyz, w = q[..., :3], q[..., 3:4]
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v + w * t + torch.cross(xyz, t, dim=-1)


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate world vectors ``v`` into the frame of ``q`` (world -> frame)."""
    xyz, w = q[..., :3], q[..., 3:4]
    t = 2.0 * torch.cross(xyz, v, dim=-1)
    return v - w * t + torch.cross(xyz, t, dim=-1)


def quat_from_yaw(yaw: torch.Tensor) -> torch.Tensor:
    """Quaternions ``(..., 4)`` of rotations by ``yaw`` (rad) about +z."""
    half = 0.5 * yaw
    zeros = torch.zeros_like(half)
    return torch.stack([zeros, zeros, torch.sin(half), torch.cos(half)], dim=-1)


def roll_pitch_yaw(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ZYX Euler angles (rad) of quaternions ``(..., 4)`` xyzw of any non-zero norm (``s q``: the angles of ``q``)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    n2 = (ww + xx + yy + zz).clamp_min(1.0e-30)
    roll = torch.atan2(2.0 * (w * x + y * z), ww - xx - yy + zz)
    pitch = torch.asin(torch.clamp(2.0 * (w * y - z * x) / n2, -1.0, 1.0))
    yaw = torch.atan2(2.0 * (w * z + x * y), ww + xx - yy - zz)
    return roll, pitch, yaw
