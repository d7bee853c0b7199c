"""Height scans: terrain height (exact piecewise-linear surface via the cell diagonal) minus a reference height.

One kernel serves both scans: ``G`` centres per env (1 base, 4 feet) x ``K`` planar offsets, yaw-aligned with
the base heading. ``out[n, g, k] = clip(surface(c + Rz(yaw) off_k) - c.z, lo, hi)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from .depth_camera import check_tensor, warp_stream
from .scene import RaycastScene, check_sensor_args

wp.set_module_options({"enable_backward": False})


@wp.func
def surface_height(heights: wp.array2d(dtype=float), hs: float, origin: wp.vec2, x: float, y: float) -> float:
    """Height (m) of the heightfield surface at world (x, y), clamped to the grid (diagonal (i,j)-(i+1,j+1))."""
    nx = heights.shape[0]
    ny = heights.shape[1]
    gu = (x - origin[0]) / hs
    gv = (y - origin[1]) / hs
    i = wp.clamp(int(wp.floor(gu)), 0, nx - 2)
    j = wp.clamp(int(wp.floor(gv)), 0, ny - 2)
    fu = wp.clamp(gu - float(i), 0.0, 1.0)
    fv = wp.clamp(gv - float(j), 0.0, 1.0)
    h00 = heights[i, j]
    h10 = heights[i + 1, j]
    h11 = heights[i + 1, j + 1]
    h01 = heights[i, j + 1]
    if fu >= fv:
        return h00 + fu * (h10 - h00) + fv * (h11 - h10)
    return h00 + fv * (h01 - h00) + fu * (h11 - h01)


@wp.kernel
def height_scan_kernel(
    heights: wp.array2d(dtype=float),
    hs: float,
    origin: wp.vec2,
    centres: wp.array(dtype=wp.vec3),
    quats: wp.array(dtype=wp.quat),
    offsets: wp.array(dtype=wp.vec2),
    groups: int,
    lo: float,
    hi: float,
    out: wp.array3d(dtype=float),
):
    """out (N, G, K) m; centres (N*G,) m, quats (N,) xyzw of any norm (only yaw used), offsets (K,) m.

    Launch dim (N, G, K)."""
    n, g, k = wp.tid()
    c = centres[n * groups + g]
    q = quats[n]
    # yaw of q at any norm: atan2(2(wz + xy), w^2 + x^2 - y^2 - z^2) does not change when q is scaled
    yaw = wp.atan2(2.0 * (q[3] * q[2] + q[0] * q[1]), q[3] * q[3] + q[0] * q[0] - q[1] * q[1] - q[2] * q[2])
    cs = wp.cos(yaw)
    sn = wp.sin(yaw)
    off = offsets[k]
    x = c[0] + cs * off[0] - sn * off[1]
    y = c[1] + sn * off[0] + cs * off[1]
    out[n, g, k] = wp.clamp(surface_height(heights, hs, origin, x, y) - c[2], lo, hi)


def _pair(name: str, v) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of numbers, got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return a, b


@dataclass
class HeightScanCfg:
    """Height-scan layout.

    Attributes:
        base_size: ``(Lx, Ly)`` m extent of the yaw-aligned base grid (x forward).
        base_resolution: spacing (m) of the base grid -> ``round(L/res) + 1`` points per axis (17 x 11 = 187).
        base_offset: ``(x, y)`` m of the grid centre in the yaw-aligned base frame.
        base_clip: ``(lo, hi)`` m clip of terrain height minus base height.
        foot_radius: ring radius (m); foot_ring_points: points on the ring; foot_centre: include the centre point.
        foot_clip: ``(lo, hi)`` m clip of terrain height minus foot height.
    """

    base_size: tuple[float, float] = (1.6, 1.0)
    base_resolution: float = 0.1
    base_offset: tuple[float, float] = (0.0, 0.0)
    base_clip: tuple[float, float] = (-1.0, 1.0)
    foot_radius: float = 0.08
    foot_ring_points: int = 8
    foot_centre: bool = True
    foot_clip: tuple[float, float] = (-1.0, 1.0)

    def __post_init__(self):
        self.base_size = _pair("HeightScanCfg.base_size", self.base_size)
        if min(self.base_size) < 0.0:
            raise ValueError(f"HeightScanCfg.base_size must be >= 0, got {self.base_size}")
        r = self.base_resolution
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
            raise ValueError(f"HeightScanCfg.base_resolution must be finite and > 0, got {r!r}")
        self.base_offset = _pair("HeightScanCfg.base_offset", self.base_offset)
        for name in ("base_clip", "foot_clip"):
            lo, hi = _pair(f"HeightScanCfg.{name}", getattr(self, name))
            if not lo < hi:
                raise ValueError(f"HeightScanCfg.{name} must satisfy lo < hi, got {(lo, hi)}")
            setattr(self, name, (lo, hi))
        fr = self.foot_radius
        if isinstance(fr, bool) or not isinstance(fr, (int, float)) or not math.isfinite(fr) or fr < 0:
            raise ValueError(f"HeightScanCfg.foot_radius must be finite and >= 0, got {fr!r}")
        k = self.foot_ring_points
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"HeightScanCfg.foot_ring_points must be an int >= 0, got {k!r}")
        if k == 0 and not self.foot_centre:
            raise ValueError("HeightScanCfg.foot_ring_points must be > 0 when foot_centre is False")

    def base_points(self) -> np.ndarray:
        """``np.float32 (P, 2)`` base-grid offsets, x-major: index ``ix * ny + iy``, x and y ascending."""
        nx = int(round(self.base_size[0] / self.base_resolution)) + 1
        ny = int(round(self.base_size[1] / self.base_resolution)) + 1
        xs = self.base_offset[0] + (np.arange(nx) - 0.5 * (nx - 1)) * self.base_resolution
        ys = self.base_offset[1] + (np.arange(ny) - 0.5 * (ny - 1)) * self.base_resolution
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)

    def foot_points(self) -> np.ndarray:
        """``np.float32 (K, 2)`` foot offsets: centre first (if enabled), then the ring counter-clockwise from +x."""
        a = 2.0 * np.pi * np.arange(self.foot_ring_points) / max(self.foot_ring_points, 1)
        ring = self.foot_radius * np.stack([np.cos(a), np.sin(a)], axis=1)
        pts = [np.zeros((1, 2))] if self.foot_centre else []
        return np.concatenate(pts + [ring], axis=0).astype(np.float32)


class HeightScanner:
    """Base and foot height scans for ``num_envs`` envs (outputs preallocated, overwritten per call)."""

    def __init__(self, cfg: HeightScanCfg, scene: RaycastScene, num_envs: int, device: str | None = None):
        device = check_sensor_args(cfg, HeightScanCfg, scene, num_envs, device)
        self.cfg, self.scene, self.num_envs = cfg, scene, num_envs
        self.device = torch.device(wp.device_to_torch(scene.wp_device))  # e.g. 'cuda' -> cuda:0
        self.base_points = torch.from_numpy(cfg.base_points()).to(self.device)
        self.foot_points = torch.from_numpy(cfg.foot_points()).to(self.device)
        self.num_base_points = self.base_points.shape[0]
        self.num_foot_points = self.foot_points.shape[0]
        self.base_heights = torch.zeros(num_envs, self.num_base_points, device=self.device)
        self.foot_heights = torch.zeros(num_envs, 4, self.num_foot_points, device=self.device)
        self._identity = torch.zeros(num_envs, 4, device=self.device)
        self._identity[:, 3] = 1.0
        self._base_pts_wp = wp.from_torch(self.base_points, dtype=wp.vec2)
        self._foot_pts_wp = wp.from_torch(self.foot_points, dtype=wp.vec2)
        self._base_out_wp = wp.from_torch(self.base_heights.view(num_envs, 1, self.num_base_points))
        self._foot_out_wp = wp.from_torch(self.foot_heights)
        self._identity_wp = wp.from_torch(self._identity, dtype=wp.quat)

    def _launch(self, centres, quats, offsets, groups, k, clip, out):
        sc = self.scene
        wp.launch(
            height_scan_kernel,
            dim=(self.num_envs, groups, k),
            inputs=[
                sc.heights,
                sc.horizontal_scale,
                sc.origin_wp,
                centres,
                quats,
                offsets,
                groups,
                clip[0],
                clip[1],
                out,
            ],
            device=sc.wp_device,
            stream=warp_stream(self.device),
        )

    def base_scan(self, base_pos: torch.Tensor, base_quat: torch.Tensor) -> torch.Tensor:
        """Terrain height minus base height on the yaw-aligned grid: ``(N, P)`` m, clipped to ``base_clip``."""
        n = self.num_envs
        base_pos = check_tensor("base_pos", base_pos, (n, 3), self.device)
        base_quat = check_tensor("base_quat", base_quat, (n, 4), self.device)
        self._launch(
            wp.from_torch(base_pos, dtype=wp.vec3),
            wp.from_torch(base_quat, dtype=wp.quat),
            self._base_pts_wp,
            1,
            self.num_base_points,
            self.cfg.base_clip,
            self._base_out_wp,
        )
        return self.base_heights

    def foot_scan(self, foot_pos: torch.Tensor, base_quat: torch.Tensor | None = None) -> torch.Tensor:
        """Terrain height minus foot height around each foot: ``(N, 4, K)`` m, clipped to ``foot_clip``.

        Args:
            foot_pos: ``(N, 4, 3)`` m world, feet FL, FR, HL, HR.
            base_quat: ``(N, 4)`` xyzw to yaw-align the rings (None: world-aligned).
        """
        n = self.num_envs
        foot_pos = check_tensor("foot_pos", foot_pos, (n, 4, 3), self.device)
        if base_quat is None:
            q_wp = self._identity_wp
        else:
            q_wp = wp.from_torch(check_tensor("base_quat", base_quat, (n, 4), self.device), dtype=wp.quat)
        self._launch(
            wp.from_torch(foot_pos.view(n * 4, 3), dtype=wp.vec3),
            q_wp,
            self._foot_pts_wp,
            4,
            self.num_foot_points,
            self.cfg.foot_clip,
            self._foot_out_wp,
        )
        return self.foot_heights
