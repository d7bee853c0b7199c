"""Pinhole depth-camera model (D435i-like) and its mounting on the Lite3 base.

Camera frame (the "camera body" frame used by the kernels): x forward along the optical axis, y left, z up.
Pixel ``(u, v)`` (column, row; row 0 at the top of the image) looks along the un-normalised direction

    d_cam = (1, -(u + 0.5 - cx) / fx, -(v + 0.5 - cy) / fy)

whose forward component is 1, so the ray parameter ``t`` of ``origin + t * d_world`` *is* the z-depth
(distance along the optical axis) of the hit. Camera pose = base pose * mounting (``pos_offset`` in the base
frame, then a pitch of ``pitch_deg`` downwards about the base y axis) * per-render shake rotation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

BACKENDS = ("heightfield", "mesh")
NEAR_MODES = ("near", "zero")


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


@dataclass
class DepthCameraCfg:
    """Depth camera intrinsics, mounting and clipping.

    Attributes:
        width, height: image resolution in pixels (network resolution, default 64 x 48).
        hfov_deg, vfov_deg: full horizontal / vertical field of view in degrees (D435i depth: ~87 x 58).
            Intrinsics follow from FOV and resolution, so a 848 x 480 camera with the same FOV is the native
            sensor the 64 x 48 image is a resize of (non-square network pixels are intended).
        pos_offset: camera optical centre in the base frame, metres (Lite3 head, front of the trunk).
        pitch_deg: downward pitch of the optical axis in degrees (positive looks down).
        near: near clip in metres. Hits closer than ``near`` return ``near`` (``near_mode="near"``) or 0
            (``near_mode="zero"``, like a real D435 reporting "invalid"); both normalise to 0.
        far: far clip in metres. No hit or a hit beyond ``far`` returns ``far``.
        backend: ``"heightfield"`` (fast 2.5-D DDA ray marcher) or ``"mesh"`` (``wp.mesh_query_ray`` on the BVH).
    """

    width: int = 64
    height: int = 48
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    pos_offset: tuple[float, float, float] = (0.29, 0.0, 0.04)
    pitch_deg: float = 30.0
    near: float = 0.1
    far: float = 2.0
    near_mode: str = "near"
    backend: str = "heightfield"

    def __post_init__(self):
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"DepthCameraCfg.{name} must be a positive int, got {v!r}")
            setattr(self, name, int(v))
        for name in ("hfov_deg", "vfov_deg"):
            v = _finite(f"DepthCameraCfg.{name}", getattr(self, name))
            if not 0.0 < v < 179.0:
                raise ValueError(f"DepthCameraCfg.{name} must lie in (0, 179) degrees, got {v}")
            setattr(self, name, v)
        if len(tuple(self.pos_offset)) != 3:
            raise ValueError(f"DepthCameraCfg.pos_offset must have 3 entries, got {self.pos_offset!r}")
        self.pos_offset = tuple(_finite("DepthCameraCfg.pos_offset", x) for x in self.pos_offset)
        self.pitch_deg = _finite("DepthCameraCfg.pitch_deg", self.pitch_deg)
        if not -90.0 <= self.pitch_deg <= 90.0:
            raise ValueError(f"DepthCameraCfg.pitch_deg must lie in [-90, 90], got {self.pitch_deg}")
        self.near = _finite("DepthCameraCfg.near", self.near)
        self.far = _finite("DepthCameraCfg.far", self.far)
        if self.near <= 0.0:
            raise ValueError(f"DepthCameraCfg.near must be > 0, got {self.near}")
        if not self.near < self.far <= 10.0:
            raise ValueError(f"DepthCameraCfg.far must satisfy near < far <= 10 m, got far={self.far}")
        if self.near_mode not in NEAR_MODES:
            raise ValueError(f"DepthCameraCfg.near_mode must be one of {NEAR_MODES}, got {self.near_mode!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"DepthCameraCfg.backend must be one of {BACKENDS}, got {self.backend!r}")

    # --- intrinsics -------------------------------------------------------------------------------------------
    @property
    def fx(self) -> float:
        """Focal length in pixels along u (columns)."""
        return 0.5 * self.width / math.tan(math.radians(0.5 * self.hfov_deg))

    @property
    def fy(self) -> float:
        """Focal length in pixels along v (rows)."""
        return 0.5 * self.height / math.tan(math.radians(0.5 * self.vfov_deg))

    @property
    def cx(self) -> float:
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        return 0.5 * self.height

    @property
    def near_value(self) -> float:
        """Depth written for hits closer than ``near`` (metres)."""
        return self.near if self.near_mode == "near" else 0.0

    @property
    def resolution(self) -> str:
        """``"WxH"``, e.g. ``"64x48"``."""
        return f"{self.width}x{self.height}"

    def mount_quat(self) -> tuple[float, float, float, float]:
        """Mounting rotation base -> camera body frame, (x, y, z, w): pitch down about +y by ``pitch_deg``."""
        a = math.radians(self.pitch_deg)
        return (0.0, math.sin(0.5 * a), 0.0, math.cos(0.5 * a))

    def pixel_directions(self) -> np.ndarray:
        """Un-normalised ray directions in the camera body frame, forward component 1.

        Returns:
            ``np.float64 (H, W, 3)``.
        """
        u = (np.arange(self.width) + 0.5 - self.cx) / self.fx
        v = (np.arange(self.height) + 0.5 - self.cy) / self.fy
        vv, uu = np.meshgrid(v, u, indexing="ij")
        return np.stack([np.ones_like(uu), -uu, -vv], axis=-1)


# --- device-side camera model (shared by both ray-cast back-ends) ---------------------------------------------
@wp.func
def camera_ray(
    base_pos: wp.vec3,
    base_quat: wp.quat,
    shake_quat: wp.quat,
    mount_pos: wp.vec3,
    mount_quat: wp.quat,
    intr: wp.vec4,
    u: int,
    v: int,
):
    """World ray of pixel (u, v): origin (m) and direction with unit optical-axis component (t = z-depth).

    ``intr`` = (fx, fy, cx, cy) pixels; camera rotation = base * mount * shake.
    """
    qb = wp.normalize(base_quat)
    q = qb * mount_quat * shake_quat
    o = base_pos + wp.quat_rotate(qb, mount_pos)
    dc = wp.vec3(1.0, -(float(u) + 0.5 - intr[2]) / intr[0], -(float(v) + 0.5 - intr[3]) / intr[1])
    return o, wp.quat_rotate(q, dc)


@wp.func
def clip_depth(t: float, near: float, far: float, near_value: float) -> float:
    """Reported z-depth of a hit at z-depth ``t`` (m; ``t < 0`` = no hit): far if none within ``far``,
    ``near_value`` closer than ``near``."""
    z = far
    if t >= 0.0 and t < far:
        z = t
        if t < near:
            z = near_value
    return z
